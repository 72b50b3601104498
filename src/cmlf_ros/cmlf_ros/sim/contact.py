"""Contact model of a flat PapillArray-style finger pad against the foam-covered object.

Normal direction (Winkler foundation over the foam cover)
    Each pad point at (x, y) in the sensor frame compresses the foam by
    eps(x, y) = max(0, delta - h(x, y)) / FOAM_THICKNESS, where delta is the closing
    distance of that finger since first contact and h(x, y) the gap of the object's
    surface to the pad plane (x^2 / 2Rx + y^2 / 2Ry for curved sides, a small tilt for
    flat ones). The foam stress is sigma = E * eps * (1 + 1.5 eps^2) / (1 - eps/0.92)^0.6
    (linear at small strain with modulus E = the object's stiffness, densifying towards
    full compression). The finger's elastic normal force F_e(delta) is the integral of
    sigma over the pad (PAD_X x PAD_Y). Viscoelastic relaxation: a one-term Prony series
    F = G_INF * F_e + h, dh = (1 - G_INF) dF_e - h dt / TAU_RELAX.

Pillars
    9 pillars on a 3x3 grid (PITCH), id = 3 * row + col, position in the sensor frame
    x = (col - 1) * PITCH, y = (1 - row) * PITCH. A pillar's normal force is the pad
    force shared in proportion to the foam stress at the pillar.

Tangential direction
    Contact friction coefficient between the silicone pillars and the object's
    textured skin: MU_CONTACT = 0.7 + 1.2 * mu (mu = the catalog coefficient measured
    on a reference surface); kinetic/static ratio 0.8.
"""
from __future__ import annotations

import math

import numpy as np

from ..core.catalog import FOAM_THICKNESS, ObjectSpec

PAD_X = 0.020          # m, pad width along the sensor x axis (horizontal)
PAD_Y = 0.030          # m, pad height along the sensor y axis (vertical)
PITCH = 0.0045         # m, pillar pitch
G_INF = 0.72           # relaxed / instantaneous modulus ratio
TAU_RELAX = 1.6        # s
EPS_MAX = 0.9
K_PILLAR_Z = 500.0     # N/m, pillar normal stiffness
K_PILLAR_T = 170.0     # N/m, pillar tangential stiffness
MU_KINETIC_RATIO = 0.8

_col = np.arange(9) % 3
_row = np.arange(9) // 3
PILLAR_XY = np.stack([(_col - 1) * PITCH, (1 - _row) * PITCH], axis=1)  # (9, 2)


def contact_mu(mu: float) -> float:
    """Static friction between the pillars' silicone and the object's skin."""
    return 0.7 + 1.2 * float(mu)


def foam_stress(eps: np.ndarray, E: float) -> np.ndarray:
    eps = np.clip(eps, 0.0, EPS_MAX)
    return E * eps * (1.0 + 1.5 * eps * eps) / (1.0 - eps / 0.92) ** 0.6


def surface_gap(obj: ObjectSpec, x: np.ndarray, y: np.ndarray, tilt: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Gap h(x, y) (m) between the pad plane and the object surface, zero at the first-contact point."""
    rx, ry = obj.contact_radii()
    h = np.zeros(np.broadcast(x, y).shape)
    if math.isfinite(rx):
        h = h + x * x / (2 * rx)
    if math.isfinite(ry):
        h = h + y * y / (2 * ry)
    h = h + tilt[0] * x + tilt[1] * y
    return h - h.min() if h.size > 1 else h


class FoamContact:
    """Precomputed force / torsion-radius tables of one object's foam contact."""

    def __init__(self, obj: ObjectSpec, stiffness: float, offset=(0.0, 0.0), tilt=(0.0, 0.0), n_table: int = 600):
        self.E = float(stiffness)
        self.t = FOAM_THICKNESS
        gx = (np.arange(24) + 0.5) / 24 * PAD_X - PAD_X / 2
        gy = (np.arange(36) + 0.5) / 36 * PAD_Y - PAD_Y / 2
        X, Y = np.meshgrid(gx, gy, indexing="xy")
        self._pad_x = X.ravel()
        self._pad_y = Y.ravel()
        # surface gap relative to the first-contact point; the patch centre is offset on the pad
        allx = np.concatenate([self._pad_x, PILLAR_XY[:, 0]]) - offset[0]
        ally = np.concatenate([self._pad_y, PILLAR_XY[:, 1]]) - offset[1]
        hall = surface_gap(obj, allx, ally, tilt)
        self.h_pad = hall[: self._pad_x.size]
        self.h_pillar = hall[self._pad_x.size:]
        dA = (PAD_X / 24) * (PAD_Y / 36)
        self.delta_grid = np.linspace(0.0, EPS_MAX * self.t, n_table)
        eps = np.clip(self.delta_grid[:, None] - self.h_pad[None, :], 0.0, None) / self.t
        sig = foam_stress(eps, self.E)
        self.force_table = sig.sum(axis=1) * dA
        r = np.hypot(self._pad_x - offset[0], self._pad_y - offset[1])
        with np.errstate(invalid="ignore", divide="ignore"):
            reff = (sig * r[None, :]).sum(axis=1) / sig.sum(axis=1)
        reff[~np.isfinite(reff)] = 0.0
        self.reff_table = np.maximum(reff, 1e-3)
        self._ddelta = float(self.delta_grid[1] - self.delta_grid[0])
        self._n = n_table
        self._ft_list = self.force_table.tolist()
        self._reff_list = self.reff_table.tolist()

    def force(self, delta: float) -> float:
        """Elastic normal force F_e(delta) (N), delta in m (scalar, fast)."""
        if delta <= 0.0:
            return 0.0
        u = delta / self._ddelta
        i = int(u)
        ft = self._ft_list
        if i >= self._n - 1:
            slope = (ft[-1] - ft[-2]) / self._ddelta
            return ft[-1] + slope * (delta - self._ddelta * (self._n - 1))
        f = u - i
        return ft[i] * (1.0 - f) + ft[i + 1] * f

    def reff(self, delta: float) -> float:
        """Torsional friction radius of the pressure distribution (m), scalar table lookup."""
        i = min(max(int(delta / self._ddelta), 0), self._n - 1)
        return self._reff_list[i]

    def delta_for_force(self, force: float) -> float:
        return float(np.interp(force, self.force_table, self.delta_grid))

    def pillar_weights(self, delta: np.ndarray) -> np.ndarray:
        """(T, 9) share of the pad normal force carried by each pillar (rows sum to 1 or 0)."""
        eps = np.clip(np.asarray(delta)[:, None] - self.h_pillar[None, :], 0.0, None) / self.t
        sig = foam_stress(eps, 1.0)
        s = sig.sum(axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.where(s > 0, sig / np.where(s > 0, s, 1.0), 0.0)
        return w


def distribute_tangential(fz: np.ndarray, f_lin: np.ndarray, torque: np.ndarray, mu_s: float,
                          global_slip: np.ndarray, pillar_xy: np.ndarray = PILLAR_XY):
    """Share a sensor's tangential load over its pillars.

    fz (T, 9) pillar normal forces, f_lin (T, 2) the sensor's tangential force (x, y),
    torque (T,) about the sensor normal, global_slip (T,) bool gross slip of the grasp.
    Equal tangential displacement for a translation and a rigid rotation about the
    pressure centroid for the torsion; a pillar whose share exceeds mu_s * fz slips
    locally (capped at the kinetic limit, the excess goes to the sticking pillars).
    Returns (ft (T, 9, 2), ratio (T, 9) = |ft| / (mu_s fz) before capping, local_slip (T, 9)).
    """
    inc = fz > 1e-4
    n = np.maximum(inc.sum(axis=1, keepdims=True), 1)
    share = np.where(inc[:, :, None], f_lin[:, None, :] / n[:, :, None], 0.0)
    wsum = np.maximum(fz.sum(axis=1, keepdims=True), 1e-9)
    cen = (fz[:, :, None] * pillar_xy[None]).sum(axis=1) / wsum            # (T, 2)
    r = pillar_xy[None, :, :] - cen[:, None, :]                             # (T, 9, 2)
    r2 = np.where(inc, (r * r).sum(axis=2), 0.0).sum(axis=1)                # (T,)
    r2 = np.maximum(r2, (0.25 * PITCH) ** 2)
    tang = np.stack([-r[:, :, 1], r[:, :, 0]], axis=2)                      # perpendicular
    share = share + np.where(inc[:, :, None], tang * (torque / r2)[:, None, None], 0.0)
    mag = np.linalg.norm(share, axis=2)
    cap = mu_s * fz
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(inc, mag / np.maximum(cap, 1e-9), 0.0)
    local = inc & (ratio > 1.0)
    # cap slipped pillars at the kinetic limit, redistribute the excess to sticking ones
    kin = MU_KINETIC_RATIO * cap
    scale = np.where(local, kin / np.maximum(mag, 1e-12), 1.0)
    capped = share * scale[:, :, None]
    excess = (share - capped).sum(axis=1)                                   # (T, 2)
    stick = inc & ~local
    room = np.where(stick, np.maximum(cap - mag, 0.0), 0.0)
    rs = room.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        wr = np.where(rs > 0, room / np.where(rs > 0, rs, 1.0), 0.0)
    ft = capped + wr[:, :, None] * excess[:, None, :]
    # gross slip: every contacting pillar sits at the kinetic limit in the direction of its load
    gs = global_slip[:, None] & inc
    if gs.any():
        m2 = np.linalg.norm(ft, axis=2)
        lim = np.where(gs, np.minimum(m2, kin), m2)
        ft = ft * np.where(m2 > 0, lim / np.maximum(m2, 1e-12), 1.0)[:, :, None]
    return ft, ratio, local
