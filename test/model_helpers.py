"""Synthetic dataset for model/trainer tests (no simulator needed)."""
from __future__ import annotations

import numpy as np

from cmlf_ros.training.dataset import DatasetWriter

RANGES = [[0, 4], [0.12, 0.175], [0, 1], [3000, 25000], [0.3, 0.7], [0.1, 0.8]]


def write_synthetic_dataset(out, n=12, t=8, seed=0):
    """Episodes whose images / windows encode their object's properties (learnable signal)."""
    rng = np.random.default_rng(seed)
    w = DatasetWriter(out, n, t)
    splits = np.array([0] * (n - 4) + [1, 1, 2, 2])
    for i in range(n):
        obj = i % 5
        p = np.array([obj / 4, (obj % 3) / 2, obj / 4, obj / 4, (obj % 3) / 2, obj / 4])
        vis = np.clip(rng.normal(0.2 + 0.6 * p[2], 0.05, size=(t, 2, 128, 128)), 0, 1)
        tac = rng.normal(0, 0.1, size=(t, 80, 80)) + 2.0 * p[3] * np.linspace(0, 1, t)[:, None, None]
        mv = np.ones(t, bool)
        mv[t // 2] = False
        w.put(i, {"vision": vis, "tactile": tac, "action": rng.normal(size=(t, 3)) * 0.01, "mask_v": mv,
                  "mask_t": np.ones(t, bool), "props": p, "props_norm": p, "obj_index": obj, "config_id": i % 16,
                  "repetition": 0, "seed": i, "split": splits[i]})
    return w.finish({"properties": {"names": ["shape", "size", "visual_texture", "stiffness", "mass", "friction"],
                                    "units": ["", "m", "", "Pa", "kg", ""], "ranges": RANGES}})
