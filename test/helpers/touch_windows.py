"""Scripted tactile windows for the belief's touch tests: both pads pressed with a given normal
force and carrying a vertical load, as the restructurer lays them out (core.tactile_channels)."""
from __future__ import annotations

import numpy as np

Z, Y = 44, 22           # first channel of the normal (z) and vertical (y) axis blocks
_NOISE = np.random.default_rng(0)   # one stream for every call, so windows differ from each other


def window(normal_n: float = 0.0, load_n: float = 0.0, offset: np.ndarray | float = 0.0,
           noise: float = 1e-4, rng: np.random.Generator | None = None) -> np.ndarray:
    """(80, 80) window in N: each pad at half `normal_n` and half `load_n` (downwards on y), its
    nine pillars a ninth each, plus `offset` (a float or (80,) per channel) and white `noise`."""
    rng = rng if rng is not None else _NOISE
    w = np.zeros((80, 80)) + offset + rng.normal(0, noise, (80, 80))
    for s in (0, 1):
        w[:, Z + s] += normal_n / 2
        w[:, Y + s] -= load_n / 2
        w[:, Z + 2 + 9 * s: Z + 11 + 9 * s] += normal_n / 18
        w[:, Y + 2 + 9 * s: Y + 11 + 9 * s] -= load_n / 18
    return w
