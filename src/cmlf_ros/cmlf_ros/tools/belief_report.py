"""Summarise a recorded /object_properties stream: per-step table, final vs truth, PNG.

    ros2 run cmlf_ros belief_report RECORDED_BAG [--truth EPISODE_BAG] [--png belief.png] [--allow-partial]

RECORDED_BAG holds cmlf_msgs/ObjectProperties (e.g. what ``pipeline --record``
wrote); the ground truth comes from /ground_truth/object_properties in the same
bag or in --truth (the episode bag that was replayed). Only those two topics are read,
whatever else the bags hold.

Bag problems get one line and the replay's exit codes: 3 a bag does not exist, 4 unreadable,
no beliefs in it, or damaged so that the beliefs end before step 98 ("episode incomplete:
beliefs end at step K of 99"; ``--allow-partial`` reports the readable steps instead).
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..bagio.errors import EpisodeBagError, EpisodeIncompleteError
from ..bagio.reader import BagReader
from ..bagio.typestore import typestore
from ..core.belief.acceptance import TOLERANCE, acceptance_failures
from ..core.belief.readout import PROPERTY_NAMES
from ..core.belief_table import DISPLAY, BeliefTable, column_title, format_value
from ..core.step_grid import NUM_STEPS
from .bag_cli import BAG_PROBLEMS, bag_problem, warn

PROG = "belief_report"

PROPERTIES_TYPE = "cmlf_msgs/msg/ObjectProperties"
BELIEF_TOPIC = "/object_properties"
TRUTH_TOPIC = "/ground_truth/object_properties"
SHAPE_NAMES = ("cylinder", "ellipsoid", "cube", "cuboid", "hexagonal_prism")


@dataclass
class BeliefTrace:
    """The belief over one episode. Arrays are (S, 6) over S published steps."""

    steps: np.ndarray            # (S,) step index k
    stamps_ns: np.ndarray        # (S,) t_k
    names: tuple[str, ...]
    units: tuple[str, ...]
    mean: np.ndarray
    std: np.ndarray
    visual_observed: np.ndarray  # (S,) bool
    tactile_observed: np.ndarray
    model_id: str


def read_properties(path: str | Path, topic: str) -> list:
    """Every message on `topic` in the bag (of its recorded type), in time order."""
    return read_properties_checked(path, topic, None)[0]


def read_properties_checked(path: str | Path, topic: str,
                            msgtype: str | None = PROPERTIES_TYPE) -> tuple[list, list[str]]:
    """(every message on `topic` in time order, what the reader could not read).
    EpisodeBagError if `topic` has another type than `msgtype` (None: any type the typestore
    knows); malformed messages are dropped and listed."""
    store = typestore()
    with BagReader(path) as bag:
        info = bag.topics.get(topic)
        if info is None:
            return [], [str(x) for x in bag.skipped]
        if (msgtype is not None and info.msgtype != msgtype) or info.msgtype not in store.types:
            raise EpisodeBagError(f"{path}: {topic} has type {info.msgtype}, expected {msgtype or 'a known type'}")
        msgs, bad = [], 0
        for _, _, raw in bag.messages(topics=[topic]):
            try:
                msgs.append(store.deserialize_cdr(raw, info.msgtype))
            except Exception:  # noqa: BLE001 - a damaged message of any kind is dropped and counted
                bad += 1
        damage = [str(x) for x in bag.skipped] + ([f"{topic}: {bad} malformed messages dropped"] if bad else [])
    return msgs, damage


def read_belief(path: str | Path, topic: str = BELIEF_TOPIC, allow_partial: bool = False) -> BeliefTrace:
    """The belief trace recorded on `topic` (:func:`read_belief_checked`)."""
    return read_belief_checked(path, topic, allow_partial)[0]


def read_belief_checked(path: str | Path, topic: str = BELIEF_TOPIC,
                        allow_partial: bool = False) -> tuple[BeliefTrace, list[str]]:
    """(the belief trace recorded on `topic`, what the reader could not read). EpisodeBagError
    when there is none; EpisodeIncompleteError when the bag is damaged and its beliefs end
    before step NUM_STEPS - 1, unless `allow_partial`."""
    msgs, damage = read_properties_checked(path, topic)
    if not msgs:
        raise EpisodeBagError(f"{path}: no {topic} messages" + (f" ({damage[0]})" if damage else ""))
    last = max(int(m.step) for m in msgs)
    if damage and last + 1 < NUM_STEPS and not allow_partial:
        raise EpisodeIncompleteError(f"{path}: episode incomplete: beliefs end at step {last + 1} of {NUM_STEPS} "
                                     f"({damage[0]})")
    return _trace(msgs), damage


def _trace(msgs: list) -> BeliefTrace:
    first = msgs[0]
    return BeliefTrace(
        steps=np.array([m.step for m in msgs]),
        stamps_ns=np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs]),
        names=tuple(p.name for p in first.properties),
        units=tuple(p.unit for p in first.properties),
        mean=np.array([[p.mean for p in m.properties] for m in msgs]),
        std=np.array([[p.std for p in m.properties] for m in msgs]),
        visual_observed=np.array([m.visual_observed for m in msgs]),
        tactile_observed=np.array([m.tactile_observed for m in msgs]),
        model_id=first.model_id,
    )


def read_truth(*paths: str | Path | None) -> dict[str, float]:
    for p in paths:
        if p is None:
            continue
        msgs = read_properties(p, TRUTH_TOPIC)
        if msgs:
            return {e.name: float(e.mean) for e in msgs[-1].properties}
    return {}


def format_table(trace: BeliefTrace, every: int = 1) -> str:
    """Per-step table (core.belief_table): mean ± std per property, which modalities were fused."""
    table = BeliefTable(trace.names, trace.units)
    lines = [table.header()]
    for i in range(len(trace.steps)):
        if i % every and i != len(trace.steps) - 1:
            continue
        lines.append(table.row(trace.steps[i], trace.visual_observed[i], trace.tactile_observed[i],
                               trace.mean[i], trace.std[i]))
    return "\n".join(lines)


def format_final(trace: BeliefTrace, truth: dict[str, float], slip_observed: bool | None = None) -> str:
    """Final estimate vs ground truth, one line per property, then the acceptance verdict
    (``core.belief.acceptance``: fixed physical tolerances and |error| <= 2 std; friction only
    within 2 std when `slip_observed` is False, the strict rule when it is unknown)."""
    lines = [f"{'property':24s} {'estimate':>22s} {'truth':>10s} {'error/std':>10s} {'tolerance':>11s}"]
    for j, (name, unit) in enumerate(zip(trace.names, trace.units)):
        m, s = trace.mean[-1, j], trace.std[-1, j]
        est = f"{format_value(m, unit)} ± {format_value(s, unit)}"
        if name in truth:
            t = truth[name]
            z = abs(m - t) / s if s > 0 else float("inf")
            extra = f"  ({SHAPE_NAMES[int(round(t))]} vs estimated {SHAPE_NAMES[int(np.clip(round(m), 0, 4))]})" \
                if name == "shape" else ""
            tol = "class" if name == "shape" else f"+-{format_value(TOLERANCE[name], unit)}" if name in TOLERANCE \
                else ""
            lines.append(f"{column_title(name, unit):24s} {est:>22s} {format_value(t, unit):>10s} {z:10.2f} "
                         f"{tol:>11s}{extra}")
        else:
            lines.append(f"{column_title(name, unit):24s} {est:>22s} {'?':>10s}")
    if all(n in truth for n in PROPERTY_NAMES) and tuple(trace.names) == PROPERTY_NAMES:
        bad = acceptance_failures(trace.mean[-1], trace.std[-1], truth, slip_observed is not False)
        note = " (no slip: friction bounded, checked within 2 std)" if slip_observed is False else ""
        lines.append(f"acceptance: every property within its tolerance and 2 std{note}" if not bad else
                     "acceptance: FAILED: " + "; ".join(f"{n}: {w}" for n, w in bad.items()) + note)
    return "\n".join(lines)


def plot_belief(trace: BeliefTrace, truth: dict[str, float], png: str | Path, title: str = "") -> Path:
    """Mean ± std per property over time (seconds since t0), ground truth dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = (trace.stamps_ns - trace.stamps_ns[0]) * 1e-9 + trace.steps[0] / 3.0
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    for j, ax in enumerate(axes.ravel()):
        name, unit = trace.names[j], trace.units[j]
        scale, shown = DISPLAY.get(unit, (1.0, unit))
        m, s = trace.mean[:, j] * scale, trace.std[:, j] * scale
        ax.plot(t, m, color="C0", label="belief mean")
        ax.fill_between(t, m - s, m + s, color="C0", alpha=0.25, label="± 1 std")
        if name in truth:
            ax.axhline(truth[name] * scale, color="k", ls="--", lw=1.2, label="ground truth")
        ax.set_title(f"{name} [{shown}]")
        ax.grid(alpha=0.3)
        if j >= 3:
            ax.set_xlabel("time since palpation onset [s]")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(title or f"CMLF belief ({trace.model_id})")
    fig.tight_layout()
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                 epilog="Exit codes: 0 done, 2 usage, 3 bag not found, 4 bag unreadable / "
                                        "no beliefs / damaged before the episode's end.")
    ap.add_argument("bag", help="bag with /object_properties (cmlf_msgs/ObjectProperties)")
    ap.add_argument("--truth", help="episode bag with /ground_truth/object_properties (default: the same bag)")
    ap.add_argument("--png", help="write the belief plot here")
    ap.add_argument("--every", type=int, default=1, help="print every N-th step (default 1: all)")
    ap.add_argument("--allow-partial", action="store_true",
                    help="report the readable beliefs of a damaged recording that ends before the episode does")
    args = ap.parse_args(argv)
    try:
        trace, damage = read_belief_checked(args.bag, allow_partial=args.allow_partial)
        truth = read_truth(args.bag, args.truth)
    except BAG_PROBLEMS as e:
        return bag_problem(PROG, e)
    if damage:
        warn(PROG, f"{args.bag}: beliefs read up to step {int(trace.steps.max())}, but not all of the bag: "
                   + "; ".join(damage))
    if not truth:
        warn(PROG, f"no /ground_truth/object_properties in {args.bag}"
                   + (f" or {args.truth}" if args.truth else " (--truth names the replayed episode bag)"))
    print(format_table(trace, every=max(1, args.every)))
    print()
    print(f"final belief after step {trace.steps[-1]} ({len(trace.steps)} steps published, model {trace.model_id}):")
    print(format_final(trace, truth))
    if args.png:
        print(f"\nplot: {plot_belief(trace, truth, args.png)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
