"""The loading curve's contact onset, where a grasp begins still pressed into the object.

A protocol with a short palpation starts GRASP before the fingers have reopened from the
palpation's press, so the grasp's own windows never show the force leave the noise band. The
stiffness then reads the closure from where the palpation touched, not from the grasp's first
sample (which took a 3 kPa object for 8 kPa on profile bags).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from cmlf_ros.core.belief.touch_evidence import FEATURE_NAMES, TouchEvidence
from cmlf_ros.core.phases import GRASP, PALPATION

from helpers.touch_windows import Z, window

OBJECT_WIDTH_M = 0.060
SPRING_N_PER_M = 1500.0          # summed normal force of both pads per metre of closure per finger
LEVELS = ("0.5", "1", "2", "3", "4")


def _spring_window(d_prev: float, d: float, rng: np.random.Generator) -> np.ndarray:
    """(80, 80) window of a linear object squeezed while the width goes from `d_prev` to `d` (m)."""
    widths = d_prev + (d - d_prev) * np.arange(1, 81) / 80
    force = SPRING_N_PER_M * np.maximum(0.5 * (OBJECT_WIDTH_M - widths), 0.0)
    w = window(0.0, rng=rng)
    for s in (0, 1):   # as touch_windows.window lays out a constant force, sample by sample
        w[:, Z + s] += force / 2
        w[:, Z + 2 + 9 * s: Z + 11 + 9 * s] += (force / 18)[:, None]
    return w


def _loading_curve(palpation_widths: list[float], grasp_start_m: float) -> dict[str, float]:
    """The touch features after a palpation through `palpation_widths` (m, one per step) and a
    grasp closing from `grasp_start_m` at 1.67 mm per step."""
    rng = np.random.default_rng(3)
    te = TouchEvidence()
    steps = [(d, PALPATION) for d in palpation_widths]
    steps += [(grasp_start_m - 0.00167 * j, GRASP) for j in range(14)]
    d_prev = steps[0][0]
    for d, phase in steps:
        te.add(_spring_window(d_prev, d, rng), np.array([d, 0.0, 0.0]), phase)
        d_prev = d
    return dict(zip(FEATURE_NAMES, te.features()))


@pytest.mark.parametrize("press_m", [0.0004, 0.002])
def test_a_grasp_that_begins_pressed_reads_the_closure_from_the_palpation_touch(press_m):
    """`press_m`: how far inside the object (width, m) the palpation pressed: 0.3 N, below every
    force level, or 1.5 N, past the first two (those are read on the secant from the touch)."""
    truth = math.log(SPRING_N_PER_M)
    inside = OBJECT_WIDTH_M - press_m
    # a full palpation: press, reopen to 8 mm outside the object, then grasp from there
    approach = [0.09, 0.09, 0.09, 0.075, 0.066, 0.062, 0.0605, inside]
    full = _loading_curve(approach + [0.064, 0.068], 0.068)
    # a short one: the grasp starts where the press was, still inside the object
    short = _loading_curve(approach, inside)
    for lv in LEVELS:   # within 10 %; the first sample of the grasp's own curve read 2.5 times high
        assert full[f"log_k_at_{lv}N"] == pytest.approx(truth, abs=0.05), lv
        assert short[f"log_k_at_{lv}N"] == pytest.approx(truth, abs=0.1), lv
    assert short["levels_reached"] == full["levels_reached"] == 5
