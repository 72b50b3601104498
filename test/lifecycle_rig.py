"""One set of running cmlf nodes fed bag after bag by separate replay processes.

The four perception nodes start once, as real processes with the pipeline's parameters
(lossless replay: reliable inputs, use_sim_time), and a collector in this process records
/object_properties and /diagnostics. `Rig.play(bag, rate)` replays one bag into them and
returns when every belief of its episode(s) has arrived (or the nodes went quiet).

Used by test_episode_lifecycle.py; runnable on its own for a quick look:
    python test/lifecycle_rig.py --rate 0 BAG BAG ...
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src" / "cmlf_ros"
CONFIG = SRC / "config"
NODES = ("superquadric_node", "mask_projector_node", "tactile_restructurer_node", "filter_node")
NUM_STEPS = 99


def node_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_LOGGING_BUFFERED_STREAM"] = "0"
    # what `pipeline` exports for lossless max-rate replay
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(CONFIG / "fastdds_lossless_replay.xml"))
    for k, v in yaml.safe_load((CONFIG / "pipeline.yaml").read_text())["pipeline"]["env"].items():
        env.setdefault(k, str(v))
    return env


def write_params(path: Path) -> Path:
    """The pipeline's `parameters` section as a ROS 2 params file."""
    params = yaml.safe_load((CONFIG / "pipeline.yaml").read_text())["parameters"]
    path.write_text(yaml.safe_dump(params))
    return path


@dataclass
class Episode:
    """The beliefs of one episode, in arrival order."""

    steps: list[int]
    mean: np.ndarray        # (n, 6)
    std: np.ndarray         # (n, 6)
    visual: np.ndarray      # (n,) bool
    tactile: np.ndarray     # (n,) bool


class Collector:
    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        from cmlf_msgs.msg import ObjectProperties

        rclpy.init()
        self.node = Node("lifecycle_test_collector")
        self.beliefs: list = []
        self.diag: dict[str, dict[str, str]] = {}
        self.lock = threading.Lock()
        keep_all = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(ObjectProperties, "/object_properties", self._on_belief, keep_all)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, keep_all)
        self.ex = rclpy.executors.SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self.ex.spin, daemon=True)
        self.thread.start()

    def _on_belief(self, m) -> None:
        with self.lock:
            self.beliefs.append(m)

    def _on_diag(self, arr) -> None:
        with self.lock:
            for st in arr.status:
                self.diag[st.name] = {kv.key: kv.value for kv in st.values}

    def count(self) -> int:
        with self.lock:
            return len(self.beliefs)

    def episodes(self) -> list[Episode]:
        """Beliefs split where the step index starts again at 0."""
        with self.lock:
            msgs = list(self.beliefs)
        groups: list[list] = []
        for m in msgs:
            if not groups or m.step == 0 or m.step <= groups[-1][-1].step:
                groups.append([])
            groups[-1].append(m)
        return [Episode([m.step for m in g], np.array([[p.mean for p in m.properties] for m in g]),
                        np.array([[p.std for p in m.properties] for m in g]),
                        np.array([m.visual_observed for m in g]), np.array([m.tactile_observed for m in g]))
                for g in groups]

    def close(self) -> None:
        import rclpy

        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown()


class Rig:
    """The four nodes (started once) plus the collector."""

    def __init__(self, workdir: Path):
        self.workdir = Path(workdir)
        self.env = node_env()
        params = write_params(self.workdir / "params.yaml")
        self.procs: dict[str, tuple[subprocess.Popen, object]] = {}
        for name in NODES:
            log = open(self.workdir / f"{name}.log", "w")
            self.procs[name] = (subprocess.Popen(
                [sys.executable, "-m", "cmlf_ros.nodes.launch", name, "--ros-args", "--params-file", str(params)],
                env=self.env, stdout=log, stderr=subprocess.STDOUT), log)
        self.collector = Collector()
        self.replays = 0

    def log(self, name: str) -> str:
        return (self.workdir / f"{name}.log").read_text(errors="replace")

    def wait_up(self, timeout: float = 60.0) -> None:
        """Until every node is subscribed (the filter last: it loads its model first)."""
        n = self.collector.node
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if (n.count_subscribers("/gripper/action") >= 4 and n.count_publishers("/object_properties") >= 1
                    and n.count_subscribers("/cmlf/visual_obs") >= 1):
                return
            dead = [k for k, (p, _) in self.procs.items() if p.poll() is not None]
            if dead:
                raise RuntimeError(f"node(s) died at start-up: {dead}\n" + "\n".join(self.log(d)[-2000:] for d in dead))
            time.sleep(0.2)
        raise RuntimeError("nodes not up in time")

    def play(self, bag: Path, rate: float, *, loops: int = 1, quiet_s: float = 8.0,
             timeout: float = 400.0) -> str:
        """Replay `bag` once (or `loops` times with --loop) and wait for its beliefs: returns the
        replay's output. Waits until NUM_STEPS * loops new beliefs arrived, or none for quiet_s
        after the replay finished."""
        self.replays += 1
        start = self.collector.count()
        want = start + NUM_STEPS * loops
        cmd = [sys.executable, "-m", "cmlf_ros.tools.replay", str(bag), "--rate", str(rate), "-q",
               "--qos-profile-overrides-path", str(CONFIG / "replay_qos_lossless.yaml"),
               "--wait-for-subscribers", "/camera/points", "/tactile/left/state", "/tactile/right/state",
               "/gripper/action:4", "--wait-timeout", "30", "--delay", "0.5",
               "--node-name", f"replay{self.replays}"]
        if loops > 1:
            cmd.append("--loop")
        out = open(self.workdir / f"replay{self.replays}.log", "w")
        proc = subprocess.Popen(cmd, env=self.env, stdout=out, stderr=subprocess.STDOUT)
        end = time.monotonic() + timeout
        last_n, last_t = start, time.monotonic()
        while time.monotonic() < end:
            n = self.collector.count()
            if n != last_n:
                last_n, last_t = n, time.monotonic()
            if n >= want:
                break
            if proc.poll() is not None and time.monotonic() - last_t > quiet_s:
                break
            time.sleep(0.1)
        if loops > 1 and proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
        out.close()
        return (self.workdir / f"replay{self.replays}.log").read_text(errors="replace")

    def close(self) -> dict[str, int | None]:
        """SIGINT every node; their exit codes (None: had to be killed)."""
        codes: dict[str, int | None] = {}
        for p, _ in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for name, (p, log) in self.procs.items():
            try:
                codes[name] = p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                codes[name] = None
            log.close()
        self.collector.close()
        return codes


def compare(ep: Episode, belief, ranges: np.ndarray) -> tuple[float, float]:
    """Max |node - offline| / range of the means and of the stds over the steps both have."""
    n = min(len(ep.steps), len(belief.property_mean))
    idx = np.asarray(ep.steps[:n])
    dm = np.abs(ep.mean[:n] - belief.property_mean[idx]) / ranges
    ds = np.abs(ep.std[:n] - belief.property_std[idx]) / ranges
    return float(dm.max()), float(ds.max())


def describe(ep: Episode) -> str:
    return (f"{len(ep.steps)} beliefs (steps {ep.steps[0]}..{ep.steps[-1]}), visual {int(ep.visual.sum())}, "
            f"tactile {int(ep.tactile.sum())}")


if __name__ == "__main__":
    import argparse
    import tempfile

    sys.path.insert(0, str(SRC))
    from cmlf_ros.tools.infer_bag import infer_bag

    ap = argparse.ArgumentParser()
    ap.add_argument("bags", nargs="+")
    ap.add_argument("--rate", type=float, default=0.0)
    ap.add_argument("--loops", type=int, default=1)
    a = ap.parse_args()
    offline = {}
    for b in set(a.bags):
        belief, _, loaded = infer_bag(b)
        offline[b] = belief
        ranges = loaded.alignment.ranges[:, 1] - loaded.alignment.ranges[:, 0]
    wd = Path(tempfile.mkdtemp(prefix="lifecycle_"))
    print("logs in", wd)
    rig = Rig(wd)
    try:
        rig.wait_up()
        order = []
        for b in a.bags:
            t = time.monotonic()
            rig.play(Path(b), a.rate, loops=a.loops)
            order += [b] * a.loops
            print(f"{b}: {time.monotonic() - t:.1f} s", flush=True)
        eps = rig.collector.episodes()
        for i, ep in enumerate(eps):
            b = order[i] if i < len(order) else None
            cmp = compare(ep, offline[b], ranges) if b else None
            print(i, b, describe(ep), cmp)
        print(rig.collector.diag)
    finally:
        print(rig.close())
