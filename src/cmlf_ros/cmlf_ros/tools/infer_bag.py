"""Offline batch inference on a recorded episode bag (no ROS graph needed).

    ros2 run cmlf_ros infer_bag EPISODE_BAG [--model DIR] [--no-cross-modal] [--allow-partial]
        [--png belief.png] [--json out.json]

Decodes the bag (``bagio.episode_reader``), pre-processes it with the front end's
core functions exactly as the dataset builder does (``core.episode_features``),
runs the batched CMLF pass (``core.model.offline``) and prints the belief per step
and the final estimate vs ground truth. The filter node fed by a replay of the same
bag must publish the same numbers (test/test_end_to_end.py checks it).

A bag without /ground_truth/object_properties is inferred all the same (the final table
shows "?" for the truth). Bag problems get one line and the replay's exit codes: 3 the bag
does not exist, 4 unreadable, damaged, not an episode bag, or an episode whose readable part
ends before the episode does ("episode incomplete: observations end at step K of 99";
``--allow-partial`` infers the readable steps instead). Topics the episode does not use are
never read, whatever their type.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..bagio.episode_reader import EpisodeRead, read_episode_checked
from ..core.model import load_model
from ..core.model.offline import EpisodeBelief, infer_episode
from ..core.step_grid import step_times_ns
from ..core.episode_features import episode_features
from ..core.width_joint import WidthJoint
from .bag_cli import BAG_PROBLEMS, add_width_joint_args, bag_problem, warn, width_joint_of
from .belief_report import BeliefTrace, format_final, format_table, plot_belief

PROG = "infer_bag"


def infer_bag(bag: str | Path, model_dir: str | Path | None = None, cross_modal: bool = True,
              mode: str = "sensing", allow_partial: bool = False,
              tactile_topics: tuple[str, str] | None = None,
              width_joint: WidthJoint | None = None) -> tuple[EpisodeBelief, dict[str, float], object]:
    """(belief per step, ground-truth properties, loaded model) for one episode bag; `mode` is
    the filter node's ``belief`` parameter ("sensing" or "paper"); `tactile_topics` the (left,
    right) PapillArray SensorState topics of a rig bag (default /hub_0/sensor_0, /hub_0/sensor_1);
    `width_joint` how its /gripper/joint_states carry the finger opening (default gripper_width)."""
    loaded = load_model(model_dir)
    read = read_episode_checked(bag, allow_partial, tactile_topics, width_joint)
    belief, read = infer_read(loaded, read, cross_modal, mode)
    return belief, read.truth, loaded


def infer_read(loaded, read: EpisodeRead, cross_modal: bool = True,
               mode: str = "sensing") -> tuple[EpisodeBelief, EpisodeRead]:
    """The batched belief of an episode :func:`read_episode_checked` decoded."""
    f = episode_features(read.episode)
    belief = infer_episode(loaded, f["vision"], f["tactile"], f["action"], f["mask_v"], f["mask_t"], cross_modal,
                           f["phase"], f["info"]["superquadric"], mode, vis_ref=f["vis_ref"])
    return belief, read


def as_trace(belief: EpisodeBelief, t0_ns: int, names, units, model_id: str) -> BeliefTrace:
    T = len(belief.property_mean)
    return BeliefTrace(steps=np.arange(T), stamps_ns=step_times_ns(t0_ns, T), names=tuple(names),
                       units=tuple(units), mean=belief.property_mean, std=belief.property_std,
                       visual_observed=belief.visual_observed, tactile_observed=belief.tactile_observed,
                       model_id=model_id)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                 epilog="Exit codes: 0 done, 1 model error, 2 usage, 3 bag not found, "
                                        "4 bag unreadable / damaged / not an episode / episode incomplete.")
    ap.add_argument("bag", help="episode bag (rosbag2 directory, .mcap or .db3)")
    ap.add_argument("--model", help="model directory (default: the shipped default model)")
    ap.add_argument("--no-cross-modal", action="store_true", help="switch the cross-modal connections off")
    ap.add_argument("--belief", choices=("sensing", "paper"), default="sensing",
                    help="published belief: sensing (evidence + gated CMLF prior, default) or paper (CMLF read-out)")
    ap.add_argument("--allow-partial", action="store_true",
                    help="infer an episode whose readable part ends early (damaged or cut short) instead of "
                         "refusing it; the steps past the end are unobserved")
    ap.add_argument("--tactile-topics", nargs=2, metavar=("LEFT", "RIGHT"),
                    help="the PapillArray driver's SensorState topics of the left and right sensor in a rig bag "
                         "(default: /hub_0/sensor_0 /hub_0/sensor_1)")
    add_width_joint_args(ap)
    ap.add_argument("--every", type=int, default=1, help="print every N-th step")
    ap.add_argument("--png", help="write the belief plot here")
    ap.add_argument("--json", help="write the per-step belief here (JSON)")
    args = ap.parse_args(argv)
    width_joint = width_joint_of(PROG, args)
    if width_joint is None:
        return 2
    t = time.perf_counter()
    try:
        read = read_episode_checked(args.bag, args.allow_partial,
                                    tuple(args.tactile_topics) if args.tactile_topics else None, width_joint)
    except BAG_PROBLEMS as e:
        return bag_problem(PROG, e)
    try:
        loaded = load_model(args.model)
    except (OSError, ValueError, RuntimeError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    for note in read.notes:
        warn(PROG, f"{args.bag}: {note}")
    cov = read.coverage
    if not cov.complete:   # only with --allow-partial
        warn(PROG, f"{cov.problem(args.bag)}; inferring the {cov.steps} readable steps (--allow-partial)")
    elif cov.damage:
        warn(PROG, f"{args.bag}: all {cov.expected} steps of the episode were read, but not all of the bag: "
                   + "; ".join(cov.damage))
    if not read.truth:
        warn(PROG, f"{args.bag}: no /ground_truth/object_properties; estimates only")
    belief, _ = infer_read(loaded, read, not args.no_cross_modal, args.belief)
    truth = read.truth
    a = loaded.alignment
    trace = as_trace(belief, 0, a.names, a.units, loaded.model_id)
    print(format_table(trace, every=max(1, args.every)))
    print(f"\nfinal belief after step {trace.steps[-1]} (offline batch inference, {time.perf_counter() - t:.1f} s):")
    slip = None if belief.slip_observed is None else bool(belief.slip_observed[-1])
    print(format_final(trace, truth, slip))
    if belief.rig_consistent is not None and not belief.rig_consistent[-1]:
        warn(PROG, f"rig_consistency: {belief.rig_summary[-1]} (their std is widened; calibrate the rig: "
                   "ros2 run cmlf_ros calibrate --help)")
    if args.png:
        print(f"\nplot: {plot_belief(trace, truth, args.png)}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "model_id": loaded.model_id, "names": list(a.names), "units": list(a.units), "truth": truth,
            "mean": belief.property_mean.tolist(), "std": belief.property_std.tolist(),
            "visual_observed": belief.visual_observed.tolist(), "tactile_observed": belief.tactile_observed.tolist(),
            "rig_consistent": None if belief.rig_consistent is None else belief.rig_consistent.tolist(),
            "rig_summary": belief.rig_summary,
        }, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
