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


def check_array(x, shape: tuple[int, ...], name: str, finite: bool = True) -> np.ndarray:
    """`x` as a float32 array of `shape` that torch may wrap (writable), or ObservationError.
    A writable float32 array is used as is: the filter only reads it. ``finite=False`` leaves the
    NaN/inf test to the caller (:meth:`CMLFFilter.step` tests the much smaller pooled inputs)."""
    a = np.asarray(x, dtype=np.float32)
    if not a.flags.writeable:
        a = a.copy()
    if a.shape != tuple(shape):
        raise ObservationError(f"{name}: expected shape {tuple(shape)}, got {a.shape}")
    if finite:
        check_finite(a, name)
    return a


def check_finite(a: np.ndarray, name: str) -> None:
    """ObservationError naming `name` and the count if `a` holds NaN or inf values."""
    if not np.isfinite(a).all():
        bad = int((~np.isfinite(a)).sum())
        raise ObservationError(f"{name}: contains {bad} NaN/inf values")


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
        self._layout_cache: tuple | None = None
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
        vis = None if visual_obs is None else check_array(visual_obs, cfg.visual_shape, "visual_obs", finite=False)
        tac = None if tactile_obs is None else check_array(tactile_obs, cfg.tactile_shape, "tactile_obs", finite=False)
        vt = torch.from_numpy(vis if vis is not None else np.zeros(cfg.visual_shape, np.float32))[None]
        tt = torch.from_numpy(tac if tac is not None else np.zeros(cfg.tactile_shape, np.float32))[None]
        vp, tp = self.model.prepare(vt, tt)
        # NaN/inf survive the affine normalisation and the average pooling, so the pooled inputs
        # (16x fewer values for the visual one) tell whether an observation has any; only then is
        # the observation itself searched, for the count. A finite observation that overflows in
        # normalisation passes, as it did when the observation itself was tested.
        if vis is not None and not np.isfinite(vp.numpy()).all():
            check_finite(vis, "visual_obs")
        if tac is not None and not np.isfinite(tp.numpy()).all():
            check_finite(tac, "tactile_obs")
        enc = self.model.encode(vp, tp)
        mask = self._masks[vis is not None, tac is not None]
        self.state, o = self.model.step(self.state, enc, mask, torch.from_numpy(a)[None], False, self.cm_gate)
        out = self._pack(o, vis is not None, tac is not None)
        self.k += 1
        return out

    def _layout(self, o) -> tuple:
        """Where each output lands in the one float64 buffer `_pack` makes per step, worked out
        on the first step (sizes come from the network's outputs). The means of one modality's
        latents sit next to each other, and so do their variances, so that the visual and the
        tactile [z, y] vectors are views of the buffer, not concatenations."""
        streams = self.model.streams
        hier = self.model.cfg.hierarchical
        sides = [("V" if "V" in streams else "S"), ("T" if "T" in streams else "S")]
        keys: list[str] = []
        side_slices = []
        for s in dict.fromkeys(sides):               # "S" once for the shared variants
            ns = [f"z{s}"] + ([f"y{s}"] if hier else [])
            for kind in ("mu", "var"):
                a = sum(o[k].shape[1] for k in keys)
                keys += [f"{n}_{kind}" for n in ns]
                side_slices.append((s, kind, slice(a, sum(o[k].shape[1] for k in keys))))
        keys += ["feat_mu", "feat_var"]                # (1, n) each; the two weights are (1,)
        slices, i = {}, 0
        for k in keys + ["v2t_weight", "t2v_weight"]:
            n = o[k].shape[1] if o[k].dim() == 2 else 1
            slices[k], i = slice(i, i + n), i + n
        names = [n for s in dict.fromkeys(sides) for n in ((f"z{s}", f"y{s}") if hier else (f"z{s}",))]
        side = {(s, kind): sl for s, kind, sl in side_slices}
        return keys, slices, names, [side[sides[0], "mu"], side[sides[0], "var"],
                                     side[sides[1], "mu"], side[sides[1], "var"]], sides[0] == sides[1]

    def _pack(self, o, v_obs: bool, t_obs: bool) -> StepOutput:
        if self._layout_cache is None:
            self._layout_cache = self._layout(o)
        keys, sl, names, (vm, vv, tm, tv), shared = self._layout_cache
        # one concatenation and one float64 conversion instead of one per latent (step latency)
        flat = torch.cat([o[k][0] for k in keys] + [o["v2t_weight"], o["t2v_weight"]]).numpy().astype(np.float64)
        lat = {n: (flat[sl[f"{n}_mu"]], flat[sl[f"{n}_var"]]) for n in names}
        t_mean, t_var = (flat[tm].copy(), flat[tv].copy()) if shared else (flat[tm], flat[tv])
        out = StepOutput(self.k, v_obs, t_obs, lat, flat[vm], flat[vv], t_mean, t_var,
                         flat[sl["feat_mu"]], flat[sl["feat_var"]],
                         float(flat[sl["v2t_weight"]][0]), float(flat[sl["t2v_weight"]][0]))
        if self.compute_properties:
            out.property_mean, out.property_std = self.alignment.predict_properties(
                out.feature_mean, out.feature_var, self.k, validate=False)
            out.property_names, out.property_units = self.alignment.names, self.alignment.units
        return out
