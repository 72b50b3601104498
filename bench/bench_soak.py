"""Soak benchmark: episode bags in sequence, then one bag with --loop, at 1x into one set of
running nodes, as a user runs them (the four nodes started once with their default
parameters, then plain ``replay BAG --rate 1`` after ``replay BAG --rate 1``).

    python bench/bench_soak.py --minutes N [--bags BAG ...] [--params FILE] [--lossless]
                               [--dds-profile XML] [--out bench/results/soak.json]

The first half of the time plays the bags one after another (cycling through them), the
second half one ``replay --loop`` of the first bag. Reported:

* per episode: beliefs published (of 99), steps with a visual / tactile observation (node
  against offline batch inference on the same bag, ``infer_bag``), and the largest difference
  from offline of a property's mean or std, as a fraction of the property's range. An episode
  counts as *complete and equal* when it has 99 beliefs, the offline observation counts, and
  differences <= 1e-4 (issue 16's target); and the tactile samples the restructurer gap-filled
  (lost in transport: a cause of a difference);
* the RSS of every node over time (sampled every ``--sample-period`` s), and its growth from
  the end of the first episode to the end (target <= 20 MB);
* the CPU share: CPU seconds / wall seconds of every node and of the replays (1.0 = one core),
  and of all of them together as a fraction of the machine's cores.

Prints tables and writes JSON with the machine description. Every process runs the source
tree (PYTHONPATH=src), in a DDS domain of its own.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src" / "cmlf_ros"
sys.path.insert(0, str(SRC))
import machine_info  # noqa: E402  (bench/ is on sys.path when a bench script runs)

from cmlf_ros.core.step_grid import NUM_STEPS  # noqa: E402

NODES = ("superquadric_node", "mask_projector_node", "tactile_restructurer_node", "filter_node")
DEFAULT_BAGS = sorted(p for p in (REPO / "bags").iterdir() if (p / "metadata.yaml").is_file())
EQUAL_TOL = 1e-4            # normalised difference from offline (issue 16)
RSS_GROWTH_TARGET_MB = 20.0
PAGE = os.sysconf("SC_PAGE_SIZE")
HZ = os.sysconf("SC_CLK_TCK")


# ---------------------------------------------------------------------------- measurements
def proc_sample(pid: int) -> tuple[float, float] | None:
    """(RSS MB, CPU seconds) of a live process from /proc; None when it has gone."""
    try:
        rss = int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * PAGE / 1e6
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return rss, (int(fields[11]) + int(fields[12])) / HZ      # utime + stime
    except (OSError, ValueError, IndexError):
        return None


class Sampler(threading.Thread):
    """Samples RSS and CPU seconds of `pids` ({name: pid}) every `period` s into `samples`:
    [wall_s since start, {name: [rss_mb, cpu_s]}]."""

    def __init__(self, pids: dict[str, int], period: float):
        super().__init__(daemon=True)
        self.pids, self.period = pids, period
        self.t0 = time.monotonic()
        self.samples: list = []
        self.stop = threading.Event()

    def sample(self) -> None:
        now = {n: s for n, p in self.pids.items() if (s := proc_sample(p)) is not None}
        self.samples.append([round(time.monotonic() - self.t0, 2), {n: [round(r, 1), round(c, 2)]
                                                                    for n, (r, c) in now.items()}])

    def run(self) -> None:
        while not self.stop.wait(self.period):
            self.sample()


class BeliefLog:
    """/object_properties received by an rclpy node spun in a thread: (monotonic s, step, mean
    (6,), std (6,), visual_observed, tactile_observed), and the gap-filled samples of every
    /cmlf/tactile_obs window (samples the restructurer did not receive)."""

    def __init__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from cmlf_msgs.msg import ObjectProperties, TactileObservation

        rclpy.init()
        self.node = rclpy.create_node("soak_belief_log")
        self.rows: list = []
        self.windows: list = []      # (monotonic s, missing_samples) of every tactile window
        self.lock = threading.Lock()
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(ObjectProperties, "/object_properties", self._on, reliable)
        self.node.create_subscription(TactileObservation, "/cmlf/tactile_obs",
                                      lambda m: self.windows.append((time.monotonic(), int(m.missing_samples))),
                                      reliable)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.running = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on(self, m) -> None:
        with self.lock:
            self.rows.append((time.monotonic(), int(m.step), np.array([p.mean for p in m.properties]),
                              np.array([p.std for p in m.properties]), bool(m.visual_observed),
                              bool(m.tactile_observed)))

    def _spin(self) -> None:
        while self.running:
            self.ex.spin_once(timeout_sec=0.1)

    def wait_subscribers(self, topic: str, n: int, timeout: float) -> float | None:
        """Seconds until `topic` had `n` subscriptions in the graph; None after `timeout`."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if self.node.count_subscribers(topic) >= n:
                return time.monotonic() - t0
            time.sleep(0.1)
        return None

    def since(self, t: float) -> list:
        with self.lock:
            return [r for r in self.rows if r[0] >= t]

    def close(self) -> None:
        import rclpy

        self.running = False
        self.thread.join(timeout=2)
        self.node.destroy_node()
        rclpy.try_shutdown()


# ---------------------------------------------------------------------------- offline reference
def offline_reference(bags: list[Path], model: str | None) -> tuple[dict, np.ndarray]:
    """({bag: belief}, property ranges (6,)) from infer_bag, the numbers the nodes must publish."""
    from cmlf_ros.tools.infer_bag import infer_bag

    ref, ranges = {}, None
    for b in bags:
        belief, _, loaded = infer_bag(b, model)
        ref[str(b)] = belief
        ranges = loaded.alignment.ranges[:, 1] - loaded.alignment.ranges[:, 0]
    return ref, ranges


def score(rows: list, belief, ranges: np.ndarray) -> dict:
    """One episode's beliefs against offline inference on its bag (see module docstring)."""
    by_step = {r[1]: r for r in rows}
    steps = sorted(by_step)
    diff = 0.0
    for k in steps:
        if 0 <= k < len(belief.property_mean):
            _, _, m, s, _, _ = by_step[k]
            diff = max(diff, float(np.max(np.abs(m - belief.property_mean[k]) / ranges)),
                       float(np.max(np.abs(s - belief.property_std[k]) / ranges)))
    vis = sum(by_step[k][4] for k in steps)
    tac = sum(by_step[k][5] for k in steps)
    ref_vis, ref_tac = int(belief.visual_observed.sum()), int(belief.tactile_observed.sum())
    complete = len(steps) == NUM_STEPS and vis == ref_vis and tac == ref_tac
    return {"beliefs": len(steps), "visual": int(vis), "visual_offline": ref_vis, "tactile": int(tac),
            "tactile_offline": ref_tac, "max_norm_diff": diff if steps else None,
            "complete": complete, "equal": bool(steps) and diff <= EQUAL_TOL,
            "ok": complete and bool(steps) and diff <= EQUAL_TOL}


def split_episodes(rows: list) -> list[list]:
    """Beliefs in arrival order -> episodes: a new one starts where the step index goes back."""
    out: list[list] = []
    last = None
    for r in rows:
        if last is None or r[1] <= last:
            out.append([])
        out[-1].append(r)
        last = r[1]
    return out


# ---------------------------------------------------------------------------- processes
def child_env(domain: int) -> dict:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(SRC) + os.pathsep + e.get("PYTHONPATH", "")
    e["PYTHONUNBUFFERED"] = "1"
    e["ROS_DOMAIN_ID"] = str(domain)
    e.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return e


def start_nodes(env: dict, logs: Path, params: str | None) -> dict[str, subprocess.Popen]:
    procs = {}
    for name in NODES:
        cmd = [sys.executable, "-m", f"cmlf_ros.nodes.{name}"]
        if params:
            cmd += ["--ros-args", "--params-file", params]
        procs[name] = subprocess.Popen(cmd, env=env, stdout=open(logs / f"{name}.log", "w"), stderr=subprocess.STDOUT)
    return procs


def replay_cmd(bag: Path, loop: bool, lossless: bool, stats: Path) -> list[str]:
    cmd = [sys.executable, "-m", "cmlf_ros.tools.replay", str(bag), "--rate", "1", "-q",
           "--stats-json", str(stats)]
    if loop:
        cmd.append("--loop")
    if lossless:
        cmd += ["--qos-profile-overrides-path", str(SRC / "config" / "replay_qos_lossless.yaml")]
    return cmd


def wait_lines(stderr: str) -> list[str]:
    """The replay's lines about its subscriber wait."""
    keys = ("waiting up to", "subscribers matched", "too few subscribers", "no subscriber")
    return [ln.split("]: ", 1)[-1] for ln in stderr.splitlines() if any(k in ln for k in keys)]


def play(bag: Path, env: dict, tmp: Path, tag: str, lossless: bool, loop_episodes: int = 0,
         log: BeliefLog | None = None, bag_s: float = 35.0) -> dict:
    """One replay process. With `loop_episodes`, --loop until the filter finished that many
    episodes (its step 98), or their bag time plus 30 s passed."""
    stats = tmp / f"stats_{tag}.json"
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    p = subprocess.Popen(replay_cmd(bag, bool(loop_episodes), lossless, stats), env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if loop_episodes:
        deadline = t0 + loop_episodes * bag_s + 30.0
        while time.monotonic() < deadline and p.poll() is None:
            if log is not None and sum(r[1] == NUM_STEPS - 1 for r in log.since(t0)) >= loop_episodes:
                break
            time.sleep(0.2)
        p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    s = json.loads(stats.read_text()) if stats.exists() else {}
    return {"bag": str(bag), "loop": bool(loop_episodes), "t0": t0, "t1": time.monotonic(), "rc": p.returncode,
            "cpu_s": cpu, "messages": s.get("messages"), "loops": s.get("loops"), "wait": wait_lines(err),
            "stderr_tail": err[-1500:] if p.returncode not in (0, 130) else ""}


# ---------------------------------------------------------------------------- report
def rss_report(samples: list, t_first_end: float, t0: float) -> dict:
    """Per node: RSS at the first sample, after the first episode, at the end, max; growth."""
    out = {}
    names = sorted({n for _, d in samples for n in d})
    cut = t_first_end - t0
    for n in names:
        series = [(t, d[n][0]) for t, d in samples if n in d]
        after = [r for t, r in series if t >= cut]
        out[n] = {"start_mb": series[0][1], "after_first_episode_mb": after[0] if after else None,
                  "end_mb": series[-1][1], "max_mb": max(r for _, r in series),
                  "growth_after_first_mb": round(series[-1][1] - after[0], 1) if after else None}
    return out


def cpu_report(samples: list, plays: list, cores: int) -> dict:
    first, last = samples[0], samples[-1]
    wall = last[0] - first[0]
    out = {n: round((last[1][n][1] - first[1][n][1]) / wall, 3) for n in last[1] if n in first[1]}
    out["replay"] = round(sum(p["cpu_s"] for p in plays) / wall, 3)
    out["all_of_machine"] = round(sum(out.values()) / cores, 3)
    return out


def print_tables(episodes: list, rss: dict, cpu: dict) -> None:
    print(f"\n{'#':>3} {'mode':5} {'bag':34} {'beliefs':>8} {'visual':>9} {'tactile':>9} {'gaps':>6} "
          f"{'max diff':>9}  ok")
    for i, e in enumerate(episodes):
        d = "-" if e["max_norm_diff"] is None else f"{e['max_norm_diff']:.2g}"
        print(f"{i + 1:3d} {e['mode']:5} {Path(e['bag']).name[:34]:34} {e['beliefs']:5d}/99 "
              f"{e['visual']:4d}/{e['visual_offline']:<4d} {e['tactile']:4d}/{e['tactile_offline']:<4d} "
              f"{e['tactile_gap_filled']:6d} {d:>9}  "
              f"{'yes' if e['ok'] else 'NO'}")
    print(f"\n{'node':28} {'RSS start':>10} {'after ep1':>10} {'end':>8} {'max':>8} {'growth':>8} {'CPU':>6}")
    for n, r in rss.items():
        print(f"{n:28} {r['start_mb']:10.0f} {r['after_first_episode_mb'] or float('nan'):10.0f} "
              f"{r['end_mb']:8.0f} {r['max_mb']:8.0f} {r['growth_after_first_mb'] or float('nan'):8.1f} "
              f"{cpu.get(n, float('nan')):6.2f}")
    print(f"{'replay processes':28} {'':>46} {cpu['replay']:6.2f}")
    print(f"CPU share of the machine, nodes + replay: {cpu['all_of_machine']:.2f} (MB; CPU in cores)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="soak length (default 10)")
    ap.add_argument("--bags", nargs="+", type=Path, default=DEFAULT_BAGS, help="episode bags (default: bags/)")
    ap.add_argument("--model", default=None, help="model for the offline reference (the filter's default)")
    ap.add_argument("--params", default=None, help="a params file for the nodes (default: their defaults)")
    ap.add_argument("--lossless", action="store_true", help="replay with config/replay_qos_lossless.yaml")
    ap.add_argument("--dds-profile", default=None, metavar="XML",
                    help="export this Fast DDS profile to every process (e.g. "
                         "src/cmlf_ros/config/fastdds_lossless_replay.xml; default: Fast DDS's defaults)")
    ap.add_argument("--sample-period", type=float, default=5.0, help="RSS / CPU sampling period, s")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "soak.json")
    args = ap.parse_args()

    print(f"offline reference for {len(args.bags)} bags ...", flush=True)
    ref, ranges = offline_reference(args.bags, args.model)
    if args.dds_profile:
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(Path(args.dds_profile).resolve())
    env = child_env(150 + os.getpid() % 80)
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    tmp = Path(tempfile.mkdtemp(prefix="soak_"))
    log = BeliefLog()
    procs = start_nodes(env, tmp, args.params)
    # the soak measures running nodes: start-up (imports, model load) is over before the first bag
    startup_s = log.wait_subscribers("/gripper/action", len(NODES), 120.0)
    print(f"nodes up after {startup_s if startup_s is None else round(startup_s, 1)} s", flush=True)
    sampler = Sampler({n: p.pid for n, p in procs.items()}, args.sample_period)
    sampler.sample()
    sampler.start()
    t_start = sampler.t0
    budget = args.minutes * 60.0
    plays: list[dict] = []
    bag_s = 35.0
    try:
        i = 0
        while not plays or time.monotonic() - t_start + bag_s + 8 <= budget / 2:   # sequence phase
            b = args.bags[i % len(args.bags)]
            print(f"[{time.monotonic() - t_start:6.0f} s] replay {b.name}", flush=True)
            plays.append(play(b, env, tmp, f"seq{i}", args.lossless))
            bag_s = max(bag_s, plays[-1]["t1"] - plays[-1]["t0"] - 6.0)
            i += 1
        left = budget - (time.monotonic() - t_start)
        n_loops = max(1, int(left // (bag_s + 1.0)))
        print(f"[{time.monotonic() - t_start:6.0f} s] replay --loop {args.bags[0].name} for {n_loops} episodes",
              flush=True)
        plays.append(play(args.bags[0], env, tmp, "loop", args.lossless, n_loops, log, bag_s))
        plays[-1]["loop_episodes"] = n_loops
        time.sleep(2.0)   # the last steps' beliefs
    finally:
        sampler.stop.set()
        sampler.sample()
        alive = {n: p.poll() is None for n, p in procs.items()}
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        log.close()

    episodes = []
    for j, pl in enumerate(plays):
        t_end = plays[j + 1]["t0"] if j + 1 < len(plays) else time.monotonic()
        rows = [r for r in log.rows if pl["t0"] <= r[0] < t_end]
        eps = split_episodes(rows)
        want = pl.get("loop_episodes", 1)
        eps = (eps + [[]] * want)[:want]
        for e in eps:
            t_lo, t_hi = (e[0][0] - 0.5, e[-1][0] + 0.5) if e else (0.0, -1.0)
            gaps = sum(n for t, n in log.windows if t_lo <= t <= t_hi)
            episodes.append({"mode": "loop" if pl["loop"] else "seq", "bag": pl["bag"],
                             **score(e, ref[pl["bag"]], ranges), "tactile_gap_filled": gaps})
    first_end = plays[0]["t1"]
    rss = rss_report(sampler.samples, first_end, t_start)
    cpu = cpu_report(sampler.samples, plays, os.cpu_count() or 1)
    print_tables(episodes, rss, cpu)
    ok = sum(e["ok"] for e in episodes)
    growth = max((r["growth_after_first_mb"] or 0.0) for r in rss.values())
    print(f"\n{ok} of {len(episodes)} episodes complete and equal to offline (target: all); "
          f"largest RSS growth after the first episode {growth:.1f} MB (target <= {RSS_GROWTH_TARGET_MB:g}); "
          f"nodes alive at the end: {sum(alive.values())} of {len(alive)}")
    doc = {
        "benchmark": "soak", "machine": machine_info.machine(), "minutes": args.minutes,
        "bags": [str(b) for b in args.bags], "params": args.params, "lossless": args.lossless,
        "dds_profile": os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE"),
        "wall_s": round(sampler.samples[-1][0], 1), "node_startup_s": startup_s,
        "targets": {"episodes_ok": "all", "rss_growth_after_first_mb": RSS_GROWTH_TARGET_MB,
                    "equal_tolerance": EQUAL_TOL},
        "summary": {"episodes": len(episodes), "episodes_ok": ok, "max_rss_growth_mb": growth,
                    "nodes_alive_at_end": alive},
        "episodes": episodes, "rss": rss, "cpu_share": cpu,
        "plays": [{k: v for k, v in p.items() if k not in ("t0", "t1")} | {"start_s": round(p["t0"] - t_start, 1),
                                                                           "end_s": round(p["t1"] - t_start, 1)}
                  for p in plays],
        "samples": sampler.samples, "logs": str(tmp),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
