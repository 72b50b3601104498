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
"""
from __future__ import annotations

import numpy as np

from ..phases import GRASP

SQ_FIELDS: tuple[str, ...] = ("a1", "a2", "a3", "eps1", "eps2", "rmse", "shape_class")
MIN_OBJECT_PIXELS = 10        # of the 64 x 64 subsampled pixels: fewer and the frame says little
VISUAL_FEATURE_NAMES: tuple[str, ...] = ("n_frames", "gray_median", "gray_q25", "gray_q75")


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

    def add(self, visual_obs: np.ndarray | None, phase: int) -> None:
        """`visual_obs` (2, 128, 128) [gray in [0, 1], depth m] or None (missing), `phase` the
        InteractionAction phase at t_k (frames from GRASP on are not used)."""
        if visual_obs is None or phase >= GRASP:
            return
        gray, depth = visual_obs[0, ::2, ::2], visual_obs[1, ::2, ::2]
        on = gray[depth > 0.0]
        n = on.size
        if n < MIN_OBJECT_PIXELS:
            return
        kth = (int(0.25 * (n - 1)), int(0.5 * (n - 1)), int(0.75 * (n - 1)))
        part = np.partition(on, kth)
        self._n += 1
        self._sums += (part[kth[1]], part[kth[0]], part[kth[2]])

    @property
    def count(self) -> int:
        return self._n

    def features(self) -> np.ndarray:
        """(4,) [frames used, mean over frames of the per-frame median / q25 / q75 gray]."""
        return np.array([self._n, *(self._sums / max(self._n, 1))])
