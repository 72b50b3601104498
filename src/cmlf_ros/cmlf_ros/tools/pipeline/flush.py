"""When the pipeline stops after the replay ended (the flush policy).

The nodes may still have queued work when the replay ends, so the pipeline waits at most
``grace_period``; it stops sooner once the flush topics were quiet for ``flush_idle`` s (after
at least ``flush_min_messages`` messages), or for ``flush_settle`` s once
``flush_complete_topic`` had one message per filter step of the bag (:class:`BagStepCount`,
counted with the front end's rule while the nodes start).
"""
from __future__ import annotations

import threading

from .config import Settings
from .output import say

__all__ = ["BagStepCount", "FlushPolicy"]


class BagStepCount:
    """The number of filter steps a bag's /gripper/action defines (core.step_grid's rule),
    counted in a background thread while the nodes start. ``value`` is None until it is
    known, and stays None if the bag cannot be read (``error`` says why)."""

    def __init__(self, bag: str):
        self.value: int | None = None
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, args=(bag,), name="bag-steps", daemon=True)
        self._thread.start()

    def _run(self, bag: str) -> None:
        try:
            from cmlf_ros.bagio.episode_reader import read_action_phases
            from cmlf_ros.core.step_grid import steps_per_episode

            self.value = sum(steps_per_episode(*read_action_phases(bag)))
        except Exception as exc:  # noqa: BLE001 - then the pipeline stops on flush.idle only
            self.error = f"{type(exc).__name__}: {exc}"


class FlushPolicy:
    """The rule of the module docstring, from the replay's end on. `watcher` (a GraphWatcher
    or None: then the grace period only) counts the flush topics' messages; `steps` (a
    BagStepCount or None) the bag's steps. :meth:`done` says what it decided."""

    def __init__(self, settings: Settings, watcher, steps: BagStepCount | None):
        self.s, self.watcher, self.steps = settings, watcher, steps
        self.replay_end: float | None = None
        self.finish_at: float | None = None
        self._complete_said = False

    def replay_ended(self, now: float) -> None:
        s, w = self.s, self.watcher
        self.replay_end, self.finish_at = now, now + s.grace_period
        if w is not None and w.topics:
            sooner = (f"; {s.flush_settle:g} s once {s.flush_complete_topic} has every step of the bag"
                      if self.steps is not None else "")
            say(f"replay finished; waiting until {', '.join(w.topics)} is quiet for {s.flush_idle:g} s{sooner} "
                f"(at most {s.grace_period:g} s)")
        else:
            say(f"replay finished; {s.grace_period:g} s grace period for the nodes to flush")

    def done(self, now: float) -> bool:
        """True once the pipeline may stop (said why); False before the replay ended."""
        s, w, steps = self.s, self.watcher, self.steps
        if self.finish_at is None:
            return False
        if now >= self.finish_at:
            if w is not None and w.topics:
                say(f"grace period over ({w.count} messages seen on the flush topics)")
            return True
        quiet = now - max(w.last, self.replay_end) if w is not None else 0.0
        if steps is not None and steps.value is not None and w is not None \
                and w.counts.get(s.flush_complete_topic, 0) >= steps.value:
            if not self._complete_said:
                say(f"{s.flush_complete_topic} has all {steps.value} steps of the bag; "
                    f"stopping after {s.flush_settle:g} s of quiet")
                self._complete_said = True
            if quiet >= s.flush_settle:
                say(f"flushed: {', '.join(w.topics)} quiet for {s.flush_settle:g} s "
                    f"({w.count} messages seen, every step of the bag)")
                return True
        if w is not None and w.topics and w.count >= s.flush_min_messages and quiet >= s.flush_idle:
            say(f"flushed: {', '.join(w.topics)} quiet for {s.flush_idle:g} s ({w.count} messages seen)")
            if steps is not None and steps.error:
                say(f"(could not count the bag's steps: {steps.error})")
            return True
        return False
