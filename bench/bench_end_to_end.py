"""End-to-end benchmark: one episode bag through all nodes at max rate.

Reports the real-time factor of the whole pipeline (bag seconds / wall seconds from
the first replayed message to the last published belief), counted only when every
step was published and no tactile sample was dropped or gap-filled, next to the
reference measured in the same run: a raw read of the same bag (rosbags iteration,
no ROS) and the replay alone at max rate with no subscriber.

    python bench/bench_end_to_end.py [--bag BAG] [--model DIR] [--out bench/results/end_to_end.json]

Prints a table and writes JSON with the machine description.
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

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src" / "cmlf_ros"))
import machine_info  # noqa: E402  (bench/ is on sys.path when a bench script runs)

from cmlf_ros.bagio.reader import BagReader  # noqa: E402
from cmlf_ros.core.step_grid import NUM_STEPS  # noqa: E402
from cmlf_ros.tools.belief_report import read_properties  # noqa: E402


def machine() -> dict:
    return machine_info.machine(rmw=os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp (default)"))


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
    subprocess.run(["ros2", "run", "cmlf_ros", "replay", str(bag), "--rate", "0", "--stats-json", str(stats)],
                   check=True, capture_output=True, timeout=600)
    wall = time.perf_counter() - t
    s = json.loads(stats.read_text())
    return {"messages": s["messages"], "play_s": s["elapsed_s"], "process_wall_s": wall,
            "msgs_per_s": s["msgs_per_s"], "rtf": s["real_time_factor"]}


def pipeline(bag: Path, model: str | None) -> dict:
    out = Path(tempfile.mkdtemp()) / "run"
    cmd = ["ros2", "run", "cmlf_ros", "pipeline", "--bag", str(bag), "--rate", "0", "--record", str(out),
           "--record-topics", "/object_properties", "/cmlf/tactile_obs"]
    import yaml

    doc = yaml.safe_load((REPO / "src/cmlf_ros/config/pipeline.yaml").read_text())
    if model:
        doc["parameters"]["filter_node"]["ros__parameters"]["model"] = model
    doc["pipeline"]["replay"]["qos_overrides"] = str(REPO / "src/cmlf_ros/config/replay_qos_lossless.yaml")
    # the recorder stamps with wall time here, so receive times measure the processing span
    doc["parameters"]["record"] = {"ros__parameters": {"use_sim_time": False}}
    cfg = out.parent / "pipeline.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    cmd += ["-c", str(cfg)]
    env = dict(os.environ)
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
    # from the replay's "playing" log line (wall clock) to the last belief's receive time
    import re
    play = next((ln for ln in proc.stdout.splitlines() if "[replay]" in ln and "playing" in ln), "")
    m = re.search(r"\[(\d+\.\d+)\]", play)
    first = int(float(m.group(1)) * 1e9) if m else min(stamps["/cmlf/tactile_obs"] or [0])
    last = max(stamps["/object_properties"]) if stamps["/object_properties"] else 0
    span = (last - first) / 1e9
    missing = sum(int(w.missing_samples) for w in windows)
    complete = len(beliefs) == NUM_STEPS and missing == 0
    replay_line = next((ln for ln in proc.stdout.splitlines() if "done:" in ln and "[replay]" in ln), "")
    return {"process_wall_s": wall, "beliefs": len(beliefs), "windows": len(windows),
            "gap_filled_samples": missing, "complete": complete,
            "processing_span_s": span, "bag_s": bag_s,
            "rtf_processing": bag_s / span if span > 0 else float("nan"),
            "rtf_whole_run": bag_s / wall, "replay": replay_line.split("]", 1)[-1].strip()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bag", default=str(REPO / "bags/hexagonal_prism_h175_t4__c05__r0"))
    ap.add_argument("--model", default=None, help="model directory (default: the shipped default model)")
    ap.add_argument("--out", default=str(REPO / "bench/results/end_to_end.json"))
    args = ap.parse_args(argv)
    bag = Path(args.bag)
    res = {"benchmark": "end_to_end", "machine": machine(), "bag": bag.name}
    res["raw_read"] = raw_read(bag)
    res["replay_alone"] = replay_alone(bag)
    res["pipeline"] = pipeline(bag, args.model)
    res["machine"]["loadavg_end"] = list(os.getloadavg())
    p, r, a = res["pipeline"], res["raw_read"], res["replay_alone"]
    print(f"end-to-end benchmark on {bag.name} ({res['machine']['cores']} cores, load {res['machine']['loadavg_start'][0]:.1f})")
    print(f"{'':34s} {'wall s':>8s} {'RTF':>7s}")
    print(f"{'raw read (rosbags, no ROS)':34s} {r['wall_s']:8.2f} {r['rtf']:7.1f}")
    print(f"{'replay alone, max rate':34s} {a['play_s']:8.2f} {a['rtf']:7.1f}")
    print(f"{'pipeline: replay start..last step':34s} {p['processing_span_s']:8.2f} {p['rtf_processing']:7.1f}")
    print(f"{'pipeline: whole run incl. start-up':34s} {p['process_wall_s']:8.2f} {p['rtf_whole_run']:7.1f}")
    print(f"beliefs {p['beliefs']}/{NUM_STEPS}, tactile windows {p['windows']}, gap-filled samples "
          f"{p['gap_filled_samples']} -> {'COMPLETE' if p['complete'] else 'INCOMPLETE (RTF not valid)'}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
