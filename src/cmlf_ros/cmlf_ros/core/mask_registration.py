"""Registering the projected object to the camera's pixels (ROS-free, docs/rigs.md).

The mask is the superquadric projected through the published camera_info. A principal point a
few pixels off the camera's own (an uncalibrated unit, a camera_info from another calibration)
puts that mask beside the object: on a box the brightest face is a strip a few pixels wide, and a
4 px offset trades it for the table, so texture read 0.2-0.3 low with a std of 0.03.

The superquadric was fitted to the point cloud, so its rendered depth must agree with the
measured depth image where the object is. Every frame before grasp onset (the object rests where
the fit put it) scores each integer image shift within ``max_shift_px`` by the share of the
rendered surface's pixels whose measured depth, shifted, lies within :data:`AGREE_M` of it. The
scores add up over the frames of the episode; the best shift is taken where it beats no shift by
:data:`MIN_GAIN` per frame, so a fit that already lies on the object keeps the published
camera_info exactly (29 of 30 nominal episodes). The shift moves the principal point of the K the
observer projects with (:func:`shifted_k`), for the mask, the finger footprint and the slip
points alike. The depth image is taken as registered to the colour pixels (the camera's own
alignment of depth to colour); where depth is registered through the same wrong camera_info, the
shift found is zero and nothing changes.
"""
from __future__ import annotations

import cv2
import numpy as np

MAX_SHIFT_PX = 6           # search radius (full-image pixels): 1.5x the rig model's largest principal point error
MIN_GAIN = 0.03            # share of surface pixels the best shift must agree on beyond no shift's, per frame
AGREE_M = 0.010            # measured depth this close to the rendered surface agrees (m)
TABLE_MARGIN_M = 0.008     # measured points this close above the support plane are the table (m)
MIN_OUTLINE_PX = 40        # rendered surface pixels a frame needs to be scored


class MaskRegistration:
    """Per-episode image shift of the rendered superquadric onto the measured depth (module doc).

    Call :meth:`add` with each frame before grasp onset; :attr:`shift` is the registration so far.
    """

    def __init__(self, K: np.ndarray, T_world_cam: np.ndarray, table_z_m: float = 0.0,
                 max_shift_px: int = MAX_SHIFT_PX) -> None:
        self.K = np.asarray(K, np.float64).reshape(3, 3)
        self.T_world_cam = np.asarray(T_world_cam, np.float64)
        self.table_z_m = float(table_z_m)
        self.radius = int(max_shift_px)
        n = 2 * self.radius + 1
        self.scores = np.zeros((n, n))      # [dv + R, du + R], summed over frames
        self.frames = 0
        dv, du = np.mgrid[-self.radius:self.radius + 1, -self.radius:self.radius + 1]
        self._dv, self._du = dv, du          # (n, n) the shifts, as the scores hold them

    def add(self, depth_m: np.ndarray, rendered: tuple[np.ndarray, int, int] | None) -> None:
        """Score one frame. `depth_m` (H, W) float32 measured depth (m, NaN: no return);
        `rendered` the superquadric's z-buffer through the published camera_info
        (``mask_projection.render_depth_roi``: (zb, v0, u0), inf off the surface). A frame whose
        surface covers fewer than :data:`MIN_OUTLINE_PX` pixels is skipped."""
        if rendered is None:
            return
        zb, v0, u0 = rendered
        with np.errstate(invalid="ignore"):
            zb = self._off_table(np.where(np.isfinite(zb), zb, np.nan).astype(np.float32), u0, v0)
        ys, xs = np.nonzero(np.isfinite(zb))
        if xs.size < MIN_OUTLINE_PX:
            return
        R = self.radius
        H, W = np.shape(depth_m)
        # the measured depth of the box the shifts can reach, off the support plane (NaN elsewhere)
        b0, b1 = max(v0 - R, 0), min(v0 + zb.shape[0] + R, H)
        a0, a1 = max(u0 - R, 0), min(u0 + zb.shape[1] + R, W)
        d = self._off_table(np.asarray(depth_m, np.float32)[b0:b1, a0:a1], a0, b0)
        pad = cv2.copyMakeBorder(np.nan_to_num(d, nan=-1.0), b0 - (v0 - R), (v0 + zb.shape[0] + R) - b1,
                                 a0 - (u0 - R), (u0 + zb.shape[1] + R) - a1, cv2.BORDER_CONSTANT, value=-1.0)
        # one flat gather for every shift: (shifts, pixels) indices into the padded box
        wp = pad.shape[1]
        at = (ys + R) * wp + (xs + R)
        got = np.take(pad.ravel(), (self._dv * wp + self._du).reshape(-1, 1) + at)
        agree = np.count_nonzero(np.abs(got - zb[ys, xs]) < AGREE_M, axis=1)
        self.scores += (agree / xs.size).reshape(self.scores.shape)
        self.frames += 1

    def _off_table(self, d: np.ndarray, u0: int, v0: int) -> np.ndarray:
        """`d` (h, w) depth (m) of the image box at column u0, row v0, NaN where its point lies
        within :data:`TABLE_MARGIN_M` of the support plane. The table just below an object is as far
        from the camera as the object's bottom edge; left in, it pulls the registration down, and
        taken out of the measured depth alone, up. So neither side scores points that low."""
        K, T = self.K, self.T_world_cam
        v, u = np.mgrid[v0:v0 + d.shape[0], u0:u0 + d.shape[1]]
        y = (v - K[1, 2]) / K[1, 1]
        x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
        z_world = d * (T[2, 0] * x + T[2, 1] * y + T[2, 2]) + T[2, 3]
        return np.where(z_world > self.table_z_m + TABLE_MARGIN_M, d, np.nan).astype(np.float32)

    @property
    def shift(self) -> tuple[int, int]:
        """(du, dv) image pixels that move the projection onto the object (0, 0: none)."""
        if not self.frames:
            return 0, 0
        R = self.radius
        iv, iu = np.unravel_index(int(np.argmax(self.scores)), self.scores.shape)
        if self.scores[iv, iu] - self.scores[R, R] < MIN_GAIN * self.frames:
            return 0, 0
        return int(iu) - R, int(iv) - R


def shifted_k(K: np.ndarray, shift: tuple[int, int]) -> np.ndarray:
    """(3, 3) K with its principal point moved by `shift` (du, dv) pixels."""
    out = np.array(K, np.float64).reshape(3, 3)
    out[0, 2] += shift[0]
    out[1, 2] += shift[1]
    return out
