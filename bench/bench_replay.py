"""Replay benchmark (docs/design.md §9): messages/s and real-time factor of the replay node at
max rate against a raw read of the same bag (rosbags Reader iteration only) in the same
run (also shown: the same read with cmlf's own bagio reader, which the replay uses, and the
ratios against it in the JSON), and publish timing error (publish wall time - scheduled wall time) p50/p99 at 1x.

    python bench/bench_replay.py [--bag BAG] [--seconds S] [--timing-seconds S]

Without --bag it uses the first bag in bags/ if there is one, else simulates one full
episode with cmlf_ros.sim (about 35 s of bag, 30 Hz camera), or with --synthetic writes a
synthetic one (2 x 600 Hz tactile, 100 Hz gripper pose, 120 Hz mocap, 30 Hz action and
30 Hz 640x240 rgb8 + 32FC1 depth images). The replay runs as its own process (the real
executable) with and without a raw subscriber process on every topic (EventsExecutor).
Prints a table and writes bench/results/replay.json with the machine description.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src" / "cmlf_ros"
sys.path.insert(0, str(SRC))
import machine_info  # noqa: E402  (bench/ is on sys.path when a bench script runs)

SUBSCRIBER = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy
    from cmlf_ros.bagio.msg_types import import_msg_class
    topics = json.loads(sys.argv[1]); out = sys.argv[2]
    rclpy.init()
    node = rclpy.create_node("bench_sub")
    count = [0]; last = [time.monotonic()]
    def cb(_raw):
        count[0] += 1
        last[0] = time.monotonic()
    for name, (mt, reliable, latched) in topics.items():
        q = QoSProfile(depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        node.create_subscription(import_msg_class(mt), name, cb, q, raw=True)
    try:
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor()
    except ImportError:
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor()
    ex.add_node(node)
    print("READY", flush=True)
    t_end = time.monotonic() + float(sys.argv[3])
    while time.monotonic() < t_end and not (count[0] and time.monotonic() - last[0] > 3.0):
        ex.spin_once(timeout_sec=0.1)
    open(out, "w").write(json.dumps({"received": count[0]}))
''')


def env() -> dict:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(SRC) + os.pathsep + e.get("PYTHONPATH", "")
    e["PYTHONUNBUFFERED"] = "1"
    return e


def synthetic_bag(path: Path, seconds: float) -> None:
    import numpy as np
    from rosbags.rosbag2 import StoragePlugin, Writer

    from cmlf_ros.bagio.typestore import typestore

    ts = typestore()
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    TSS, PS = T["cmlf_msgs/msg/TactileSensorState"], T["cmlf_msgs/msg/PillarState"]
    IA, Image = T["cmlf_msgs/msg/InteractionAction"], T["sensor_msgs/msg/Image"]
    PoseS, Pose = T["geometry_msgs/msg/PoseStamped"], T["geometry_msgs/msg/Pose"]
    P, Q = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    t0 = 1_700_000_000 * 10**9
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, 640 * 240 * 3, dtype=np.uint8)
    depth = rng.random(640 * 240, dtype=np.float32).view(np.uint8)

    def hdr(t, f):
        return Header(Time(t // 10**9, t % 10**9), f)

    streams = [("/tactile/left/state", 600), ("/tactile/right/state", 600), ("/gripper/pose", 100),
               ("/mocap/object_pose", 120), ("/gripper/action", 30), ("/camera/color/image_raw", 30),
               ("/camera/depth/image_raw", 30)]
    events = []
    for name, hz in streams:
        for i in range(int(seconds * hz)):
            events.append((t0 + i * 10**9 // hz, name, i))
    events.sort()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        types = {"/tactile/left/state": TSS.__msgtype__, "/tactile/right/state": TSS.__msgtype__,
                 "/gripper/pose": PoseS.__msgtype__, "/mocap/object_pose": PoseS.__msgtype__,
                 "/gripper/action": IA.__msgtype__, "/camera/color/image_raw": Image.__msgtype__,
                 "/camera/depth/image_raw": Image.__msgtype__}
        for name, mt in types.items():
            conns[name] = w.add_connection(name, mt, typestore=ts)
        for t, name, i in events:
            if name.startswith("/tactile"):
                m = TSS(hdr(t, "tactile"), 0, [PS(j, 0., 0., 0., 0., 0., float(i), True, 1) for j in range(9)],
                        0., 0., 1., 0., 0., 0., True)
            elif name.endswith("pose"):
                m = PoseS(hdr(t, "world"), Pose(P(0., 0., float(i)), Q(0., 0., 0., 1.)))
            elif name == "/gripper/action":
                m = IA(hdr(t, "tool"), 0.05, 0.0, 0.0, 1)
            elif "color" in name:
                m = Image(hdr(t, "cam"), 240, 640, "rgb8", 0, 640 * 3, rgb)
            else:
                m = Image(hdr(t, "cam"), 240, 640, "32FC1", 0, 640 * 4, depth)
            w.write(conns[name], t, ts.serialize_cdr(m, types[name]))


def simulated_bag(path: Path) -> Path:
    """One full simulated episode written by the simulator's own bag writer."""
    from cmlf_ros.sim.bag_writer import write_episode_bag
    from cmlf_ros.core.catalog import get_object
    from cmlf_ros.sim.episode import simulate_episode
    from cmlf_ros.sim.protocol import get_config

    print("simulating one episode (about 30 s) ...", flush=True)
    ep = simulate_episode(get_object("cube_h150_t2"), get_config(0), seed=1, frame_rate_hz=30.0)
    return write_episode_bag(ep, path)


def _timed_read(payloads, bag_seconds: float) -> dict:
    """Iterate raw message bytes, counting them: the read's messages/s and real-time factor."""
    n = nbytes = 0
    t = time.perf_counter()
    for raw in payloads:
        n += 1
        nbytes += len(raw)
    el = time.perf_counter() - t
    return {"messages": n, "bytes": nbytes, "elapsed_s": el, "msgs_per_s": n / el,
            "real_time_factor": bag_seconds / el, "bag_seconds": bag_seconds}


def raw_read(bag: Path) -> dict:
    from rosbags.rosbag2 import Reader

    with Reader(bag) as r:  # opening is not timed (the replay's msgs/s does not count it either)
        return _timed_read((raw for _c, _t, raw in r.messages()), (r.end_time - r.start_time) / 1e9)


def bagio_read(bag: Path) -> dict:
    """The same read with cmlf's own reader (bagio.BagReader: the chunk reader for an indexed
    MCAP), which is what the replay reads with."""
    from cmlf_ros.bagio.reader import BagReader

    with BagReader(bag) as r:
        return _timed_read((raw for _tp, _t, raw in r.messages()), r.duration_ns / 1e9)


def run_replay(bag: Path, args: list[str], subscriber_topics: dict | None, tmp: Path, tag: str) -> dict:
    stats = tmp / f"stats_{tag}.json"
    sub = None
    if subscriber_topics is not None:
        script = tmp / "sub.py"
        script.write_text(SUBSCRIBER)
        sub_out = tmp / f"sub_{tag}.json"
        sub = subprocess.Popen([sys.executable, str(script), json.dumps(subscriber_topics), str(sub_out), "300"],
                               env=env(), stdout=subprocess.PIPE, text=True)
        assert sub.stdout.readline().strip() == "READY"
        args = args + ["--wait-for-subscribers", *subscriber_topics, "--wait-timeout", "20"]
    else:
        args = args + ["--no-wait"]   # nobody listens: do not wait for the nodes' subscribers
    res = subprocess.run([sys.executable, "-m", "cmlf_ros.tools.replay", str(bag), "-q",
                          "--stats-json", str(stats), *args], env=env(), capture_output=True, text=True, timeout=600)
    if res.returncode != 0:
        raise SystemExit(f"replay failed ({res.returncode}): {res.stderr[-2000:]}")
    out = json.loads(stats.read_text())
    if sub is not None:
        sub.wait(timeout=60)
        out["received"] = json.loads(sub_out.read_text())["received"]
    return out


def machine() -> dict:
    return machine_info.machine(rmw=os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp (default)"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bag", type=Path, default=None)
    ap.add_argument("--synthetic", action="store_true", help="use the synthetic bag instead of a simulated episode")
    ap.add_argument("--seconds", type=float, default=5.0, help="length of the synthetic episode (s)")
    ap.add_argument("--timing-seconds", type=float, default=10.0, help="bag seconds played at 1x for timing")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "replay.json")
    a = ap.parse_args()
    mach = machine()
    with tempfile.TemporaryDirectory(prefix="bench_replay_") as td:
        tmp = Path(td)
        bag = a.bag
        source = str(bag) if bag is not None else None
        if bag is None and not a.synthetic:
            found = sorted(p for p in (REPO / "bags").glob("*")
                           if (p / "metadata.yaml").exists() or p.suffix == ".mcap")
            if found:
                bag, source = found[0], str(found[0].relative_to(REPO))
        if bag is None and not a.synthetic:
            try:
                bag = simulated_bag(tmp / "sim_episode")
                source = "simulated episode cube_h150_t2 / config 0 / seed 1, 30 Hz camera (cmlf_ros.sim)"
            except ImportError as exc:
                print(f"simulator unavailable ({exc}); using a synthetic bag", flush=True)
        if bag is None:
            bag = tmp / "synthetic"
            print(f"writing a synthetic {a.seconds:g} s episode ...", flush=True)
            synthetic_bag(bag, a.seconds)
            source = f"synthetic {a.seconds:g} s episode (bench_replay.synthetic_bag)"
        from cmlf_ros.bagio.reader import BagReader, replay_qos

        with BagReader(bag) as r:
            topics = {n: (t.msgtype, replay_qos(t.qos).reliable, replay_qos(t.qos).latched)
                      for n, t in r.topics.items()}
        from cmlf_ros.bagio.msg_types import import_msg_class

        for n in list(topics):  # the replay skips topics of unknown type; so does the subscriber
            try:
                import_msg_class(topics[n][0])
            except ImportError:
                del topics[n]
            count = r.message_count
        raw_read(bag)  # warm the page cache
        ref = raw_read(bag)
        own = bagio_read(bag)
        max_nosub = run_replay(bag, ["--max-rate"], None, tmp, "max_nosub")
        max_sub = run_replay(bag, ["--max-rate"], topics, tmp, "max_sub")
        ref2 = raw_read(bag)  # again, after the replays: the reference under the same conditions
        timing = run_replay(bag, ["--rate", "1", "--playback-duration", str(a.timing_seconds)], topics, tmp, "timing")
        timing_rt = run_replay(bag, ["--rate", "1", "--playback-duration", str(a.timing_seconds), "--realtime"],
                               topics, tmp, "timing_rt")
        load_end = os.getloadavg()[0]
    ref_rate = (ref["msgs_per_s"] + ref2["msgs_per_s"]) / 2
    result = {
        "benchmark": "replay", "machine": mach, "bag": source, "messages": count,
        "bag_seconds": ref["bag_seconds"], "raw_read": {"first": ref, "second": ref2, "msgs_per_s_mean": ref_rate},
        "max_rate_no_subscriber": max_nosub, "max_rate_with_subscriber": max_sub, "timing_1x": timing,
        "timing_1x_realtime": timing_rt, "load_avg_1m_at_end": load_end,
        "ratio_vs_raw_read": {"no_subscriber": max_nosub["msgs_per_s"] / ref_rate,
                              "with_subscriber": max_sub["msgs_per_s"] / ref_rate},
        "bagio_read": own,
        "ratio_vs_bagio_read": {"no_subscriber": max_nosub["msgs_per_s"] / own["msgs_per_s"],
                                "with_subscriber": max_sub["msgs_per_s"] / own["msgs_per_s"]},
        "targets": {"ratio_vs_raw_read_min": 0.5, "timing_p99_ms_max": 2.0},
    }
    result["pass"] = {"ratio": result["ratio_vs_raw_read"]["with_subscriber"] >= 0.5,
                      "timing_p99": timing["timing_error_ms"]["p99"] <= 2.0,
                      "timing_p99_realtime": timing_rt["timing_error_ms"]["p99"] <= 2.0}
    rows = [
        ("raw read (rosbags Reader iteration)", ref_rate, ref["real_time_factor"], "", ""),
        ("read with bagio.BagReader (the replay's)", own["msgs_per_s"], own["real_time_factor"],
         f"{own['msgs_per_s'] / ref_rate:.2f}x", ""),
        ("replay --max-rate, no subscriber", max_nosub["msgs_per_s"], max_nosub["real_time_factor"],
         f"{max_nosub['msgs_per_s'] / ref_rate:.2f}x", ""),
        ("replay --max-rate, raw subscriber", max_sub["msgs_per_s"], max_sub["real_time_factor"],
         f"{max_sub['msgs_per_s'] / ref_rate:.2f}x", f"{max_sub['received']}/{max_sub['messages']}"),
        ("replay --rate 1 (timing run)", timing["msgs_per_s"], timing["real_time_factor"], "",
         f"{timing['received']}/{timing['messages']}"),
    ]
    print(f"\nmachine: {mach['cpu']} x{mach['cores']}, Python {mach['python']}, load {mach['loadavg_start'][0]:.2f}")
    print(f"bag: {result['bag']}: {count} messages, {ref['bag_seconds']:.2f} s, {ref['bytes'] / 1e6:.1f} MB\n")
    print(f"{'run':40s} {'msgs/s':>10s} {'RTF':>8s} {'vs raw':>8s} {'received':>12s}")
    for name, mps, rtf, rel, rec in rows:
        print(f"{name:40s} {mps:10.0f} {rtf:8.2f} {rel:>8s} {rec:>12s}")
    print("\ntiming error at 1x (publish - scheduled), target p99 <= 2 ms:")
    for name, t in (("default scheduling", timing), ("--realtime (SCHED_RR)", timing_rt)):
        te = t["timing_error_ms"]
        print(f"  {name:24s} {te['n']} msgs: p50 {te['p50']:.3f} ms, p99 {te['p99']:.3f} ms, max {te['max']:.3f} ms"
              f", received {t['received']}/{t['messages']}")
    print(f"load average (1 min) at start {mach['loadavg_start'][0]:.2f}, at end {load_end:.2f}")
    print(f"pass: {result['pass']}")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=2))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
