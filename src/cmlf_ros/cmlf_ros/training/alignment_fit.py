"""Fit a trained model's property alignment, choosing its free settings on the validation split.

Used by the trainer (``--export``) and by ``refit_alignment`` (no retraining), so both give
the same alignment for the same model and data.

The choices, each scored by validation NMSE x 100 averaged over all steps (the quantity
Table 1 reports):

* ``align_on``: the latent read, ``y`` (the paper) or ``zy`` ([z^m, y^m] per modality);
* ``grouping``: ``modality`` (visual half -> extrinsic, tactile half -> intrinsic, the paper)
  or ``all`` (the whole vector -> all six); shared-latent variants only have ``all``;
* the ridge strength;
* ``uncertainty``: ``ut`` (the paper's unscented transform of the latent Gaussian) or
  ``calibrated`` (held-out RMS error per step, see :mod:`cmlf_ros.core.model.alignment`),
  scored by the Gaussian negative log-likelihood of the truth on one half of the validation
  episodes with the calibration taken from the other half; the shipped calibration then uses
  all validation episodes.

Training pairs are every step's latent mean of every training episode with that episode's
properties (``last_steps = 0``) or only the final ``last_steps`` steps.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.model import PropertyAlignment
from ..core.model.alignment import GROUPINGS, residual_std_per_step, step_training_set
from ..core.model.cmlf import CMLF
from .dataset import EpisodeStore

RIDGE_STRENGTHS = (1e-3, 1e-2, 1e-1)


@dataclass
class AlignmentFit:
    alignment: PropertyAlignment
    align_on: str
    grouping: str
    reg: float
    val_nmse: float                                   # x 100, validation split, all steps
    scores: dict[str, float] = field(default_factory=dict)   # "align_on/grouping/reg" -> val NMSE x 100
    uncertainty: str = "ut"
    nll: dict[str, float] = field(default_factory=dict)      # uncertainty mode -> held-out mean Gaussian NLL

    def describe(self, last_steps: int) -> str:
        steps = "every step" if last_steps <= 0 else f"the final {last_steps} steps"
        return (f"RBF KRR fit on {steps} of each training episode; align_on={self.align_on}, "
                f"grouping={self.grouping}, ridge={self.reg:g} chosen on the validation split "
                f"(NMSE x100 {self.val_nmse:.2f}); uncertainty={self.uncertainty} (held-out Gaussian NLL per "
                f"property and step: " + ", ".join(f"{k} {v:.2f}" for k, v in self.nll.items()) + ")")

    def meta(self, last_steps: int) -> dict[str, Any]:
        return {"alignment": self.describe(last_steps), "alignment_validation_nmse": self.scores,
                "alignment_choice": {"align_on": self.align_on, "grouping": self.grouping, "ridge": self.reg,
                                     "last_steps": last_steps, "uncertainty": self.uncertainty},
                "alignment_uncertainty_nll": self.nll}


def y_columns(model: CMLF) -> np.ndarray:
    """Columns of the ``zy`` feature vector that form the ``y`` feature vector."""
    c = model.cfg
    if c.separate:
        return np.r_[c.n_z:c.n_z + c.n_y, 2 * c.n_z + c.n_y:2 * (c.n_z + c.n_y)]
    return np.arange(2 * c.n_z, 2 * (c.n_z + c.n_y))


def fit_alignment(model: CMLF, store: EpisodeStore, train_idx, val_idx, align_on: str = "auto",
                  grouping: str = "auto", last_steps: int = 0, max_points: int = 3000,
                  log=sys.stderr) -> AlignmentFit:
    """Fit the alignment of `model` (its cross-modal gate as set) on `store`'s `train_idx` episodes.

    Sets ``model.cfg.align_on`` to the chosen latent. Without validation episodes the paper's
    settings (y, modality) and ridge 1e-2 are used."""
    from .evaluate import run_episodes
    props = store.meta["properties"]
    ranges = np.asarray(props["ranges"])
    P = store.arr["props_norm"]
    hier = model.cfg.hierarchical
    ons = ["y"] if not hier else (["y", "zy"] if align_on == "auto" else [align_on])
    groupings = ["all"] if not model.cfg.separate else (list(GROUPINGS) if grouping == "auto" else [grouping])
    regs = list(RIDGE_STRENGTHS)
    if len(val_idx) == 0:
        ons, groupings, regs = ons[:1], groupings[:1], [1e-2]
    saved = model.cfg.align_on
    if hier:
        model.cfg.align_on = "zy"            # a superset of y: one forward pass serves both
    f_tr = run_episodes(model, store, train_idx)["feat"]
    r_va = run_episodes(model, store, val_idx) if len(val_idx) else None
    f_va = r_va["feat"] if r_va is not None else None
    model.cfg.align_on = saved
    best: AlignmentFit | None = None
    scores: dict[str, float] = {}
    for on in ons:
        cols = y_columns(model) if (hier and on == "y") else np.arange(f_tr.shape[-1])
        X, Y = step_training_set(f_tr[..., cols], P[train_idx], last_steps)
        for g in groupings:
            for r in regs:
                al = PropertyAlignment.fit(X, Y, ranges, separate=model.cfg.separate, names=props["names"],
                                           units=props["units"], reg=r, max_points=max_points, grouping=g)
                if f_va is None:
                    nmse = float("nan")
                else:
                    Fv = f_va[..., cols]
                    pred = al.predict_norm(Fv.reshape(-1, len(cols))).reshape(len(val_idx), -1, 6)
                    nmse = float(((pred - P[val_idx][:, None]) ** 2).mean() * 100)
                key = f"{on}/{g}/{r:g}"
                scores[key] = nmse
                print(f"[alignment] {key}: validation NMSE x100 = {nmse:.2f}", file=log, flush=True)
                if best is None or nmse < best.val_nmse:
                    best = AlignmentFit(al, on, g, r, nmse)
    assert best is not None
    best.scores = scores
    if hier:
        model.cfg.align_on = best.align_on
    if r_va is not None and len(val_idx) >= 4:
        cols = y_columns(model) if (hier and best.align_on == "y") else np.arange(f_va.shape[-1])
        choose_uncertainty(best, f_va[..., cols], r_va["feat_var"][..., cols], P[val_idx], log)
    return best


def gaussian_nll(mean: np.ndarray, std: np.ndarray, truth: np.ndarray) -> float:
    """Mean Gaussian negative log-likelihood; std floored at 1e-3 (normalised units)."""
    s = np.maximum(std, 1e-3)
    return float((0.5 * ((mean - truth) / s) ** 2 + np.log(s) + 0.5 * np.log(2 * np.pi)).mean())


def choose_uncertainty(fit: AlignmentFit, feat: np.ndarray, feat_var: np.ndarray, truth: np.ndarray,
                       log=sys.stderr) -> None:
    """Score ``ut`` vs ``calibrated`` on validation features (N,T,D) / variances (N,T,D) / truth (N,6)
    and set `fit.uncertainty` and the alignment's calibration accordingly."""
    al = fit.alignment
    al.set_calibration(None)
    N, T, D = feat.shape
    pred = al.predict_norm(feat.reshape(-1, D)).reshape(N, T, 6)
    half = np.arange(N) % 2 == 0
    ut_m, ut_s = np.zeros((N, T, 6)), np.zeros((N, T, 6))
    for i in np.flatnonzero(~half):
        for t in range(T):
            ut_m[i, t], ut_s[i, t] = al.predict_properties_norm(feat[i, t], feat_var[i, t], t)
    truth_b = np.broadcast_to(truth[~half][:, None], (int((~half).sum()), T, 6))
    cal = residual_std_per_step(pred[half], truth[half])
    fit.nll = {"ut": gaussian_nll(ut_m[~half], ut_s[~half], truth_b),
               "calibrated": gaussian_nll(pred[~half], np.broadcast_to(cal, truth_b.shape), truth_b)}
    fit.uncertainty = min(fit.nll, key=fit.nll.get)
    print("[alignment] held-out Gaussian NLL: " + ", ".join(f"{k} {v:.3f}" for k, v in fit.nll.items())
          + f" -> uncertainty={fit.uncertainty}", file=log, flush=True)
    if fit.uncertainty == "calibrated":
        al.set_calibration(residual_std_per_step(pred, truth))
