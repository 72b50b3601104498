"""Online CMLF filter: one call per 3 Hz step, same numbers as the batched pass.

    from cmlf_ros.core.model import load_model, CMLFFilter
    f = CMLFFilter(load_model())          # default model models/cmlf_w-cm
    f.reset()
    out = f.step(visual_obs, tactile_obs, action)
    out.property_mean, out.property_std   # (6,) SI units, order shape, size, visual_texture, stiffness, mass, friction

visual_obs: (2, 128, 128) float [gray in [0,1], depth in m clipped to [0,1]] or None (missing)
tactile_obs: (80, 80) float, the window in SI units as published (rows = samples) or None
action: (3,) [d (m), v_z (m/s), v_beta (rad/s)], the action at or before t_k.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from .alignment import PropertyAlignment
from .artifact import LoadedModel
from .cmlf import CMLF


class ObservationError(ValueError):
    """An observation has the wrong shape or non-finite values (message names the field)."""


@dataclass
class StepOutput:
    step: int                                  # index k of this step (0-based)
    visual_observed: bool
    tactile_observed: bool
    latents: dict[str, tuple[np.ndarray, np.ndarray]]   # name -> (mean, var); zV yV zT yT or zS yS
    visual_latent_mean: np.ndarray             # [z^V, y^V] (shared variants: [z, y])
    visual_latent_var: np.ndarray
    tactile_latent_mean: np.ndarray            # [z^T, y^T] (shared variants: [z, y])
    tactile_latent_var: np.ndarray
    feature_mean: np.ndarray                   # alignment input (CMLF._features)
    feature_var: np.ndarray
    v2t_prior_weight: float                    # share of y^T precision from the V2T prior (0 if off)
    t2v_prior_weight: float                    # share of y^V precision from the T2V prior
    property_mean: np.ndarray | None = None    # (6,) SI
    property_std: np.ndarray | None = None     # (6,) SI
    property_names: tuple[str, ...] = ()
    property_units: tuple[str, ...] = ()


def check_array(x, shape: tuple[int, ...], name: str) -> np.ndarray:
    """`x` as a float32 array of `shape` that torch may wrap (writable), or ObservationError.
    A writable float32 array is used as is: the filter only reads it."""
    a = np.asarray(x, dtype=np.float32)
    if not a.flags.writeable:
        a = a.copy()
    if a.shape != tuple(shape):
        raise ObservationError(f"{name}: expected shape {tuple(shape)}, got {a.shape}")
    # one pass: a float64 sum of float32 values is non-finite only if a value is
    if not np.isfinite(a.sum(dtype=np.float64)):
        raise ObservationError(f"{name}: contains {int((~np.isfinite(a)).sum())} NaN/inf values")
    return a


class CMLFFilter:
    def __init__(self, model: LoadedModel | CMLF, alignment: PropertyAlignment | None = None,
                 cross_modal: bool = True, compute_properties: bool = True):
        if isinstance(model, LoadedModel):
            alignment = alignment if alignment is not None else model.alignment
            self.model_id = model.model_id
            model = model.model
        else:
            self.model_id = "unnamed"
        self.model: CMLF = model.eval()
        self.alignment = alignment
        self.cm_gate = None if cross_modal else 0.0
        self.compute_properties = compute_properties and alignment is not None
        # the four observed/missing combinations, built once (two tensor constructions per step)
        self._masks = {(v, t): {"V": torch.tensor([v]), "T": torch.tensor([t])}
                       for v in (False, True) for t in (False, True)}
        self.reset()

    @property
    def config(self):
        return self.model.cfg

    def reset(self) -> None:
        self.state = self.model.initial_state(1)
        self.k = 0

    def warm_up(self) -> float:
        """Run one step with both modalities (zeros) and reset: torch's first-call set-up and
        the read-out's lazy state are paid here, not by an episode's first step. Returns the
        seconds it took."""
        import time

        t = time.perf_counter()
        cfg = self.model.cfg
        self.step(np.zeros(cfg.visual_shape, np.float32), np.zeros(cfg.tactile_shape, np.float32),
                  np.zeros(cfg.action_dim, np.float32))
        self.reset()
        return time.perf_counter() - t

    @torch.no_grad()
    def step(self, visual_obs, tactile_obs, action) -> StepOutput:
        cfg = self.model.cfg
        a = check_array(action, (cfg.action_dim,), "action")
        vis = None if visual_obs is None else check_array(visual_obs, cfg.visual_shape, "visual_obs")
        tac = None if tactile_obs is None else check_array(tactile_obs, cfg.tactile_shape, "tactile_obs")
        vt = torch.from_numpy(vis if vis is not None else np.zeros(cfg.visual_shape, np.float32))[None]
        tt = torch.from_numpy(tac if tac is not None else np.zeros(cfg.tactile_shape, np.float32))[None]
        vp, tp = self.model.prepare(vt, tt)
        enc = self.model.encode(vp, tp)
        mask = self._masks[vis is not None, tac is not None]
        self.state, o = self.model.step(self.state, enc, mask, torch.from_numpy(a)[None], False, self.cm_gate)
        out = self._pack(o, vis is not None, tac is not None)
        self.k += 1
        return out

    def _pack(self, o, v_obs: bool, t_obs: bool) -> StepOutput:
        streams = self.model.streams
        hier = self.model.cfg.hierarchical
        names = [n for s in streams for n in ((f"z{s}", f"y{s}") if hier else (f"z{s}",))]
        keys = [k for n in names for k in (f"{n}_mu", f"{n}_var")] + ["feat_mu", "feat_var"]
        # one concatenation and one float64 conversion instead of one per latent (step latency)
        flat = torch.cat([o[k][0] for k in keys] + [o["v2t_weight"], o["t2v_weight"]]).numpy().astype(np.float64)
        parts, i = {}, 0
        for k in keys:
            n = o[k].shape[1]
            parts[k], i = flat[i:i + n], i + n
        lat = {n: (parts[f"{n}_mu"], parts[f"{n}_var"]) for n in names}

        def cat(s):
            ns = [f"z{s}"] + ([f"y{s}"] if hier else [])
            return np.concatenate([lat[n][0] for n in ns]), np.concatenate([lat[n][1] for n in ns])

        vm, vv = cat("V" if "V" in streams else "S")
        tm, tv = cat("T" if "T" in streams else "S")
        out = StepOutput(self.k, v_obs, t_obs, lat, vm, vv, tm, tv, parts["feat_mu"], parts["feat_var"],
                         float(flat[i]), float(flat[i + 1]))
        if self.compute_properties:
            out.property_mean, out.property_std = self.alignment.predict_properties(
                out.feature_mean, out.feature_var, self.k, validate=False)
            out.property_names, out.property_units = self.alignment.names, self.alignment.units
        return out
