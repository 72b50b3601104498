"""The filter node's /diagnostics (``nodes.filter_node``): its counters, the action counts, the
step latency and the rig check of the belief."""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from ..core.measured_action import MeasuredActionCounts, StepAction
from .diagnostics import Diagnostics, ThrottledWarner

FILTER_COUNTERS = ("received", "dropped", "repaired", "rejected", "steps", "visual_missing", "tactile_missing",
                   "episodes", "episode_resets", "stale", "clock_jumps", "missed_starts", "superquadric_missing",
                   "joint_states_without_width")
LATENCY_STEPS_KEPT = 300   # the step latency statistics are over this many latest steps


class StepReport:
    """What each filter step adds to /diagnostics. `action_timeouts`: the step pairing's count of
    steps that used the latest action before t_k after waiting action_wait_s (event-driven
    actions), read at each report (the pairing is replaced at each episode epoch)."""

    def __init__(self, diag: Diagnostics, warn: ThrottledWarner, action_timeouts: Callable[[], int]):
        self.diag, self.warn = diag, warn
        self.diag.set_value("action_timeouts", action_timeouts)
        # steps with a stale action: measured from joint states and poses, or not covered by them
        self.action_counts = MeasuredActionCounts()
        self.diag.set_value("actions_measured", lambda: self.action_counts.measured)
        self.diag.set_value("actions_unmeasured", lambda: self.action_counts.unmeasured)
        self.latency_ms: list[float] = []

    def action(self, got: StepAction) -> None:
        """The step's action (core.measured_action), counted."""
        self.action_counts.add(got)

    def step(self, k: int, latency_ms: float, out: Any, rig: Any) -> None:
        """A step ran in `latency_ms` (ms); `out` the filter's output, `rig` the belief's rig check
        (None without one)."""
        self.latency_ms.append(float(latency_ms))
        self.latency_ms = self.latency_ms[-LATENCY_STEPS_KEPT:]
        self.diag.inc("steps")
        if rig is not None:
            self.report_rig(k, rig)
        if not out.visual_observed:
            self.diag.inc("visual_missing")
        if not out.tactile_observed:
            self.diag.inc("tactile_missing")
        self.diag.set_value("step_latency_p50_ms", f"{np.percentile(self.latency_ms, 50):.2f}")
        self.diag.set_value("step_latency_max_ms", f"{max(self.latency_ms):.2f}")

    def report_rig(self, k: int, rig: Any) -> None:
        """The step's rig check (``core.belief.rig_check``) as the ``rig_consistency`` status, and a
        warning naming the properties and causes when the rig does not match the calibration."""
        self.diag.set_status("rig_consistency", not rig.consistent, rig.summary(), rig.values)
        if not rig.consistent:
            self.warn.warn("rig_consistency", f"rig_consistency: step {k}: {rig.summary()}; "
                                              "their published std is widened")
