"""Grasp onset, release and the finger opening through one episode (ROS-free).

The rule (docs/design.md §6), shared by the mask projector, the dataset builder and the filter
node's published pose: grasp onset is the first action with phase >= GRASP; the object is
released at the first instant in PLACE at which the finger opening exceeds its minimum since
grasp onset by ``open_margin_m``.

The opening at an instant s is the width of the latest /gripper/action at or before s while
that action is fresh; once it is stale (older than ``MeasuredActionConfig.stale_after_s``: a
controller that publishes only on a phase change sends one width per phase) it is the
measured one, :func:`core.measured_action.measured_width` of /gripper/joint_states, where
those cover s. The instants looked at are the actions' stamps and, in the stale stretches,
the stamps of the measured samples (100 Hz), so a release is found to one sample, not to one
step (0.33 s), and a 30 Hz controller's release is the one of its actions alone.

Every decision at s uses only what is stamped at or before s, taken in stamp order, so the
result does not depend on how far the actions run ahead of the measured widths or of the
frames: a node that advances to t_k once every stream has passed t_k gets what the offline
builder gets.
"""
from __future__ import annotations

import bisect

from .measured_action import MeasuredActionConfig, StampedLookup, action_is_stale, measured_width
from .phases import GRASP, PLACE
from .step_grid import NS_PER_S


class ReleaseDetector:
    """Grasp onset and release of one episode from its stamped actions and measured widths.

    Feed every action of the episode with :meth:`on_action` in stamp order. `widths`: the
    measured finger openings (m) by stamp, a live buffer or arrays (None: a rig without
    /gripper/joint_states; then every decision is made as the actions arrive, from their
    widths alone). With `widths`, :meth:`advance` makes the decisions up to t; the queries
    (:meth:`held`, :meth:`held_s`, :meth:`width_at`) advance themselves.
    """

    def __init__(self, open_margin_m: float = 0.003, widths: StampedLookup | None = None,
                 cfg: MeasuredActionConfig = MeasuredActionConfig()):
        self.open_margin_m = float(open_margin_m)
        self.widths = widths
        self.cfg = cfg
        self.grasp_ns: int | None = None
        self.release_ns: int | None = None
        self._stamps: list[int] = []                  # every action of the episode, stamp order
        self._actions: list[tuple[int, float]] = []   # (phase, width m) of each
        self._min_width = float("inf")
        self._done_ns: int | None = None              # every instant <= this is decided
        self._next_action = 0                         # index of the first action not decided

    def on_action(self, stamp_ns: int, phase: int, gripper_width: float) -> None:
        """One /gripper/action of the episode (in stamp order, as recorded)."""
        stamp_ns = int(stamp_ns)
        i = bisect.bisect_right(self._stamps, stamp_ns)
        self._stamps.insert(i, stamp_ns)
        self._actions.insert(i, (int(phase), float(gripper_width)))
        if i < self._next_action:
            self._next_action += 1   # stamped before what is decided already: too late to count
        if self.grasp_ns is None and int(phase) >= GRASP:
            self.grasp_ns = stamp_ns
        if self.widths is None:
            self.advance(stamp_ns)   # a pure function of the actions: decided as they come

    def _action_at(self, t_ns: int) -> tuple[int, int, float] | None:
        """(stamp, phase, width) of the latest action at or before t_ns."""
        i = bisect.bisect_right(self._stamps, int(t_ns)) - 1
        return (self._stamps[i], *self._actions[i]) if i >= 0 else None

    def width_at(self, t_ns: int) -> float | None:
        """Finger opening (m) at t_ns: the latest action's width while it is fresh, the measured
        one once it is stale (where the measured widths cover t_ns); None before any action."""
        got = self._action_at(t_ns)
        if got is None:
            return None
        if self.widths is not None and action_is_stale(int(t_ns), got[0], self.cfg):
            w = measured_width(self.widths, int(t_ns), self.cfg)
            if w is not None:
                return w
        return got[2]

    def _measured_stamps(self, after_ns: int, t_ns: int) -> list[int]:
        """Stamps of the measured samples in (after_ns, t_ns], ascending."""
        out: list[int] = []
        got = self.widths.at_or_before(int(t_ns)) if self.widths is not None else None
        while got is not None and got[0] > after_ns:
            out.append(int(got[0]))
            got = self.widths.at_or_before(got[0] - 1)
        return out[::-1]

    def _decide(self, s_ns: int, phase: int, width: float) -> None:
        # the minimum includes this width: a width over it by the margin is over the earlier one
        self._min_width = min(self._min_width, width)
        if phase == PLACE and width > self._min_width + self.open_margin_m:
            self.release_ns = s_ns

    def advance(self, t_ns: int) -> None:
        """Make every decision at instants up to t_ns (once all streams have passed t_ns)."""
        t_ns = int(t_ns)
        if self.grasp_ns is None or self.release_ns is not None or t_ns < self.grasp_ns:
            return
        start = self.grasp_ns - 1 if self._done_ns is None else self._done_ns
        if t_ns <= start:
            return
        samples = self._measured_stamps(start, t_ns)
        j = 0
        while self.release_ns is None:
            a = self._next_action
            a_st = self._stamps[a] if a < len(self._stamps) and self._stamps[a] <= t_ns else None
            s_st = samples[j] if j < len(samples) else None
            if a_st is None and s_st is None:
                break
            if a_st is not None and (s_st is None or a_st <= s_st):
                self._next_action += 1
                if a_st >= self.grasp_ns:
                    self._decide(a_st, *self._actions[a])
                continue
            j += 1
            act = self._action_at(s_st)
            if not action_is_stale(s_st, act[0], self.cfg):
                continue                 # a fresh action decides for itself
            w = measured_width(self.widths, s_st, self.cfg)
            if w is not None:
                self._decide(s_st, act[1], w)
        self._done_ns = t_ns

    def held(self, t_ns: int) -> bool:
        """Between grasp onset and release (the fingers are around the object)."""
        self.advance(t_ns)
        return self.grasp_ns is not None and t_ns >= self.grasp_ns and (self.release_ns is None
                                                                         or t_ns < self.release_ns)

    def held_s(self, t_ns: int) -> float:
        """Seconds the object has been held (grasp onset to t_ns, or to the release): 0 before grasp."""
        self.advance(t_ns)
        if self.grasp_ns is None or t_ns < self.grasp_ns:
            return 0.0
        end = t_ns if self.release_ns is None else min(t_ns, self.release_ns)
        return (end - self.grasp_ns) / NS_PER_S
