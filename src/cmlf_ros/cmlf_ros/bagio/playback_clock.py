"""ROS-free pacing core of the bag player.

:class:`PlaybackClock` maps bag time to wall time: ``bag = anchor_bag + (wall -
anchor_wall) * rate``. Pausing freezes bag time, resuming and changing the rate
re-anchor at the current bag time (so bag time never jumps), ``rate == 0`` (or
``inf``) is max-rate mode in which bag time simply follows the messages handed to
:meth:`PlaybackClock.advance`. It is thread safe: a service thread may pause,
resume or set the rate while the playback thread sleeps in
:meth:`PlaybackClock.wait_until`, which wakes up at once on any such change.

:func:`playback_window` turns ``start_offset`` / ``duration`` into the time window
of the bag to play. Time comes from an injectable ``time_fn`` (monotonic ns), so
everything here is unit-testable without ROS and without real sleeping.
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["PlaybackClock", "PlaybackWindow", "playback_window", "percentile"]


def _is_max_rate(rate: float) -> bool:
    return rate == 0 or math.isinf(rate)


class PlaybackClock:
    """Bag time ↔ wall time with rate, pause/resume and set-rate (see module docstring).

    ``spin_ns``: the last part of a wait is spent yielding the CPU in a tight loop
    instead of a timed condition wait, for sub-millisecond publish timing.
    """

    def __init__(
        self,
        bag_start_ns: int,
        rate: float = 1.0,
        paused: bool = False,
        time_fn: Callable[[], int] = time.monotonic_ns,
        spin_ns: int = 150_000,
    ):
        if rate < 0 or math.isnan(rate):
            raise ValueError(f"rate must be >= 0 (0 = max rate), got {rate}")
        self._time = time_fn
        self._cond = threading.Condition()
        self._rate = float(rate)
        self.max_rate = _is_max_rate(rate)
        self.paused = bool(paused)
        self._anchor_wall = time_fn()
        self._anchor_bag = int(bag_start_ns)
        self._last_bag = int(bag_start_ns)  # max-rate mode: last advanced stamp
        self.spin_ns = int(spin_ns)
        self.version = 0  # bumped on every state change

    # ------------------------------------------------------------------ state
    @property
    def rate(self) -> float:
        return self._rate

    def now(self) -> int:
        """Current bag time (ns)."""
        with self._cond:
            return self._now_locked(self._time())

    def _now_locked(self, wall: int) -> int:
        if self.paused or self.max_rate:
            return self._anchor_bag if not self.max_rate else self._last_bag
        return self._anchor_bag + int((wall - self._anchor_wall) * self._rate)

    def _reanchor(self) -> None:
        wall = self._time()
        self._anchor_bag = self._now_locked(wall)
        self._anchor_wall = wall
        self._last_bag = self._anchor_bag

    def _changed(self) -> None:
        self.version += 1
        self._cond.notify_all()

    def pause(self) -> bool:
        """Freeze bag time. Returns False if it was already paused."""
        with self._cond:
            if self.paused:
                return False
            self._reanchor()
            self.paused = True
            self._changed()
            return True

    def resume(self) -> bool:
        """Continue from the frozen bag time. Returns False if it was not paused."""
        with self._cond:
            if not self.paused:
                return False
            self._anchor_wall = self._time()
            self.paused = False
            self._changed()
            return True

    def set_rate(self, rate: float) -> None:
        if rate < 0 or math.isnan(rate):
            raise ValueError(f"rate must be >= 0 (0 = max rate), got {rate}")
        with self._cond:
            self._reanchor()
            self._rate = float(rate)
            self.max_rate = _is_max_rate(rate)
            self._changed()

    def jump(self, bag_ns: int) -> None:
        """Set bag time to ``bag_ns`` now (start of playback, loop restart)."""
        with self._cond:
            self._anchor_wall = self._time()
            self._anchor_bag = int(bag_ns)
            self._last_bag = int(bag_ns)
            self._changed()

    def advance(self, bag_ns: int) -> None:
        """Max-rate mode: bag time follows the stamps of the published messages."""
        if bag_ns > self._last_bag:
            self._last_bag = bag_ns

    def wake(self) -> None:
        """Wake a waiting :meth:`wait_until` (e.g. on shutdown)."""
        with self._cond:
            self._changed()

    # ------------------------------------------------------------------ waiting
    def wall_for(self, bag_ns: int) -> int | None:
        """Wall time (time_fn ns) at which ``bag_ns`` is due; None while paused or at max rate."""
        with self._cond:
            if self.paused or self.max_rate:
                return None
            return self._anchor_wall + int((bag_ns - self._anchor_bag) / self._rate)

    def wait_until(
        self,
        bag_ns: int,
        wall_deadline_ns: int | None = None,
        should_stop: Callable[[], bool] | None = None,
        max_block_ns: int = 100_000_000,
    ) -> bool:
        """Block until bag time reaches ``bag_ns`` (True) or wall time reaches
        ``wall_deadline_ns`` / ``should_stop()`` turns true (False). While paused it
        waits for resume. At max rate it returns True at once (unless paused)."""
        cond = self._cond
        time_fn = self._time
        with cond:
            while True:
                if should_stop is not None and should_stop():
                    return False
                wall = time_fn()
                if wall_deadline_ns is not None and wall >= wall_deadline_ns:
                    # due exactly now counts as reached
                    if not self.paused and (self.max_rate or self._now_locked(wall) >= bag_ns):
                        return True
                    return False
                if self.paused:
                    timeout = max_block_ns if wall_deadline_ns is None else min(max_block_ns, wall_deadline_ns - wall)
                    cond.wait(timeout / 1e9)
                    continue
                if self.max_rate:
                    return True
                due = self._anchor_wall + int((bag_ns - self._anchor_bag) / self._rate)
                if wall >= due:
                    return True
                target = due if wall_deadline_ns is None else min(due, wall_deadline_ns)
                remaining = target - wall
                if remaining > self.spin_ns:
                    cond.wait(min(remaining - self.spin_ns, max_block_ns) / 1e9)
                    continue
                version = self.version
                cond.release()
                try:
                    while time_fn() < target and self.version == version:
                        time.sleep(0)
                finally:
                    cond.acquire()


@dataclass(frozen=True)
class PlaybackWindow:
    start_ns: int  # first stamp to play (inclusive)
    stop_ns: int | None  # end (exclusive); None = to the end of the bag

    def contains(self, stamp_ns: int) -> bool:
        return stamp_ns >= self.start_ns and (self.stop_ns is None or stamp_ns < self.stop_ns)


def playback_window(
    bag_start_ns: int, bag_end_ns: int, start_offset_s: float = 0.0, duration_s: float | None = None
) -> PlaybackWindow:
    """The part of a bag to play: from ``bag_start + start_offset`` for ``duration``
    seconds (None or <= 0: to the end). A start offset past the end gives an empty window."""
    if start_offset_s < 0:
        raise ValueError(f"start offset must be >= 0, got {start_offset_s}")
    start = bag_start_ns + int(round(start_offset_s * 1e9))
    if duration_s is not None and duration_s > 0:
        stop = start + int(round(duration_s * 1e9))
    else:
        stop = None if start <= bag_end_ns else start
    return PlaybackWindow(start, stop)


def percentile(values, q: float) -> float:
    """q-th percentile (0..100) with linear interpolation; nan for no values."""
    xs = sorted(values)
    if not xs:
        return float("nan")
    k = (len(xs) - 1) * q / 100.0
    lo, hi = math.floor(k), math.ceil(k)
    return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)
