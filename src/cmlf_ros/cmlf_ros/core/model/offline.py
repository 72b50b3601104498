"""Offline batch inference: a whole episode's observations through the batched CMLF pass.

This is the reference the filter node is checked against (no train/serve skew):
the same SI observations (``core.episode_features``) through ``CMLF.prepare`` and
``forward_sequence`` instead of 99 online ``CMLFFilter.step`` calls.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..belief import belief_over_episode, prior_std_floor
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
    readout_mean: np.ndarray | None = None   # (T, 6) the CMLF read-out (the belief's prior) when
    readout_std: np.ndarray | None = None    # property_* hold the published belief
    slip_observed: np.ndarray | None = None  # (T,) bool, the belief's: friction read, not only bounded
    rig_consistent: np.ndarray | None = None  # (T,) bool, the belief's rig check (core.belief.rig_check)
    rig_summary: list[str] | None = None      # (T,) its one-line verdict per step


@torch.no_grad()
def infer_episode(loaded: LoadedModel, vision: np.ndarray, tactile: np.ndarray, action: np.ndarray,
                  mask_v: np.ndarray, mask_t: np.ndarray, cross_modal: bool = True, phase: np.ndarray | None = None,
                  superquadric: np.ndarray | None = None, belief: str = "sensing",
                  vis_ref: np.ndarray | None = None) -> EpisodeBelief:
    """vision (T,2,128,128) SI, tactile (T,80,80) SI, action (T,3), masks (T,) bool -> belief per step.

    With ``belief="sensing"``, a model with an evidence read-out (``belief.npz``) and the per-step
    `phase` (T,), the properties are the published belief of ``core.belief`` (the filter node's
    default) given the `superquadric` (7,) vector or None and the scene references `vis_ref`
    (T, 2) or None; ``belief="paper"`` keeps the CMLF
    read-out alone, as does a model without ``belief.npz``."""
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
    out = EpisodeBelief(mean, std, fm, fv, res["v2t_weight"][0].numpy(), res["t2v_weight"][0].numpy(),
                        np.asarray(mask_v, bool), np.asarray(mask_t, bool))
    if belief == "sensing" and loaded.belief is not None and phase is not None and loaded.alignment is not None:
        steps = belief_over_episode(loaded.belief, np.asarray(vision, np.float32), np.asarray(tactile, np.float32),
                                    np.asarray(action, np.float32), phase, mask_v, mask_t, superquadric, mean, std,
                                    prior_std_floor(loaded.alignment), vis_ref=vis_ref)
        out.readout_mean, out.readout_std = mean, std
        out.property_mean = np.stack([s.mean for s in steps])
        out.property_std = np.stack([s.std for s in steps])
        out.v2t_prior_weight = np.array([s.v2t_prior_weight for s in steps])
        out.t2v_prior_weight = np.array([s.t2v_prior_weight for s in steps])
        out.slip_observed = np.array([s.slip_observed for s in steps])
        out.rig_consistent = np.array([s.rig.consistent for s in steps])
        out.rig_summary = [s.rig.summary() for s in steps]
    return out
