"""What the sensors record of a simulated grasp: the two tactile pads, the camera frames, the exploration clouds.

Tactile frames tactile_left / tactile_right: z = sensor normal pointing out of the pad into
the object (left: +tool y, right: -tool y); y = -tool z (world up while the tool is not
rotated) for both; x = y cross z (left: +tool x, right: -tool x). Pillar i at
x = (i % 3 - 1) * 4.5 mm, y = (1 - i // 3) * 4.5 mm. Forces are the forces ON the pillars:
fz > 0 compression; while the object hangs in the grasp fy < 0 (its weight pulls the pillar
tips down). Tactile values are quantised to 1 mN / 1 um / 1e-5 N m (sensor resolution).

Camera frames carry shot noise that depends on the frame number only, so the 3 Hz and the
30 Hz mode give the same frame at the same time; depth has spatially correlated stereo error
growing with z^2 and holes at depth discontinuities.
"""
from __future__ import annotations

import math
import cv2
import numpy as np

from ..core.catalog import ObjectSpec
from ..core.episode import TactileStream
from .contact import K_PILLAR_T, K_PILLAR_Z, PILLAR_XY, distribute_tangential
from .render import Renderer, to_srgb
from .scene import look_at
from .trajectory import CAMERA_RATE, NS, SIM_RATE


def tactile_streams(stamps, delta, N, F, tau, slip, contacts, share_left, mu_s, rng) -> tuple:
    """Both sensors' streams from the grasp's per-sample closing distance delta (T,) m, normal force N (T,) N
    per finger, tangential force F (T, 2) N, torque tau (T,) N m and gross slip (T,) bool."""
    T = stamps.size
    out = []
    sides = (("tactile_left", share_left, 1.0), ("tactile_right", 1 - share_left, -1.0))
    for sid, (name, share, sx) in enumerate(sides):
        fcs = contacts[sid]
        Ns = 2.0 * N * share
        w = fcs.pillar_weights(delta)
        fz = Ns[:, None] * w
        f_lin = np.stack([-sx * F[:, 0] * share, F[:, 1] * share], axis=1)
        torque = -sx * tau * share
        ft, ratio, local = distribute_tangential(fz, f_lin, torque, mu_s, slip)
        inc = fz > 2e-3
        # slip state (Contactile convention)
        last = np.where(inc, np.arange(T)[:, None], -10 ** 9)
        last = np.maximum.accumulate(last, axis=0)
        recently = (np.arange(T)[:, None] - last) <= int(0.25 * SIM_RATE)
        state = np.where(recently, -1, -2).astype(np.int8)
        st_in = np.where(local | slip[:, None], 3, np.where(ratio >= 0.3, 2, 1)).astype(np.int8)
        state = np.where(inc, st_in, state)
        force = np.concatenate([ft, fz[:, :, None]], axis=2)                  # (T, 9, 3)
        gain = 1.0 + rng.normal(0.0, 0.03)
        bias = rng.normal(0.0, 0.004, (1, 9, 3))
        noise = rng.normal(0.0, 1.0, (T, 9, 3)) * np.array([0.004, 0.004, 0.006])
        meas = force * gain + bias + noise
        disp = np.concatenate([ft / K_PILLAR_T, fz[:, :, None] / K_PILLAR_Z], axis=2)
        disp = disp + rng.normal(0.0, 8e-6, disp.shape)
        gforce = force.sum(axis=1) * gain + rng.normal(0.0, 0.01, 3) + rng.normal(0.0, 0.008, (T, 3))
        x, y = PILLAR_XY[:, 0], PILLAR_XY[:, 1]
        gtx = (force[:, :, 2] * y).sum(1)
        gty = -(force[:, :, 2] * x).sum(1)
        # torsion about the normal = the contact torque the sensor carries (equilibrium), also when
        # peripheral pillars slip locally
        gtz = torque
        gtorque = np.stack([gtx, gty, gtz], axis=1) * gain + rng.normal(0.0, 4e-5, (T, 3))
        # sensor resolution: 1 mN, 1 um, 1e-5 N m (also keeps the recorded bags compact)
        meas = np.round(meas / 1e-3) * 1e-3
        disp = np.round(disp / 1e-6) * 1e-6
        gforce = np.round(gforce / 1e-3) * 1e-3
        gtorque = np.round(gtorque / 1e-5) * 1e-5
        out.append(TactileStream(sensor_id=sid, frame_id=name, stamps_ns=stamps.astype(np.int64),
                                 pillar_disp=disp.astype(np.float32), pillar_force=meas.astype(np.float32),
                                 in_contact=inc, slip_state=state, global_force=gforce.astype(np.float32),
                                 global_torque=gtorque.astype(np.float32), is_contact=inc.any(axis=1)))
    return tuple(out)


class FrameMaker:
    """Frame n of the 30 Hz camera grid; its noise depends on n only (same frame in 3 Hz and 30 Hz mode)."""

    PAD = 16

    def __init__(self, renderer: Renderer, gain: float, seedseq):
        self.r = renderer
        self.gain = gain
        rng = np.random.default_rng(seedseq)
        self.entropy = int(rng.integers(0, 2 ** 31))
        H, W, P = renderer.h, renderer.w, self.PAD
        noise = np.rint(rng.normal(0.0, 1.6, (3, H + P, W + P, 3)))
        self.noise_pos = np.clip(noise, 0, 255).astype(np.uint8)
        self.noise_neg = np.clip(-noise, 0, 255).astype(np.uint8)
        self.bg8 = np.clip(to_srgb(renderer.bg_lin, gain) + 0.5, 0, 255).astype(np.uint8)
        self.bg_depth = renderer.bg_depth

    def frame(self, n: int, T_obj, T_tool, width):
        r = self.r
        img = self.bg8.copy()
        depth = self.bg_depth.copy()
        mask = np.zeros((r.h, r.w), dtype=bool)
        out = r.render(T_obj, T_tool, width)
        if out is not None:
            v0, v1, u0, u1 = out["roi"]
            img[v0:v1, u0:u1] = np.clip(to_srgb(out["lin"], self.gain) + 0.5, 0, 255).astype(np.uint8)
            rng = np.random.default_rng([self.entropy, n + 1_000_000])
            fg = out["fg"]
            dz = out["depth"]
            # stereo depth error: spatially correlated (matching windows), grows with z^2
            hh, ww = fg.shape
            lo = rng.normal(0.0, 1.0, (hh // 4 + 2, ww // 4 + 2)).astype(np.float32)
            field = cv2.resize(lo, (ww, hh), interpolation=cv2.INTER_LINEAR)
            z = dz[fg]
            dz[fg] = z + field[fg] * (0.0016 * (z / 0.7) ** 2 + 0.0003)
            # stereo holes at depth discontinuities
            fg8 = fg.astype(np.uint8)
            k3 = np.ones((3, 3), np.uint8)
            edge = cv2.dilate(fg8, k3) != cv2.erode(fg8, k3)
            holes = edge & (field > 0.4)
            dz[holes] = np.nan
            depth[v0:v1, u0:u1] = dz
            mask[v0:v1, u0:u1] = out["obj"]
        k = n % self.noise_pos.shape[0]
        oy, ox = (n * 7) % self.PAD, (n * 11) % self.PAD
        img = cv2.add(img, np.ascontiguousarray(self.noise_pos[k, oy:oy + r.h, ox:ox + r.w]))
        img = cv2.subtract(img, np.ascontiguousarray(self.noise_neg[k, oy:oy + r.h, ox:ox + r.w]))
        return img, depth, mask


def exploration_cloud(renderer: Renderer, T_obj, obj: ObjectSpec, view: int, rng) -> np.ndarray:
    """Partial point cloud of the object from one exploration view (world frame, float32)."""
    centre = T_obj[:3, 3]
    az = math.radians((-40.0, 0.0, 40.0)[view] + rng.normal(0, 3))
    el = math.radians((35.0, 25.0, 40.0)[view] + rng.normal(0, 3))
    dist = 0.45
    eye = centre + dist * np.array([-math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az), math.sin(el)])
    Tv = look_at(eye, centre)
    n = 72
    ext = 1.3 * max(obj.half_extents()) / dist
    u = np.linspace(-ext, ext, n)
    U, V = np.meshgrid(u, u)
    dirs = np.stack([U, V, np.ones_like(U)], axis=2).reshape(-1, 3) @ Tv[:3, :3].T
    pts, _ = renderer.cast(T_obj, eye, dirs)
    if pts.shape[0]:
        ray = pts - eye
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        pts = pts + ray * rng.normal(0.0, 0.0015, (pts.shape[0], 1)) + rng.normal(0.0, 0.0004, pts.shape)
    n_out = max(1, int(0.03 * pts.shape[0]))
    half = np.array(obj.half_extents()) * 1.6
    outl = centre + rng.uniform(-1, 1, (n_out, 3)) * half
    cloud = np.concatenate([pts, outl])
    cloud = cloud[rng.permutation(cloud.shape[0])]
    return cloud.astype(np.float32)


def render_frames(vis: FrameMaker, frame_n: np.ndarray, i_first: int, obj_T, tool_T,
                  finger_width: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames n of the 30 Hz camera grid: color (F, H, W, 3) uint8 sRGB, depth (F, H, W) float32 m
    (NaN = no return), true mask (F, H, W) bool. obj_T(i) / tool_T(i) give the world poses at grid
    position i; finger_width (T,) m the gripper opening."""
    r = vis.r
    F = frame_n.size
    color = np.empty((F, r.h, r.w, 3), dtype=np.uint8)
    depth = np.empty((F, r.h, r.w), dtype=np.float32)
    mask = np.zeros((F, r.h, r.w), dtype=bool)
    for f, n in enumerate(frame_n):
        i = int(n) * (SIM_RATE // CAMERA_RATE) - i_first
        color[f], depth[f], mask[f] = vis.frame(int(n), obj_T(i), tool_T(i), float(finger_width[i]))
    return color, depth, mask


def exploration_clouds(renderer: Renderer, T_obj0: np.ndarray, obj: ObjectSpec, t0_ns: int, lead_s: float,
                       rng: np.random.Generator) -> list[tuple[int, np.ndarray]]:
    """The three exploration views before t0 as (stamp ns, (N, 3) float32 world points), at 20, 45
    and 70 % of the lead-in, on the camera grid."""
    clouds = []
    for j, frac in enumerate((0.2, 0.45, 0.7)):
        n_c = int(round((-lead_s + frac * lead_s) * CAMERA_RATE))
        st_c = t0_ns + (n_c * NS) // CAMERA_RATE
        clouds.append((int(st_c), exploration_cloud(renderer, T_obj0, obj, j, rng)))
    return clouds
