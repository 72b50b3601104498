"""The filter's 3 Hz step grid (docs/design.md section 2).

Step k of an episode has time t_k = t0 + k / STEP_RATE_HZ, where t0 is the stamp
of the first non-IDLE /gripper/action (palpation onset). The visual observation
for step k is the latest frame at or before t_k; the tactile window is the
interval (t_k - 1/3 s, t_k].
"""
from __future__ import annotations

import numpy as np

from .phases import IDLE, PALPATION, PLACE

STEP_RATE_HZ: float = 3.0
STEP_PERIOD_S: float = 1.0 / STEP_RATE_HZ
NUM_STEPS: int = 99
NS_PER_S: int = 1_000_000_000


def step_time_ns(t0_ns: int, k: int) -> int:
    """t_k in integer nanoseconds (exact, so every node computes the same stamp)."""
    return int(t0_ns) + (int(k) * NS_PER_S) // int(STEP_RATE_HZ)


def step_times_ns(t0_ns: int, num_steps: int = NUM_STEPS) -> np.ndarray:
    """(num_steps,) int64 array of t_k in nanoseconds."""
    return np.array([step_time_ns(t0_ns, k) for k in range(num_steps)], dtype=np.int64)


def step_index(t0_ns: int, t_ns: int) -> int:
    """Index k of the last step with t_k <= t_ns (-1 before t0)."""
    if t_ns < t0_ns:
        return -1
    return int(((int(t_ns) - int(t0_ns)) * int(STEP_RATE_HZ)) // NS_PER_S)


def window_start_ns(t_k_ns: int) -> int:
    """Exclusive start of the tactile window ending at t_k (t_k - 1/3 s)."""
    return int(t_k_ns) - NS_PER_S // int(STEP_RATE_HZ)


class EpisodeTracker:
    """Step-grid bookkeeping from /gripper/action (docs/design.md §2), ROS-free.

    `update(stamp_ns, phase)` returns "start" when a non-IDLE action begins an episode
    (t0 = its stamp), "end" when IDLE follows a running episode, else None. A PALPATION
    after the PLACE of a running episode also returns "start": it ends that episode and
    starts the next one (a rig going on to the next trial without an IDLE in between).
    `due_steps(now_ns)` yields the step indices k (with t_k) that became due since the
    last call (t_k <= now_ns), capped at `num_steps` per episode.
    """

    def __init__(self, num_steps: int = NUM_STEPS):
        self._step_time_ns = step_time_ns
        self.num_steps = int(num_steps)
        self.t0_ns: int | None = None
        self.active = False
        self.episode = 0
        self.next_k = 0
        self.phase = IDLE

    def update(self, stamp_ns: int, phase: int) -> str | None:
        previous, self.phase = self.phase, int(phase)
        if self.active and int(phase) == PALPATION and previous == PLACE:
            self.t0_ns = int(stamp_ns)
            self.next_k = 0
            self.episode += 1
            return "start"
        if int(phase) != IDLE and not self.active:
            self.active = True
            self.t0_ns = int(stamp_ns)
            self.next_k = 0
            self.episode += 1
            return "start"
        if int(phase) == IDLE and self.active:
            self.active = False
            return "end"
        return None

    def on_action(self, stamp_ns: int, phase: int) -> tuple[str | None, list[tuple[int, int]]]:
        """:meth:`update` for one /gripper/action, and the steps its IDLE released: an IDLE that
        ends the episode makes every step up to its stamp due (no later stamp of the episode
        will come); so does a PALPATION that restarts it. Returns (event, [(k, t_k), ...])."""
        ends = int(phase) == IDLE or (int(phase) == PALPATION and self.phase == PLACE)
        ended = self.due_steps(stamp_ns) if ends and self.active else []
        return self.update(stamp_ns, phase), ended

    def step_time(self, k: int) -> int:
        assert self.t0_ns is not None
        return self._step_time_ns(self.t0_ns, k)

    def due_steps(self, now_ns: int) -> list[tuple[int, int]]:
        out: list[tuple[int, int]] = []
        if self.t0_ns is None or not self.active:
            return out
        while self.next_k < self.num_steps:
            t_k = self._step_time_ns(self.t0_ns, self.next_k)
            if t_k > now_ns:
                break
            out.append((self.next_k, t_k))
            self.next_k += 1
        return out


def steps_per_episode(stamps_ns, phases, num_steps: int = NUM_STEPS) -> list[int]:
    """Number of filter steps each episode of an action stream makes due, in order.

    `stamps_ns` (n,) and `phases` (n,) of /gripper/action in arrival order. The rule is the
    front end's: a step k is due once an action stamped at or after t_k arrived, or the IDLE
    action that ends its episode did; at most `num_steps` per episode. An episode the
    stream cuts short counts the steps its last action reached."""
    tracker = EpisodeTracker(num_steps)
    counts: list[int] = []
    for stamp, phase in zip(stamps_ns, phases):
        stamp = int(stamp)
        event, ended = tracker.on_action(stamp, int(phase))
        if ended:
            counts[-1] += len(ended)
        if event == "start":
            counts.append(0)
        if tracker.active:
            counts[-1] += len(tracker.due_steps(stamp))
    return counts
