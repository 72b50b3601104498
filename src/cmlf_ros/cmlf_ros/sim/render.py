"""Cheap analytic ray casting of the scene: table, back wall, the object primitive and
the gripper (two fingers, palm, wrist), with Lambertian shading and registered depth.

Rays are cast only inside the image region the object and the gripper project to;
the rest of the frame is a static background rendered once per episode.
"""
from __future__ import annotations

import math

import numpy as np

from ..core.catalog import HEX_CIRCUMRADIUS, ObjectSpec

LIGHT_DIR = np.array([-0.45, 0.35, 0.82]) / np.linalg.norm([-0.45, 0.35, 0.82])
AMBIENT = 0.28
TABLE_X = (0.15, 1.15)          # world x extent of the table top (z = 0)
WALL_X = 1.15                   # back wall plane x = WALL_X
TABLE_ALBEDO = 0.42
WALL_ALBEDO = 0.72
GRIPPER_ALBEDO = (0.22, 0.30, 0.18)   # finger, palm, wrist

# texture tints (r, g, b), luminance-normalised so gray = brightness
_TINTS = np.array([[1.0, 1.0, 1.0], [1.06, 1.0, 0.88], [0.86, 1.0, 1.16], [1.16, 0.96, 0.84], [1.0, 1.0, 1.0]])
_TINTS = _TINTS / (_TINTS @ np.array([0.299, 0.587, 0.114]))[:, None]


def hex_normals() -> np.ndarray:
    ang = np.deg2rad([90.0, 30.0, 150.0])   # flats facing +-y (normal along y), +-30, +-150 deg
    return np.stack([np.cos(ang), np.sin(ang), np.zeros(3)], axis=1)


def _slabs(o, d, normals, halfw):
    """Ray vs convex polytope given as slab pairs |n.x| <= w (o: (1, 3) common origin or (N, 3)).

    Returns t_near, t_far, entry normal index, entry normal sign."""
    N = d.shape[0]
    tn = np.full(N, -np.inf)
    tf = np.full(N, np.inf)
    idx = np.zeros(N, dtype=np.int64)
    sgn = np.ones(N)
    for k, (n, w) in enumerate(zip(normals, halfw)):
        num = o @ n
        den = d @ n
        den = np.where(np.abs(den) < 1e-12, 1e-12, den)
        inv = 1.0 / den
        t1 = (-w - num) * inv
        t2 = (w - num) * inv
        lo = np.minimum(t1, t2)
        hi = np.maximum(t1, t2)
        upd = lo > tn
        tn = np.where(upd, lo, tn)
        idx[upd] = k
        sgn = np.where(upd, -np.sign(den), sgn)
        np.minimum(tf, hi, out=tf)
    return tn, tf, idx, sgn


def intersect_object(obj: ObjectSpec, o: np.ndarray, d: np.ndarray):
    """Rays in the object frame -> (t (N,), normal (N, 3)) with t = inf for a miss."""
    a1, a2, a3 = obj.half_extents()
    N = d.shape[0]
    t = np.full(N, np.inf)
    nrm = np.zeros((N, 3))
    ez = np.array([[0.0, 0.0, 1.0]])
    if obj.shape in ("cube", "cuboid", "hexagonal_prism"):
        if obj.shape == "hexagonal_prism":
            normals = np.concatenate([hex_normals(), ez])
            halfw = [HEX_CIRCUMRADIUS * math.sqrt(3) / 2] * 3 + [a3]
        else:
            normals = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
            halfw = [a1, a2, a3]
        tn, tf, idx, sgn = _slabs(o, d, normals, halfw)
        hit = (tn <= tf) & (tn > 0) & np.isfinite(tn)
        t = np.where(hit, tn, np.inf)
        nrm = normals[idx] * sgn[:, None]
        return t, nrm
    if obj.shape == "cylinder":
        A = d[:, 0] ** 2 + d[:, 1] ** 2
        B = 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1])
        C = o[:, 0] ** 2 + o[:, 1] ** 2 - a1 * a1
        disc = B * B - 4 * A * C
        ok = (disc >= 0) & (A > 1e-12)
        sq = np.sqrt(np.where(ok, disc, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            ts = np.where(ok, (-B - sq) / (2 * A), np.inf)
        zs = o[:, 2] + ts * d[:, 2]
        side = ok & (ts > 0) & (np.abs(zs) <= a3)
        # caps
        with np.errstate(divide="ignore", invalid="ignore"):
            tc = np.where(d[:, 2] < 0, (a3 - o[:, 2]) / d[:, 2], (-a3 - o[:, 2]) / d[:, 2])
        xc = o[:, 0] + tc * d[:, 0]
        yc = o[:, 1] + tc * d[:, 1]
        cap = np.isfinite(tc) & (tc > 0) & (xc * xc + yc * yc <= a1 * a1)
        t = np.where(side, ts, np.inf)
        usecap = cap & (tc < t)
        t = np.where(usecap, tc, t)
        p = o + np.where(np.isfinite(t), t, 0.0)[:, None] * d
        nrm = np.stack([p[:, 0], p[:, 1], np.zeros(N)], axis=1) / a1
        nrm[usecap] = np.stack([np.zeros(usecap.sum()), np.zeros(usecap.sum()), -np.sign(d[usecap, 2])], axis=1)
        return t, nrm
    if obj.shape == "ellipsoid":
        s = np.array([a1, a2, a3])
        os_, ds = o / s, d / s
        A = (ds * ds).sum(1)
        B = 2 * (os_ * ds).sum(1)
        C = (os_ * os_).sum(1) - 1
        disc = B * B - 4 * A * C
        ok = disc >= 0
        sq = np.sqrt(np.where(ok, disc, 0.0))
        ts = (-B - sq) / (2 * A)
        hit = ok & (ts > 0)
        t = np.where(hit, ts, np.inf)
        p = o + np.where(hit, t, 0.0)[:, None] * d
        nrm = p / (s * s)
        nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        return t, nrm
    raise ValueError(obj.shape)


def object_pattern(texture: int, p: np.ndarray) -> np.ndarray:
    """Surface pattern in [0, 1] (mean ~0.5) at object-frame points p (N, 3)."""
    phi = np.arctan2(p[:, 1], p[:, 0])
    u = phi * 0.035                      # arc length around the object (m)
    z = p[:, 2]
    if texture == 0:
        return np.full(p.shape[0], 0.5)
    if texture == 1:                     # fine horizontal stripes
        return 0.5 + 0.5 * np.sin(2 * np.pi * z / 0.008)
    if texture == 2:                     # checker
        return ((np.floor(u / 0.018) + np.floor(z / 0.018)) % 2).astype(np.float64)
    if texture == 3:                     # dots
        fu = (u / 0.014) % 1.0 - 0.5
        fz = (z / 0.014) % 1.0 - 0.5
        return np.where(fu * fu + fz * fz < 0.09, 0.0, 0.62)
    # woven
    return 0.5 + 0.5 * np.sin(2 * np.pi * u / 0.006) * np.sin(2 * np.pi * z / 0.006)


def object_albedo(obj: ObjectSpec, p: np.ndarray) -> np.ndarray:
    """(N, 3) linear rgb albedo."""
    base = 0.03 + 0.9 * obj.brightness
    amp = 0.0 if obj.texture == 0 else 0.10 + 0.05 * obj.brightness
    a = np.clip(base + amp * (object_pattern(obj.texture, p) - 0.5), 0.0, 1.0)
    return a[:, None] * _TINTS[obj.texture][None, :]


def gripper_boxes(width: float):
    """Boxes (centre, half-extents) in the tool frame for the given finger opening (m)."""
    fy = width / 2 + 0.005
    return [
        ((0.0, -fy, -0.012), (0.011, 0.005, 0.030), 0),   # left finger
        ((0.0, fy, -0.012), (0.011, 0.005, 0.030), 0),    # right finger
        ((0.0, 0.0, -0.080), (0.030, max(fy + 0.008, 0.045), 0.038), 1),   # palm
        ((0.0, 0.0, -0.230), (0.032, 0.032, 0.112), 2),   # wrist / arm link
    ]


_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
_EYE3 = np.eye(3)


def intersect_box(o, d, centre, half):
    oc = o - np.asarray(centre)
    tn, tf, idx, sgn = _slabs(oc, d, _EYE3, half)
    hit = (tn <= tf) & (tn > 0) & np.isfinite(tn)
    t = np.where(hit, tn, np.inf)
    nrm = _EYE3[idx] * sgn[:, None]
    return t, nrm


class Renderer:
    """Renders frames for one episode (fixed camera)."""

    def __init__(self, obj: ObjectSpec, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int,
                 table_phase: float = 0.0):
        self.obj = obj
        self.K = K
        self.T = T_world_cam
        self.w, self.h = width, height
        u, v = np.meshgrid(np.arange(width) + 0.0, np.arange(height) + 0.0)
        dc = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=2)
        self.rays_cam = dc                                        # (H, W, 3), z = 1
        self.rays_world = dc @ T_world_cam[:3, :3].T
        self.origin = T_world_cam[:3, 3].copy()
        self.bg_lin, self.bg_depth = self._background(table_phase)

    def _background(self, phase):
        d = self.rays_world.reshape(-1, 3)
        o = self.origin
        N = d.shape[0]
        t = np.full(N, np.inf)
        alb = np.zeros(N)
        nz = np.zeros(N)
        with np.errstate(divide="ignore", invalid="ignore"):
            tt = -o[2] / d[:, 2]
        px = o[0] + tt * d[:, 0]
        py = o[1] + tt * d[:, 1]
        tab = (tt > 0) & (px >= TABLE_X[0]) & (px <= TABLE_X[1])
        grain = 0.5 + 0.5 * np.sin(2 * np.pi * (px * 9.0 + 0.6 * np.sin(py * 23.0 + phase)) + phase)
        t = np.where(tab, tt, t)
        alb = np.where(tab, TABLE_ALBEDO * (0.9 + 0.2 * grain), alb)
        nz = np.where(tab, LIGHT_DIR[2], nz)
        with np.errstate(divide="ignore", invalid="ignore"):
            tw = (WALL_X - o[0]) / d[:, 0]
        wall = (tw > 0) & (tw < t)
        t = np.where(wall, tw, t)
        alb = np.where(wall, WALL_ALBEDO, alb)
        nz = np.where(wall, max(-LIGHT_DIR[0], 0.0) + 0.25, nz)
        lin = alb * (AMBIENT + (1 - AMBIENT) * np.clip(nz, 0, 1))
        lin = np.repeat(lin[:, None], 3, axis=1).reshape(self.h, self.w, 3)
        depth = np.where(np.isfinite(t), t, np.nan).reshape(self.h, self.w).astype(np.float32)
        return lin, depth

    def roi(self, points_world: np.ndarray, margin: int = 3):
        pc = (points_world - self.T[:3, 3]) @ self.T[:3, :3]
        pc = pc[pc[:, 2] > 0.05]
        if pc.shape[0] == 0:
            return None
        u = self.K[0, 0] * pc[:, 0] / pc[:, 2] + self.K[0, 2]
        v = self.K[1, 1] * pc[:, 1] / pc[:, 2] + self.K[1, 2]
        u0 = max(int(np.floor(u.min())) - margin, 0)
        u1 = min(int(np.ceil(u.max())) + margin, self.w)
        v0 = max(int(np.floor(v.min())) - margin, 0)
        v1 = min(int(np.ceil(v.max())) + margin, self.h)
        if u1 <= u0 or v1 <= v0:
            return None
        return v0, v1, u0, u1

    def render(self, T_world_obj: np.ndarray, T_world_tool: np.ndarray, finger_width: float):
        """Foreground of one frame inside its region of interest.

        Each primitive (object, fingers, palm, wrist) is ray cast only inside its own
        projected bounding box and z-buffered. -> None when nothing projects into the
        image, else a dict with roi (v0, v1, u0, u1) and (h, w) arrays lin (linear rgb, 3),
        depth (z along the optical axis), fg (object or gripper in front of the
        background) and obj (visible object pixels).
        """
        corners = _CORNERS
        a = np.array(self.obj.half_extents())
        prims = [("obj", None, None, (corners * a) @ T_world_obj[:3, :3].T + T_world_obj[:3, 3])]
        for c, hlf, kind in gripper_boxes(finger_width):
            prims.append(("box", (c, hlf), kind,
                          (np.asarray(c) + corners * np.asarray(hlf)) @ T_world_tool[:3, :3].T + T_world_tool[:3, 3]))
        rois = [self.roi(p[3]) for p in prims]
        valid = [r for r in rois if r is not None]
        if not valid:
            return None
        V0, V1 = min(r[0] for r in valid), max(r[1] for r in valid)
        U0, U1 = min(r[2] for r in valid), max(r[3] for r in valid)
        hh, ww = V1 - V0, U1 - U0
        lin = self.bg_lin[V0:V1, U0:U1].copy()
        bgd = self.bg_depth[V0:V1, U0:U1]
        zbuf = np.where(np.isfinite(bgd), bgd, np.inf).astype(np.float64)
        objm = np.zeros((hh, ww), dtype=bool)
        fg = np.zeros((hh, ww), dtype=bool)
        Ro, po = T_world_obj[:3, :3], T_world_obj[:3, 3]
        Rt, pt = T_world_tool[:3, :3], T_world_tool[:3, 3]
        o_obj = ((self.origin - po) @ Ro)[None, :]
        o_tool = ((self.origin - pt) @ Rt)[None, :]
        for (kindname, box, kind, _), r in zip(prims, rois):
            if r is None:
                continue
            v0, v1, u0, u1 = r
            d = self.rays_world[v0:v1, u0:u1].reshape(-1, 3)
            if kindname == "obj":
                dl = d @ Ro
                tt, nn = intersect_object(self.obj, o_obj, dl)
                R = Ro
            else:
                dl = d @ Rt
                tt, nn = intersect_box(o_tool, dl, box[0], box[1])
                R = Rt
            zb = zbuf[v0 - V0:v1 - V0, u0 - U0:u1 - U0].reshape(-1)
            closer = tt < zb
            if not closer.any():
                continue
            shade = AMBIENT + (1 - AMBIENT) * np.clip((nn[closer] @ R.T) @ LIGHT_DIR, 0.0, 1.0)
            if kindname == "obj":
                p = o_obj + tt[closer, None] * dl[closer]
                col = object_albedo(self.obj, p) * shade[:, None]
            else:
                col = (GRIPPER_ALBEDO[kind] * shade)[:, None] * np.array([1.0, 1.0, 1.05])
            sl = (slice(v0 - V0, v1 - V0), slice(u0 - U0, u1 - U0))
            cl = closer.reshape(v1 - v0, u1 - u0)
            zsub = zbuf[sl]
            zsub[cl] = tt[closer]
            lsub = lin[sl]
            lsub[cl] = col
            fsub = fg[sl]
            fsub[cl] = True
            osub = objm[sl]
            osub[cl] = kindname == "obj"
        depth = np.where(fg, zbuf, bgd).astype(np.float32)
        return {"roi": (V0, V1, U0, U1), "lin": lin, "depth": depth, "fg": fg, "obj": objm}

    def cast(self, obj_T: np.ndarray, origin: np.ndarray, dirs: np.ndarray):
        """Object-only rays from an arbitrary origin (world) -> hit points (world) and mask."""
        Ro, po = obj_T[:3, :3], obj_T[:3, 3]
        oo = ((origin - po) @ Ro)[None, :]
        do = dirs @ Ro
        t, _ = intersect_object(self.obj, oo, do)
        hit = np.isfinite(t)
        return origin + t[hit, None] * dirs[hit], hit


_LUT_N = 4096
_GAMMA_LUT = (np.power(np.arange(_LUT_N + 1) / _LUT_N, 1.0 / 2.2) * 255.0).astype(np.float32)


def to_srgb(lin: np.ndarray, gain: float) -> np.ndarray:
    """Linear rgb -> float32 sRGB-like DN (gamma 2.2) with exposure gain (lookup table)."""
    idx = np.clip(lin * (gain * _LUT_N), 0, _LUT_N).astype(np.int32)
    return _GAMMA_LUT[idx]
