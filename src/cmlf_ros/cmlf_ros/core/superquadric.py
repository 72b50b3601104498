"""Superquadric shape / pose estimation of an object resting on a table (ROS-free).

Method (``fit_superquadric``):

1. **Outlier rejection.** Points below the table (``z < table_z + table_margin``) are
   dropped (the table itself and the unseen bottom). Sparse points are rejected by their
   mean distance to the k = 8 nearest neighbours (> 3 × the median, k-d tree); then
   points far from the robust xy centre (> 4 × the median radius) are dropped.
2. **Support plane.** The object rests on the table with z up, so the superquadric is
   upright (only yaw is free) and its centre is at ``table_z + a3``: the unseen bottom is
   supplied by the plane instead of being extrapolated. The top height comes from the top
   cap: the median z of the points in the upper 4 mm band of the robust maximum
   (99.5th percentile) for flat-topped primitives, and from the superquadric fit for the
   dome of an ellipsoid.
3. **Cross-section fit with several starts.** The side-wall points (z between 15 % and
   85 % of the height) are fitted in the xy plane by each primitive's exact 2-D signed
   distance (circle, ellipse, square, rectangle, regular hexagon) with a robust
   (soft-L1) loss; orientation starts come from the points' principal axes, +45° and the
   hexagon's 60° period (several axis orderings: a1/a2 swap = yaw + 90°).
4. **Superquadric refinement.** An upright superquadric (a1, a2, a3, ε1, ε2, cx, cy, yaw;
   centre z = table_z + a3) is fitted to all inliers with the radial distance residual
   ``|x| (1 - F^{-ε1/2})`` and a soft-L1 loss, started from the best cross-section model;
   points with residual > 3 robust σ (≥ 3 mm) are rejected and the fit repeated once.
5. **Nearest primitive (documented cues).** Ellipsoid vs. prisms: the side-wall radius
   shrinks towards the top for an ellipsoid (ratio of the median radius in the 72–82 %
   height band to the 40–55 % band < 0.93) and it has no flat top cap. Among prisms, the
   cross-section model with the lowest robust RMS wins (circle, square, rectangle,
   hexagon); a rectangle / ellipse only beats a square / circle if its aspect ratio
   exceeds 1.12 (one extra parameter). A hexagonal prism or a cube is not exactly a
   superquadric, hence this classification by exact cross-section distances rather than
   by ε thresholds.

The returned pose's xy centre and yaw come from the winning cross-section model (exact
for the prisms), the height from the support plane + top cap, and a1, a2, ε1, ε2 from the
superquadric refinement (the superquadric that best matches the primitive; used for the
mask and the RViz mesh).

The shapes themselves (cross-section distances, the superquadric's residual, surface points and
mesh) are in :mod:`.superquadric_geometry`; the robust solver in :mod:`.robust_lsq`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .robust_lsq import robust_lm
from .superquadric_geometry import sdf_circle, sdf_ellipse, sdf_hexagon, sdf_rect, sdf_square, sq_radial_residual_xyz

SHAPE_CLASSES: tuple[str, ...] = ("cylinder", "ellipsoid", "cube", "cuboid", "hexagonal_prism")

EPS_MIN, EPS_MAX = 0.1, 1.9


@dataclass
class SuperquadricFit:
    scale: np.ndarray              # (3,) half-extents a1, a2, a3 (m), a3 vertical
    epsilon: np.ndarray            # (2,) eps1 (vertical), eps2 (xy plane)
    T_world_obj: np.ndarray        # (4, 4) world <- object frame (centre, z up)
    rmse: float                    # RMS radial distance of inliers (m)
    num_points: int                # inlier points used
    shape_class: str               # nearest primitive
    primitive: dict = field(default_factory=dict)  # cross-section model, parameters, scores

    @property
    def height(self) -> float:
        return 2.0 * float(self.scale[2])

    @property
    def centre(self) -> np.ndarray:
        return self.T_world_obj[:3, 3].copy()


# --------------------------------------------------------------------------- fitting


def _reject_outliers(pts: np.ndarray, table_z: float, margin: float) -> np.ndarray:
    pts = pts[np.isfinite(pts).all(axis=1)]
    pts = pts[pts[:, 2] > table_z + margin]
    if pts.shape[0] < 20:
        return pts
    from scipy.spatial import cKDTree   # here, not at the top: the nodes that only evaluate a fit start 0.5 s faster

    tree = cKDTree(pts)
    k = min(7, pts.shape[0])
    d, _ = tree.query(pts, k=k)
    md = d[:, 1:].mean(axis=1)
    keep = md < 3.0 * np.median(md) + 1e-4
    pts = pts[keep]
    c = np.median(pts[:, :2], axis=0)
    r = np.hypot(*(pts[:, :2] - c).T)
    pts = pts[r < 4.0 * np.median(r) + 0.01]
    return pts


def _circle_init(q: np.ndarray) -> tuple[float, float, float]:
    """Algebraic (Kasa) circle fit."""
    A = np.c_[2 * q[:, 0], 2 * q[:, 1], np.ones(q.shape[0])]
    b = (q * q).sum(axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    cx, cy = sol[0], sol[1]
    r = np.sqrt(max(sol[2] + cx * cx + cy * cy, 1e-8))
    return float(cx), float(cy), float(r)


def _robust_rms(res: np.ndarray, clip: float) -> float:
    return float(np.sqrt(np.mean(np.minimum(res * res, clip * clip))))


def _yaw_matrix(cx, cy, cz, th) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(th), np.sin(th)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [cx, cy, cz]
    return T


def _lsq(fun, x0, lb, ub, q, f_scale, max_iter=40, qcap=None, cap_weight=1.0):
    """Robust fit of a 2-D model: signed distances of the side points q, plus one-sided
    penalties max(sdf, 0) for the top-cap points qcap (they must lie inside the
    cross-section; the cap outline constrains the unseen back side)."""
    def batch(P):
        pt = tuple(P[:, i:i + 1] for i in range(P.shape[1]))
        r = fun(q, pt)
        if qcap is not None and qcap.shape[0]:
            r = np.concatenate([r, cap_weight * np.maximum(fun(qcap, pt), 0.0)], axis=-1)
        return r

    return robust_lm(batch, x0, f_scale, lb, ub, max_iter=max_iter)


def _best_angle(fun, q, cx, cy, size_args, thetas):
    """Orientation start: the angle of `thetas` with the lowest clipped cost (one batched call)."""
    th = np.asarray(thetas, dtype=np.float64)[:, None]
    res = fun(q, (cx, cy, *size_args, th))
    costs = np.mean(np.minimum(res * res, 0.003 ** 2), axis=1)
    return float(th[int(np.argmin(costs)), 0])


def _model_rms(fun, p, q, qcap) -> float:
    res = fun(q, p)
    if qcap is not None and qcap.shape[0]:
        res = np.concatenate([res, np.maximum(fun(qcap, p), 0.0)])
    return _robust_rms(res, 0.004)


def _split_rim(qcap: np.ndarray, rim_mm: float = 2.5) -> tuple[np.ndarray, np.ndarray]:
    """Top-cap xy points -> (rim points within rim_mm of the cap's convex hull boundary,
    interior points). The whole top face is visible from the elevated views, so its rim
    traces the full cross-section outline, including the back side no view sees."""
    import cv2

    if qcap.shape[0] < 10:
        return qcap[:0], qcap
    hull = cv2.convexHull(qcap.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    # distance of every point to the hull polygon (vectorised over edges)
    a = hull
    b = np.roll(hull, -1, axis=0)
    ab = b - a
    L2 = np.maximum((ab * ab).sum(1), 1e-18)
    ap = qcap[:, None, :] - a[None, :, :]
    t = np.clip((ap * ab[None]).sum(-1) / L2[None], 0.0, 1.0)
    proj = a[None] + t[..., None] * ab[None]
    dist = np.sqrt(((qcap[:, None, :] - proj) ** 2).sum(-1)).min(axis=1)
    rim = dist < rim_mm * 1e-3
    return qcap[rim], qcap[~rim]


def _fit_cross_sections(q: np.ndarray, f_scale: float, qcap: np.ndarray | None = None,
                        only: tuple[str, ...] | None = None) -> dict[str, dict]:
    import cv2

    cx, cy, r = _circle_init(q)
    out: dict[str, dict] = {}
    big = 1.0
    kw = {"qcap": qcap}
    # circle
    p = _lsq(sdf_circle, (cx, cy, r), (cx - 0.05, cy - 0.05, 0.002), (cx + 0.05, cy + 0.05, big), q, f_scale, **kw)
    out["circle"] = {"params": p, "fun": sdf_circle}
    cx, cy, r = p
    # principal axis of the side points for the orientation starts
    d = q - np.array([cx, cy])
    cov = d.T @ d / max(1, d.shape[0])
    w, V = np.linalg.eigh(cov)
    th0 = float(np.arctan2(V[1, 1], V[0, 1]))
    lbc, ubc = (cx - 0.05, cy - 0.05), (cx + 0.05, cy + 0.05)
    # ellipse: starts with the major axis along the principal axis
    proj = np.abs(np.c_[np.cos(th0) * d[:, 0] + np.sin(th0) * d[:, 1], -np.sin(th0) * d[:, 0] + np.cos(th0) * d[:, 1]])
    ea, eb = np.percentile(proj[:, 0], 98), np.percentile(proj[:, 1], 98)
    p = _lsq(sdf_ellipse, (cx, cy, max(ea, 0.003), max(eb, 0.003), th0),
             (*lbc, 0.002, 0.002, th0 - np.pi / 2), (*ubc, big, big, th0 + np.pi / 2), q, f_scale, **kw)
    out["ellipse"] = {"params": p, "fun": sdf_ellipse}
    if only is not None and set(only) <= {"circle", "ellipse"}:
        for m in out.values():
            m["rms"] = _model_rms(m["fun"], m["params"], q, qcap)
        return out
    # rectangle / square: start from the minimum-area rectangle of side + cap points
    allp = q if qcap is None or not qcap.shape[0] else np.r_[q, qcap]
    (rcx, rcy), (rw, rh), ang = cv2.minAreaRect(allp.astype(np.float32))
    tha = float(np.deg2rad(ang))
    ra, rb = max(rw / 2, 0.003), max(rh / 2, 0.003)
    p = _lsq(sdf_rect, (rcx, rcy, ra, rb, tha), (rcx - 0.05, rcy - 0.05, 0.002, 0.002, tha - np.pi / 4),
             (rcx + 0.05, rcy + 0.05, big, big, tha + np.pi / 4), q, f_scale, **kw)
    out["rectangle"] = {"params": p, "fun": sdf_rect}
    sq0 = 0.5 * (ra + rb)
    ths = tha + np.linspace(-np.pi / 4, np.pi / 4, 12, endpoint=False)
    tha = _best_angle(sdf_square, q, rcx, rcy, (sq0,), ths)
    p = _lsq(sdf_square, (rcx, rcy, sq0, tha), (rcx - 0.05, rcy - 0.05, 0.002, tha - np.pi / 4),
             (rcx + 0.05, rcy + 0.05, big, tha + np.pi / 4), q, f_scale, **kw)
    out["square"] = {"params": p, "fun": sdf_square}
    # hexagon: 60-degree period
    ths = np.linspace(0, np.pi / 3, 12, endpoint=False)
    ap0 = r * 0.93
    tha = _best_angle(sdf_hexagon, q, cx, cy, (ap0,), ths)
    p = _lsq(sdf_hexagon, (cx, cy, ap0, tha), (*lbc, 0.002, tha - np.pi / 6), (*ubc, big, tha + np.pi / 6), q, f_scale,
             **kw)
    out["hexagon"] = {"params": p, "fun": sdf_hexagon}
    for m in out.values():
        m["rms"] = _model_rms(m["fun"], m["params"], q, qcap)
    return out


_CLASS_OF = {"circle": "cylinder", "ellipse": "cylinder", "square": "cube", "rectangle": "cuboid",
             "hexagon": "hexagonal_prism"}


def _choose_cross_section(models: dict[str, dict], aspect_min: float = 1.12) -> str:
    scores = {k: m["rms"] for k, m in models.items()}
    pe = models["ellipse"]["params"]
    if max(pe[2], pe[3]) / min(pe[2], pe[3]) < aspect_min:
        scores.pop("ellipse")
    pr = models["rectangle"]["params"]
    if max(pr[2], pr[3]) / min(pr[2], pr[3]) < aspect_min:
        scores.pop("rectangle")
    return min(scores, key=scores.get)


def _model_centre_yaw_size(name: str, p: np.ndarray) -> tuple[float, float, float, float, float]:
    """(cx, cy, yaw, a1, a2) of a cross-section model (a1 along object x)."""
    if name == "circle":
        return p[0], p[1], 0.0, p[2], p[2]
    if name in ("ellipse", "rectangle"):
        return p[0], p[1], p[4], p[2], p[3]
    if name == "square":
        return p[0], p[1], p[3], p[2], p[2]
    if name == "hexagon":
        # object x through a vertex: circumradius along x, apothem along y
        R = p[2] / np.cos(np.pi / 6)
        return p[0], p[1], p[3], R, p[2]
    raise KeyError(name)


def _wrap_yaw(th: float, period: float) -> float:
    return float((th + period / 2) % period - period / 2)


def fit_superquadric(points, *, table_z: float = 0.0, rng=None, max_points: int = 1500, max_side_points: int = 300,
                     max_refine_points: int = 500, max_cap_points: int = 120,
                     table_margin: float = 0.003) -> SuperquadricFit:
    """Fit an upright superquadric resting on the plane z = table_z to (N, 3) world points.

    See the module docstring for the method. rng (np.random.Generator or seed) drives the
    subsampling to `max_points`. Raises ValueError with fewer than 30 usable points.
    """
    rng = np.random.default_rng(rng)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] > max_points:
        pts = pts[rng.choice(pts.shape[0], max_points, replace=False)]
    pts = _reject_outliers(pts, table_z, table_margin)
    if pts.shape[0] < 30:
        raise ValueError(f"too few object points after outlier rejection ({pts.shape[0]})")
    z = pts[:, 2] - table_z
    zmax = np.percentile(z, 99.5)
    top_band = z > zmax - 0.004
    z_top_cap = float(np.median(z[top_band]))
    h0 = max(z_top_cap, 0.01)

    side = (z > 0.15 * h0) & (z < 0.85 * h0)
    if np.count_nonzero(side) < 20:
        side = z < 0.9 * h0
    q = pts[side, :2]
    if q.shape[0] > max_side_points:
        q = q[rng.choice(q.shape[0], max_side_points, replace=False)]
    f_scale = 0.0015
    # vertical profile cue: the side radius shrinks towards the top for an ellipsoid
    c0x, c0y, r0 = _circle_init(q)
    cxc, cyc, _ = _lsq(sdf_circle, (c0x, c0y, r0), (c0x - 0.05, c0y - 0.05, 0.002), (c0x + 0.05, c0y + 0.05, 1.0),
                       q, f_scale)
    rad = np.hypot(pts[:, 0] - cxc, pts[:, 1] - cyc)
    mid = (z > 0.40 * h0) & (z < 0.55 * h0)
    upp = (z > 0.72 * h0) & (z < 0.82 * h0)
    ratio = float(np.median(rad[upp]) / np.median(rad[mid])) if mid.sum() > 5 and upp.sum() > 5 else 1.0
    upper = z > 0.8 * h0
    cap_frac = float(np.count_nonzero(top_band) / max(1, np.count_nonzero(upper)))
    is_ellipsoid = ratio < 0.93

    if is_ellipsoid:
        # the equator band only; the centre is refined in 3-D below
        eq = (z > 0.35 * h0) & (z < 0.65 * h0)
        qe = pts[eq, :2] if np.count_nonzero(eq) >= 20 else q
        models = _fit_cross_sections(qe, f_scale, None, only=("circle", "ellipse"))
        name = "ellipse"
        pe = models["ellipse"]["params"]
        if max(pe[2], pe[3]) / min(pe[2], pe[3]) < 1.12:
            name = "circle"
        shape_class = "ellipsoid"
    else:
        # top-cap points: the rim traces the whole outline, the interior must lie inside
        cap = z > h0 - 0.004
        qcap = pts[cap, :2]
        if qcap.shape[0] > max_cap_points:
            qcap = qcap[rng.choice(qcap.shape[0], max_cap_points, replace=False)]
        qrim, qcap = _split_rim(qcap)
        q_all = np.r_[q, qrim] if qrim.shape[0] else q
        models = _fit_cross_sections(q_all, f_scale, qcap)
        name = _choose_cross_section(models)
        shape_class = _CLASS_OF[name]
    cx, cy, yaw, a1, a2 = (float(v) for v in _model_centre_yaw_size(name, models[name]["params"]))

    # superquadric refinement, upright with the bottom on the table
    e1_0 = 1.0 if is_ellipsoid else 0.2
    e2_0 = {"circle": 1.0, "ellipse": 1.0, "square": 0.2, "rectangle": 0.2, "hexagon": 0.6}[name]
    a3_0 = (h0 if not is_ellipsoid else zmax) / 2.0

    # centre and yaw are fixed to the cross-section model (exact for the prisms); for the
    # flat-topped primitives a3 is fixed by the top cap, for an ellipsoid it is fitted.
    c, s_ = np.cos(yaw), np.sin(yaw)
    dxy = pts[:, :2] - [cx, cy]
    loc_xy = np.c_[c * dxy[:, 0] + s_ * dxy[:, 1], -s_ * dxy[:, 0] + c * dxy[:, 1]]
    zz = pts[:, 2] - table_z
    fixed_a3 = None if is_ellipsoid else h0 / 2.0

    def resid_batch(P, L, Z):
        b1, b2, ee1, ee2 = (P[:, i:i + 1] for i in range(4))
        if fixed_a3 is None:  # ellipsoid: a3 and the centre offset (du, dv) are free too
            b3, du, dv = P[:, 4:5], P[:, 5:6], P[:, 6:7]
            return sq_radial_residual_xyz(L[:, 0] - du, L[:, 1] - dv, Z - b3, b1, b2, b3, ee1, ee2)
        b3 = fixed_a3
        return sq_radial_residual_xyz(L[:, 0], L[:, 1], Z - b3, b1, b2, b3, ee1, ee2)

    def resid(p, L, Z):
        return resid_batch(np.asarray(p, float)[None, :], L, Z)[0]

    x0 = [a1, a2, e1_0, e2_0] + ([a3_0, 0.0, 0.0] if fixed_a3 is None else [])
    lb = [0.003, 0.003, EPS_MIN, EPS_MIN] + ([0.003, -0.02, -0.02] if fixed_a3 is None else [])
    ub = [0.5, 0.5, EPS_MAX, EPS_MAX] + ([0.5, 0.02, 0.02] if fixed_a3 is None else [])
    x0 = np.clip(np.asarray(x0, float), np.asarray(lb) + 1e-9, np.asarray(ub) - 1e-9)
    n_sub = min(pts.shape[0], max_refine_points)
    sel = rng.choice(pts.shape[0], n_sub, replace=False) if pts.shape[0] > n_sub else np.arange(pts.shape[0])
    L, Z = loc_xy[sel], zz[sel]
    xs = robust_lm(lambda P: resid_batch(P, L, Z), x0, f_scale, lb, ub, max_iter=40)
    res_inl = resid(xs, loc_xy, zz)
    sig = 1.4826 * np.median(np.abs(res_inl))
    mask = np.abs(res_inl) < max(3.0 * sig, 0.003)
    rmse = float(np.sqrt(np.mean(res_inl[mask] ** 2))) if mask.any() else float("nan")
    b1, b2, ee1, ee2 = (float(v) for v in xs[:4])
    b3 = float(xs[4]) if fixed_a3 is None else fixed_a3
    num_inliers = int(mask.sum())

    if is_ellipsoid:
        a3 = b3
        du, dv = float(xs[5]), float(xs[6])
        cx, cy = cx + c * du - s_ * dv, cy + s_ * du + c * dv
    else:
        a3 = z_top_cap / 2.0
    if name == "circle":
        yaw = 0.0 if not np.isfinite(yaw) else yaw
    if shape_class == "hexagonal_prism":
        yaw = _wrap_yaw(yaw, np.pi / 3)
    elif shape_class in ("cube",):
        yaw = _wrap_yaw(yaw, np.pi / 2)
    elif shape_class in ("cuboid", "ellipsoid"):
        yaw = _wrap_yaw(yaw, np.pi)
    T = _yaw_matrix(cx, cy, table_z + a3, yaw)
    prim = {
        "model": name,
        "params": [float(v) for v in models[name]["params"]],
        "rms": {k: float(m["rms"]) for k, m in models.items()},
        "top_ratio": ratio,
        "cap_fraction": cap_frac,
        "sq_params": [float(v) for v in xs],
        "num_inliers": num_inliers,
        "a_xy_primitive": [a1, a2],
    }
    return SuperquadricFit(scale=np.array([b1, b2, a3]), epsilon=np.array([ee1, ee2]), T_world_obj=T,
                           rmse=rmse, num_points=int(pts.shape[0]), shape_class=shape_class, primitive=prim)
