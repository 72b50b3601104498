"""The published belief of one episode, step by step, for the filter node and the offline path.

    tracker = BeliefTracker(loaded.belief)        # the model's evidence read-out
    tracker.set_superquadric(superquadric_vector(...))
    tracker.reset()                               # new episode (the superquadric is kept)
    b = tracker.step(visual_obs, tactile_obs, action, phase, cmlf_out.property_mean,
                     cmlf_out.property_std, cmlf_out.visual_observed)
    b.mean, b.std                                 # (6,) SI, PROPERTY_NAMES order

``belief_over_episode`` runs the same calls over a whole episode's arrays.
"""
from __future__ import annotations

import numpy as np

from .evidence import EpisodeEvidence
from .fusion import BeliefStep, PublishedBelief
from .readout import EvidenceReadout
from .rig_check import RigCheck, apply_check, check_rig


def prior_std_floor(alignment) -> np.ndarray | None:
    """(T, 6) SI: the CMLF read-out's calibrated std per step made non-increasing by its upper
    envelope from the right (the held-out error per step index is noisy: a prior that narrows
    and widens again as steps pass would make the belief's std grow with no new evidence).
    None for an alignment without a calibration table (unscented transform)."""
    table = getattr(alignment, "residual_std", None)
    if table is None:
        return None
    env = np.maximum.accumulate(np.asarray(table, np.float64)[::-1], axis=0)[::-1]
    return env * (alignment.ranges[:, 1] - alignment.ranges[:, 0])


class BeliefTracker:
    """Evidence accumulation plus gated fusion with the CMLF read-out (see :mod:`.fusion`).
    `prior_floor` (T, 6) SI, usually :func:`prior_std_floor`, bounds the prior's std from below
    at each step index."""

    def __init__(self, readout: EvidenceReadout, prior_floor: np.ndarray | None = None, **fusion_options) -> None:
        self.evidence = EpisodeEvidence()
        self.fusion = PublishedBelief(readout, **fusion_options)
        self.prior_floor = None if prior_floor is None else np.asarray(prior_floor, np.float64)
        self.readout = readout
        cal = readout.calibration
        # a calibrated model's own rig is both its reference and what its std covers
        self.rig_limits = cal.meta.get("rig_limits") if cal is not None else None
        self.k = 0
        self.rig: RigCheck = RigCheck()

    def reset(self) -> None:
        self.evidence.reset()
        self.fusion.reset()
        self.k = 0
        self.rig = RigCheck()

    def set_superquadric(self, sq: np.ndarray | None) -> None:
        self.evidence.set_superquadric(sq)

    @property
    def needs_prior(self) -> bool:
        """False once every property's prior is frozen (from the first contact on): the next steps do not
        use the CMLF read-out, so the filter may skip computing it (it is the costliest part of
        a step after the network)."""
        return self.fusion.needs_prior

    def fuse(self, visual_obs: np.ndarray | None, tactile_obs: np.ndarray | None, action: np.ndarray,
             phase: int, prior_mean: np.ndarray | None, prior_std: np.ndarray | None,
             visual_observed: bool, visual_reference: np.ndarray | None = None) -> tuple[BeliefStep, np.ndarray]:
        """:meth:`step` without the rig check: the fused belief and the (NUM_EVIDENCE,) evidence
        it read (``bench_filter_step`` times the checks against it)."""
        e = self.evidence.step(visual_obs, tactile_obs, action, phase, visual_reference)
        if self.prior_floor is not None and prior_std is not None:
            prior_std = np.maximum(prior_std, self.prior_floor[min(self.k, len(self.prior_floor) - 1)])
        self.k += 1
        return self.fusion.step(prior_mean, prior_std, e, visual_observed), e

    def step(self, visual_obs: np.ndarray | None, tactile_obs: np.ndarray | None, action: np.ndarray,
             phase: int, prior_mean: np.ndarray | None, prior_std: np.ndarray | None,
             visual_observed: bool, visual_reference: np.ndarray | None = None) -> BeliefStep:
        """One filter step: the observations the CMLF used (None = missing), the action (3,) and
        phase at t_k, and the CMLF read-out of this step (the prior; None when
        :attr:`needs_prior` was False); `visual_reference` (2,) the frame's scene reference grays."""
        b, e = self.fuse(visual_obs, tactile_obs, action, phase, prior_mean, prior_std, visual_observed,
                         visual_reference)
        # the rig check widens what is published, not the fusion's own state: a later step
        # re-checks from the evidence it has then
        self.rig = check_rig(e, self.readout.outside_training(e), float(b.mean[4]), self.rig_limits, self.rig_limits,
                             self.readout.beyond_measured(e))
        if not self.rig.consistent:
            b.std = apply_check(b.std, self.rig)
        b.rig, b.evidence_row = self.rig, e
        return b


def belief_over_episode(readout: EvidenceReadout, vision: np.ndarray, tactile: np.ndarray, action: np.ndarray,
                        phase: np.ndarray, mask_v: np.ndarray, mask_t: np.ndarray, sq: np.ndarray | None,
                        prior_mean: np.ndarray, prior_std: np.ndarray, prior_floor: np.ndarray | None = None,
                        vis_ref: np.ndarray | None = None, **fusion_options) -> list[BeliefStep]:
    """The belief at every step of an episode: arrays as the dataset holds them ((T, ...), masks
    (T,) bool), `sq` (7,) or None, `prior_*` (T, 6) the CMLF read-out per step, `vis_ref` (T, 2)
    the scene references (None: none)."""
    tr = BeliefTracker(readout, prior_floor, **fusion_options)
    ok = sq is not None and np.isfinite(np.asarray(sq, float)).all()
    tr.set_superquadric(np.asarray(sq, float) if ok else None)
    return [tr.step(vision[k] if mask_v[k] else None, tactile[k] if mask_t[k] else None, action[k],
                    int(phase[k]), prior_mean[k], prior_std[k], bool(mask_v[k]),
                    None if vis_ref is None else vis_ref[k]) for k in range(len(action))]
