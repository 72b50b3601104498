"""Offline batch inference: a whole episode's observations through the batched CMLF pass.

This is the reference the filter node is checked against (no train/serve skew):
the same SI observations (``core.episode_features``) through ``CMLF.prepare`` and
``forward_sequence`` instead of 99 online ``CMLFFilter.step`` calls.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .artifact import LoadedModel


@dataclass
class EpisodeBelief:
    """Per-step belief of one episode; arrays are (T, ...)."""

    property_mean: np.ndarray     # (T, 6) SI
    property_std: np.ndarray      # (T, 6) SI
    feature_mean: np.ndarray      # (T, D)
    feature_var: np.ndarray       # (T, D)
    v2t_prior_weight: np.ndarray  # (T,)
    t2v_prior_weight: np.ndarray  # (T,)
    visual_observed: np.ndarray   # (T,) bool
    tactile_observed: np.ndarray  # (T,) bool


@torch.no_grad()
def infer_episode(loaded: LoadedModel, vision: np.ndarray, tactile: np.ndarray, action: np.ndarray,
                  mask_v: np.ndarray, mask_t: np.ndarray, cross_modal: bool = True) -> EpisodeBelief:
    """vision (T,2,128,128) SI, tactile (T,80,80) SI, action (T,3), masks (T,) bool -> belief per step."""
    model = loaded.model.eval()
    vis = torch.from_numpy(np.asarray(vision, np.float32))
    tac = torch.from_numpy(np.asarray(tactile, np.float32))
    mv = torch.from_numpy(np.asarray(mask_v, bool))[None]
    mt = torch.from_numpy(np.asarray(mask_t, bool))[None]
    # missing observations are zero-filled before the encoder, as the online filter does
    vis = vis * mv[0, :, None, None, None]
    tac = tac * mt[0, :, None, None]
    vp, tp = model.prepare(vis, tac)
    act = torch.from_numpy(np.asarray(action, np.float32))[None]
    res = model.forward_sequence(vp[None], tp[None], act, mv, mt, cm_gate=None if cross_modal else 0.0)
    fm = res["feat_mu"][0].numpy().astype(np.float64)
    fv = res["feat_var"][0].numpy().astype(np.float64)
    mean = np.zeros((len(fm), 6))
    std = np.zeros((len(fm), 6))
    if loaded.alignment is not None:
        for t in range(len(fm)):
            mean[t], std[t] = loaded.alignment.predict_properties(fm[t], fv[t], t)
    return EpisodeBelief(mean, std, fm, fv, res["v2t_weight"][0].numpy(), res["t2v_weight"][0].numpy(),
                         np.asarray(mask_v, bool), np.asarray(mask_t, bool))
