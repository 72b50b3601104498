"""Scene references for reading texture on any camera (ROS-free, docs/rigs.md).

A camera's response to the light an object sends back differs from rig to rig: exposure,
gain, white balance and gamma. Over the range that matters it is a power law per channel,
``observed = c * value ** gamma``, so two surfaces of the scene that every frame sees, and
that do not change between episodes, pin it down: in log gray, every pixel is an affine map
of what the nominal camera would have seen, and the two references fix the map's offset and
slope.

The references are the median gray of two image regions, outside the object's mask:

* ``low``: the table in front of the object (default: the bottom 8 % of the rows);
* ``high``: the background behind it (default: the top 10 % of the rows), brighter than the
  table.

:func:`nominal_gray` maps an observed gray back to the gray the simulator's nominal camera
would have recorded, given the two references of the same frame. The map is exact for a
power-law response and gray surfaces. A reference that is missing, too dark, saturated, or
too close to the other to fix a slope leaves the map with less: with the low reference alone
it corrects the gain only, with neither it returns the observed gray unchanged.

Regions are ``(x, y, w, h)`` fractions of the image, so they cover the same part of the scene
at any resolution; a zero width or height (or an empty tuple) switches a reference off.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# The nominal camera's median gray of the simulator's table strip and back wall (sim/render.py:
# albedos 0.42 and 0.72 under its light; medians over the 310 episodes of data/belief_train,
# 0.631 and 0.769, 90 % of episodes within +-0.03 by the simulator's per-episode exposure): the
# gray levels that texture is read in.
NOMINAL_LOW_GRAY = 0.63
NOMINAL_HIGH_GRAY = 0.77
MIN_REFERENCE_GRAY = 0.03      # darker and the region shows padding or shadow, not the scene
MAX_REFERENCE_GRAY = 0.96      # brighter and the region may be clipped by the sensor
MIN_LOG_SPAN = 0.05            # log(high / low) below which the two fix no slope
MIN_PIXELS = 50                # pixels of a region outside the object mask


@dataclass(frozen=True)
class SceneReferenceConfig:
    """Reference regions as (x, y, w, h) fractions of the image (mask projector parameters)."""

    low_roi: tuple[float, ...] = (0.0, 0.92, 1.0, 0.08)
    high_roi: tuple[float, ...] = (0.0, 0.0, 1.0, 0.10)


def validate_roi(roi, name: str) -> tuple[float, ...]:
    """`roi` as a tuple of 4 fractions inside the image, or () when switched off (empty, or a
    zero width or height); ValueError naming `name` otherwise."""
    roi = tuple(float(v) for v in roi)
    if not roi or (len(roi) == 4 and (roi[2] == 0.0 or roi[3] == 0.0)):
        return ()
    ok = len(roi) == 4 and all(np.isfinite(roi))
    if ok:
        x, y, w, h = roi
        ok = 0.0 <= x < 1.0 and 0.0 <= y < 1.0 and 0.0 < w <= 1.0 - x + 1e-9 and 0.0 < h <= 1.0 - y + 1e-9
    if not ok:
        raise ValueError(f"{name} must be [x, y, w, h], fractions of the image with x + w <= 1 and y + h <= 1 "
                         f"(w or h 0 switches it off); got {list(roi)}")
    return roi


def _region_gray(rgb: np.ndarray, mask: np.ndarray | None, roi: tuple[float, ...]) -> float:
    if not roi:
        return float("nan")
    H, W = rgb.shape[:2]
    x0, y0 = int(round(roi[0] * W)), int(round(roi[1] * H))
    x1, y1 = min(W, x0 + max(1, int(round(roi[2] * W)))), min(H, y0 + max(1, int(round(roi[3] * H))))
    # every second pixel of every second row: a median of thousands of pixels needs no more
    part = np.ascontiguousarray(rgb[y0:y1:2, x0:x1:2])
    if part.size == 0:
        return float("nan")
    gray = cv2.cvtColor(part, cv2.COLOR_RGB2GRAY)
    if mask is not None:
        gray = gray[~np.asarray(mask, bool)[y0:y1:2, x0:x1:2]]
    if gray.size < MIN_PIXELS:
        return float("nan")
    return float(np.median(gray)) / 255.0


def reference_grays(rgb: np.ndarray, mask: np.ndarray | None,
                    cfg: SceneReferenceConfig = SceneReferenceConfig()) -> np.ndarray:
    """(2,) float32 [low, high] median gray in [0, 1] of the reference regions of one frame,
    outside `mask` (H, W) bool; NaN for a region switched off or with too few pixels.
    `rgb` (H, W, 3) uint8."""
    return np.array([_region_gray(rgb, mask, cfg.low_roi), _region_gray(rgb, mask, cfg.high_roi)], np.float32)


def usable_references(ref: np.ndarray | None) -> tuple[bool, bool]:
    """Whether the low and the high reference of `ref` (2,) can be used (see module doc)."""
    if ref is None:
        return False, False
    lo, hi = float(ref[0]), float(ref[1])
    ok = [np.isfinite(v) and MIN_REFERENCE_GRAY <= v <= MAX_REFERENCE_GRAY for v in (lo, hi)]
    both = ok[0] and ok[1] and np.log(hi / lo) >= MIN_LOG_SPAN
    return ok[0], bool(both)


def nominal_gray(gray: np.ndarray, ref: np.ndarray | None) -> np.ndarray:
    """Observed gray levels (any shape, in (0, 1]) -> the nominal camera's gray of the same
    surfaces, given this frame's references `ref` (2,) [low, high] (module doc)."""
    g = np.maximum(np.asarray(gray, np.float64), 1.0 / 255.0)
    low_ok, both_ok = usable_references(ref)
    if both_ok:
        lo, hi = np.log(float(ref[0])), np.log(float(ref[1]))
        z = (np.log(g) - lo) / (hi - lo)
        l0, h0 = np.log(NOMINAL_LOW_GRAY), np.log(NOMINAL_HIGH_GRAY)
        return np.exp(l0 + z * (h0 - l0))
    if low_ok:
        return g * (NOMINAL_LOW_GRAY / float(ref[0]))
    return g
