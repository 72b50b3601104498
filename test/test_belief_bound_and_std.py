"""The belief's friction bound from grasps that held, and a std that does not grow while the
evidence agrees with the belief (core/belief/friction_bound.py, core/belief/fusion.py)."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from cmlf_ros.core.belief import EVIDENCE_NAMES, EvidenceReadout, PublishedBelief
from cmlf_ros.core.belief.evidence import index
from cmlf_ros.core.belief.friction_bound import (BOUND_FEATURE, BOUND_QUANTILE, fit_friction_bound, lower_bound,
                                                 truncate_below)

sys.path.insert(0, str(Path(__file__).parent / "helpers"))
from belief_rows import mass_rows

rng = np.random.default_rng(3)


def test_truncated_gaussian_moments_match_the_half_normal_and_stay_finite_far_out():
    # N(0, 1) cut at 0 is the half-normal: mean sqrt(2/pi), std sqrt(1 - 2/pi)
    m, s = truncate_below(0.0, 1.0, 0.0)
    assert m == pytest.approx(math.sqrt(2 / math.pi), rel=1e-9)
    assert s == pytest.approx(math.sqrt(1 - 2 / math.pi), rel=1e-9)
    # a bound far below changes nothing; one far above moves the mean to just above it
    assert truncate_below(0.4, 0.1, -1.0) == (0.4, 0.1)
    m, s = truncate_below(0.2, 0.05, 0.9)
    assert 0.9 < m < 0.91 and 0.0 < s < 0.01


def _grasp_rows(n: int = 400):
    """Evidence rows of grasps: one that slipped reads mu = 0.75 r - 0.45 (+ noise); one that
    held has r anywhere between 0.4 and the slip value, so it only bounds mu from below."""
    E = np.zeros((n, len(EVIDENCE_NAMES)))
    mu = rng.uniform(0.1, 0.8, n)
    slipped = rng.random(n) < 0.5
    r_slip = (mu + 0.45) / 0.75
    r = np.where(slipped, r_slip + rng.normal(0, 0.03, n), rng.uniform(0.4, 1.0, n) * r_slip)
    E[:, index(BOUND_FEATURE)] = r
    return E, mu, slipped


def test_bound_is_the_slip_calibration_less_a_margin_that_holds_for_held_grasps():
    E, mu, slipped = _grasp_rows()
    bound = fit_friction_bound(E, mu, slipped, np.ones(len(E), bool))
    assert bound[1] == pytest.approx(0.75, abs=0.05)       # the slipping grasps' calibration slope
    assert bound[0] == pytest.approx(-0.45, abs=0.05)
    held = ~slipped
    lbs = np.array([lower_bound(bound, e) for e in E[held]])
    assert np.mean(mu[held] >= lbs) >= BOUND_QUANTILE - 0.01
    # too few grasps of either kind: no bound, and the bound then cuts nothing
    none = fit_friction_bound(E[:5], mu[:5], slipped[:5], np.ones(5, bool))
    assert lower_bound(none, E[0]) == -math.inf


def test_readout_moves_a_held_grasp_up_to_what_it_proves():
    """A read-out without the bound that reads 0.3 for a grasp whose ratio proves mu >= 0.6."""
    T = 20
    E = np.zeros((60 * T, len(EVIDENCE_NAMES)))
    Y = np.zeros((60 * T, 6))
    for e in range(60):
        mu = rng.uniform(0.1, 0.8)
        slip = e % 2 == 0
        for t in range(T):
            r = e * T + t
            E[r, index("n_held")] = t
            E[r, index("normal_growth")] = 1.3 if slip else 1.0
            ratio = (mu + 0.45) / 0.75 * (1.0 if slip else rng.uniform(0.5, 1.0))
            E[r, index(BOUND_FEATURE)] = ratio
            E[r, index("sq_a3")], E[r, index("sq_shape_class")] = 0.075, 2
            Y[r] = [2, 0.15, 0.5, 1e4, 0.5, mu]
    ro = EvidenceReadout.fit(E, Y, np.repeat(np.arange(60), T))
    e = E[1 * T + T - 1].copy()                              # a held grasp
    e[index(BOUND_FEATURE)] = 1.4                            # proves mu >= 0.75 * 1.4 - 0.45 - margin
    lb = lower_bound(ro.friction_bound, e)
    mean, std, _ = ro.predict(e)
    assert lb > 0.5
    assert mean[5] > lb and std[5] > 0
    rows_mean, rows_std = ro.predict_rows(e[None])
    assert rows_mean[0, 5] == pytest.approx(mean[5], rel=1e-12)
    assert rows_std[0, 5] == pytest.approx(std[5], rel=1e-12)


def _mass_readout():
    return EvidenceReadout.fit(*mass_rows(rng))


def _mass_steps(fb: PublishedBelief, loads: list[float], prior_mean: float = 0.5) -> list:
    out = []
    for t, load in enumerate(loads):
        e = np.zeros(len(EVIDENCE_NAMES))
        e[index("n_held")] = max(0, t - 10)
        e[index("held_load_kg")] = load
        e[index("sq_a3")], e[index("sq_shape_class")] = 0.075, 2
        out.append(fb.step(np.array([2, 0.15, 0.5, 1e4, prior_mean, 0.3]),
                           np.array([0.5, 0.01, 0.1, 5e3, 0.05, 0.2]), e, visual_observed=True))
    return out


def test_std_does_not_grow_while_the_evidence_agrees_and_grows_on_a_surprise():
    ro = _mass_readout()
    # the load jitters around 0.52 kg: the measurement agrees with itself and with the prior
    loads = [0.52 + 0.004 * math.sin(3 * t) for t in range(30)]
    free = [b.std[4] for b in _mass_steps(PublishedBelief(ro, monotone_std=False), loads)]
    kept = _mass_steps(PublishedBelief(ro), loads)
    std = [b.std[4] for b in kept]
    assert np.any(np.diff(free) > 0)                       # the raw mixture jitters upwards ...
    assert np.all(np.diff(std) <= 0)                       # ... the published std does not
    assert not any(b.surprised[4] for b in kept)
    assert std[-1] < 0.02                                  # and still shrinks with evidence
    # the load jumps to 0.30 kg at step 20 (the object slipped in the grasp and was re-gripped):
    # the mean leaves its 2-std interval, and the std may grow there
    jump = _mass_steps(PublishedBelief(ro), loads[:20] + [0.30] * 10)
    assert any(b.surprised[4] for b in jump[20:])
    assert jump[-1].mean[4] == pytest.approx(0.30, abs=0.02)


def test_touch_priors_freeze_at_the_first_contact_and_the_read_out_is_then_skipped():
    """From the first contact on, the CMLF latents carry touch: the priors of stiffness, mass
    and friction stop following them, so the measurement's touch is not counted twice."""
    ro = _mass_readout()
    fb = PublishedBelief(ro)
    e = np.zeros(len(EVIDENCE_NAMES))
    e[index("sq_a3")], e[index("sq_shape_class")] = 0.075, 2
    std = np.array([0.5, 0.01, 0.1, 5e3, 0.05, 0.2])
    e[index("n_frames")] = 1
    fb.step(np.array([2, 0.15, 0.5, 1e4, 0.40, 0.3]), std, e, visual_observed=True)
    assert fb.needs_prior
    e[index("n_grasp")] = 1                                  # contact: the loading curve starts
    b = fb.step(np.array([2, 0.15, 0.5, 1e4, 0.45, 0.3]), std, e, visual_observed=True)
    # mass has no evidence yet, but its prior stays the last one before contact ...
    assert b.mean[4] == pytest.approx(0.40)
    assert not fb.needs_prior                                # ... from here on
    b = fb.step(np.array([2, 0.15, 0.5, 1e4, 0.60, 0.3]), std, e, visual_observed=True)
    assert b.mean[4] == pytest.approx(0.40)
    b = fb.step(None, None, e, visual_observed=True)         # the filter may skip the read-out
    assert b.mean[4] == pytest.approx(0.40)
