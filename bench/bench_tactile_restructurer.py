"""Tactile restructurer benchmark (docs/design.md §9).

A separate publisher process sends 2 × 600 Hz cmlf_msgs/TactileSensorState (best effort,
stamps = publish wall time) and 30 Hz /gripper/action (one long non-IDLE episode) for
`--seconds` (default 60). Measured in the same run, concurrently on the same topics:
  * the tactile_restructurer_node process (raw CDR + EventsExecutor, its defaults),
  * a bare rclpy subscriber process (typed messages, SingleThreadedExecutor, no work),
  * a bare raw subscriber process (raw=True, EventsExecutor, no work).
CPU = (utime + stime) from /proc over the measurement window (after a warm-up), as % of one
core. Also: samples received vs published, dropped (gap) count and gap-filled samples in
the windows, window latency = receipt of /cmlf/tactile_obs at a subscriber in this process
minus the publish time of the last input sample the window needs (t_k + 23.3 ms lookahead).

    python bench/bench_tactile_restructurer.py [--seconds 60] [--realtime PRIO]

Prints a table and writes bench/results/tactile_restructurer.json (machine included).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import numpy as np

import machine_info

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src" / "cmlf_ros"
sys.path.insert(0, str(SRC))

PUBLISHER = textwrap.dedent('''
    import json, struct, sys, time
    import numpy as np
    import rclpy
    from rclpy.serialization import serialize_message
    from cmlf_msgs.msg import InteractionAction, PillarState, TactileSensorState
    from cmlf_ros.nodes.conversions import ns_to_stamp, stamp_to_ns
    from cmlf_ros.nodes.qos import reliable_qos, sensor_qos
    from cmlf_ros.nodes.runtime import make_executor
    seconds, out, rate = float(sys.argv[1]), sys.argv[2], 600.0
    rclpy.init()
    node = rclpy.create_node("bench_tactile_pub")
    pubs = [node.create_publisher(TactileSensorState, t, sensor_qos(1000))
            for t in ("/tactile/left/state", "/tactile/right/state")]
    pa = node.create_publisher(InteractionAction, "/gripper/action", reliable_qos(100))
    tmpl = []
    for sid, fid in ((0, "tactile_left"), (1, "tactile_right")):
        m = TactileSensorState(); m.header.frame_id = fid; m.sensor_id = sid
        m.pillars = [PillarState(id=i, fx=0.01 * i, fy=-0.02 * i, fz=0.5 + 0.1 * i, in_contact=True, slip_state=1)
                     for i in range(9)]
        m.gfx, m.gfy, m.gfz, m.gtz = 0.1, -0.3, 4.5, 0.001
        tmpl.append(bytearray(serialize_message(m)))
    # wait for the subscribers (node, bare typed, bare raw)
    t_wait = time.time()
    while time.time() - t_wait < 30 and min(p.get_subscription_count() for p in pubs) < int(sys.argv[3]):
        time.sleep(0.05)
    time.sleep(0.5)
    stamps, sent = [], []
    start = time.monotonic(); start_ns = time.time_ns(); i = 0; next_action = start
    while True:
        now = time.monotonic()
        if now - start >= seconds:
            break
        if now >= next_action:
            a = InteractionAction(); ns = time.time_ns()
            a.header.stamp = ns_to_stamp(ns); a.header.frame_id = "tool0"; a.phase = 1; a.gripper_width = 0.08
            pa.publish(a); next_action += 1.0 / 30.0
        target = start + i / rate
        if now < target:
            time.sleep(min(target - now, 0.0005))
            continue
        ns = start_ns + (i * 1_000_000_000) // 600  # sensor clock: uniform 600 Hz stamps
        for b in tmpl:
            struct.pack_into("<iI", b, 4, ns // 1_000_000_000, ns % 1_000_000_000)
        for p, b in zip(pubs, tmpl):
            p.publish(bytes(b))
        stamps.append(ns); sent.append(time.time_ns()); i += 1
    a = InteractionAction(); ns = time.time_ns(); a.header.stamp = ns_to_stamp(ns); a.phase = 0
    pa.publish(a)
    time.sleep(1.0)
    np.save(out, np.array([stamps, sent], dtype=np.int64))
    node.destroy_node(); rclpy.shutdown()
''')

BARE = textwrap.dedent('''
    import sys, time, json
    import rclpy
    from cmlf_msgs.msg import TactileSensorState
    from cmlf_ros.nodes.conversions import ns_to_stamp, stamp_to_ns
    from cmlf_ros.nodes.qos import reliable_qos, sensor_qos
    from cmlf_ros.nodes.runtime import make_executor
    raw = sys.argv[1] == "raw"; out = sys.argv[2]
    rclpy.init()
    node = rclpy.create_node("bench_bare_" + sys.argv[1])
    count = [0]
    def cb(_m):
        count[0] += 1
    for t in ("/tactile/left/state", "/tactile/right/state"):
        node.create_subscription(TactileSensorState, t, cb, sensor_qos(1000), raw=raw)
    ex = make_executor("events" if raw else "single"); ex.add_node(node)
    try:
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    open(out, "w").write(json.dumps({"received": count[0]}))
''')


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def machine() -> dict:
    return machine_info.machine()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--warmup", type=float, default=3.0, help="seconds excluded from the CPU window")
    ap.add_argument("--realtime", type=int, default=0, metavar="PRIO",
                    help="run the node with realtime_priority PRIO (SCHED_RR; 0 = normal scheduling)")
    ap.add_argument("--node-param", action="append", default=[], metavar="NAME:=VALUE",
                    help="extra parameter of the node (repeatable), e.g. poll_period_s:=0.0 for per-sample callbacks")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "tactile_restructurer.json"))
    a = ap.parse_args(argv)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("ROS_DOMAIN_ID", str(50 + os.getpid() % 50))
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    tmp = Path(tempfile.mkdtemp(prefix="bench_tactile_"))
    info = machine()

    import rclpy
    from cmlf_msgs.msg import TactileObservation
    from cmlf_ros.core.tactile_restructure import LOOKAHEAD_NS
    from cmlf_ros.nodes.conversions import stamp_to_ns
    from cmlf_ros.nodes.qos import reliable_qos
    from cmlf_ros.nodes.runtime import make_executor

    rclpy.init()
    col = rclpy.create_node("bench_tactile_collector")
    windows = []
    diag = {}
    from diagnostic_msgs.msg import DiagnosticArray

    def on_diag(arr):
        for st in arr.status:
            if st.name == "tactile_restructurer_node":
                diag.update({kv.key: kv.value for kv in st.values})

    col.create_subscription(DiagnosticArray, "/diagnostics", on_diag, reliable_qos(100))
    col.create_subscription(TactileObservation, "/cmlf/tactile_obs",
                            lambda m: windows.append((time.time_ns(), stamp_to_ns(m.header.stamp),
                                                      m.missing_samples)),
                            reliable_qos(1000))
    ex = make_executor("single")
    ex.add_node(col)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.1)

    th = threading.Thread(target=spin, daemon=True)
    th.start()

    node = subprocess.Popen([sys.executable, "-m", "cmlf_ros.nodes.tactile_restructurer_node", "--ros-args",
                             "-p", "num_steps:=100000", "-p", f"realtime_priority:={a.realtime}",
                             *[x for kv in a.node_param for x in ("-p", kv)]], env=env,
                            stdout=open(tmp / "node.log", "w"), stderr=subprocess.STDOUT)
    bare = {k: subprocess.Popen([sys.executable, "-c", BARE, k, str(tmp / f"bare_{k}.json")], env=env)
            for k in ("typed", "raw")}
    time.sleep(2.0)
    pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, str(a.seconds), str(tmp / "stamps.npy"), "3"], env=env)
    # wait for the publisher to start publishing, then warm up
    t_start = time.time()
    while not windows and time.time() - t_start < 60:
        time.sleep(0.05)
    time.sleep(a.warmup)
    procs = {"node": node, "bare_typed": bare["typed"], "bare_raw": bare["raw"], "publisher": pub}
    c0 = {k: cpu_seconds(p.pid) for k, p in procs.items()}
    w0 = time.monotonic()
    meas = max(5.0, a.seconds - a.warmup - 2.0)
    time.sleep(meas)
    c1 = {k: cpu_seconds(p.pid) for k, p in procs.items()}
    wall = time.monotonic() - w0
    pub.wait(timeout=a.seconds + 60)
    time.sleep(2.5)  # last /diagnostics of the node
    for p in (node, bare["typed"], bare["raw"]):
        p.send_signal(signal.SIGINT)
    for p in (node, bare["typed"], bare["raw"]):
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
    stamps, sent = np.load(tmp / "stamps.npy")
    cpu = {k: 100.0 * (c1[k] - c0[k]) / wall for k in procs}
    bare_counts = {k: json.loads((tmp / f"bare_{k}.json").read_text())["received"]
                   for k in ("typed", "raw") if (tmp / f"bare_{k}.json").exists()}
    # latency per window: receipt - publish time of the first sample at/after t_k + lookahead
    lat = []
    missing = []
    for recv, t_k, miss in windows:
        j = np.searchsorted(stamps, t_k + LOOKAHEAD_NS, side="left")
        if j < len(stamps) and stamps[j] <= stamps[-1] and t_k + LOOKAHEAD_NS <= stamps[-1]:
            lat.append((recv - sent[j]) / 1e6)
            if stamps[0] + 10**9 // 3 < t_k:
                missing.append(miss)
    lat = np.array(lat)
    complete = [m for m in missing]
    res = {
        "benchmark": "tactile_restructurer", "machine": info, "seconds": a.seconds, "cpu_window_s": wall,
        "node_realtime_priority": a.realtime,
        "node_params": list(a.node_param),
        "published_per_sensor": int(len(stamps)), "rate_hz_per_sensor": float(len(stamps) / a.seconds),
        "cpu_percent_of_core": cpu,
        "node_over_bare_typed": cpu["node"] / cpu["bare_typed"] if cpu["bare_typed"] > 0 else None,
        "node_over_bare_raw": cpu["node"] / cpu["bare_raw"] if cpu["bare_raw"] > 0 else None,
        "bare_received": bare_counts,
        "node_received": int(diag.get("received", -1)),
        "node_dropped_samples": int(2 * len(stamps) - int(diag.get("received", 0))),
        "node_gap_counter": int(diag.get("dropped", -1)),
        # the node's own view: publish time - arrival of the sample that completed the window
        "node_internal_latency_p99_ms": (float(diag["window_latency_p99_ms"])
                                         if "window_latency_p99_ms" in diag else None),
        "windows": len(windows), "windows_with_full_input": len(complete),
        "gap_filled_samples_total": int(np.sum(complete)) if complete else 0,
        "windows_with_gaps": int(np.count_nonzero(np.array(complete) > 0)) if complete else 0,
        "latency_ms": {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                       "max": float(lat.max())} if len(lat) else None,
    }
    res["machine"]["loadavg_end"] = os.getloadavg()
    # the node's own counters from its log are not needed: received == published check via gaps
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1))
    print(f"machine: {info['cpu']}, {info['cores']} cores, "
          f"load {info['loadavg_start']} -> {res['machine']['loadavg_end']}")
    print(f"2 x {res['rate_hz_per_sensor']:.1f} Hz for {a.seconds:.0f} s ({len(stamps)} samples per sensor); "
          f"CPU window {wall:.1f} s")
    print(f"{'process':28s} {'CPU % of a core':>16s} {'received':>10s}")
    print(f"{'tactile_restructurer_node':28s} {cpu['node']:16.1f} {res['node_received']:10d}")
    print(f"{'bare typed subscriber':28s} {cpu['bare_typed']:16.1f} {bare_counts.get('typed', -1):10d}")
    print(f"{'bare raw subscriber':28s} {cpu['bare_raw']:16.1f} {bare_counts.get('raw', -1):10d}")
    print(f"{'publisher':28s} {cpu['publisher']:16.1f} {2 * len(stamps):10d}")
    print(f"node / bare typed = {res['node_over_bare_typed']:.2f}x, node / bare raw = {res['node_over_bare_raw']:.2f}x")
    print(f"node: dropped samples {res['node_dropped_samples']} (published - received), stamp gaps seen "
          f"{res['node_gap_counter']}")
    print(f"windows {len(windows)} ({len(complete)} with full input): {res['windows_with_gaps']} with gaps, "
          f"{res['gap_filled_samples_total']} gap-filled samples")
    if res["latency_ms"]:
        print(f"window latency after its last needed sample: p50 {res['latency_ms']['p50']:.2f} ms, "
              f"p99 {res['latency_ms']['p99']:.2f} ms, max {res['latency_ms']['max']:.2f} ms")
    if res["node_internal_latency_p99_ms"] is not None:
        print(f"inside the node (publish - arrival of the completing sample): p99 "
              f"{res['node_internal_latency_p99_ms']:.2f} ms (last 2000 windows)")
    print(f"wrote {a.out}")
    stop.set()
    th.join(timeout=5)
    ex.shutdown()
    col.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
