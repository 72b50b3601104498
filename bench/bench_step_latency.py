"""Step latency at 1x with event-driven gripper actions: t_k to the belief's publish time.

One episode bag is written twice from the same decoded episode: as the suite records it
(the reference: /gripper/action at 30 Hz with the commanded width) and as a controller that
publishes its action only when the phase changes, with its measured width (0.5 mm noise).
Each is played at 1x through the whole pipeline (the four nodes, ``pipeline --rate 1``,
``action_wait_s`` 0.05 s as in config/frontend.yaml) with the recorder on
/object_properties. A step's latency is the belief's receive time at the recorder (wall
clock) minus the wall time at which the replay reached t_k (its start time plus bag time
since the bag's start). Reports p50 / p99 / max per run and how many steps were published.

    python bench/bench_step_latency.py [--bag BAG] [--repeat N] [--out bench/results/step_latency.json]

Prints a table and writes JSON with the machine description. Target: p99 <= 150 ms with
event-driven actions.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src" / "cmlf_ros"))
import machine_info  # noqa: E402  (bench/ is on sys.path when a bench script runs)

from cmlf_ros.bagio.episode_reader import read_episode  # noqa: E402
from cmlf_ros.bagio.reader import BagReader  # noqa: E402
from cmlf_ros.bagio.typestore import typestore  # noqa: E402
from cmlf_ros.sim.bag_writer import write_episode_bag  # noqa: E402
from cmlf_ros.sim.rig_profile import event_driven_actions  # noqa: E402

DDS_PROFILE = REPO / "src/cmlf_ros/config/fastdds_lossless_replay.xml"
ENV = dict(os.environ, FASTRTPS_DEFAULT_PROFILES_FILE=os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE",
                                                                     str(DDS_PROFILE)),
           # a DDS domain of its own: another pipeline on this machine would feed its nodes
           ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", str(101 + os.getpid() % 100)))


def run_1x(bag: Path, work: Path) -> dict:
    """The pipeline at 1x on `bag`: per-step latency (ms) and counts."""
    import yaml

    out = work / f"run_{bag.name}"
    doc = yaml.safe_load((REPO / "src/cmlf_ros/config/pipeline.yaml").read_text())
    doc["pipeline"]["replay"]["qos_overrides"] = str(REPO / "src/cmlf_ros/config/replay_qos_lossless.yaml")
    if doc["pipeline"].get("dds_profile"):
        doc["pipeline"]["dds_profile"] = str(REPO / "src/cmlf_ros/config" / doc["pipeline"]["dds_profile"])
    stats = work / f"stats_{bag.name}.json"
    doc["pipeline"]["replay"]["args"] = list(doc["pipeline"]["replay"].get("args") or []) + ["--stats-json", str(stats)]
    doc["parameters"]["record"] = {"ros__parameters": {"use_sim_time": False}}   # receive times = wall clock
    for node in ("mask_projector_node", "filter_node"):   # a live rig's value (config/frontend.yaml)
        doc["parameters"].setdefault(node, {}).setdefault("ros__parameters", {})["action_wait_s"] = 0.05
    cfg = work / f"pipeline_{bag.name}.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    cmd = ["ros2", "run", "cmlf_ros", "pipeline", "-c", str(cfg), "--bag", str(bag), "--rate", "1",
           "--record", str(out), "--record-topics", "/object_properties"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=REPO, env=ENV)
    if proc.returncode != 0:
        raise RuntimeError(f"pipeline failed ({proc.returncode}): {proc.stdout[-2000:]}")
    rs = json.loads(stats.read_text())
    with BagReader(bag) as b:
        bag_start = b.start_ns
    store = typestore()
    lat = []
    with BagReader(out) as b:
        for _, recv, raw in b.messages(topics=["/object_properties"]):
            h = store.deserialize_cdr(raw, "cmlf_msgs/msg/ObjectProperties").header.stamp
            t_k = int(h.sec) * 1_000_000_000 + int(h.nanosec)
            lat.append((recv - (int(rs["started_unix_ns"]) + t_k - bag_start)) / 1e6)
    a = np.asarray(lat)
    return {"steps": int(a.size), "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "latency_ms": [round(x, 2) for x in lat]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bag", default=str(REPO / "bags/hexagonal_prism_h175_t4__c05__r0"))
    ap.add_argument("--repeat", type=int, default=1, help="runs of each bag")
    ap.add_argument("--out", default=str(REPO / "bench/results/step_latency.json"))
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="step_latency_"))
    ep, _ = read_episode(args.bag)
    bags = {"periodic 30 Hz (reference)": write_episode_bag(ep, work / "periodic"),
            "event-driven, measured width": write_episode_bag(event_driven_actions(ep, 0.0005, seed=1),
                                                              work / "event_driven")}
    t = time.perf_counter()
    results: dict[str, list[dict]] = {k: [] for k in bags}
    for _ in range(max(1, args.repeat)):
        for name, bag in bags.items():        # alternated, so load changes hit both alike
            results[name].append(run_1x(bag, work))
    print(f"step latency at 1x, t_k -> belief received ({Path(args.bag).name}, {time.perf_counter() - t:.0f} s)")
    print(f"{'actions':32s} {'steps':>5s} {'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s}")
    for name, runs in results.items():
        for r in runs:
            print(f"{name:32s} {r['steps']:5d} {r['p50_ms']:8.1f} {r['p99_ms']:8.1f} {r['max_ms']:8.1f}")
    doc = {"bag": Path(args.bag).name, "machine": machine_info.machine(), "target_p99_ms": 150.0,
           "runs": {k: [{kk: vv for kk, vv in r.items()} for r in v] for k, v in results.items()}}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(doc, indent=1))
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
