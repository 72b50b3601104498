"""Episode epochs of a node's inputs (``core.step_gate.EpisodeEpochs``): admission of each
message, the advance to the next epoch once the current episode is out, and the missed-start
check on the actions. Shared by the nodes that hold the next episode's messages until the
current one is out (filter, mask projector, tactile restructurer)."""
from __future__ import annotations

from typing import Any, Callable

from ..core.phases import IDLE
from ..core.step_gate import EpisodeEpochs
from ..core.step_grid import EpisodeTracker


class EpochAdmission:
    """Mixin for a node with ``diag``, ``warn``, ``tracker`` (EpisodeTracker) and the parameter
    ``num_steps``. The node calls :meth:`_init_epochs` in its constructor, :meth:`_admit` on
    every message of an epoch-tracked stream, :meth:`_check_start` on every admitted action and
    :meth:`_maybe_advance` whenever its current episode may have finished. It overrides:

    - :meth:`_episode_out`: the current episode has nothing left to emit (the epoch may advance);
    - :meth:`_reset_epoch`: reset what must not carry over into the next epoch;
    - :meth:`_new_epoch_message` (what a stream that moved to the next epoch means to it),
      :meth:`_after_hold`, :meth:`_before_advance` and :meth:`_after_advance` where needed.
    """

    def _init_epochs(self, epochs: EpisodeEpochs) -> None:
        self.epochs = epochs
        self._replaying = False   # True while the held messages of a new epoch are re-run
        self._seen_idle = False   # an IDLE action in this epoch: the episode's start was seen

    # ------------------------------------------------------------------ admission
    def _admit(self, stream: str, stamp_ns: int, handler: Callable[..., Any], *args: Any) -> bool:
        """True to process this message now; otherwise it was held for the next episode epoch
        (handler(*args) runs it then) or dropped as stale."""
        if self._replaying:
            return True
        got = self.epochs.classify(stream, stamp_ns)
        if got == "current":
            return True
        if got == "stale":
            self.diag.inc("stale")
            self.warn.warn(f"stale_{stream}", f"{stream} message stamped {stamp_ns} ns belongs to a finished "
                                              f"episode epoch: ignored (counted as stale)")
            return False
        self._new_epoch_message(stream, stamp_ns)
        if not self.epochs.hold(stream, (handler, args)):
            self.diag.inc("dropped")
            self.warn.warn("hold_full", "too many messages of the next episode held: dropped")
        self._after_hold()
        return False

    def _check_start(self, phase: int, stamp_ns: int) -> None:
        """An admitted action of `phase`: count an episode whose first action seen is not IDLE
        (its start was missed; t0 is taken from this action)."""
        if phase == IDLE:
            self._seen_idle = True
        elif not self.tracker.active and not self._seen_idle:
            self.diag.inc("missed_starts")
            self.warn.warn("missed_start", f"first action seen is phase {phase}, not IDLE: the start of this "
                                           f"episode may have been missed (t0 = {stamp_ns} ns taken from it)")

    # ------------------------------------------------------------------ advance
    def _maybe_advance(self) -> None:
        """Start the held episode epoch once the current episode is out: reset, then process the
        held messages of the new epoch as if they arrived now."""
        while self.epochs.pending and not self._replaying and self._episode_out():
            self._before_advance()
            items = self.epochs.advance()
            episode = self.tracker.episode   # episodes are numbered across epochs
            self.tracker = EpisodeTracker(num_steps=int(self.p.num_steps))
            self.tracker.episode = episode
            self._seen_idle = False
            what = self._reset_epoch()
            self.diag.inc("episode_resets")
            self.get_logger().info(f"episode epoch {self.epochs.epoch}: {what} reset, {len(items)} held messages")
            self._replaying = True
            try:
                for handler, args in items:
                    handler(*args)
            finally:
                self._replaying = False
            self._after_advance()

    # ------------------------------------------------------------------ the node's part
    def _episode_out(self) -> bool:
        """The current episode has nothing left to emit, so the held epoch may start."""
        raise NotImplementedError

    def _reset_epoch(self) -> str:
        """Reset the node's state for the new epoch (the step grid is reset already); returns
        what was reset, for the log line."""
        raise NotImplementedError

    def _new_epoch_message(self, stream: str, stamp_ns: int) -> None:
        """A message of `stream` belongs to the next epoch and is about to be held."""

    def _after_hold(self) -> None:
        """Runs after a message was held (e.g. to see whether the epoch can advance)."""

    def _before_advance(self) -> None:
        """Runs before the epoch advances (e.g. to release what is left of the episode)."""

    def _after_advance(self) -> None:
        """Runs after the held messages of the new epoch were processed."""
