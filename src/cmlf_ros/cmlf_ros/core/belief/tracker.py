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


class BeliefTracker:
    """Evidence accumulation plus gated fusion with the CMLF read-out (see :mod:`.fusion`)."""

    def __init__(self, readout: EvidenceReadout, **fusion_options) -> None:
        self.evidence = EpisodeEvidence()
        self.fusion = PublishedBelief(readout, **fusion_options)

    def reset(self) -> None:
        self.evidence.reset()
        self.fusion.reset()

    def set_superquadric(self, sq: np.ndarray | None) -> None:
        self.evidence.set_superquadric(sq)

    def step(self, visual_obs: np.ndarray | None, tactile_obs: np.ndarray | None, action: np.ndarray,
             phase: int, prior_mean: np.ndarray, prior_std: np.ndarray, visual_observed: bool) -> BeliefStep:
        """One filter step: the observations the CMLF used (None = missing), the action (3,) and
        phase at t_k, and the CMLF read-out of this step (the prior)."""
        e = self.evidence.step(visual_obs, tactile_obs, action, phase)
        return self.fusion.step(prior_mean, prior_std, e, visual_observed)


def belief_over_episode(readout: EvidenceReadout, vision: np.ndarray, tactile: np.ndarray, action: np.ndarray,
                        phase: np.ndarray, mask_v: np.ndarray, mask_t: np.ndarray, sq: np.ndarray | None,
                        prior_mean: np.ndarray, prior_std: np.ndarray, **fusion_options) -> list[BeliefStep]:
    """The belief at every step of an episode: arrays as the dataset holds them ((T, ...), masks
    (T,) bool), `sq` (7,) or None, `prior_*` (T, 6) the CMLF read-out per step."""
    tr = BeliefTracker(readout, **fusion_options)
    ok = sq is not None and np.isfinite(np.asarray(sq, float)).all()
    tr.set_superquadric(np.asarray(sq, float) if ok else None)
    return [tr.step(vision[k] if mask_v[k] else None, tactile[k] if mask_t[k] else None, action[k],
                    int(phase[k]), prior_mean[k], prior_std[k], bool(mask_v[k])) for k in range(len(action))]
