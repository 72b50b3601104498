"""The geometry of the upright superquadric and of the 2-D cross-sections the fit compares
(ROS-free): exact signed distances of the five primitives' cross-sections in the xy plane, the
superquadric's inside-outside function and radial residual, and its surface points and mesh.

Units: metres; points are (N, 2) xy or (N, 3) xyz arrays in the object frame (centre, z up).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .superquadric import SuperquadricFit



# --------------------------------------------------------------------------- 2-D signed distances


def _rot2(q: np.ndarray, cx: float, cy: float, th: float) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(th), np.sin(th)
    dx, dy = q[:, 0] - cx, q[:, 1] - cy
    return c * dx + s * dy, -s * dx + c * dy


def sdf_circle(q, p):
    cx, cy, r = p
    return np.hypot(q[:, 0] - cx, q[:, 1] - cy) - r


def sdf_ellipse(q, p):
    cx, cy, a, b, th = p
    x, y = _rot2(q, cx, cy, th)
    r = np.hypot(x, y) + 1e-12
    re = 1.0 / np.sqrt((x / (r * a)) ** 2 + (y / (r * b)) ** 2)
    return r - re


def sdf_rect(q, p):
    cx, cy, a, b, th = p
    x, y = _rot2(q, cx, cy, th)
    dx, dy = np.abs(x) - a, np.abs(y) - b
    out = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
    ins = np.minimum(np.maximum(dx, dy), 0.0)
    return out + ins


def sdf_square(q, p):
    cx, cy, a, th = p
    return sdf_rect(q, (cx, cy, a, a, th))


_HK = np.array([-0.8660254037844386, 0.5, 0.5773502691896258])


def sdf_hexagon(q, p):
    """Regular hexagon with apothem r (inradius), rotated by th (period 60 deg)."""
    cx, cy, r, th = p
    x, y = _rot2(q, cx, cy, th)
    x, y = np.abs(x), np.abs(y)
    d = np.minimum(_HK[0] * x + _HK[1] * y, 0.0)
    x = x - 2.0 * d * _HK[0]
    y = y - 2.0 * d * _HK[1]
    x = x - np.clip(x, -_HK[2] * r, _HK[2] * r)
    y = y - r
    return np.hypot(x, y) * np.sign(y)


# --------------------------------------------------------------------------- superquadric


def sq_radial_residual_xyz(x, y, z, a1, a2, a3, e1, e2):
    """Radial Euclidean distance |p| (1 - F^(-e1/2)) of points (x, y, z) in the superquadric
    frame; broadcasts (parameters may be (K, 1) arrays for batched evaluation)."""
    r = np.sqrt(x * x + y * y + z * z)
    lx = np.log(np.abs(x) / a1 + 1e-12)
    ly = np.log(np.abs(y) / a2 + 1e-12)
    lz = np.log(np.abs(z) / a3 + 1e-12)
    t1 = (2.0 / e2) * lx
    t2 = (2.0 / e2) * ly
    m = np.maximum(t1, t2)
    lxy = m + np.log1p(np.exp(-np.abs(t1 - t2)))  # log(x^(2/e2) + y^(2/e2))
    u = (e2 / e1) * lxy
    v = (2.0 / e1) * lz
    mm = np.maximum(u, v)
    lF = mm + np.log1p(np.exp(-np.abs(u - v)))
    return r * (1.0 - np.exp(-0.5 * e1 * lF))


def sq_radial_residual(pts_local: np.ndarray, a1, a2, a3, e1, e2) -> np.ndarray:
    """Radial Euclidean distance of (N, 3) points in the superquadric frame to its surface."""
    return sq_radial_residual_xyz(pts_local[:, 0], pts_local[:, 1], pts_local[:, 2], a1, a2, a3, e1, e2)


def sq_implicit(x, y, z, a1, a2, a3, e1, e2):
    """Inside-outside function F (1 on the surface, < 1 inside) of the superquadric."""
    xy = (np.abs(x) / a1) ** (2.0 / e2) + (np.abs(y) / a2) ** (2.0 / e2)
    return xy ** (e2 / e1) + (np.abs(z) / a3) ** (2.0 / e1)


def superquadric_surface_points(fit: SuperquadricFit, n: int = 2000, *, include_bottom: bool = True) -> np.ndarray:
    """(about n, 3) points on the fitted superquadric surface, in the object frame.

    A regular grid on the faces of the bounding box (spacing chosen for n points) is
    projected radially onto the surface (p · F(p)^(-ε1/2)): nearly uniform for box-like
    and round superquadrics alike (the (η, ω) parametrisation crowds the edges when ε is
    small).
    """
    a = np.asarray(fit.scale, dtype=np.float64)
    e1, e2 = (float(v) for v in fit.epsilon)
    a1, a2, a3 = a
    area = 8.0 * (a1 * a2 + a2 * a3 + a1 * a3)
    sp = np.sqrt(area / max(int(n), 8))
    out = []
    for ax in range(3):
        o1, o2 = [i for i in range(3) if i != ax]
        m1 = max(2, int(np.ceil(2 * a[o1] / sp)))
        m2 = max(2, int(np.ceil(2 * a[o2] / sp)))
        g1 = (np.arange(m1) + 0.5) / m1 * 2 * a[o1] - a[o1]
        g2 = (np.arange(m2) + 0.5) / m2 * 2 * a[o2] - a[o2]
        G1, G2 = np.meshgrid(g1, g2, indexing="ij")
        for sgn in (-1.0, 1.0):
            if ax == 2 and sgn < 0 and not include_bottom:
                continue
            P = np.empty((G1.size, 3))
            P[:, ax] = sgn * a[ax]
            P[:, o1] = G1.ravel()
            P[:, o2] = G2.ravel()
            out.append(P)
    P = np.concatenate(out)
    F = sq_implicit(P[:, 0], P[:, 1], P[:, 2], a1, a2, a3, e1, e2)
    return P * (F ** (-e1 / 2.0))[:, None]


def superquadric_mesh(fit: SuperquadricFit, nu: int = 16, nv: int = 32) -> np.ndarray:
    """Triangle list (3M, 3) of the superquadric surface in the object frame (RViz marker)."""
    a1, a2, a3 = (float(v) for v in fit.scale)
    e1, e2 = (float(v) for v in fit.epsilon)
    u = np.linspace(-np.pi / 2, np.pi / 2, nu + 1)
    v = np.linspace(-np.pi, np.pi, nv + 1)
    U, V = np.meshgrid(u, v, indexing="ij")

    def sp(w, e):
        return np.sign(w) * np.abs(w) ** e

    P = np.stack([a1 * sp(np.cos(U), e1) * sp(np.cos(V), e2), a2 * sp(np.cos(U), e1) * sp(np.sin(V), e2),
                  a3 * sp(np.sin(U), e1)], axis=-1)
    tris = []
    for i in range(nu):
        for j in range(nv):
            p00, p01, p10, p11 = P[i, j], P[i, j + 1], P[i + 1, j], P[i + 1, j + 1]
            tris += [p00, p10, p11, p00, p11, p01]
    return np.asarray(tris)
