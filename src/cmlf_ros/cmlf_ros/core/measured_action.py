"""A step's action with the gripper's measured width and the tool's measured motion (ROS-free).

The action of step k is the latest /gripper/action stamped at or before t_k
(docs/real-rig.md). A controller that publishes only on a phase change leaves that action
seconds old: one width for the whole GRASP (no closure for the stiffness evidence) and the
velocity of the phase's first instant (zero at the start of LIFT, so the held load is never
read). Two streams a rig publishes anyway carry what the action lacks:

* ``/gripper/joint_states`` (sensor_msgs/JointState, 100 Hz): the finger opening the gripper's
  driver measures (m), read by :class:`.width_joint.WidthJoint`;
* ``/gripper/pose`` (geometry_msgs/PoseStamped, 100 Hz): world <- tool.

From them a *stale* action (stamped more than :attr:`MeasuredActionConfig.stale_after_s`
before t_k, or none at all) gets

* ``gripper_width`` d: the mean measured width over ``width_window_s`` ending at the latest
  sample at or before t_k (:func:`measured_width` says why a mean);
* ``lift_velocity`` v_z: world z of the latest tool pose at or before t_k minus that of the
  pose ``lift_window_s`` earlier, over their time apart (m/s, up positive);
* ``rotation_velocity`` v_beta: the rotation about tool y (the grasp axis) between the same two
  poses, over their time apart (rad/s).

A fresh action is kept as it is. A 30 Hz controller's actions are what the model was trained
and the belief calibrated on; replacing them too (``always``) only swapped a commanded width
for a noisier measured one (docs/real-rig.md, "What event-driven actions cost the belief").
Where a stream does not cover t_k (no sample at or before it, or the latest one older than
``max_age_s``) the action's own value is kept and the step counted
(:class:`MeasuredActionCounts`). The filter node (buffers of the live streams) and the offline
front end (``core.episode_features``, arrays of a bag's streams) both call
:func:`measured_action`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from .step_grid import NS_PER_S


class StampedLookup(Protocol):
    """A stamp-ordered stream (``core.stamped_buffer.StampedBuffer`` is one)."""

    def at_or_before(self, t_ns: int) -> tuple[int, Any] | None:
        """(stamp ns, value) of the latest entry stamped <= t_ns, None if there is none."""


class ArrayLookup:
    """:class:`StampedLookup` over arrays: stamps (N,) int64 ns, values (N, ...)."""

    def __init__(self, stamps_ns: np.ndarray, values: np.ndarray):
        self.stamps = np.asarray(stamps_ns, np.int64)
        self.values = np.asarray(values)
        if len(self.values) != len(self.stamps):
            raise ValueError(f"{len(self.stamps)} stamps but {len(self.values)} values")
        if np.any(np.diff(self.stamps) < 0):      # a recording in arrival order: by stamp
            order = np.argsort(self.stamps, kind="stable")
            self.stamps, self.values = self.stamps[order], self.values[order]

    def at_or_before(self, t_ns: int) -> tuple[int, Any] | None:
        i = int(np.searchsorted(self.stamps, int(t_ns), side="right")) - 1
        return (int(self.stamps[i]), self.values[i]) if i >= 0 else None


@dataclass(frozen=True)
class MeasuredActionConfig:
    """stale_after_s: an action stamped longer than this before t_k is stale (s; three periods
    of a 30 Hz controller); always: substitute fresh actions too (measured, not the default);
    max_age_s: a stream whose latest sample at or before t_k is older than this does not cover
    t_k (s); lift_window_s: span of the finite difference of the tool pose (s; 5 samples at
    100 Hz: short against the 0.25 s velocity ramps, long against stamp jitter);
    lift_deadband_mps: |v_z| below this reads 0 (m/s; pose noise over the window, not motion:
    the belief takes any v_z > 0 in LIFT as the lift's start); width_window_s: the span the
    measured width is averaged over (s; 20 samples at 100 Hz)."""

    stale_after_s: float = 0.1
    always: bool = False
    max_age_s: float = 0.05
    lift_window_s: float = 0.05
    lift_deadband_mps: float = 0.001
    width_window_s: float = 0.2


@dataclass(frozen=True)
class StepAction:
    """action (3,) float32 [d (m), v_z (m/s), v_beta (rad/s)] for the step; stale: the step's
    action was stale (or missing); width_measured / motion_measured: d / (v_z, v_beta) came
    from the measured streams; unmeasured: a value that was to be measured kept the action's."""

    action: np.ndarray
    stale: bool
    width_measured: bool
    motion_measured: bool
    unmeasured: bool


@dataclass
class MeasuredActionCounts:
    """Steps per episode (or node lifetime): stale (the action was stale), measured (some value
    taken from the measured streams), unmeasured (a stream did not cover t_k: the action's
    value was kept)."""

    stale: int = 0
    measured: int = 0
    unmeasured: int = 0

    def add(self, got: StepAction) -> None:
        self.stale += int(got.stale)
        self.measured += int(got.width_measured or got.motion_measured)
        self.unmeasured += int(got.unmeasured)

    def as_dict(self) -> dict[str, int]:
        return {"stale": self.stale, "measured": self.measured, "unmeasured": self.unmeasured}


def _covering(stream: StampedLookup | None, t_ns: int, max_age_ns: int) -> tuple[int, Any] | None:
    got = stream.at_or_before(t_ns) if stream is not None else None
    return got if got is not None and t_ns - got[0] <= max_age_ns else None


def measured_width(widths: StampedLookup | None, t_ns: int,
                   cfg: MeasuredActionConfig = MeasuredActionConfig()) -> float | None:
    """The finger opening (m) at t_ns: the mean of the samples of the ``width_window_s`` ending
    at the latest sample at or before t_ns; None where the widths do not cover t_ns.

    Why a mean: an encoder's noise (0.5 mm in the rig profile) is as large as the closure at the
    first force levels of the stiffness evidence; 20 samples divide it by 4.5. Its lag (half
    the window) shifts the width at contact onset and every later width alike while the fingers
    close at a steady speed, so the closure the stiffness reads keeps its value."""
    end = _covering(widths, t_ns, int(cfg.max_age_s * NS_PER_S))
    if end is None:
        return None
    first = end[0] - int(cfg.width_window_s * NS_PER_S)
    total, n, stamp = float(end[1]), 1, end[0]
    while cfg.width_window_s > 0:
        got = widths.at_or_before(stamp - 1)
        if got is None or got[0] <= first:
            break
        stamp, total, n = got[0], total + float(got[1]), n + 1
    return total / n


def tool_motion(poses: StampedLookup | None, t_ns: int,
                cfg: MeasuredActionConfig = MeasuredActionConfig()) -> tuple[float, float] | None:
    """(v_z m/s, v_beta rad/s) of the tool at t_ns from poses [x y z qx qy qz qw] (world <-
    tool): the backward difference over ``lift_window_s`` ending at the latest pose at or
    before t_ns; None where the poses do not cover t_ns."""
    max_age = int(cfg.max_age_s * NS_PER_S)
    end = _covering(poses, t_ns, max_age)
    if end is None:
        return None
    s1, p1 = end
    start = poses.at_or_before(s1 - int(cfg.lift_window_s * NS_PER_S))
    # both ends within twice the window: a gap in the stream is no velocity
    if start is None or not 0 < s1 - start[0] <= 2 * int(cfg.lift_window_s * NS_PER_S):
        return None
    s0, p0 = start
    dt = (s1 - s0) / NS_PER_S
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    v_z = (p1[2] - p0[2]) / dt
    if abs(v_z) < cfg.lift_deadband_mps:
        v_z = 0.0
    # rotation between the poses in the tool frame, R0^T R1: its y component is the turn
    # about the grasp axis (small over the window, so the rotation vector is that angle)
    from scipy.spatial.transform import Rotation

    rel = Rotation.from_quat(p0[3:7]).inv() * Rotation.from_quat(p1[3:7])
    return float(v_z), float(rel.as_rotvec()[1] / dt)


def action_is_stale(t_ns: int, action_stamp_ns: int | None,
                    cfg: MeasuredActionConfig = MeasuredActionConfig()) -> bool:
    """The latest action at or before t_ns (stamped `action_stamp_ns`, None if there is none)
    is older than ``cfg.stale_after_s``: its width and motion are no longer the gripper's."""
    return action_stamp_ns is None or (int(t_ns) - int(action_stamp_ns)) / NS_PER_S > cfg.stale_after_s


def measured_action(t_k_ns: int, action: np.ndarray | None, action_stamp_ns: int | None,
                    widths: StampedLookup | None, poses: StampedLookup | None,
                    cfg: MeasuredActionConfig = MeasuredActionConfig()) -> StepAction:
    """The action of the step at t_k_ns (module doc). `action` (3,) [d, v_z, v_beta] is the
    latest stamped at or before t_k (`action_stamp_ns`), None / None if there is none (then
    zeros, measured where the streams cover t_k); `widths`: measured widths (m) by stamp;
    `poses`: tool poses (7,) by stamp; either None when the rig does not publish it."""
    out = np.zeros(3, np.float32) if action is None else np.array(action, np.float32).reshape(3)
    stale = action_is_stale(t_k_ns, action_stamp_ns, cfg)
    if not (stale or cfg.always):
        return StepAction(out, False, False, False, False)
    w = measured_width(widths, int(t_k_ns), cfg)
    if w is not None:
        out[0] = w
    motion = tool_motion(poses, int(t_k_ns), cfg)
    if motion is not None:
        out[1], out[2] = motion
    return StepAction(out, stale, w is not None, motion is not None, w is None or motion is None)


def episode_streams(ep: Any) -> tuple[ArrayLookup | None, ArrayLookup | None]:
    """(measured widths, tool poses) of an ``core.episode.Episode`` as lookups; None for a
    stream the episode lacks (a bag recorded without /gripper/joint_states)."""
    widths = None
    if ep.width_stamps_ns is not None and ep.measured_width is not None and len(ep.width_stamps_ns):
        widths = ArrayLookup(ep.width_stamps_ns, np.asarray(ep.measured_width, np.float64))
    poses = ArrayLookup(ep.gripper_stamps_ns, ep.gripper_pose) if len(ep.gripper_stamps_ns) else None
    return widths, poses


def episode_step_actions(ep: Any, tks: np.ndarray, cfg: MeasuredActionConfig = MeasuredActionConfig(),
                         streams: tuple[ArrayLookup | None, ArrayLookup | None] | None = None
                         ) -> tuple[np.ndarray, np.ndarray, MeasuredActionCounts]:
    """Per step of an Episode at t_k `tks` (T,) int64 ns: the action (T, 3) float32 of
    :func:`measured_action`, the phase (T,) uint8 of the latest action at or before t_k (IDLE
    if none), and the counts. `streams`: the episode's :func:`episode_streams` if the caller
    has them already."""
    a_st = np.asarray(ep.action_stamps_ns, np.int64)
    widths, poses = episode_streams(ep) if streams is None else streams
    T = len(tks)
    action = np.zeros((T, 3), np.float32)
    phase = np.zeros(T, np.uint8)
    counts = MeasuredActionCounts()
    for k, tk in enumerate(np.asarray(tks, np.int64)):
        j = int(np.searchsorted(a_st, int(tk), side="right")) - 1
        got = measured_action(int(tk), ep.action[j] if j >= 0 else None, int(a_st[j]) if j >= 0 else None,
                              widths, poses, cfg)
        counts.add(got)
        action[k] = got.action
        if j >= 0:
            phase[k] = ep.phase[j]
    return action, phase, counts
