"""The published belief: a static posterior over the six properties, step by step.

Two sources per property (DESIGN.md section 10):

* the **prior** is the CMLF read-out (the latents through the property alignment): what the
  look and the model's memory of similar objects predict. It is kept as a snapshot taken at
  the last step with a visual observation, and it is frozen for a property once that
  property's own evidence has started (for stiffness, mass and friction once any touch has:
  from the first contact on the latents carry touch, which the measurement already counts),
  so a silent modality moves nothing and touch is not counted twice;
* the **measurement** is :class:`.readout.EvidenceReadout` on the episode's accumulated
  evidence (superquadric, texture statistics, touch physics). Its std never grows with more
  evidence.

They are combined by a two-hypothesis marginal likelihood (``gate="mixture"``, the default):
H1 "the look predicts this property", under which prior and measurement multiply as Gaussians
and the measurement's likelihood is ``N(z; mu_prior, s_prior^2 + s_z^2)``, against H0 "it does
not", under which the prior is flat over the property's training span and the measurement
stands alone. The belief is the moment-matched mixture of the two posteriors weighted by
their evidence (prior odds ``look_prior_odds``), so a surprise or decorrelated object, whose
touch contradicts its look, converges to what it feels like, and an ambiguous one says so in
its std. ``gate="chi2"`` instead rejects the prior outright when the innovation
``(z - mu_prior)^2 / (s_z^2 + s_prior^2)`` exceeds ``gate_chi2``; ``gate="off"`` always
multiplies. The shape class is never blended: a measured class replaces the prior. The published prior weights are the
prior's share of the belief's precision: ``v2t`` averaged over stiffness, mass and friction
(the look's prior on touch), ``t2v`` over shape, size and texture.
"""
from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np

from .bounds import bound_belief, published_ranges
from .evidence import index
from .readout import SLIP_GROWTH, EvidenceReadout

LOOK = (0, 1, 2)        # shape, size, visual_texture
CATEGORICAL = (0,)      # the shape class: a measured class replaces the prior, never a blend of classes
# the texture statistics read the same pixels as the CMLF's look prior: multiplying the two would
# count the camera's response twice (on another camera both are off the same way, and would
# agree with each other with twice the confidence), so a measured texture replaces the prior
SAME_PIXELS = (2,)
TOUCH = (3, 4, 5)       # stiffness, mass, friction
GATE_CHI2_99 = 6.63
GATES = ("mixture", "chi2", "off")
JITTER = 1.05           # a std widening by at most this factor, with the mean in place, is jitter
_I_GROWTH = index("normal_growth")


@dataclass
class BeliefStep:
    """One step of the published belief; arrays (6,) in PROPERTY_NAMES order, SI."""
    mean: np.ndarray
    std: np.ndarray
    prior_weight: np.ndarray     # share of the prior in each property's precision (0 = rejected or absent)
    prior_rejected: np.ndarray   # bool: the data favour "the look does not predict it" this step
    evidence: np.ndarray         # evidence count per property (0 = prior only)
    v2t_prior_weight: float
    t2v_prior_weight: float
    slip_observed: bool = False  # the grip tightened while held: friction read, not only bounded
    surprised: np.ndarray | None = None   # bool (6,): the std grew because the mean left its 2-std interval
    bounded: np.ndarray | None = None     # bool (6,): the mean was moved into its published range (.bounds)
    rig: object = None                    # the step's .rig_check.RigCheck (set by the tracker)
    evidence_row: np.ndarray | None = None  # (NUM_EVIDENCE,) the evidence vector read (set by the tracker)


class PublishedBelief:
    """Fuses the CMLF read-out (prior) with the evidence read-out (measurement); see module doc.

    ``use_prior=False`` publishes the measurement alone wherever there is one; ``gate`` is one of
    :data:`GATES`; ``hold_prior=False`` uses the current read-out as the prior at every
    step; ``measure`` lists the property indices that take a measurement (the others publish
    the prior); ``monotone_std=False`` lets the std follow every step's mixture (see
    :meth:`_keep_std_from_growing`): the ablation rows of the evaluation."""

    def __init__(self, readout: EvidenceReadout, gate_chi2: float = GATE_CHI2_99, use_prior: bool = True,
                 gate: str = "mixture", hold_prior: bool = True, measure: tuple[int, ...] = (0, 1, 2, 3, 4, 5),
                 look_prior_odds: float = 1.0, monotone_std: bool = True) -> None:
        if gate not in GATES:
            raise ValueError(f"gate: expected one of {GATES}, got {gate!r}")
        self.readout = readout
        self.p_look = float(look_prior_odds) / (1.0 + float(look_prior_odds))
        self.flat_density = (1.0 / np.maximum(readout.spans, 1e-12)).tolist()
        self.measure = [j in measure for j in range(6)]
        self.gate_chi2 = float(gate_chi2)
        self.use_prior = use_prior
        self.gate = gate
        self.hold_prior = hold_prior
        self.monotone_std = monotone_std
        self.ranges = published_ranges(readout.ranges)
        cal = readout.calibration
        self.size_std_fraction = cal.size_std_fraction if cal is not None and cal.size_std_fraction is not None \
            else readout.size_std_fraction
        self.reset()

    def reset(self) -> None:
        self._prior_mean: list[float] | None = None
        self._prior_std: list[float] | None = None
        self._frozen = False     # every property has evidence: the prior no longer moves
        self._last: tuple[list[float], list[float]] | None = None   # the previous step's (mean, std)
        self._anchor: list[float] = []   # per property: the mean at which its current std was reached

    @property
    def needs_prior(self) -> bool:
        """Whether the next step reads the prior (see :meth:`_prior`)."""
        return not (self.hold_prior and self._frozen)

    def step(self, prior_mean: np.ndarray, prior_std: np.ndarray, evidence: np.ndarray,
             visual_observed: bool) -> BeliefStep:
        """`prior_*` (6,) the CMLF read-out of this step, `evidence` the (NUM_EVIDENCE,) vector of
        :class:`.evidence.EpisodeEvidence`, `visual_observed` whether this step saw vision.
        Scalar arithmetic over six properties: this runs at every filter step."""
        z, sz, counts = self.readout.predict(evidence)
        started = self._started(counts.tolist())
        if prior_mean is None or prior_std is None:
            if self.needs_prior:
                raise ValueError("PublishedBelief.step: the prior is needed this step (needs_prior is True)")
            pm, ps = self._prior_mean, self._prior_std
        else:
            pm, ps = self._prior(np.asarray(prior_mean, np.float64).tolist(),
                                 np.asarray(prior_std, np.float64).tolist(), visual_observed, started)
        self._frozen = all(started)
        mean, std, weight, rejected = list(pm), list(ps), [1.0] * 6, [False] * 6
        for j, (b_m, b_s) in enumerate(zip(z.tolist(), sz.tolist())):
            if not self.measure[j] or not math.isfinite(b_s):
                continue
            if not self.use_prior:
                mean[j], std[j], weight[j] = b_m, b_s, 0.0
            else:
                mean[j], std[j], weight[j], rejected[j] = self._combine(pm[j], ps[j], b_m, b_s, j)
        std[1] = max(std[1], self.size_std_fraction * abs(mean[1]))
        bounded = bound_belief(mean, std, self.ranges)
        surprised = self._keep_std_from_growing(mean, std) if self.monotone_std else [False] * 6
        return BeliefStep(np.array(mean), np.array(std), np.array(weight), np.array(rejected), counts,
                          sum(weight[j] for j in TOUCH) / len(TOUCH), sum(weight[j] for j in LOOK) / len(LOOK),
                          bool(evidence[_I_GROWTH] > SLIP_GROWTH), np.array(surprised), np.array(bounded))

    def _keep_std_from_growing(self, mean: list[float], std: list[float]) -> list[bool]:
        """Evidence that agrees with the belief does not make it less certain. The step-to-step
        jitter of the mixture weight and of the calibration bins would widen the std by small
        amounts; such a widening is held at the previous std. The std grows only on a surprise:
        it would widen by more than ``JITTER`` (a touch that splits the belief between the look
        and the measurement, a slip after a firm hold), or the mean has left the 2-std interval
        around the mean at which the current std was reached (its anchor). Held steps do not
        move the held std or the anchor, so a slow creep adds up to a surprise instead of hiding
        a growing ambiguity. Updates `std` in place; returns the surprise flags."""
        surprised = [False] * 6
        if self._last is None:
            self._anchor = list(mean)
        else:
            last_std = self._last[1]
            for j in range(6):
                if std[j] <= last_std[j]:
                    self._anchor[j] = mean[j]
                elif std[j] <= JITTER * last_std[j] and abs(mean[j] - self._anchor[j]) <= 2.0 * last_std[j]:
                    std[j] = last_std[j]
                else:
                    surprised[j] = True
                    self._anchor[j] = mean[j]
        self._last = (list(mean), list(std))
        return surprised

    def _combine(self, a_m: float, a_s: float, b_m: float, b_s: float, j: int) -> tuple[float, float, float, bool]:
        """(mean, std, prior weight, rejected) of prior N(a_m, a_s^2) and measurement N(b_m, b_s^2)
        of property `j` (see module doc)."""
        pv, zv = max(a_s, 1e-12) ** 2, max(b_s, 1e-12) ** 2
        prec = 1.0 / pv + 1.0 / zv
        m1, v1, share = (a_m / pv + b_m / zv) / prec, 1.0 / prec, (1.0 / pv) / prec
        if j in CATEGORICAL or j in SAME_PIXELS:
            w1 = 0.0
        elif self.gate == "mixture":
            l1 = math.exp(-0.5 * (b_m - a_m) ** 2 / (pv + zv)) / math.sqrt(2 * math.pi * (pv + zv))
            a, b = self.p_look * l1, (1 - self.p_look) * self.flat_density[j]
            w1 = a / max(a + b, 1e-300)
        elif self.gate == "chi2":
            w1 = 0.0 if (b_m - a_m) ** 2 / (pv + zv) > self.gate_chi2 else 1.0
        else:
            w1 = 1.0
        mean = w1 * m1 + (1 - w1) * b_m
        var = w1 * (v1 + m1 * m1) + (1 - w1) * (zv + b_m * b_m) - mean * mean
        return mean, math.sqrt(max(var, 1e-300)), w1 * share, w1 < 0.5

    def _prior(self, pm: list[float], ps: list[float], visual_observed: bool,
               started: list[bool]) -> tuple[list[float], list[float]]:
        if not self.hold_prior or self._prior_mean is None:
            self._prior_mean, self._prior_std = list(pm), list(ps)
        elif visual_observed:
            for j in range(6):
                if not started[j]:
                    self._prior_mean[j], self._prior_std[j] = pm[j], ps[j]
        return self._prior_mean, self._prior_std

    @staticmethod
    def _started(counts: list[int]) -> list[bool]:
        """Per property, whether its prior has stopped moving: once its own evidence has started,
        and for the touch properties once any touch evidence has (from the first contact on, the
        CMLF latents carry touch, which the measurement already counts)."""
        touched = any(counts[k] > 0 for k in TOUCH)
        return [counts[j] > 0 or (j in TOUCH and touched) for j in range(6)]
