"""The replay's playback loop, ROS-free: messages from a source, paced by a PlaybackClock,
handed to publish functions.

:class:`Player` plays one or more passes (``loop``) over a bag. Each pass opens a source
(:func:`.prefetch.open_source`), primes it before bag time starts, then for every message
waits until it is due (paced) or advances bag time to its stamp (max rate), measures how late
it went out, and publishes it through :func:`publish_with_backpressure`. Every ``tick_ns`` of
wall time, also while waiting, it calls ``on_tick`` (the replay publishes /clock and the
progress line there). What it measured is a :class:`PlayStats`.

Everything that touches ROS comes in as a function, and time and sleeping are injectable, so
the loop is tested without a ROS graph and, at max rate, without sleeping.
"""
from __future__ import annotations

import math
import sys
import time
from array import array
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol

from .playback_clock import PlaybackClock, percentile

__all__ = ["BACKPRESSURE_LIMIT_S", "PlayStats", "Player", "Progress", "publish_with_backpressure"]

BACKPRESSURE_LIMIT_S = 30.0
LATE_NS = 1_000_000          # a message more than 1 ms late is listed (at most MAX_LATE of them)
MAX_LATE = 1000


class Source(Protocol):
    """What :func:`.prefetch.open_source` returns."""

    error: BaseException | None

    def prime(self) -> None: ...
    def __iter__(self): ...
    def close(self) -> None: ...


def publish_with_backpressure(publish: Callable[[bytes], None], raw: bytes, refused: Callable[[Exception], bool],
                              should_stop: Callable[[], bool], waits: list, limit_s: float = BACKPRESSURE_LIMIT_S,
                              time_fn: Callable[[], int] = time.monotonic_ns,
                              sleep: Callable[[float], None] = time.sleep) -> bool:
    """Publish; when `refused(exc)` says the middleware refused the sample (a keep-all reliable
    topic whose history is full because a subscriber is behind), wait and retry, so that a
    max-rate replay is lossless flow control instead of loss. False if it is still refused
    after `limit_s`. `waits` ([ns in publish, refused attempts]) accumulates where the playback
    thread waited."""
    deadline = None
    while True:
        try:
            t = time_fn()
            publish(raw)
            waits[0] += time_fn() - t
            return True
        except Exception as exc:  # rclpy raises RCLError; `refused` tells a refused sample
            if not refused(exc):
                raise
            waits[1] += 1
            now = time_fn()
            deadline = deadline or now + int(limit_s * 1e9)
            if now >= deadline or should_stop():
                return False
            sleep(0.002)


@dataclass
class PlayStats:
    """What a :meth:`Player.run` measured. Lateness: publish wall time - due wall time (ns) of
    every paced message; `late`: (lateness, index, stamp, topic) of messages > 1 ms late."""

    count: int = 0
    loops: int = 0
    dropped: int = 0
    started_ns: int | None = None           # monotonic, at the first message
    started_unix_ns: int | None = None      # system clock then (to line up with other logs)
    ended_ns: int | None = None
    lateness: array = field(default_factory=lambda: array("q"))
    late: list = field(default_factory=list)
    publish_waits: dict[str, list] = field(default_factory=dict)

    @property
    def elapsed_s(self) -> float:
        if self.started_ns is None or self.ended_ns is None:
            return 0.0
        return (self.ended_ns - self.started_ns) / 1e9

    def as_dict(self, bag: str, bag_seconds: float, start_ns: int, rate: float, skipped: list[str],
                interrupted: bool) -> dict[str, Any]:
        """The replay's ``--stats-json`` document."""
        el = self.elapsed_s
        lat_ms = [x / 1e6 for x in self.lateness]
        played_s = bag_seconds * max(1, self.loops)
        return {
            "bag": bag, "messages": self.count, "loops": self.loops, "elapsed_s": el,
            "started_unix_ns": self.started_unix_ns,
            "msgs_per_s": self.count / el if el > 0 else float("nan"),
            "bag_seconds": played_s, "rate": rate,
            "real_time_factor": played_s / el if el > 0 else float("nan"),
            "timing_error_ms": {"n": len(lat_ms), "p50": percentile(lat_ms, 50), "p99": percentile(lat_ms, 99),
                                "max": max(lat_ms) if lat_ms else float("nan")},
            "latest_messages": [{"late_ms": d / 1e6, "index": i, "bag_time_s": (t - start_ns) / 1e9, "topic": tp}
                                for d, i, t, tp in sorted(self.late, reverse=True)[:20]],
            "skipped": skipped, "interrupted": interrupted,
            "publish_s": {t: round(w[0] / 1e9, 4)
                          for t, w in sorted(self.publish_waits.items(), key=lambda kv: -kv[1][0])},
            "publish_refused": {t: w[1] for t, w in self.publish_waits.items() if w[1]},
        }


class Player:
    """Plays a bag through `publishers` ({topic: publish(raw)}) paced by `clock`.

    ``open_source()`` returns the source of one pass (called again for every ``loop`` pass);
    ``on_tick(now_ns, bag_ns, count)`` runs every ``tick_ns`` of wall time; ``should_stop()``
    ends playback between messages; ``refused(exc)`` tells a refused publish (backpressure)
    from an error; ``warn(text)`` reports a dropped message."""

    def __init__(self, clock: PlaybackClock, publishers: dict[str, Callable[[bytes], None]],
                 open_source: Callable[[], Source], start_ns: int, *, loop: bool = False,
                 should_stop: Callable[[], bool] = lambda: False,
                 on_tick: Callable[[int, int, int], None] = lambda now, bag, count: None,
                 tick_ns: int = 10_000_000, refused: Callable[[Exception], bool] = lambda exc: False,
                 warn: Callable[[str], None] = lambda text: None,
                 time_fn: Callable[[], int] = time.monotonic_ns, sleep: Callable[[float], None] = time.sleep):
        self.clock = clock
        self.publishers = publishers
        self.open_source = open_source
        self.start_ns = int(start_ns)
        self.loop = loop
        self.should_stop = should_stop
        self.on_tick = on_tick
        self.tick_ns = int(tick_ns)
        self.refused = refused
        self.warn = warn
        self.time = time_fn
        self.sleep = sleep
        self.skipped: list[str] = []          # what the sources reported (reader process)
        self.stats = PlayStats(publish_waits={t: [0, 0] for t in publishers})

    def run(self) -> PlayStats:
        """Play until the end (every pass with ``loop``) or ``should_stop()``. A source's fatal
        read error (a BagError) is raised after its pass."""
        st = self.stats
        while not self.should_stop():
            source = self.open_source()
            try:
                source.prime()              # the first chunk is read before bag time starts running
                self.clock.jump(self.start_ns)
                if st.started_ns is None:   # playback time excludes opening the bag / the reader
                    st.started_ns, st.started_unix_ns = self.time(), time.time_ns()
                self._play_pass(source)
            finally:
                source.close()
            if source.error is not None:
                raise source.error
            self.skipped.extend(t for t in getattr(source, "skipped", []) if t not in self.skipped)
            st.loops += 1
            if not self.loop:
                break
        st.ended_ns = self.time()
        return st

    def _play_pass(self, source: Iterable[tuple[str, int, bytes]]) -> None:
        st, clock = self.stats, self.clock
        next_tick = self.time()
        stop = self.should_stop
        for topic, stamp, raw in source:
            if clock.max_rate and not clock.paused:
                if stop():
                    return
                clock.advance(stamp)
                now = self.time()
            else:
                next_tick = self._wait_due(stamp, next_tick)
                if self.should_stop():
                    return
                now = self.time()
                due = clock.wall_for(stamp)
                if due is not None:
                    st.lateness.append(now - due)
                    if now - due > LATE_NS and len(st.late) < MAX_LATE:
                        st.late.append((now - due, st.count, stamp, topic))
            if not publish_with_backpressure(self.publishers[topic], raw, self.refused, self.should_stop,
                                             st.publish_waits[topic], time_fn=self.time, sleep=self.sleep):
                st.dropped += 1
                self.warn(f"{topic}: a subscriber did not take messages for {BACKPRESSURE_LIMIT_S:g} s; "
                          "message dropped")
            st.count += 1
            if now >= next_tick:
                self.on_tick(now, stamp, st.count)
                next_tick = now + self.tick_ns

    def _wait_due(self, stamp: int, next_tick: int) -> int:
        """Wait until `stamp` is due, ticking every tick_ns meanwhile; the next tick time."""
        while not self.clock.wait_until(stamp, next_tick, self.should_stop):
            if self.should_stop():
                break
            now = self.time()
            self.on_tick(now, self.clock.now(), self.stats.count)
            next_tick = now + self.tick_ns
        return next_tick


class Progress:
    """The progress line on stderr: ``\\r``-updated on a terminal, one line per `period` s
    otherwise; period 0 = none."""

    def __init__(self, period: float, tty: bool, total_s: float, out=None):
        self.period_ns = int(period * 1e9)
        self.tty = tty
        self.total_s = total_s
        self.out = out if out is not None else sys.stderr
        self.next = 0
        self.t_start = time.monotonic_ns()

    def show(self, now: int, bag_t: float, rate: float, paused: bool, count: int, final: bool = False) -> None:
        if self.period_ns <= 0 or (now < self.next and not final):
            return
        self.next = now + self.period_ns
        el = max(1e-9, (now - self.t_start) / 1e9)
        state = "PAUSED" if paused else ("max-rate" if rate == 0 or math.isinf(rate) else f"{rate:g}x")
        line = f"[replay] {bag_t:8.3f} / {self.total_s:.3f} s  {state:>8}  {count} msgs  ({count / el:.0f} msg/s)"
        self.out.write(("\r" + line + ("\n" if final else "   ")) if self.tty else line + "\n")
        self.out.flush()
