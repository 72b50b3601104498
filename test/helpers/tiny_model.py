"""A tiny, untrained but complete CMLF model artifact for node tests (seconds to make)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from cmlf_ros.core.model import CMLF, PropertyAlignment, preset, save_model

NAMES = ("shape", "size", "visual_texture", "stiffness", "mass", "friction")
UNITS = ("class", "m", "1", "Pa", "kg", "1")
RANGES = np.array([[0, 4], [0.12, 0.175], [0, 1], [3e3, 25e3], [0.3, 0.7], [0.1, 0.8]], float)


def make_tiny_model(path: Path, variant: str = "w-cm", seed: int = 0) -> Path:
    torch.manual_seed(seed)
    cfg = preset("tiny", variant=variant)
    model = CMLF(cfg).eval()
    rng = np.random.default_rng(seed)
    feats = rng.normal(size=(60, cfg.latent_dim))
    props = rng.uniform(size=(60, 6))
    align = PropertyAlignment.fit(feats, props, RANGES, separate=cfg.separate, names=NAMES, units=UNITS)
    return save_model(path, model, align, model_id=f"tiny-{variant}")
