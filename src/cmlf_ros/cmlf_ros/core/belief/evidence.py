"""One episode's evidence vector, step by step: touch, superquadric and texture statistics.

``EpisodeEvidence.step`` is called once per filter step by the filter node and by the
offline path alike, so both see the same numbers. Its output, a flat float64 vector laid out
as :data:`EVIDENCE_NAMES`, is the input of :class:`..readout.EvidenceReadout`.
"""
from __future__ import annotations

import numpy as np

from .look_evidence import SQ_FIELDS, VISUAL_FEATURE_NAMES, VisualEvidence
from .touch_evidence import FEATURE_NAMES as TOUCH_FEATURE_NAMES
from .touch_evidence import TouchEvidence

EVIDENCE_NAMES: tuple[str, ...] = (*TOUCH_FEATURE_NAMES, *VISUAL_FEATURE_NAMES, *(f"sq_{n}" for n in SQ_FIELDS))
TOUCH_SLICE = slice(0, len(TOUCH_FEATURE_NAMES))
VISUAL_SLICE = slice(TOUCH_SLICE.stop, TOUCH_SLICE.stop + len(VISUAL_FEATURE_NAMES))
SQ_SLICE = slice(VISUAL_SLICE.stop, VISUAL_SLICE.stop + len(SQ_FIELDS))
NUM_EVIDENCE = SQ_SLICE.stop


def index(name: str) -> int:
    return EVIDENCE_NAMES.index(name)


class EpisodeEvidence:
    """Touch and look accumulators of one episode plus the latest superquadric."""

    def __init__(self) -> None:
        self.touch = TouchEvidence()
        self.look = VisualEvidence()
        self.reset()

    def reset(self) -> None:
        """New episode. The superquadric is kept: it is fitted before the episode's first
        action, and a new fit replaces it through :meth:`set_superquadric`."""
        self.touch.reset()
        self.look.reset()
        if not hasattr(self, "sq"):
            self.sq = np.full(len(SQ_FIELDS), np.nan)

    def set_superquadric(self, sq: np.ndarray | None) -> None:
        """(7,) :func:`.look_evidence.superquadric_vector`, or None (no fit)."""
        self.sq = np.full(len(SQ_FIELDS), np.nan) if sq is None else np.asarray(sq, np.float64).copy()

    def step(self, visual_obs: np.ndarray | None, tactile_obs: np.ndarray | None, action: np.ndarray,
             phase: int, visual_reference: np.ndarray | None = None) -> np.ndarray:
        """Add one step's observations (`visual_reference` (2,) the frame's scene reference grays,
        ``VisualObservation.reference_*``); returns the (NUM_EVIDENCE,) evidence vector so far."""
        self.touch.add(tactile_obs, action, int(phase))
        self.look.add(visual_obs, int(phase), visual_reference)
        return np.concatenate([self.touch.features(), self.look.features(), self.sq])


def episode_evidence(vision: np.ndarray, tactile: np.ndarray, action: np.ndarray, phase: np.ndarray,
                     mask_v: np.ndarray, mask_t: np.ndarray, sq: np.ndarray | None,
                     vis_ref: np.ndarray | None = None) -> np.ndarray:
    """(T, NUM_EVIDENCE) evidence of a whole episode's arrays (the dataset's or a bag's; `vis_ref`
    (T, 2) the scene references, None: none), by the same per-step calls the filter node makes."""
    ev = EpisodeEvidence()
    sq = None if sq is None or not np.isfinite(np.asarray(sq, float)).all() else sq
    ev.set_superquadric(sq)
    out = np.empty((len(action), NUM_EVIDENCE))
    for k in range(len(action)):
        out[k] = ev.step(vision[k] if mask_v[k] else None, tactile[k] if mask_t[k] else None,
                         action[k], int(phase[k]), None if vis_ref is None else vis_ref[k])
    return out
