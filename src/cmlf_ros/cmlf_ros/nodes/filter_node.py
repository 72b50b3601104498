"""filter_node: the Cross-Modal Latent Filter as a ROS 2 node.

Subscribes  /cmlf/visual_obs (cmlf_msgs/VisualObservation), /cmlf/tactile_obs
            (cmlf_msgs/TactileObservation), /gripper/action (cmlf_msgs/InteractionAction),
            /object/superquadric (cmlf_msgs/Superquadric, transient local), /gripper/pose,
            /gripper/joint_states (sensor_msgs/JointState: the measured finger opening)
Publishes   /object_properties (cmlf_msgs/ObjectProperties, reliable, keep-last 100),
            /diagnostics
Services    ~/reset (std_srvs/Trigger)

All estimation lives in core: observations are paired per step by
``core.step_sync.StepSynchronizer`` and fused by ``core.model.CMLFFilter``; with
``belief:=sensing`` (the default, for a model with ``belief.npz``) the published properties are
``core.belief.BeliefTracker``'s posterior (superquadric and touch evidence, the CMLF read-out as a
gated prior), with ``belief:=paper`` the CMLF read-out itself; the
object pose follows the superquadric, rigidly attached to the gripper from grasp
onset and left where the gripper released it (``core.visual_observer.EpisodeObjectPose``,
the rule of the mask projector and the dataset builder, with the measured finger opening where
the action is stale). A step whose action is stale (a
controller that publishes on phase change) takes the measured width and tool motion from
/gripper/joint_states and /gripper/pose (``core.measured_action``, as the dataset builder).

Episodes: a stream whose stamps go back in time (a new bag, a replay --loop) delivers a new
episode epoch (``core.step_gate.EpisodeEpochs``); its messages are held until the current
episode's steps are out, then the step pairing, actions, poses and the superquadric are reset
and the held messages processed. Each reset is logged and counted (``episode_resets``);
late messages of a finished epoch are counted as ``stale``. An episode whose
start was missed (its first action seen is not IDLE) is counted as ``missed_starts``.
Observations that arrive before their episode's first action are held until the actions
pass their stamp (``core.step_gate``), then used or dropped (counted).
"""
from __future__ import annotations

import time

import numpy as np
import rclpy
from cmlf_msgs.msg import (
    InteractionAction,
    ObjectProperties,
    Superquadric,
    TactileObservation,
    VisualObservation,
)
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from ..core.belief import BeliefTracker, prior_std_floor, superquadric_vector
from ..core.measured_action import measured_action
from ..core.model import CMLFFilter, load_model
from ..core.model.filter import ObservationError
from ..core.stamped_buffer import StampedBuffer
from ..core.step_gate import EpisodeEpochs, StepGate
from ..core.step_grid import NS_PER_S, EpisodeTracker, step_time_ns
from ..core.step_sync import StepSynchronizer
from ..core.superquadric import SHAPE_CLASSES
from ..core.visual_observer import EpisodeObjectPose
from .arrays import ImageFormatError
from .conversions import pose_msg_problem, pose_msg_to_matrix, read_tool_pose, stamp_to_ns, tool_pose_at
from .diagnostics import Diagnostics, ThrottledWarner
from .filter_admission import MISSING, FilterAdmission
from .filter_diagnostics import FILTER_COUNTERS, StepReport
from .filter_observations import tactile_array, visual_arrays
from .filter_output import pose_with_covariance, properties_msg
from .filter_params import FILTER_PARAMS
from .params import declare_parameters, width_joint
from .qos import action_qos, input_qos, latched_qos, reliable_qos
from .runtime import NodeConfigError, create_wall_timer, run_node, watch_clock_jumps


class FilterNode(FilterAdmission, Node):
    def __init__(self) -> None:
        super().__init__("filter_node")
        self.p = declare_parameters(self, FILTER_PARAMS)
        self.width_joint = width_joint(self.p)
        model_path = self.p.model or None
        loaded = load_model(model_path, threads=int(self.p.threads))
        self.filter = CMLFFilter(loaded, cross_modal=bool(self.p.cross_modal))
        mode = str(self.p.belief)
        if mode not in ("sensing", "paper"):
            raise NodeConfigError(f"parameter belief: expected 'sensing' or 'paper', got {mode!r}")
        if mode == "sensing" and loaded.belief is None:
            self.get_logger().warning(f"model '{loaded.model_id}' has no belief.npz: publishing the paper read-out")
        self.belief = BeliefTracker(loaded.belief, prior_std_floor(loaded.alignment)) \
            if mode == "sensing" and loaded.belief is not None else None
        warm_s = self.filter.warm_up()
        self.model_id = loaded.model_id
        self.sync = StepSynchronizer(timeout_s=float(self.p.step_timeout), num_steps=int(self.p.num_steps),
                                     action_wait_s=float(self.p.action_wait_s))
        self.tracker = EpisodeTracker(num_steps=int(self.p.num_steps))
        self.diag = Diagnostics(self, counters=FILTER_COUNTERS)
        self.warn = ThrottledWarner(self)
        self._clock_jumps = watch_clock_jumps(self, self.diag)
        self.report = StepReport(self.diag, self.warn, lambda: self.sync.counters.action_timeouts)
        self._busy_until = float("-inf")
        self._early: list = []   # observations that arrived before their episode's first action
        # an early observation waits until the actions passed its stamp (its episode has
        # started by then, if it ever does) or went quiet (core.step_gate)
        self._early_gate = StepGate(("action",), float(self.p.step_timeout))
        # Observations may arrive out of stamp order within an episode (the step pairing takes
        # them in any order): only a step back of more than half an episode is a new epoch.
        self._init_epochs(EpisodeEpochs(back_tolerance_ns=step_time_ns(0, int(self.p.num_steps)) // 2))
        self.next_sq: Superquadric | None = None   # a fit for the episode after the current one
        # steps released before this episode's superquadric arrived (the fit travels on its own
        # topic and can come in after the first observations): they wait for it, as long as a
        # step waits for its second modality, so that the belief uses the fit from step 0 on
        self._held_steps: list = []
        self._held_since: float | None = None
        self._episode_has_visual = False           # a fit arriving after this is the next episode's

        self.sq: Superquadric | None = None
        self.T_world_obj0: np.ndarray | None = None
        self.tool_poses = StampedBuffer(maxlen=6000)   # (stamp, [x y z qx qy qz qw]), 60 s at 100 Hz
        self.widths = StampedBuffer(maxlen=6000)       # (stamp, measured finger opening m), 60 s at 100 Hz
        self.episode_actions: list[tuple[int, int, float]] = []   # (stamp, phase, width) of this episode
        self.pose_track: EpisodeObjectPose | None = None          # built from self.sq when a step needs it

        self.pub = self.create_publisher(ObjectProperties, "/object_properties", reliable_qos(100))
        obs_qos = reliable_qos(100)
        self.create_subscription(VisualObservation, "/cmlf/visual_obs", self.on_visual, obs_qos)
        self.create_subscription(TactileObservation, "/cmlf/tactile_obs", self.on_tactile, obs_qos)
        self.create_subscription(InteractionAction, "/gripper/action", self.on_action,
                                 action_qos(bool(self.p.reliable_inputs)))
        self.create_subscription(Superquadric, "/object/superquadric", self.on_superquadric, latched_qos())
        # raw: ~100 Hz of poses, of which one per step is used (cmlf_ros/cdr)
        self.create_subscription(PoseStamped, "/gripper/pose", self.on_gripper_pose,
                                 input_qos(bool(self.p.reliable_inputs), 2000), raw=True)
        self.create_subscription(JointState, "/gripper/joint_states", self.on_joint_states,
                                 input_qos(bool(self.p.reliable_inputs), 2000))
        self.create_service(Trigger, "~/reset", self.on_reset)
        create_wall_timer(self, 0.02, self.tick)  # wall clock: sim time stops with the replay
        self.get_logger().info(
            f"model '{self.model_id}' ({self.filter.config.variant}), cross_modal={bool(self.p.cross_modal)}, "
            f"step_timeout={self.p.step_timeout} s, warm-up {warm_s * 1e3:.0f} ms")

    # ------------------------------------------------------------------ episode epochs
    def _reset_epoch(self) -> str:
        self.sync = StepSynchronizer(timeout_s=float(self.p.step_timeout), num_steps=int(self.p.num_steps),
                                     action_wait_s=float(self.p.action_wait_s))
        self._early = []
        self._early_gate.reset()
        self.episode_actions = []
        self.pose_track = None
        self.tool_poses.clear()
        self.widths.clear()
        if self.next_sq is not None:
            self._set_superquadric(self.next_sq)
        elif self._episode_has_visual:
            self.sq, self.T_world_obj0 = None, None   # the finished episode's fit
        self.next_sq = None
        self._episode_has_visual = False
        self.reset_belief()
        return "step pairing, actions, poses and belief"

    # ------------------------------------------------------------------ inputs
    def on_action(self, msg: InteractionAction) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        if not self._admit("action", stamp, self.on_action, msg):
            return
        self._early_gate.arrived("action", stamp, time.monotonic())
        self._check_start(int(msg.phase), stamp)
        event = self.tracker.update(stamp, msg.phase)
        if event == "start":
            self._finish_episode()
            self.reset_belief()
            if self.next_sq is not None:
                self._set_superquadric(self.next_sq)
                self.next_sq = None
            self._episode_has_visual = False
            self.episode_actions = []
            self.pose_track = None
            self.sync.start_episode(stamp)
            self.diag.inc("episodes")
            self.get_logger().info(f"episode {self.tracker.episode}: t0 = {stamp} ns")
        self._release_early()
        # An IDLE "end" does not flush: at max-rate replay the last observations can still
        # be in flight behind it; they complete normally (or time out).
        if self.tracker.active:
            a = (stamp, int(msg.phase), float(msg.gripper_width))
            self.episode_actions.append(a)
            if self.pose_track is not None:
                self.pose_track.on_action(*a)
        # with its arrival time: a step waits until the actions have reached its t_k
        self.sync.add_action(stamp, [msg.gripper_width, msg.lift_velocity, msg.rotation_velocity], time.monotonic())
        self.tick()

    def on_visual(self, msg: VisualObservation) -> None:
        if not self._admit("visual", stamp_to_ns(msg.header.stamp), self.on_visual, msg):
            return
        self.diag.inc("received")
        self._episode_has_visual = True
        obs = None
        if msg.valid:
            try:
                obs = visual_arrays(msg)   # the scene references travel with the observation
            except ImageFormatError as e:
                self.diag.inc("rejected")
                self.warn.warn("visual_format", f"/cmlf/visual_obs rejected: {e}; stepping predict-only for vision")
        # an invalid or unreadable observation still marks the step as answered (predict-only)
        self._add("visual", stamp_to_ns(msg.header.stamp), obs)

    def on_tactile(self, msg: TactileObservation) -> None:
        if not self._admit("tactile", stamp_to_ns(msg.header.stamp), self.on_tactile, msg):
            return
        self.diag.inc("received")
        obs, problem = tactile_array(msg)
        if problem is not None:
            self.diag.inc("rejected")
            self.warn.warn("tactile_size", f"/cmlf/tactile_obs rejected: {problem}")
        if msg.missing_samples:
            self.diag.inc("repaired", int(msg.missing_samples))
        self._add("tactile", stamp_to_ns(msg.header.stamp), obs)

    def on_superquadric(self, msg: Superquadric) -> None:
        bad = pose_msg_problem(msg.pose)
        if bad:
            self.diag.inc("rejected")
            self.warn.warn("sqvalue", f"/object/superquadric rejected: its pose: {bad}")
            return
        t0 = self.sync.t0_ns
        # a fit of this episode's exploration is stamped before palpation onset; a later one
        # (or any while a new epoch waits) is the next episode's
        later = t0 is not None and stamp_to_ns(msg.header.stamp) > t0 + NS_PER_S
        if self.epochs.pending or (self._episode_has_visual and (later or self.sq is not None)):
            self.next_sq = msg   # this episode's steps already use the fit they had
            return
        self._set_superquadric(msg)
        self.tick()

    def _set_superquadric(self, msg: Superquadric) -> None:
        self.sq = msg
        self.T_world_obj0 = pose_msg_to_matrix(msg.pose)
        if self.belief is not None:
            cls = SHAPE_CLASSES.index(msg.shape_class) if msg.shape_class in SHAPE_CLASSES else float("nan")
            self.belief.set_superquadric(superquadric_vector((msg.a1, msg.a2, msg.a3), (msg.epsilon1, msg.epsilon2),
                                                             msg.fit_rmse, cls))
        self.pose_track = None   # rebuilt on this fit, with the episode's actions so far

    def on_gripper_pose(self, raw: bytes) -> None:
        got = read_tool_pose(raw, self.p.frame_id, self.diag, self.warn)
        if got is not None and self._admit("gripper", got[0], self.on_gripper_pose, raw):
            self.tool_poses.add(*got)   # (7,); a matrix only when a step looks it up

    def on_joint_states(self, msg: JointState) -> None:
        stamp, width = stamp_to_ns(msg.header.stamp), self.width_joint.width(msg.name, msg.position)
        if width is None:
            self.diag.inc("joint_states_without_width")
            self.warn.warn("width_joint", self.width_joint.missing_note(msg.name))
        elif self._admit("joint_states", stamp, self.on_joint_states, msg):
            self.widths.add(stamp, width)

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.reset_belief()  # the step grid goes on: the next step keeps its index k
        response.success = True
        response.message = "belief reset to the prior"
        return response

    def reset_belief(self) -> None:
        """Back to the model's prior (the object pose estimate is kept)."""
        self.filter.reset()
        if self.belief is not None:
            self.belief.reset()

    # ------------------------------------------------------------------ stepping
    def tick(self) -> None:
        # While this node was busy stepping, observations may have queued up unprocessed:
        # timeouts count from the end of that work (see StepSynchronizer.ready).
        steps = self.sync.ready(time.monotonic(), busy_until_s=self._busy_until)
        if self._run_released(steps):
            self._busy_until = time.monotonic()
        if self._early:
            self._release_early()
        if self.epochs.pending:
            self._maybe_advance()

    def _run_released(self, steps: list, force: bool = False) -> bool:
        """Run released steps, holding them while this episode's superquadric has not arrived
        (see ``_held_steps``); True when any step ran."""
        self._held_steps.extend(steps)
        if not self._held_steps:
            return False
        if self.belief is not None and self.sq is None and not force:
            now = time.monotonic()
            self._held_since = now if self._held_since is None else self._held_since
            if now - self._held_since < float(self.p.step_timeout):
                return False
            self.diag.inc("superquadric_missing")
            self.warn.warn("no_superquadric", f"no /object/superquadric for this episode after "
                                              f"{self.p.step_timeout} s: stepping without shape evidence")
        held, self._held_steps, self._held_since = self._held_steps, [], None
        for inputs in held:
            self.run_step(inputs)
        return True

    def _finish_episode(self) -> None:
        self._run_released(self.sync.flush(), force=True)
        self._busy_until = time.monotonic()

    def run_step(self, inputs) -> None:
        # None: no observation arrived for the step; MISSING: one arrived but was unusable
        vis, vis_ref = (None, None) if inputs.visual is None or inputs.visual is MISSING else inputs.visual
        tac = None if inputs.tactile is MISSING else inputs.tactile
        t_start = time.perf_counter()
        got = measured_action(inputs.t_k_ns, inputs.action, inputs.action_stamp_ns, self.widths, self.tool_poses)
        self.report.action(got)
        inputs.action = got.action
        # the CMLF read-out is only the belief's prior: once every property has evidence it is unused
        self.filter.compute_properties = self.filter.alignment is not None and (
            self.belief is None or self.belief.needs_prior)
        try:
            out = self.filter.step(vis, tac, inputs.action)
        except ObservationError as e:
            # a bad observation is dropped (counted) and the step runs predict-only for it
            self.diag.inc("rejected")
            self.warn.warn("obs_invalid", f"step {inputs.k}: {e}; stepping predict-only for that modality")
            bad_vis = "visual" in str(e)
            out = self.filter.step(None if bad_vis else vis, tac if bad_vis else None, inputs.action)
        belief = None
        if self.belief is not None:
            belief = self.belief.step(vis if out.visual_observed else None, tac if out.tactile_observed else None,
                                      inputs.action, self.phase_at(inputs.t_k_ns), out.property_mean,
                                      out.property_std, out.visual_observed, vis_ref)
        self.report.step(inputs.k, (time.perf_counter() - t_start) * 1e3, out, None if belief is None else belief.rig)
        if rclpy.ok(context=self.context):  # not while shutting down (Ctrl-C mid-step)
            self.pub.publish(self.to_msg(inputs.k, inputs.t_k_ns, out, belief))

    def phase_at(self, t_k_ns: int) -> int:
        """Phase of this episode's latest action at or before t_k (IDLE if none)."""
        for stamp, phase, _ in reversed(self.episode_actions):
            if stamp <= t_k_ns:
                return phase
        return InteractionAction.IDLE

    def to_msg(self, k: int, t_k_ns: int, out, belief=None) -> ObjectProperties:
        al = self.filter.alignment      # the names even on steps that skipped the read-out
        return properties_msg(k, t_k_ns, self.p.frame_id, self.model_id, al, out, belief, self.pose_estimate(t_k_ns))

    def pose_estimate(self, t_k_ns: int):
        """World <- object pose with a diagonal covariance (m², rad²); zero pose, huge covariance if unknown."""
        if self.T_world_obj0 is not None and self.pose_track is None:
            self.pose_track = EpisodeObjectPose(self.T_world_obj0, float(self.p.release_open_margin_m), self.widths)
            for a in self.episode_actions:
                self.pose_track.on_action(*a)
        track = self.pose_track if self.T_world_obj0 is not None else None
        return pose_with_covariance(track, self.sq, t_k_ns, lambda t: tool_pose_at(self.tool_poses, t))


def main(args=None) -> int:
    return run_node(FilterNode, args, executor="events")


if __name__ == "__main__":
    raise SystemExit(main())
