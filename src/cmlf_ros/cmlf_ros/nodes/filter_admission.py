"""Which episode epoch and which episode an observation of the filter node belongs to
(``nodes.filter_node``).

Epochs (``nodes.epoch_admission``): an observation stream that goes back in time by more than
half an episode moves on to the next epoch; once every step of the current episode is out (or
both observation streams moved on, and what is left is released predict-only) the node resets.

Early observations: at max-rate replay an observation can arrive before its episode's first
action has been processed. It is held until the actions pass its stamp (its episode has started
by then, if it ever does) or go quiet (``core.step_gate``), then added to the step pairing or
dropped (counted).
"""
from __future__ import annotations

import time
from typing import Any

from ..core.step_grid import step_time_ns
from .epoch_admission import EpochAdmission

# Observations held while their episode has not started yet (2 modalities x 99 steps).
EARLY_OBSERVATIONS_KEPT = 400


class _Missing:
    """Marker for 'this step's observation arrived but was unusable' (predict-only, counted)."""

    def __repr__(self) -> str:
        return "<missing>"


MISSING = _Missing()


class FilterAdmission(EpochAdmission):
    """Mixin of the filter node: besides EpochAdmission's, it needs ``sync``
    (core.step_sync.StepSynchronizer), ``_early`` (list), ``_early_gate`` (a StepGate on
    "action") and :meth:`_finish_episode` (release what is left of the episode)."""

    # ------------------------------------------------------------------ episode epochs
    def _new_epoch_message(self, stream: str, stamp_ns: int) -> None:
        if stream in ("visual", "tactile") and stream not in self.sync.moved_on:
            self.sync.move_on(stream, time.monotonic())
            self.get_logger().info(f"/cmlf/{stream}_obs went back in time (stamp {stamp_ns} ns): a new episode "
                                   f"epoch; finishing the current episode first")

    def _after_hold(self) -> None:
        self._maybe_advance()

    def _episode_out(self) -> bool:
        """Every step released, or both observation streams moved on (what is left is then
        released predict-only by :meth:`_before_advance`)."""
        return self.sync.finished or self.sync.t0_ns is None or {"visual", "tactile"} <= self.sync.moved_on

    def _before_advance(self) -> None:
        self._finish_episode()

    # ------------------------------------------------------------------ early observations
    def _add(self, modality: str, stamp_ns: int, obs: Any) -> None:
        """An observation of `modality` ("visual" / "tactile") stamped `stamp_ns`: `obs` what the
        step gets (the tactile window, the visual ``filter_observations.VisualStep``), None when
        it arrived but is unusable (the step runs predict-only for it)."""
        t0 = self.sync.t0_ns
        if t0 is None or stamp_ns >= step_time_ns(t0, self.sync.num_steps):
            # Its episode's first action has not been processed yet (topics arrive out of
            # order at max-rate replay): hold it until that episode starts.
            self._early.append((modality, stamp_ns, obs, time.monotonic()))
            if len(self._early) > EARLY_OBSERVATIONS_KEPT:
                self._drop_early(self._early.pop(0), "too many observations held")
            return
        add = self.sync.add_visual if modality == "visual" else self.sync.add_tactile
        if not add(stamp_ns, obs if obs is not None else MISSING, time.monotonic()):
            self.diag.inc("dropped")
            k = self.sync.step_of(stamp_ns)
            why = ("no episode running (no non-IDLE /gripper/action yet)" if self.sync.t0_ns is None else
                   f"not on the step grid of t0 = {self.sync.t0_ns} ns" if k is None else
                   f"step {k} was already released or this step has one already")
            self.warn.warn(f"drop_{modality}", f"{modality} observation stamped {stamp_ns} ns dropped: {why}")

    def _release_early(self) -> None:
        """Held observations: into the episode that covers them once it started; dropped once
        the actions passed their stamp (or went quiet) with no episode covering them."""
        if not self._early:
            return
        now = time.monotonic()
        held, self._early = self._early, []
        for item in held:
            modality, stamp_ns, obs, since = item
            t0 = self.sync.t0_ns
            if t0 is not None and t0 <= stamp_ns < step_time_ns(t0, self.sync.num_steps):
                self._add(modality, stamp_ns, obs)
            elif self._early_gate.releasable(stamp_ns, since, now):
                self._drop_early(item, "no episode covers it")
            else:
                self._early.append(item)

    def _drop_early(self, item: tuple, why: str) -> None:
        self.diag.inc("dropped")
        self.warn.warn("drop_early", f"{item[0]} observation stamped {item[1]} ns dropped: {why}")
