"""Fixed physical tolerances of a final estimate, the project's acceptance rule.

A final belief is accepted when the shape class is right, every other property is within its
tolerance of the truth, and every error is within 2 published std. One exception follows the
physics: friction is read where the grasp slips; where nothing slipped touch only bounds it
from below, and the belief is accepted when it covers the truth within 2 std (a tolerance
would reward a confident guess from the look). The end-to-end test checks
every bundled bag with it, ``make demo`` prints it, and the belief evaluation reports the share
of episodes within the tolerances.
"""
from __future__ import annotations

import numpy as np

from .readout import PROPERTY_NAMES

TOLERANCE: dict[str, float] = {"shape": 0.5, "size": 0.005, "visual_texture": 0.1, "stiffness": 2500.0,
                               "mass": 0.05, "friction": 0.1}
UNIT_TEXT = {"shape": "class", "size": "m", "visual_texture": "", "stiffness": "Pa", "mass": "kg", "friction": ""}
MAX_Z = 2.0


def acceptance_failures(mean: np.ndarray, std: np.ndarray, truth: dict[str, float],
                        slip_observed: bool = True) -> dict[str, str]:
    """Property name -> what is wrong with the final estimate (empty when it is accepted); `mean`,
    `std` (6,) SI in PROPERTY_NAMES order, `truth` name -> SI value, `slip_observed` whether the
    episode's grasp slipped (:attr:`.fusion.BeliefStep.slip_observed`)."""
    out = {}
    for j, name in enumerate(PROPERTY_NAMES):
        err = float(mean[j]) - float(truth[name])
        why = []
        bounded_only = name == "friction" and not slip_observed
        if abs(err) > TOLERANCE[name] and not bounded_only:
            why.append(f"error {err:+.4g} {UNIT_TEXT[name]} beyond +-{TOLERANCE[name]:g}")
        if abs(err) > MAX_Z * max(float(std[j]), 0.0):
            why.append(f"|error| {abs(err):.4g} > {MAX_Z:g} std ({float(std[j]):.4g})")
        if why:
            out[name] = "; ".join(why)
    return out
