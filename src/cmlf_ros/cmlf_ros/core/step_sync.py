"""Pairing of visual and tactile observations on the filter's step grid (ROS-free).

The mask projector and the tactile restructurer stamp the observation for step k
with t_k exactly (``core.step_grid``), so the filter pairs them by stamp. A step is
released by the rule of ``core.step_gate`` with the two modalities as its streams: a
modality has passed step k when its observation for step k arrived (or its stream moved on
to a later episode epoch), and goes quiet after ``timeout_s`` (receive-clock seconds,
normally wall time) counted from the first observation of that step or of any later step;
what is still missing then is reported as missing and the filter runs predict-only for it.
Steps are released strictly in order, so a slow modality delays the belief but never
reorders it.

The action for step k is the latest ``InteractionAction`` stamped at or before t_k. When
the caller reports action arrival times (``add_action(..., now_s=...)``), a step is also
held until an action stamped at or after t_k arrived, or for at most ``action_wait_s``
(receive clock) after it was otherwise ready and the action stream was quiet: observations
can overtake the action stream in the caller's own queue, and a step released then would use
a stale action. A controller that publishes actions only when the phase changes leaves the
stream quiet for seconds, so each of its steps waits ``action_wait_s`` and no longer.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .step_gate import StepGate
from .step_grid import NS_PER_S, NUM_STEPS, STEP_RATE_HZ, step_time_ns

# Stamps within this distance of t_k count as step k (float seconds in some message
# paths lose sub-microsecond precision).
STAMP_TOLERANCE_NS = 1_000_000


@dataclass
class StepInputs:
    """Everything the filter needs for step k."""

    k: int
    t_k_ns: int
    visual: Any | None          # the visual observation object, None when missing
    tactile: Any | None         # the tactile observation object, None when missing
    action: np.ndarray          # (3,) float32 [d (m), v_z (m/s), v_beta (rad/s)] at or before t_k
    action_stamp_ns: int | None = None   # that action's stamp (None: no action yet, zeros)


@dataclass
class _Pending:
    first_arrival_s: float
    visual: Any | None = None
    tactile: Any | None = None


@dataclass
class SyncCounters:
    """What the synchroniser repaired or rejected (reported on /diagnostics)."""

    off_grid: int = 0           # stamp not on the step grid of the running episode
    late: int = 0               # arrived after its step was already released
    duplicate: int = 0          # second observation of one modality for one step
    visual_missing: int = 0     # steps released without a visual observation
    tactile_missing: int = 0    # steps released without a tactile observation
    action_waits: int = 0       # steps held until the action stream reached their t_k
    action_timeouts: int = 0    # steps released after action_wait_s with the stream short of t_k
    extra: dict[str, int] = field(default_factory=dict)


class StepSynchronizer:
    """Collects observations per step and releases complete (or timed-out) steps in order."""

    def __init__(self, timeout_s: float = 1.0, num_steps: int = NUM_STEPS, max_actions: int = 4096,
                 action_wait_s: float | None = None):
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be > 0 s, got {timeout_s}")
        self.timeout_s = float(timeout_s)
        # the longest a ready step waits for the action stream to reach its t_k (default timeout_s)
        self.action_wait_s = self.timeout_s if action_wait_s is None else float(action_wait_s)
        if self.action_wait_s < 0:
            raise ValueError(f"action_wait_s must be >= 0 s, got {action_wait_s}")
        self.num_steps = int(num_steps)
        self.max_actions = int(max_actions)
        self.counters = SyncCounters()
        self.t0_ns: int | None = None
        self._next_k = 0
        self._pending: dict[int, _Pending] = {}
        # receive time of each modality's latest observation, and which moved on to a later epoch
        self._gate = StepGate(("visual", "tactile"), self.timeout_s)
        # the action stream has passed t_k once an action stamped at or after t_k (within the
        # stamp tolerance) arrived; only gated when the caller reports arrival times
        self._action_gate = StepGate(("action",), self.action_wait_s, {"action": -STAMP_TOLERANCE_NS})
        self._action_stamps: list[int] = []
        self._action_hold_k = -1
        self._actions: list[np.ndarray] = []

    # ------------------------------------------------------------------ episode
    def start_episode(self, t0_ns: int) -> None:
        """Begin a new episode at t0 (first non-IDLE action); drops what was pending."""
        self.t0_ns = int(t0_ns)
        self._next_k = 0
        self._pending.clear()

    def move_on(self, modality: str, now_s: float) -> None:
        """``modality``'s stream started delivering a later episode epoch: nothing more of this
        episode will come on it, so steps no longer wait for it."""
        self._gate.move_on(modality, now_s)

    @property
    def moved_on(self) -> set[str]:
        return self._gate.moved_on

    @property
    def next_step(self) -> int:
        return self._next_k

    @property
    def finished(self) -> bool:
        return self._next_k >= self.num_steps

    def step_of(self, stamp_ns: int) -> int | None:
        """Step index whose t_k equals `stamp_ns` (within STAMP_TOLERANCE_NS), else None."""
        if self.t0_ns is None:
            return None
        dt = int(stamp_ns) - self.t0_ns
        k = int(round(dt * STEP_RATE_HZ / NS_PER_S))
        if not 0 <= k < self.num_steps:
            return None
        if abs(step_time_ns(self.t0_ns, k) - int(stamp_ns)) > STAMP_TOLERANCE_NS:
            return None
        return k

    # ------------------------------------------------------------------ inputs
    def add_action(self, stamp_ns: int, action: np.ndarray, now_s: float | None = None) -> None:
        """Record an action; `now_s` (its arrival, receive clock) also gates steps on the
        action stream having reached t_k (see the module doc)."""
        stamp_ns = int(stamp_ns)
        if now_s is not None:
            self._action_gate.arrived("action", stamp_ns, float(now_s))
        i = bisect.bisect_right(self._action_stamps, stamp_ns)
        self._action_stamps.insert(i, stamp_ns)
        self._actions.insert(i, np.asarray(action, dtype=np.float32).reshape(3))
        if len(self._action_stamps) > self.max_actions:
            del self._action_stamps[: -self.max_actions]
            del self._actions[: -self.max_actions]

    def action_at(self, t_ns: int) -> np.ndarray:
        """Latest action stamped at or before t_ns (zeros before the first one)."""
        i = bisect.bisect_right(self._action_stamps, int(t_ns))
        return self._actions[i - 1].copy() if i else np.zeros(3, dtype=np.float32)

    def action_stamp_at(self, t_ns: int) -> int | None:
        """Stamp of the latest action stamped at or before t_ns (None before the first one)."""
        i = bisect.bisect_right(self._action_stamps, int(t_ns))
        return self._action_stamps[i - 1] if i else None

    def add_visual(self, stamp_ns: int, obs: Any, now_s: float) -> bool:
        return self._add("visual", stamp_ns, obs, now_s)

    def add_tactile(self, stamp_ns: int, obs: Any, now_s: float) -> bool:
        return self._add("tactile", stamp_ns, obs, now_s)

    def _add(self, modality: str, stamp_ns: int, obs: Any, now_s: float) -> bool:
        k = self.step_of(stamp_ns)
        if k is None:
            self.counters.off_grid += 1
            return False
        if k < self._next_k:
            self.counters.late += 1
            return False
        entry = self._pending.setdefault(k, _Pending(first_arrival_s=float(now_s)))
        if getattr(entry, modality) is not None:
            self.counters.duplicate += 1
            return False
        setattr(entry, modality, obs)
        self._gate.arrived(modality, stamp_ns, float(now_s))
        return True

    # ------------------------------------------------------------------ output
    def ready(self, now_s: float, busy_until_s: float = float("-inf")) -> list[StepInputs]:
        """Steps that can be released now, in order.

        ``busy_until_s``: when the caller last finished being busy (e.g. running filter
        steps). The timeout clock of a step starts no earlier than that, because while
        the caller was busy, observations may have queued up unprocessed: its own
        stall must never turn into a missing observation.
        """
        out: list[StepInputs] = []
        while self.t0_ns is not None and self._next_k < self.num_steps and self._pending:
            k = self._next_k
            entry = self._pending.get(k)
            if entry is not None and entry.visual is not None and entry.tactile is not None:
                pass
            else:
                # The oldest arrival of this or any later step starts the clock; a missing
                # modality whose stream is still delivering (a backlog) is waited for.
                first = max(min(p.first_arrival_s for p in self._pending.values()), busy_until_s)
                behind = [m for m in ("visual", "tactile") if (entry is None or getattr(entry, m) is None)
                          and m not in self._gate.moved_on]
                if not all(self._gate.quiet(m, first, now_s) for m in behind):
                    break
            t_k = step_time_ns(self.t0_ns, k)
            ag = self._action_gate
            if "action" in ag.arrival and ag.behind(t_k):
                if self._action_hold_k != k:
                    self.counters.action_waits += 1
                    self._action_hold_k = k
                # counted from the step's first observation, or the end of the caller's own stall
                since = entry.first_arrival_s if entry is not None else float(now_s)
                if not ag.releasable(t_k, max(since, busy_until_s), now_s):
                    break
                self.counters.action_timeouts += 1   # an event-driven stream: its latest action holds
            entry = self._pending.pop(k, None) or _Pending(first_arrival_s=float(now_s))
            if entry.visual is None:
                self.counters.visual_missing += 1
            if entry.tactile is None:
                self.counters.tactile_missing += 1
            out.append(StepInputs(k, t_k, entry.visual, entry.tactile, self.action_at(t_k), self.action_stamp_at(t_k)))
            self._next_k += 1
        return out

    def flush(self) -> list[StepInputs]:
        """Release every step that has at least one observation (episode end), predict-only for the rest."""
        if not self._pending:
            return []
        last = max(self._pending)
        out: list[StepInputs] = []
        while self._next_k <= last:
            out += self.ready(now_s=float("inf"))
        return out
