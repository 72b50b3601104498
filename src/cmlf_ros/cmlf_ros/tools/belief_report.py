"""Summarise a recorded /object_properties stream: per-step table, final vs truth, PNG.

    ros2 run cmlf_ros belief_report RECORDED_BAG [--truth EPISODE_BAG] [--png belief.png]

RECORDED_BAG holds cmlf_msgs/ObjectProperties (e.g. what ``pipeline --record``
wrote); the ground truth comes from /ground_truth/object_properties in the same
bag or in --truth (the episode bag that was replayed).
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..bagio.reader import BagReader
from ..bagio.typestore import typestore
from ..core.belief.acceptance import TOLERANCE, acceptance_failures
from ..core.belief.readout import PROPERTY_NAMES
from ..core.belief_table import DISPLAY, BeliefTable, column_title, format_value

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
    """Every ObjectProperties message on `topic` in the bag, in time order."""
    store = typestore()
    with BagReader(path) as bag:
        if topic not in bag.topics:
            return []
        return [store.deserialize_cdr(raw, bag.topics[topic].msgtype) for _, _, raw in bag.messages(topics=[topic])]


def read_belief(path: str | Path, topic: str = BELIEF_TOPIC) -> BeliefTrace:
    msgs = read_properties(path, topic)
    if not msgs:
        raise ValueError(f"{path}: no {topic} messages")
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
    ap = argparse.ArgumentParser(prog="belief_report", description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", help="bag with /object_properties (cmlf_msgs/ObjectProperties)")
    ap.add_argument("--truth", help="episode bag with /ground_truth/object_properties (default: the same bag)")
    ap.add_argument("--png", help="write the belief plot here")
    ap.add_argument("--every", type=int, default=1, help="print every N-th step (default 1: all)")
    args = ap.parse_args(argv)
    try:
        trace = read_belief(args.bag)
    except (ValueError, OSError) as e:
        print(f"belief_report: error: {e}", file=sys.stderr)
        return 1
    truth = read_truth(args.bag, args.truth)
    print(format_table(trace, every=max(1, args.every)))
    print()
    print(f"final belief after step {trace.steps[-1]} ({len(trace.steps)} steps published, model {trace.model_id}):")
    print(format_final(trace, truth))
    if args.png:
        print(f"\nplot: {plot_belief(trace, truth, args.png)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
