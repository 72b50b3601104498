"""When may the replay start? Waiting for the bag's topics to have their subscribers (ROS-free).

A publisher that starts before its subscribers have matched loses what it sends meanwhile:
the exploration clouds at the start of an episode bag, so no superquadric is fitted. The
replay therefore waits before it plays:

* by default, for the subscribers that the four processing nodes make with their default
  parameters (:data:`NODE_SUBSCRIBERS`: four on /gripper/action, two on /gripper/pose and on
  /gripper/joint_states, one on every camera and tactile topic), on the topics the bag has, at
  most ``DEFAULT_TIMEOUT_S``, then ``DEFAULT_SETTLE_S`` more so that the subscribers' side of
  the match completes too
  (a best-effort reader drops what arrives before it has matched the writer);
* with ``--wait-for-subscribers TOPIC[:N] ...``, for those topics only, at most 30 s.

Either way it plays when the time is up, and says what had too few subscribers.
:class:`SubscriberWait` holds the rule; the subscriber counts come from a function
(``Publisher.get_subscription_count`` in the replay), time from an injectable clock.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

__all__ = [
    "DEFAULT_SETTLE_S",
    "DEFAULT_TIMEOUT_S",
    "EXPLICIT_TIMEOUT_S",
    "NODE_SUBSCRIBERS",
    "SubscriberWait",
    "default_wanted",
    "parse_wanted",
]

# Subscriptions of superquadric_node, mask_projector_node, tactile_restructurer_node and
# filter_node on recorded topics (their default topic parameters).
NODE_SUBSCRIBERS: Mapping[str, int] = {
    "/camera/points": 1,                        # superquadric
    "/camera/color/image_raw": 1,               # mask projector (raw or compressed, whichever the bag has)
    "/camera/color/image_raw/compressed": 1,
    "/camera/depth/image_raw": 1,
    "/camera/color/camera_info": 1,
    "/camera/pose": 1,
    "/gripper/pose": 2,                         # mask projector, filter
    "/gripper/joint_states": 2,                 # mask projector, filter
    "/gripper/action": 4,                       # all four
    "/tactile/left/state": 1,                   # tactile restructurer
    "/tactile/right/state": 1,
}
DEFAULT_TIMEOUT_S = 10.0
DEFAULT_SETTLE_S = 0.5
EXPLICIT_TIMEOUT_S = 30.0


def default_wanted(played: Iterable[str]) -> dict[str, int]:
    """The default wait: :data:`NODE_SUBSCRIBERS` restricted to the played topics."""
    return {t: NODE_SUBSCRIBERS[t] for t in played if t in NODE_SUBSCRIBERS}


def parse_wanted(specs: Iterable[str], waitable: Iterable[str]) -> tuple[dict[str, int], list[str]]:
    """``TOPIC`` / ``TOPIC:N`` specs -> ({topic: subscribers wanted}, specs naming no waitable
    topic). A topic named twice wants the larger count."""
    able = set(waitable)
    wanted: dict[str, int] = {}
    ignored: list[str] = []
    for spec in specs:
        head, _, tail = spec.rpartition(":")
        topic, count = (head, int(tail)) if head and tail.isdigit() else (spec, 1)
        if topic in able:
            wanted[topic] = max(wanted.get(topic, 1), count)
        else:
            ignored.append(spec)
    return wanted, ignored


@dataclass
class WaitResult:
    """How a wait ended: seconds waited, and "topic (k of n)" for each topic short of subscribers."""

    waited_s: float
    missing: list[str]


class SubscriberWait:
    """Wait until every topic of `wanted` has its number of subscribers, then `settle_s` more,
    or until `timeout_s` passed; `count(topic)` is the current number of matched subscribers.

    Call :meth:`done` repeatedly (the replay does, between /clock messages); :meth:`result`
    says how it went. ``time_fn`` is monotonic nanoseconds."""

    def __init__(self, wanted: Mapping[str, int], count: Callable[[str], int], timeout_s: float,
                 settle_s: float = 0.0, time_fn: Callable[[], int] = time.monotonic_ns):
        self.wanted = dict(wanted)
        self._count = count
        self._time = time_fn
        self.t_start = time_fn()
        self.deadline = self.t_start + int(max(0.0, timeout_s) * 1e9)
        self.settle_ns = int(max(0.0, settle_s) * 1e9)
        self._satisfied_at: int | None = None

    def satisfied(self) -> bool:
        return all(self._count(t) >= n for t, n in self.wanted.items())

    def done(self) -> bool:
        now = self._time()
        if self.satisfied():
            if self._satisfied_at is None:
                self._satisfied_at = now
            if now - self._satisfied_at >= self.settle_ns:
                return True
        else:
            self._satisfied_at = None   # a subscriber went away again: settle anew
        return now >= self.deadline

    def result(self) -> WaitResult:
        missing = [f"{t} ({self._count(t)} of {n})" for t, n in self.wanted.items() if self._count(t) < n]
        return WaitResult((self._time() - self.t_start) / 1e9, missing)
