"""Where a published mean may lie, and the least std a measurement can claim.

No published mean leaves its property's range: the physical range (what a gripper of this kind
can hold and its sensors can read) narrowed to the training range widened by
``TRAINING_MARGIN`` of its span on each side (outside it the read-out extrapolates). A mean that
had to be moved keeps a std at least as large as the move, so an evidence read-out that ran
away says "I do not know" instead of publishing its number. A mean that is not finite is
replaced by the middle of the range with the std of a uniform distribution over it.

The size's std never falls below what a depth camera's scale error allows: an RGB-D camera of
the RealSense kind has a scale error of 1-2 % that no number of views averages out
(``docs/rigs.md``). A rig calibration replaces that fraction with what it measured.
"""
from __future__ import annotations

import math

import numpy as np

PROPERTY_NAMES: tuple[str, ...] = ("shape", "size", "visual_texture", "stiffness", "mass", "friction")
# SI: class index, m, brightness, Pa, kg, Coulomb coefficient
PHYSICAL_RANGES: tuple[tuple[float, float], ...] = (
    (0.0, 4.0), (0.02, 0.40), (0.0, 1.0), (300.0, 3.0e5), (0.0, 3.0), (0.0, 2.0))
TRAINING_MARGIN = 0.25
# uniform scale error within +-2 %: std 0.04 / sqrt(12)
DEPTH_SCALE_STD = 0.04 / math.sqrt(12.0)


def published_ranges(training: np.ndarray | None) -> np.ndarray:
    """(6, 2) the bounds of each published mean; `training` (6, 2) min / max of the training
    truth (None: the physical ranges alone)."""
    phys = np.array(PHYSICAL_RANGES, np.float64)
    if training is None:
        return phys
    t = np.asarray(training, np.float64)
    span = t[:, 1] - t[:, 0]
    lo = np.maximum(phys[:, 0], t[:, 0] - TRAINING_MARGIN * span)
    hi = np.minimum(phys[:, 1], t[:, 1] + TRAINING_MARGIN * span)
    return np.stack([np.minimum(lo, hi), np.maximum(lo, hi)], axis=1)


def bound_belief(mean: list[float], std: list[float], ranges: np.ndarray) -> list[bool]:
    """Moves each mean into `ranges` (6, 2) in place, widening its std to cover the move;
    returns per property whether it was moved (or replaced because it was not finite)."""
    moved = [False] * len(mean)
    for j, (lo, hi) in enumerate(ranges.tolist()):
        m, s = mean[j], std[j]
        if not (math.isfinite(m) and math.isfinite(s)):
            mean[j], std[j], moved[j] = 0.5 * (lo + hi), (hi - lo) / math.sqrt(12.0), True
        elif m < lo or m > hi:
            c = min(max(m, lo), hi)
            mean[j], std[j], moved[j] = c, max(s, min(abs(m - c), hi - lo)), True
    return moved
