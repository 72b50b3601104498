"""End-to-end benchmark: one episode bag through all nodes at max rate.

Reports the real-time factor of the whole pipeline (bag seconds / wall seconds from
the first replayed message to the last published belief), counted only when every
step was published and no tactile sample was dropped or gap-filled, next to the
references measured in the same run: a raw read of the same bag (bagio.BagReader iteration,
no ROS), the replay alone at max rate with no subscriber, and the transport floor: the
replay into four processes that make the nodes' subscriptions (same topics, same QoS, raw,
EventsExecutor) and do nothing with the messages - what DDS delivery alone costs here.

    python bench/bench_end_to_end.py [--bag BAG] [--model DIR] [--repeat N] [--param NODE.NAME=VALUE ...]
                                     [--out bench/results/end_to_end.json]
    python bench/bench_end_to_end.py --floor-subscriber NODE   (one floor process; internal)

Each pipeline run also reports the machine-wide CPU seconds it used and the steal time during
it (/proc/stat; steal = CPU time the hypervisor gave to other guests while this VM wanted a
core), start-up included. On the shared 2-core machines the same run needs 5-9 CPU seconds
from one run to the next, and its RTF follows; `--repeat N` runs the pipeline N times and
reports the median of the complete ones.

Prints a table and writes JSON with the machine description.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src" / "cmlf_ros"))
import machine_info  # noqa: E402  (bench/ is on sys.path when a bench script runs)

from cmlf_ros.bagio.reader import BagReader  # noqa: E402
from cmlf_ros.core.step_grid import NUM_STEPS  # noqa: E402
from cmlf_ros.tools.belief_report import read_properties  # noqa: E402


DDS_PROFILE = REPO / "src/cmlf_ros/config/fastdds_lossless_replay.xml"   # as config/pipeline.yaml
# every process of every run measures with the pipeline's transport settings
DDS_ENV = dict(os.environ, FASTRTPS_DEFAULT_PROFILES_FILE=os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE",
                                                                         str(DDS_PROFILE)))


def machine() -> dict:
    return machine_info.machine(rmw=os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp (default)"),
                                dds_profile=DDS_ENV["FASTRTPS_DEFAULT_PROFILES_FILE"])


def raw_read(bag: Path) -> dict:
    t = time.perf_counter()
    with BagReader(bag) as b:
        n = sum(1 for _ in b.messages())
        dur = b.duration_ns / 1e9
    wall = time.perf_counter() - t
    return {"messages": n, "wall_s": wall, "msgs_per_s": n / wall, "rtf": dur / wall}


def replay_alone(bag: Path) -> dict:
    stats = Path(tempfile.mkdtemp()) / "stats.json"
    t = time.perf_counter()
    subprocess.run(["ros2", "run", "cmlf_ros", "replay", str(bag), "--rate", "0", "--no-wait",
                    "--stats-json", str(stats)],
                   check=True, capture_output=True, timeout=600, env=DDS_ENV)
    wall = time.perf_counter() - t
    s = json.loads(stats.read_text())
    return {"messages": s["messages"], "play_s": s["elapsed_s"], "process_wall_s": wall,
            "msgs_per_s": s["msgs_per_s"], "rtf": s["real_time_factor"]}


# the node subscriptions of the floor (topic -> kind): sensor streams reliable keep-all
# (reliable_inputs), actions transient local, as the nodes make them in config/pipeline.yaml
FLOOR_SUBSCRIPTIONS = {
    "superquadric_node": {"/camera/points": "sensor", "/gripper/action": "action"},
    "mask_projector_node": {"/camera/color/image_raw": "sensor", "/camera/color/image_raw/compressed": "sensor",
                            "/camera/depth/image_raw": "sensor", "/gripper/pose": "sensor",
                            "/gripper/action": "action"},
    "tactile_restructurer_node": {"/tactile/left/state": "sensor", "/tactile/right/state": "sensor",
                                  "/gripper/action": "action"},
    "filter_node": {"/gripper/pose": "sensor", "/gripper/action": "action"},
}


def floor_subscriber(node_name: str, bag: Path) -> int:
    """Subscribe like `node_name` does, count messages, print the count on SIGINT/SIGTERM."""
    import signal

    import rclpy
    from rclpy.experimental import EventsExecutor

    from cmlf_ros.nodes.qos import action_qos, input_qos

    rclpy.init()
    node = rclpy.create_node(f"floor_{node_name}")
    with BagReader(Path(bag)) as b:
        types = {t.name: t.msgtype for t in b.topics.values()}
    count = [0]

    def cb(_raw):
        count[0] += 1

    from cmlf_ros.bagio.msg_types import import_msg_class

    for topic, kind in FLOOR_SUBSCRIPTIONS[node_name].items():
        if topic not in types:  # e.g. raw color in a bag with compressed color only
            continue
        qos = input_qos(True, 10) if kind == "sensor" else action_qos(True)
        node.create_subscription(import_msg_class(types[topic]), topic, cb, qos, raw=True)
    ex = EventsExecutor()
    ex.add_node(node)
    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__(0, True))
    while not stop[0]:
        ex.spin_once(timeout_sec=0.1)
    print(f"{node_name} {count[0]}", flush=True)
    return 0


def transport_floor(bag: Path) -> dict:
    """The replay (lossless QoS, max rate) into the nodes' subscriptions with empty callbacks."""
    import signal

    subs = [subprocess.Popen([sys.executable, __file__, "--floor-subscriber", n, "--bag", str(bag)],
                             stdout=subprocess.PIPE, text=True, env=DDS_ENV) for n in FLOOR_SUBSCRIPTIONS]
    stats = Path(tempfile.mkdtemp()) / "stats.json"
    try:
        cmd = ["ros2", "run", "cmlf_ros", "replay", str(bag), "--rate", "0", "--stats-json", str(stats),
               "--qos-profile-overrides-path", str(REPO / "src/cmlf_ros/config/replay_qos_lossless.yaml"),
               "--wait-for-subscribers", "/gripper/action:4", "/tactile/left/state", "/camera/depth/image_raw",
               "--wait-timeout", "60", "--delay", "0.5"]
        subprocess.run(cmd, check=True, capture_output=True, timeout=600, env=DDS_ENV)
    finally:
        for p in subs:
            p.send_signal(signal.SIGINT)
        received = {}
        for p in subs:
            out, _ = p.communicate(timeout=30)
            name, _, n = out.strip().rpartition(" ")
            received[name] = int(n) if n.isdigit() else None
    s = json.loads(stats.read_text())
    expected = {n: 0 for n in FLOOR_SUBSCRIPTIONS}
    with BagReader(bag) as b:
        counts = {t.name: t.count for t in b.topics.values()}
    for n, topics in FLOOR_SUBSCRIPTIONS.items():
        expected[n] = sum(counts.get(t, 0) for t in topics)
    return {"messages": s["messages"], "play_s": s["elapsed_s"], "msgs_per_s": s["msgs_per_s"],
            "rtf": s["real_time_factor"], "received": received, "expected": expected,
            "lossless": received == expected, "publish_s": s.get("publish_s", {})}


def parse_param(text: str) -> tuple[str, str, object]:
    """``NODE.NAME=VALUE`` (VALUE read as YAML: true, 0.5, [1, 2], text) -> (node, name, value)."""
    import yaml

    key, sep, value = text.partition("=")
    node, dot, name = key.strip().partition(".")
    if not sep or not dot or not node or not name:
        raise argparse.ArgumentTypeError(f"--param {text!r}: expected NODE.NAME=VALUE, e.g. "
                                         "tactile_restructurer_node.reliable_inputs=false")
    return node, name, yaml.safe_load(value)


def pipeline(bag: Path, model: str | None, params: list[tuple[str, str, object]] = ()) -> dict:
    out = Path(tempfile.mkdtemp()) / "run"
    cmd = ["ros2", "run", "cmlf_ros", "pipeline", "--bag", str(bag), "--rate", "0", "--record", str(out),
           "--record-topics", "/object_properties", "/cmlf/tactile_obs"]
    import yaml

    doc = yaml.safe_load((REPO / "src/cmlf_ros/config/pipeline.yaml").read_text())
    if model:
        doc["parameters"]["filter_node"]["ros__parameters"]["model"] = model
    for node, name, value in params:
        doc["parameters"].setdefault(node, {}).setdefault("ros__parameters", {})[name] = value
    doc["pipeline"]["replay"]["qos_overrides"] = str(REPO / "src/cmlf_ros/config/replay_qos_lossless.yaml")
    if doc["pipeline"].get("dds_profile"):
        doc["pipeline"]["dds_profile"] = str(REPO / "src/cmlf_ros/config" / doc["pipeline"]["dds_profile"])
    stats = out.parent / "replay_stats.json"
    doc["pipeline"]["replay"]["args"] = list(doc["pipeline"]["replay"].get("args") or []) + ["--stats-json", str(stats)]
    # the recorder stamps with wall time here, so receive times measure the processing span
    doc["parameters"]["record"] = {"ros__parameters": {"use_sim_time": False}}
    cfg = out.parent / "pipeline.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    cmd += ["-c", str(cfg)]
    env = DDS_ENV
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1200, cwd=REPO, env=env)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise RuntimeError(f"pipeline failed ({proc.returncode}): {proc.stdout[-2000:]}")
    with BagReader(out) as b:
        stamps = {tp: [t for _, t, _ in b.messages(topics=[tp])] for tp in ("/object_properties", "/cmlf/tactile_obs")}
    beliefs = read_properties(out, "/object_properties")
    windows = read_properties(out, "/cmlf/tactile_obs")
    with BagReader(bag) as src:
        bag_s = src.duration_ns / 1e9
    # from the replay's first published message (system clock) to the last belief's receive time
    rs = json.loads(stats.read_text())
    first = int(rs["started_unix_ns"])
    last = max(stamps["/object_properties"]) if stamps["/object_properties"] else 0
    span = (last - first) / 1e9
    missing = sum(int(w.missing_samples) for w in windows)
    complete = len(beliefs) == NUM_STEPS and missing == 0
    replay_line = next((ln for ln in proc.stdout.splitlines() if "done:" in ln and "[replay]" in ln), "")
    return {"process_wall_s": wall, "beliefs": len(beliefs), "windows": len(windows),
            "gap_filled_samples": missing, "complete": complete,
            "processing_span_s": span, "bag_s": bag_s,
            "rtf_processing": bag_s / span if span > 0 else float("nan"),
            "rtf_whole_run": bag_s / wall, "replay": replay_line.split("]", 1)[-1].strip(),
            "replay_publish_s": rs.get("publish_s", {})}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bag", default=str(REPO / "bags/hexagonal_prism_h175_t4__c05__r0"))
    ap.add_argument("--model", default=None, help="model directory (default: the shipped default model)")
    ap.add_argument("--out", default=str(REPO / "bench/results/end_to_end.json"))
    ap.add_argument("--repeat", type=int, default=1, metavar="N",
                    help="pipeline runs (the references run once); the table shows each and the median")
    ap.add_argument("--param", type=parse_param, action="append", default=[], metavar="NODE.NAME=VALUE",
                    help="set a node parameter in the pipeline runs (repeatable; the references are not "
                         "changed), e.g. filter_node.cross_modal=false")
    ap.add_argument("--floor-subscriber", metavar="NODE", choices=sorted(FLOOR_SUBSCRIPTIONS), default=None,
                    help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.floor_subscriber:
        return floor_subscriber(args.floor_subscriber, Path(args.bag))
    bag = Path(args.bag)
    res = {"benchmark": "end_to_end", "machine": machine(), "bag": bag.name,
           "params": [f"{n}.{k}={v}" for n, k, v in args.param]}
    res["raw_read"] = raw_read(bag)
    res["replay_alone"] = replay_alone(bag)
    res["transport_floor"] = transport_floor(bag)
    runs = []
    for _ in range(max(1, args.repeat)):
        c0 = machine_info.cpu_seconds()
        runs.append(pipeline(bag, args.model, args.param))
        runs[-1]["cpu"] = machine_info.cpu_delta(c0, machine_info.cpu_seconds())
    res["pipeline"] = runs[0] if len(runs) == 1 else runs
    valid = [x["rtf_processing"] for x in runs if x["complete"]]
    floor = res["transport_floor"]["rtf"]
    # the floor moves with the machine's speed (no code of ours in it): the ratio is what the
    # pipeline's own work costs, comparable across invocations
    res["pipeline_rtf"] = {"runs": [x["rtf_processing"] for x in runs], "complete": [x["complete"] for x in runs],
                           "median_complete": statistics.median(valid) if valid else None,
                           "over_transport_floor": [x["rtf_processing"] / floor for x in runs]}
    res["machine"]["loadavg_end"] = list(os.getloadavg())
    r, a, f = res["raw_read"], res["replay_alone"], res["transport_floor"]
    print(f"end-to-end benchmark on {bag.name} ({res['machine']['cores']} cores, "
          f"load {res['machine']['loadavg_start'][0]:.1f})")
    print(f"{'':36s} {'wall s':>8s} {'RTF':>7s}  {'CPU s':>6s} {'steal s':>7s} {'/ floor':>7s}")
    print(f"{'raw read (bagio.BagReader, no ROS)':36s} {r['wall_s']:8.2f} {r['rtf']:7.1f}")
    print(f"{'replay alone, max rate':36s} {a['play_s']:8.2f} {a['rtf']:7.1f}")
    print(f"{'transport floor (empty callbacks)':36s} {f['play_s']:8.2f} {f['rtf']:7.1f}"
          f"{'' if f['lossless'] else '  (messages lost: ' + str(f['received']) + ')'}")
    for i, p in enumerate(runs):
        tag = f" #{i + 1}" if len(runs) > 1 else ""
        incomplete = (f"  INCOMPLETE (RTF not valid): {p['beliefs']}/{NUM_STEPS} beliefs, "
                      f"{p['gap_filled_samples']} gap-filled samples")
        print(f"{'pipeline' + tag + ': first message..last step':36s} {p['processing_span_s']:8.2f} "
              f"{p['rtf_processing']:7.1f}  {p['cpu'].get('busy_s', float('nan')):6.1f} "
              f"{p['cpu'].get('steal_s', float('nan')):7.2f} {p['rtf_processing'] / f['rtf']:7.2f}"
              f"{'' if p['complete'] else incomplete}")
    p = runs[0]
    print(f"{'pipeline: whole run incl. start-up':36s} {p['process_wall_s']:8.2f} {p['rtf_whole_run']:7.1f}")
    print(f"beliefs {p['beliefs']}/{NUM_STEPS}, tactile windows {p['windows']}, gap-filled samples "
          f"{p['gap_filled_samples']} -> {'COMPLETE' if p['complete'] else 'INCOMPLETE (RTF not valid)'}")
    if len(runs) > 1:
        m = res["pipeline_rtf"]["median_complete"]
        print(f"pipeline RTF over {len(runs)} runs: median of complete runs "
              f"{'n/a' if m is None else f'{m:.1f}'} (CPU s / steal s: the whole run incl. start-up, all cores)")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
