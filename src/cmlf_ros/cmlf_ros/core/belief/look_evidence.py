"""Evidence of the look: the superquadric fit (shape, size) and the visual observations
(texture brightness), accumulated over one episode (ROS-free).

* The superquadric of the exploration clouds is fitted once, before palpation; its nearest
  primitive is the shape class and twice its vertical half-extent the object's height.
  ``superquadric_vector`` is what both the dataset and the filter node keep of a fit.
* Texture brightness: the visual observation's gray channel is masked by the object, and its
  depth channel is non-zero exactly on the object's pixels. The median gray of those pixels,
  and its quartiles, per observed frame, are averaged over the frames before the grasp (once
  the fingers close they cover part of the object and it leaves its lit place on the table;
  every second pixel of every second row is enough for a quantile and four times cheaper).
  Each frame's quantiles are read in the nominal camera's gray levels through that frame's
  scene references (:func:`..scene_reference.nominal_gray`), so that another camera's exposure,
  gain and gamma do not pass for another texture. ``ref_frames`` counts the frames used that
  had both references usable, ``ref_high`` is their mean background gray and ``ref_low`` the
  mean table gray of the frames whose table reference was usable: with the table alone the
  camera's gain is corrected but not its gamma, with neither texture is read in the camera's
  own gray levels.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..phases import GRASP
from ..scene_reference import nominal_gray, usable_references

SQ_FIELDS: tuple[str, ...] = ("a1", "a2", "a3", "eps1", "eps2", "rmse", "shape_class")
MIN_OBJECT_PIXELS = 10        # of the 64 x 64 subsampled pixels: fewer and the frame says little
RIM_PX = 2                    # 128 x 128 pixels dropped at the mask's rim (4 px of the 240 px crop)
_RIM = np.ones((2 * RIM_PX + 1, 2 * RIM_PX + 1), np.uint8)
VISUAL_FEATURE_NAMES: tuple[str, ...] = ("n_frames", "gray_median", "gray_q25", "gray_q75", "ref_frames", "ref_low",
                                         "ref_high")


def superquadric_vector(scale, epsilon, rmse: float, shape_class_index: int) -> np.ndarray:
    """(7,) float64 [a1, a2, a3 (m), eps1, eps2, fit rmse (m), shape class index]."""
    return np.array([*np.asarray(scale, float)[:3], *np.asarray(epsilon, float)[:2], float(rmse),
                     float(shape_class_index)])


class VisualEvidence:
    """Per-frame texture statistics of one episode; ``add`` once per filter step."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._n = 0
        self._sums = np.zeros(3)
        self._n_ref = self._n_low = 0
        self._low_sum = self._high_sum = 0.0

    def add(self, visual_obs: np.ndarray | None, phase: int, reference: np.ndarray | None = None) -> None:
        """`visual_obs` (2, 128, 128) [gray in [0, 1], depth m] or None (missing), `phase` the
        InteractionAction phase at t_k (frames from GRASP on are not used), `reference` (2,) the
        frame's scene reference grays [table, background] (NaN or None: none)."""
        if visual_obs is None or phase >= GRASP:
            return
        # the mask's rim is where a camera_info a few pixels off puts the table: read the inner part
        inner = cv2.erode((visual_obs[1] > 0.0).astype(np.uint8), _RIM)[::2, ::2].astype(bool)
        gray = visual_obs[0, ::2, ::2]
        on = gray[inner]
        if on.size < MIN_OBJECT_PIXELS:
            on = gray[visual_obs[1, ::2, ::2] > 0.0]
        n = on.size
        if n < MIN_OBJECT_PIXELS:
            return
        kth = (int(0.25 * (n - 1)), int(0.5 * (n - 1)), int(0.75 * (n - 1)))
        part = np.partition(on, kth)
        self._n += 1
        self._sums += nominal_gray(np.array([part[kth[1]], part[kth[0]], part[kth[2]]]), reference)
        low_ok, both_ok = usable_references(reference)
        if low_ok:
            self._n_low += 1
            self._low_sum += float(reference[0])
        if both_ok:
            self._n_ref += 1
            self._high_sum += float(reference[1])

    @property
    def count(self) -> int:
        return self._n

    def features(self) -> np.ndarray:
        """(7,) [frames used, mean over frames of the per-frame median / q25 / q75 gray (nominal
        camera), frames with both references, mean table gray, mean background gray (NaN: none)]."""
        low = self._low_sum / self._n_low if self._n_low else np.nan
        high = self._high_sum / self._n_ref if self._n_ref else np.nan
        return np.array([self._n, *(self._sums / max(self._n, 1)), self._n_ref, low, high])
