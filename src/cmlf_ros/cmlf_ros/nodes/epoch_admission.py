"""Admission of a node's input messages into episode epochs (``core.step_gate.EpisodeEpochs``),
shared by the nodes that hold the next episode's messages until the current one is out."""
from __future__ import annotations


class EpochAdmission:
    """Mixin for a node with ``epochs`` (EpisodeEpochs), ``diag``, ``warn`` and ``_replaying``
    (True while it re-runs held messages). A node overrides :meth:`_new_epoch_message` (what a
    stream that moved to the next epoch means to it) and :meth:`_after_hold`."""

    def _admit(self, stream: str, stamp_ns: int, handler, *args) -> bool:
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

    def _new_epoch_message(self, stream: str, stamp_ns: int) -> None:
        """A message of `stream` belongs to the next epoch and is about to be held."""

    def _after_hold(self) -> None:
        """Runs after a message was held (e.g. to see whether the epoch can advance)."""
