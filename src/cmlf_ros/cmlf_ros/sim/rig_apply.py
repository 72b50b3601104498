"""Record a simulated episode through a rig (:class:`.rig.Rig`): what each sensor of that rig would
have written of the same physical trial.

* tactile: resampled from the simulator's 600 Hz grid to the rig's rate with stamp jitter;
  per pillar ``f' = gain * (C f) + bias + drift(t) + noise``, quantised; the global force is the
  sum of the measured pillars and the global torque follows the pillars' errors, as the
  sensor's own firmware computes them;
* gripper: the reported width (the actions' and the joint states') carries an offset and noise;
* camera: colour through exposure, gamma, gain, white balance and pixel noise; depth and the
  exploration clouds through a scale error and noise; the published intrinsics are off by the
  rig's error; camera stamps are offset from the tactile clock.

The nominal rig returns the episode unchanged. Every draw comes from `seed`, so one episode on
one rig is reproducible.
"""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from ..core.episode import CameraModel, Episode, TactileStream
from .contact import PILLAR_XY
from .rig import Rig

NS = 1_000_000_000


def apply_rig(ep: Episode, rig: Rig, seed: int) -> Episode:
    """`ep` as `rig` records it (a new Episode; `ep` is not modified)."""
    if rig.is_nominal:
        return ep
    ss = np.random.SeedSequence([0x5EA, int(seed) & 0xFFFFFFFF])
    s_t, s_g, s_c, s_d = ss.spawn(4)
    rng_t = np.random.default_rng(s_t)
    kinds = set(rig.shift_kinds())
    # a part of the rig that is nominal records as the simulator does (the nominal sensors'
    # global force is not the sum of their pillars, as the rig model's is)
    tactile = tuple(_tactile(s, rig, rng_t) for s in ep.tactile) if kinds & {"gain", "offset", "rate"} \
        else ep.tactile
    action = ep.action.copy()
    rng_g = np.random.default_rng(s_g)
    width_error = rig.width_offset_m + rng_g.normal(0.0, rig.width_noise_m, len(action))
    action[:, 0] += width_error.astype(np.float32)
    # the joint states come from the same encoder: the same offset, noise drawn per sample
    # (after the actions' draws, so the actions' errors are those of a bag without joint states)
    measured = ep.measured_width
    if measured is not None:
        measured = measured + rig.width_offset_m + rng_g.normal(0.0, rig.width_noise_m, len(measured))
    camera_shift = "camera" in kinds
    color = _color(ep.color, rig, np.random.default_rng(s_c)) if camera_shift else ep.color
    rng_d = np.random.default_rng(s_d)
    depth = _depth(ep.depth, rig, rng_d) if camera_shift else ep.depth
    clouds = [(int(st) + int(rig.clock_offset_s * NS), _cloud(c, ep.camera, rig, rng_d) if camera_shift else c)
              for st, c in ep.clouds]
    cam = ep.camera
    K = cam.K.astype(np.float64).copy()
    K[0, 0] *= 1.0 + rig.focal_error[0]
    K[1, 1] *= 1.0 + rig.focal_error[1]
    K[0, 2] += rig.principal_error_px[0]
    K[1, 2] += rig.principal_error_px[1]
    camera = CameraModel(cam.width, cam.height, K, cam.T_world_cam, cam.frame_id)
    frames = ep.frame_stamps_ns + np.int64(round(rig.clock_offset_s * NS))
    info = dict(ep.info, rig=rig.name)
    return dataclasses.replace(ep, tactile=tactile, action=action, color=color, depth=depth, clouds=clouds,
                               camera=camera, frame_stamps_ns=frames, measured_width=measured, info=info)


def _resample(stream: TactileStream, rig: Rig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(new stamps (M,) int64, index (M,) of the sample at or before, fraction (M,) to the next)."""
    st = stream.stamps_ns
    t0, t1 = int(st[0]), int(st[-1])
    period = NS / float(rig.rate_hz)
    n = int((t1 - t0) // period) + 1
    nominal = t0 + np.round(np.arange(n) * period).astype(np.int64)
    jitter = np.clip(rng.normal(0.0, rig.stamp_jitter_s, n), -0.45 / rig.rate_hz, 0.45 / rig.rate_hz)
    stamps = np.clip(nominal + np.round(jitter * NS).astype(np.int64), t0, t1)
    stamps = np.maximum.accumulate(stamps)
    i = np.clip(np.searchsorted(st, stamps, side="right") - 1, 0, st.size - 2)
    frac = (stamps - st[i]) / np.maximum(st[i + 1] - st[i], 1)
    return stamps, i, np.clip(frac, 0.0, 1.0)


def _lerp(a: np.ndarray, i: np.ndarray, frac: np.ndarray) -> np.ndarray:
    f = frac.reshape((-1,) + (1,) * (a.ndim - 1))
    return a[i] * (1.0 - f) + a[i + 1] * f


def _lowpass_noise(rng: np.random.Generator, shape: tuple, sigma: float, corner_hz: float,
                   rate_hz: float) -> np.ndarray:
    """First-order low-pass noise of stationary std `sigma` along axis 0."""
    a = float(np.exp(-2.0 * np.pi * corner_hz / rate_hz))
    e = rng.normal(0.0, sigma * np.sqrt(1.0 - a * a), shape)
    out = np.empty(shape)
    out[0] = rng.normal(0.0, sigma, shape[1:])
    # scipy.signal.lfilter along axis 0 is the same recursion, vectorised
    from scipy.signal import lfilter
    out[1:] = lfilter([1.0], [1.0, -a], e[1:], axis=0, zi=a * out[0][None])[0]
    return out


def _tactile(stream: TactileStream, rig: Rig, rng: np.random.Generator) -> TactileStream:
    stamps, i, frac = _resample(stream, rig, rng)
    sid = stream.sensor_id
    true = _lerp(stream.pillar_force.astype(np.float64), i, frac)                        # (M, 9, 3)
    M = stamps.size
    gain = rig.array("gain")[sid]                                                         # (9, 3)
    cross = rig.array("crosstalk")[sid]                                                   # (9, 3, 3)
    meas = np.einsum("pab,mpb->mpa", cross, true) * gain + rig.array("bias_n")[sid]
    dt = np.diff(stamps, prepend=stamps[0]) / NS
    walk = np.cumsum(rng.normal(0.0, 1.0, (M, 9, 3)) * np.sqrt(dt)[:, None, None], axis=0)
    meas += rig.drift_n_per_sqrt_s * walk
    meas += rng.normal(0.0, rig.white_noise_n, (M, 9, 3))
    if rig.lowfreq_noise_n > 0:
        meas += _lowpass_noise(rng, (M, 9, 3), rig.lowfreq_noise_n, rig.lowfreq_corner_hz, rig.rate_hz)
    q = max(rig.quantum_n, 1e-6)
    meas = np.round(meas / q) * q
    err = meas - true
    gforce = meas.sum(axis=1)
    torque = _lerp(stream.global_torque.astype(np.float64), i, frac)
    x, y = PILLAR_XY[:, 0], PILLAR_XY[:, 1]
    torque[:, 0] += (err[:, :, 2] * y).sum(1)
    torque[:, 1] -= (err[:, :, 2] * x).sum(1)
    torque[:, 2] = torque[:, 2] * float(gain[:, :2].mean()) + (x * err[:, :, 1] - y * err[:, :, 0]).sum(1)
    disp = _lerp(stream.pillar_disp.astype(np.float64), i, frac) * gain
    near = np.where(frac < 0.5, i, i + 1)
    return TactileStream(sensor_id=sid, frame_id=stream.frame_id, stamps_ns=stamps,
                         pillar_disp=disp.astype(np.float32), pillar_force=meas.astype(np.float32),
                         in_contact=stream.in_contact[near], slip_state=stream.slip_state[near],
                         global_force=gforce.astype(np.float32),
                         global_torque=(np.round(torque / 1e-5) * 1e-5).astype(np.float32),
                         is_contact=stream.is_contact[near])


def _color(color: np.ndarray, rig: Rig, rng: np.random.Generator) -> np.ndarray:
    """(F, H, W, 3) uint8 through the rig's camera response: a lookup table per channel, then
    pixel noise from a few shifted noise planes (a fresh normal draw per pixel of every frame
    would dominate the simulation time)."""
    v = np.arange(256) / 255.0
    e = float(rig.exposure) ** (1.0 / 2.2)      # linear-light exposure on an sRGB-like (gamma 2.2) value
    luts = [np.clip(255.0 * rig.camera_gain * wb * np.power(e * v, rig.gamma), 0, 255).round().astype(np.uint8)
            for wb in rig.white_balance]
    out = np.empty_like(color)
    for c in range(3):
        out[..., c] = luts[c][color[..., c]]
    if rig.pixel_noise_dn > 0:
        F, H, W, _ = color.shape
        pad = 16
        planes = np.rint(rng.normal(0.0, rig.pixel_noise_dn, (4, H + pad, W + pad, 3)))
        pos, neg = np.clip(planes, 0, 255).astype(np.uint8), np.clip(-planes, 0, 255).astype(np.uint8)
        for f in range(F):
            k, oy, ox = f % 4, (f * 5) % pad, (f * 3) % pad
            img = cv2.add(out[f], np.ascontiguousarray(pos[k, oy:oy + H, ox:ox + W]))
            out[f] = cv2.subtract(img, np.ascontiguousarray(neg[k, oy:oy + H, ox:ox + W]))
    return out


def _depth(depth: np.ndarray, rig: Rig, rng: np.random.Generator) -> np.ndarray:
    """(F, H, W) float32 m: scale error and spatially correlated noise (stereo matching windows)."""
    out = depth * np.float32(1.0 + rig.depth_scale_error)
    if rig.depth_noise_m > 0:
        F, H, W = depth.shape
        for f in range(F):
            lo = rng.normal(0.0, rig.depth_noise_m, (H // 6 + 2, W // 6 + 2)).astype(np.float32)
            out[f] += cv2.resize(lo, (W, H), interpolation=cv2.INTER_LINEAR)
    return out


def _cloud(points: np.ndarray, camera: CameraModel, rig: Rig, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) world points of one exploration view. A depth scale error scales the view about the
    camera that took it; that camera is not stored, so the view is scaled about its centroid and
    moved along the line to the scene camera (the size error is the same)."""
    if points.shape[0] == 0:
        return points
    p = points.astype(np.float64)
    c = np.median(p, axis=0)
    eye = camera.T_world_cam[:3, 3]
    ray = (c - eye) / max(np.linalg.norm(c - eye), 1e-9)
    p = c + (p - c) * (1.0 + rig.depth_scale_error) + ray * rig.depth_scale_error * 0.45
    p += ray[None] * rng.normal(0.0, rig.depth_noise_m, (p.shape[0], 1))
    return p.astype(np.float32)
