"""What a grasp that held says about friction: a lower bound on the coefficient.

A grasp that slipped reads the friction coefficient: every pillar sits at its friction limit,
so the shear-to-normal ratio *is* the (kinetic) coefficient. A grasp that held only bounds it:
the ratio stayed below the limit, so the coefficient is at least what the same ratio reads
when it slips. The bound is therefore the slipping grasps' calibration line
``mu = b0 + b1 * r`` applied to a grasp that held, less a margin that keeps ``1 - BOUND_QUANTILE``
of the held training grasps' true coefficients above it (the ratio is noisy and the
kinetic-to-static step is not known exactly). ``r`` is :data:`BOUND_FEATURE`, the mean per
held window of the pillars' 90th-percentile shear-to-normal ratio.

The no-slip measurement of the read-out (a Gaussian from the ridge regression) is then cut at
the bound: :func:`truncate_below` gives the moments of the Gaussian truncated to
``[bound, inf)``. Where the ridge already sits well above the bound nothing changes; where it
sits below (a grippy object held with room to spare, whose look says slippery), the measurement
moves up to what the grasp proves.
"""
from __future__ import annotations

import math

import numpy as np

from .evidence import index

BOUND_FEATURE = "ratio_mean_p90"
BOUND_QUANTILE = 0.975           # share of held training grasps whose true coefficient lies above the bound
NO_BOUND = np.array([np.nan, np.nan, np.nan])
_I_FEATURE = index(BOUND_FEATURE)
_SQRT_2_OVER_PI = math.sqrt(2.0 / math.pi)


def fit_friction_bound(E: np.ndarray, mu: np.ndarray, slipped: np.ndarray, held: np.ndarray) -> np.ndarray:
    """(3,) [b0, b1, margin] from evidence rows E (N, NUM_EVIDENCE), true coefficients mu (N,),
    whether each row's grasp has slipped (N,) bool and whether it has held evidence (N,) bool;
    :data:`NO_BOUND` when either group has fewer than 8 rows."""
    r = E[:, _I_FEATURE]
    s, h = held & slipped, held & ~slipped
    if s.sum() < 8 or h.sum() < 8:
        return NO_BOUND.copy()
    b0, b1 = np.linalg.lstsq(np.c_[np.ones(int(s.sum())), r[s]], mu[s], rcond=None)[0]
    margin = max(float(np.quantile(b0 + b1 * r[h] - mu[h], BOUND_QUANTILE)), 0.0)
    return np.array([b0, b1, margin])


def lower_bound(bound: np.ndarray, e: np.ndarray) -> float:
    """The coefficient a held grasp with evidence `e` (NUM_EVIDENCE,) proves at least; -inf
    without a fitted bound."""
    b0, b1, margin = (float(x) for x in bound)
    if not math.isfinite(b0):
        return -math.inf
    return b0 + b1 * float(e[_I_FEATURE]) - margin


def truncate_below(mean: float, std: float, lb: float) -> tuple[float, float]:
    """Mean and std of N(mean, std^2) restricted to [lb, inf). Stable for a bound far above the
    mean (the inverse Mills ratio through erfcx), where the result tends to (lb, 0+)."""
    if not math.isfinite(lb) or std <= 0.0 or not math.isfinite(std):
        return mean, std
    a = (lb - mean) / std
    if a < -8.0:                     # the bound is far below: nothing is cut
        return mean, std
    lam = _SQRT_2_OVER_PI / _erfcx(a / math.sqrt(2.0))          # phi(a) / (1 - Phi(a))
    var_factor = max(1.0 + a * lam - lam * lam, 1e-6)
    return mean + std * lam, std * math.sqrt(var_factor)


def _erfcx(x: float) -> float:
    """exp(x^2) erfc(x) without overflow (asymptotic series for large x)."""
    if x < 25.0:
        return math.exp(x * x) * math.erfc(x)
    return 1.0 / (x * math.sqrt(math.pi)) * (1.0 - 0.5 / (x * x))
