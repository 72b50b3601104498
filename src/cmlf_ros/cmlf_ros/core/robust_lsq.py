"""Robust (soft-L1) least squares by Levenberg-Marquardt for small batched models (ROS-free),
the solver of the superquadric fit: a few parameters, a few hundred residuals, and one numpy
call per Jacobian."""
from __future__ import annotations

import numpy as np


def soft_l1_residual(r: np.ndarray, f_scale: float) -> np.ndarray:
    """Residual whose square is the soft-L1 loss f² ρ(r/f), ρ(z) = 2 (sqrt(1 + z²) - 1):
    least squares on it is the robust soft-L1 fit, solvable with MINPACK's LM (fast)."""
    z = r / f_scale
    return np.sign(z) * f_scale * np.sqrt(2.0 * (np.sqrt(1.0 + z * z) - 1.0))


def robust_lm(fun, x0, f_scale, lb=None, ub=None, max_iter=30, tol=1e-6):
    """Soft-L1 robust least squares by Levenberg-Marquardt with a batched forward-difference
    Jacobian: fun(P) takes a (K, n) parameter batch and returns (K, N) residuals, so one
    numpy call evaluates all n + 1 perturbed models (no per-column Python overhead).
    Box bounds by projection."""
    x = np.asarray(x0, dtype=np.float64).copy()
    n = x.size
    lo = -np.inf * np.ones(n) if lb is None else np.asarray(lb, float)
    hi = np.inf * np.ones(n) if ub is None else np.asarray(ub, float)
    x = np.clip(x, lo, hi)

    def rr(P):
        return soft_l1_residual(fun(P), f_scale)

    r = rr(x[None, :])[0]
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(max_iter):
        h = 1e-7 * np.maximum(np.abs(x), 1e-2)
        P = np.repeat(x[None, :], n, axis=0) + np.diag(h)
        R = rr(P)
        J = (R - r[None, :]) / h[:, None]  # (n, N)
        A = J @ J.T
        g = J @ r
        improved = False
        for _ in range(6):
            dx = -np.linalg.solve(A + lam * (np.diag(np.diag(A)) + 1e-12 * np.eye(n)), g)
            xn = np.clip(x + dx, lo, hi)
            rn = rr(xn[None, :])[0]
            cn = float(rn @ rn)
            if cn < cost:
                improved = True
                lam = max(lam / 3.0, 1e-9)
                rel = (cost - cn) / max(cost, 1e-300)
                x, r, cost = xn, rn, cn
                break
            lam *= 5.0
        if not improved or rel < tol:
            break
    return x
