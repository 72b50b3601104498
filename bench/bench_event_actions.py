"""What event-driven gripper actions cost the belief, and what the measured width and tool
motion (core.measured_action) give back.

Five episodes (configuration 5) are recorded as `simulate --profile papillarray-realsense`
records them (``sim.rig_profile.record_profile_episode``: random phase lengths, the
PapillArray driver, realsense frames at 30 Hz, /gripper/joint_states with 0.5 mm encoder
noise), each twice: with /gripper/action at 30 Hz (``--profile-actions 30hz``) and only on phase
change (the default). Each bag is read and pre-processed as ``infer_bag`` does, and the belief
is inferred with the step actions of three rules:

  action   the latest action at or before t_k as it is (the belief before the measured streams)
  stale    the measured width and tool motion where that action is stale (the default)
  always   the measured width and tool motion at every step

    python bench/bench_event_actions.py [--objects ...] [--config 5] [--seed 0]
        [--out bench/results/event_actions.json]

Prints the final stiffness and mass (mean ± std) per episode, variant and rule, and writes
JSON with the machine description.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src" / "cmlf_ros"))
import machine_info  # noqa: E402  (bench/ is on sys.path when a bench script runs)

from cmlf_ros.bagio.episode_reader import read_episode_checked  # noqa: E402
from cmlf_ros.core.catalog import get_object  # noqa: E402
from cmlf_ros.core.episode_features import episode_features  # noqa: E402
from cmlf_ros.core.measured_action import MeasuredActionConfig, episode_step_actions  # noqa: E402
from cmlf_ros.core.model import load_model  # noqa: E402
from cmlf_ros.core.model.offline import infer_episode  # noqa: E402
from cmlf_ros.sim.protocol import get_config  # noqa: E402
from cmlf_ros.sim.rig_profile import record_profile_episode  # noqa: E402

OBJECTS = ("surprise_0", "surprise_1", "surprise_2", "cylinder_h150_t0", "cube_h175_t0")
RULES = {"action": replace(MeasuredActionConfig(), stale_after_s=float("inf")),
         "stale": MeasuredActionConfig(),
         "always": replace(MeasuredActionConfig(), always=True)}
SHOWN = ("stiffness", "mass", "friction")


def episode_rows(loaded, bag: Path) -> dict:
    """Final estimate (mean, std) of SHOWN per rule for one bag, and the rules' step counts."""
    read = read_episode_checked(bag)
    f = episode_features(read.episode)
    names = list(loaded.alignment.names)
    out = {"truth": {n: read.truth[n] for n in SHOWN}, "rules": {}}
    for rule, cfg in RULES.items():
        action, _, counts = episode_step_actions(read.episode, f["t_k"], cfg)
        b = infer_episode(loaded, f["vision"], f["tactile"], action, f["mask_v"], f["mask_t"], True, f["phase"],
                          f["info"]["superquadric"], "sensing")
        # the final estimate: the last step the episode observed (it ends at PLACE -> IDLE)
        k = int(np.flatnonzero(b.tactile_observed)[-1])
        out["rules"][rule] = {"step": k, "counts": counts.as_dict(),
                              **{n: [float(b.property_mean[k, names.index(n)]),
                                     float(b.property_std[k, names.index(n)])] for n in SHOWN}}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", nargs="+", default=list(OBJECTS))
    ap.add_argument("--config", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frame-rate", type=float, default=30.0, help="camera rate of the bags (30, or 3: frames at t_k)")
    ap.add_argument("--out", type=Path, default=REPO / "bench/results/event_actions.json")
    args = ap.parse_args(argv)
    loaded = load_model(None)
    results = []
    with tempfile.TemporaryDirectory(prefix="event_actions_") as tmp:
        for oid in args.objects:
            for actions in ("30hz", "on-change"):
                t = time.perf_counter()
                bag = Path(tmp) / f"{oid}__{actions}"
                record_profile_episode("papillarray-realsense", get_object(oid), get_config(args.config), args.seed, 0,
                                       bag, frame_rate_hz=args.frame_rate, actions=actions)
                row = {"object": oid, "actions": actions, **episode_rows(loaded, bag)}
                row["seconds"] = time.perf_counter() - t
                results.append(row)
                print(json.dumps(row), flush=True)
                for p in Path(tmp).glob(f"{oid}__{actions}*"):   # one bag on disk at a time
                    if p.is_dir():
                        shutil.rmtree(p)
                    else:
                        p.unlink()
    print("\n| object | actions | rule | stiffness kPa | mass kg | friction | truth kPa / kg / mu |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        tr = r["truth"]
        for rule, v in r["rules"].items():
            kpa = [x / 1e3 for x in v["stiffness"]]
            print(f"| {r['object']} | {r['actions']} | {rule} | {kpa[0]:.2f} ± {kpa[1]:.2f}"
                  f" | {v['mass'][0]:.3f} ± {v['mass'][1]:.3f} | {v['friction'][0]:.2f} ± {v['friction'][1]:.2f}"
                  f" | {tr['stiffness'] / 1e3:g} / {tr['mass']:g} / {tr['friction']:g} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": machine_info.machine(), "config": args.config, "seed": args.seed,
                                    "frame_rate_hz": args.frame_rate, "results": results}, indent=1))
    print(f"\nwritten: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
