"""Visual pre-processing of one frame into the filter's observation (ROS-free, docs/design.md §6).

RGB -> gray in [0, 1]; the object mask is applied to gray and depth (0 outside); depth
NaN -> 0 and clipped to [0, 1] m; a FIXED square crop; resize to 128 × 128 with
cv2.INTER_AREA.

Crop choice (`crop_for_episode`): the crop is fixed for the whole episode and never
rescales with the object, so the object's apparent size (height!) and its motion stay
visible to the model. Its side is a configured number of pixels at the simulator camera's
focal length (default 240 = the full image height of the 640 × 240 rig camera, fx 320 px),
scaled by fx / 320 for another camera or resolution so that it spans the same angle; it is
centred horizontally on the projection
of the superquadric's initial (table) centre and vertically on the projection of a point
`lift_margin_m / 2` above it (so the lifted object stays inside), then shifted to lie
inside the image. It is computed once per episode from the initial superquadric pose.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .scene_reference import SceneReferenceConfig, reference_grays

OBS_SIZE = 128


@dataclass(frozen=True)
class CropSpec:
    x: int          # left column of the square crop in the full image
    y: int          # top row
    size: int       # side length (pixels)

    @property
    def roi(self) -> tuple[int, int, int, int]:
        return (self.x, self.y, self.size, self.size)


@dataclass
class VisualObs:
    gray: np.ndarray         # (128, 128) float32 in [0, 1], masked
    depth: np.ndarray        # (128, 128) float32 m in [0, 1], masked, NaN -> 0
    roi: tuple[int, int, int, int]  # (x, y, w, h) of the crop in the full image
    mask_coverage: float     # fraction of the crop covered by the mask
    valid: bool
    # (2,) float32 [table, background] median gray of the scene references (core.scene_reference), NaN: none
    reference: np.ndarray = field(default_factory=lambda: np.full(2, np.nan, np.float32))


def depth_mm_to_m(depth_mm: np.ndarray) -> np.ndarray:
    """16UC1 depth in millimetres (0 = no return) -> float32 metres with NaN for no return."""
    d = np.asarray(depth_mm)
    out = d.astype(np.float32) * np.float32(1e-3)
    out[d == 0] = np.nan
    return out


def clamp_crop(cx: float, cy: float, size: int, width: int, height: int) -> CropSpec:
    """Square crop of `size` px centred at (cx, cy), shifted (not resized) to lie inside the image."""
    size = int(min(size, width, height))
    x = int(round(cx - size / 2.0))
    y = int(round(cy - size / 2.0))
    x = min(max(x, 0), width - size)
    y = min(max(y, 0), height - size)
    return CropSpec(x, y, size)


REFERENCE_FOCAL_PX = 320.0   # the simulator camera's fx (sim/scene.py), at which size_px is given


def crop_for_episode(T_world_obj0: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int,
                     size_px: int = 240, lift_margin_m: float = 0.12) -> CropSpec:
    """The fixed crop of an episode (see module doc)."""
    from .mask_projection import project_points

    c = np.asarray(T_world_obj0, float)[:3, 3]
    pts = np.array([c, c + [0.0, 0.0, lift_margin_m / 2.0]])
    K = np.asarray(K, float).reshape(3, 3)
    # size_px is at the simulator's focal length: the crop spans the same angle on any camera and
    # resolution, so the object fills the 128 x 128 input as it did in training
    size_px = int(round(size_px * K[0, 0] / REFERENCE_FOCAL_PX))
    uv, z = project_points(pts, K, T_world_cam)
    if not np.all(np.isfinite(uv)) or np.any(z <= 0):
        return clamp_crop(width / 2.0, height / 2.0, size_px, width, height)
    return clamp_crop(float(uv[0, 0]), float(uv[1, 1]), size_px, width, height)


def rgb_to_gray(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (H, W) float32 in [0, 1] (ITU-R BT.601 weights, as cv2)."""
    return cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0


def make_visual_observation(rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray, crop: CropSpec,
                            *, min_coverage: float = 1e-3,
                            reference: SceneReferenceConfig = SceneReferenceConfig()) -> VisualObs:
    """Pre-process one frame (see module doc). rgb (H, W, 3) uint8, depth (H, W) float32 m
    (NaN = no return), mask (H, W) bool; crop in full-image pixels; `reference` the scene's
    reference regions, read from the full frame outside the mask."""
    H, W = mask.shape
    if rgb.shape[:2] != (H, W) or depth.shape[:2] != (H, W):
        raise ValueError(f"rgb {rgb.shape[:2]}, depth {depth.shape[:2]} and mask {(H, W)} sizes differ")
    x, y, s = int(crop.x), int(crop.y), int(crop.size)
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + s, W), min(y + s, H)
    m = np.asarray(mask, dtype=bool)
    g = rgb_to_gray(rgb[y0:y1, x0:x1])   # a new array: masked in place below
    d = np.array(depth[y0:y1, x0:x1], dtype=np.float32)
    np.nan_to_num(d, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
    np.clip(d, 0.0, 1.0, out=d)
    mc = m[y0:y1, x0:x1]
    outside = ~mc
    g[outside] = 0.0
    d[outside] = 0.0
    if (x0, y0, x1, y1) != (x, y, x + s, y + s):  # crop partly outside: pad with zeros
        gp = np.zeros((s, s), np.float32)
        dp = np.zeros((s, s), np.float32)
        gp[y0 - y:y1 - y, x0 - x:x1 - x] = g
        dp[y0 - y:y1 - y, x0 - x:x1 - x] = d
        g, d = gp, dp
    cov = float(np.count_nonzero(mc)) / float(s * s)
    g128 = cv2.resize(g, (OBS_SIZE, OBS_SIZE), interpolation=cv2.INTER_AREA)
    d128 = cv2.resize(d, (OBS_SIZE, OBS_SIZE), interpolation=cv2.INTER_AREA)
    np.clip(g128, 0.0, 1.0, out=g128)
    np.clip(d128, 0.0, 1.0, out=d128)
    return VisualObs(gray=g128, depth=d128, roi=(x, y, s, s), mask_coverage=cov, valid=bool(cov >= min_coverage),
                     reference=reference_grays(rgb, m, reference))


def invalid_observation(crop: CropSpec | None) -> VisualObs:
    """All-zero observation flagged invalid (no usable frame / mask for t_k)."""
    roi = crop.roi if crop is not None else (0, 0, 0, 0)
    z = np.zeros((OBS_SIZE, OBS_SIZE), np.float32)
    return VisualObs(gray=z, depth=z.copy(), roi=roi, mask_coverage=0.0, valid=False)
