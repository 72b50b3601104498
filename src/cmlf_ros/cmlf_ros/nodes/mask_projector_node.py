"""mask_projector_node: camera frames + superquadric + gripper pose -> /object/mask, /cmlf/visual_obs per step t_k.

Thin adapter over core.visual_observer (EpisodeVisualObserver: object_mask, the object pose,
the slip correction of core.inhand_pose, the crop and observation of core.visual_preproc).
Its parameters are declared in nodes.mask_projector_params, its frames read and decoded by
nodes.camera_frames, its camera model and superquadric taken in by nodes.mask_scene_inputs, its
steps observed and published by nodes.mask_step_output, its episode epochs advanced by
nodes.epoch_admission.

Subscribes
  /camera/color/image_raw              sensor_msgs/Image rgb8 / bgr8 (sensor QoS)
  /camera/color/image_raw/compressed   sensor_msgs/CompressedImage (jpeg / png)
  /camera/depth/image_raw              sensor_msgs/Image 32FC1 (m) or 16UC1 (mm)
  /camera/color/camera_info            sensor_msgs/CameraInfo (latched or volatile)
  /camera/pose                         geometry_msgs/PoseStamped world <- camera optical (latched)
  /object/superquadric                 cmlf_msgs/Superquadric (latched)
  /gripper/pose                        geometry_msgs/PoseStamped world <- tool
  /gripper/action                      cmlf_msgs/InteractionAction (step grid, grasp / release)
  /gripper/joint_states                sensor_msgs/JointState (measured finger opening: release and
                                       in-hand width where the action is stale)
Publishes (stamp t_k, frame_id = the camera optical frame)
  /object/mask       sensor_msgs/Image mono8 (255 = object), full resolution
  /cmlf/visual_obs   cmlf_msgs/VisualObservation (reliable, depth 100)
  /diagnostics

The camera streams and the gripper pose are subscribed raw (see cmlf_ros/cdr): on arrival
only the header, geometry and encoding are read; a frame's pixels are deserialized only
when a step uses it (one of ~10 frames at 30 Hz).

Step k is processed once both the color and the depth stream delivered a frame stamped at
or after t_k (or `step_timeout_s` of wall time after it became due): the frame used is the
latest color frame at or before t_k and newer than t_k - `max_frame_age_s` (else an invalid
observation); depth is the latest depth frame at or before t_k in the same age window.
Object pose at t_k: initial superquadric pose until grasp onset (first action with phase
>= GRASP), then rigidly attached to the gripper pose (latest at or before t_k), corrected
for in-grasp slip from the depth image (`refine_slip`), frozen when the fingers open in
PLACE (core.release_detector: the action's width, or the measured one of /gripper/joint_states
where the action is stale, as the filter's action; a step then also waits for the joint
states to pass t_k, once they have delivered anything); while held, mask pixels on the
fingers are dropped (`drop_finger_pixels`, core.inhand_pose). /diagnostics reports the
current slip correction (slip_mm, slip_deg) and its fit residual (slip_rms_mm), and the
shift of the camera_info's principal point registered against the depth image before grasp
(principal_point_shift_px, core.mask_registration; a nonzero one is warned). The crop is
fixed per episode (see core.visual_preproc).

Episodes: a stream whose stamps go back in time (a new bag, a replay --loop) delivers a new
episode epoch (``core.step_gate.EpisodeEpochs``). Its messages are held until every step of
the current episode is out (a stream that moved on has passed all of them), then the node
resets (frames, poses, step grid, the superquadric unless a new one arrived) and processes
the held messages; each reset is logged and counted (``episode_resets``), late messages of a
finished epoch are counted as ``stale``. An episode whose start was missed (its first action
seen is not IDLE) is counted as ``missed_starts``.
"""
from __future__ import annotations

import time
from collections import deque

from rclpy.node import Node
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, JointState

from cmlf_msgs.msg import InteractionAction, Superquadric, VisualObservation

from ..core.stamped_buffer import StampedBuffer
from ..core.step_gate import EpisodeEpochs, StepGate
from ..core.step_grid import NS_PER_S, EpisodeTracker
from ..core.visual_observer import EpisodeVisualObserver
from .camera_frames import FrameError, stored_frame
from .conversions import read_tool_pose, stamp_to_ns
from .color_source import ColorSource
from .diagnostics import Diagnostics, ThrottledWarner
from .epoch_admission import EpochAdmission
from .mask_projector_params import MASK_PROJECTOR_PARAMS, observer_config, reference_rois
from .mask_scene_inputs import SceneInputs
from .mask_step_output import MaskStepOutput
from .params import declare_parameters, width_joint
from .qos import action_qos, input_qos, reliable_qos, subscribe_latched
from .runtime import create_wall_timer, run_node, watch_clock_jumps


class MaskProjectorNode(SceneInputs, MaskStepOutput, EpochAdmission, Node):
    def __init__(self):
        super().__init__("mask_projector_node")
        self.p = declare_parameters(self, MASK_PROJECTOR_PARAMS)
        self.diag = Diagnostics(self, counters=("received", "dropped", "repaired", "rejected", "steps",
                                                "invalid_steps", "episode_resets", "stale", "clock_jumps",
                                                "missed_starts", "color_ignored", "joint_states_without_width"))
        self.warn = ThrottledWarner(self)
        self._clock_jumps = watch_clock_jumps(self, self.diag)
        nb = int(self.p.frame_buffer)
        self.color = StampedBuffer(nb)
        self.depth = StampedBuffer(nb)
        # 60 s at 100 Hz: the tool pose at grasp onset is looked up when the first step after it
        # is processed, which at max-rate replay can be many seconds of poses later
        self.gripper = StampedBuffer(6000)
        self.widths = StampedBuffer(6000)   # measured finger openings (m), 60 s at 100 Hz
        self.K = None
        self.cam_size = None
        self.cam_frame = ""
        self.T_world_cam = None
        self.fit = None
        self.fit_stamp = None
        self.tracker = EpisodeTracker(num_steps=int(self.p.num_steps))
        self.prev_episode_end_ns = None   # a superquadric for the new episode is stamped after this
        self.episode_wall = None
        self.pending: deque = deque()
        # a step waits until every stream has passed t_k, and gives a stream up only when it
        # went quiet (a backlog of queued messages at max-rate replay is not a dead stream)
        self.gate = StepGate(self.STEP_STREAMS, float(self.p.step_timeout_s),
                             stream_timeout_s={"action": float(self.p.action_wait_s)}, optional=("joint_states",))
        self._init_epochs(EpisodeEpochs(max_held=4 * nb + 20000))
        self.fit_wall = None              # when self.fit arrived (wall)
        self.observer_wall = None         # when this episode's observer was built from self.fit
        self.next_fit = None              # a superquadric that arrived while the old epoch drained
        self.cfg = observer_config(self.p)
        self.width_joint = width_joint(self.p)
        for problem in reference_rois(self.p)[2]:
            self.get_logger().error(problem)
        self._new_episode_state()

        self.pub_mask = self.create_publisher(Image, "/object/mask", reliable_qos(10))
        self.pub_obs = self.create_publisher(VisualObservation, "/cmlf/visual_obs", reliable_qos(100))
        sq = input_qos(bool(self.p.reliable_inputs), int(self.p.qos_depth))
        self.color_source = ColorSource(self, str(self.p.color_source),
                                        {"raw": self.p.color_topic, "compressed": self.p.compressed_topic},
                                        self.diag, self.warn)
        if self.color_source.subscribes("raw"):
            self.create_subscription(Image, self.p.color_topic, self.on_color, sq, raw=True)
        if self.color_source.subscribes("compressed"):
            self.create_subscription(CompressedImage, self.p.compressed_topic, self.on_compressed, sq, raw=True)
        self.create_subscription(Image, self.p.depth_topic, self.on_depth, sq, raw=True)
        subscribe_latched(self, CameraInfo, self.p.camera_info_topic, self.on_info)
        subscribe_latched(self, PoseStamped, self.p.camera_pose_topic, self.on_cam_pose)
        subscribe_latched(self, Superquadric, self.p.superquadric_topic, self.on_superquadric)
        self.create_subscription(PoseStamped, self.p.gripper_pose_topic, self.on_gripper,
                                 input_qos(bool(self.p.reliable_inputs), 2000), raw=True)
        self.create_subscription(InteractionAction, self.p.action_topic, self.on_action,
                                 action_qos(bool(self.p.reliable_inputs)))
        self.create_subscription(JointState, self.p.joint_states_topic, self.on_joint_states,
                                 input_qos(bool(self.p.reliable_inputs), 2000))
        create_wall_timer(self, 0.05, self.on_timer)

    def _new_episode_state(self) -> None:
        self.observer: EpisodeVisualObserver | None = None
        self.episode_actions: list[tuple[int, int, float]] = []   # fed to the observer once it exists

    # ----------------------------------------------------------------- inputs
    def on_gripper(self, raw: bytes) -> None:
        got = read_tool_pose(raw, self.p.world_frame, self.diag, self.warn)
        if got is not None and self._admit("gripper", got[0], self.on_gripper, raw):
            self.gripper.add(*got)   # (7,); made a matrix only when a step looks it up
            self._arrived("gripper", got[0])

    def on_joint_states(self, msg: JointState) -> None:
        stamp, width = stamp_to_ns(msg.header.stamp), self.width_joint.width(msg.name, msg.position)
        if width is None:
            self.diag.inc("joint_states_without_width")
            self.warn.warn("width_joint", self.width_joint.missing_note(msg.name, self.p.joint_states_topic))
        elif self._admit("joint_states", stamp, self.on_joint_states, msg):
            self.widths.add(stamp, width)
            self._arrived("joint_states", stamp)

    def _check_frame(self, kind: str, frame_id: str) -> bool:
        if self.cam_frame and frame_id and frame_id != self.cam_frame:
            self.diag.inc("rejected")
            self.warn.warn(f"frame_{kind}", f"{kind} frame_id '{frame_id}' != camera_info frame "
                                            f"'{self.cam_frame}': frame ignored")
            return False
        return True

    def _add_frame(self, kind: str, stream: str, stamp_ns: int, frame_id: str, value) -> None:
        """Keep a (still serialized) frame of `stream` ("color" / "depth") if its frame_id is the
        camera's, count an eviction from a full buffer, then process what became due."""
        if not self._check_frame(kind, frame_id):
            return
        if not self._admit(stream, stamp_ns, lambda: self._add_frame(kind, stream, stamp_ns, frame_id, value)):
            return
        if (self.color if stream == "color" else self.depth).add(stamp_ns, value):
            self.diag.inc("dropped")
            self.warn.warn(f"full_{stream}", f"{stream} frame buffer full ({self.p.frame_buffer} frames, no step "
                                             f"due yet: is /gripper/action arriving?): oldest frame dropped")
        self._arrived(stream, stamp_ns)
        self._process()

    def _on_frame(self, kind: str, raw: bytes) -> None:
        """An arriving frame of `kind` ("color", "compressed color", "depth"), still serialized."""
        self.diag.inc("received")
        try:
            stamp, frame_id, value = stored_frame(kind, raw)
        except FrameError as e:
            self.diag.inc("rejected")
            self.warn.warn(e.key, str(e))
            return
        if kind != "depth" and not self.color_source.accept("raw" if kind == "color" else "compressed"):
            return
        self._add_frame(kind, "depth" if kind == "depth" else "color", stamp, frame_id, value)

    def on_color(self, raw: bytes) -> None:
        self._on_frame("color", raw)

    def on_compressed(self, raw: bytes) -> None:
        self._on_frame("compressed color", raw)

    def on_depth(self, raw: bytes) -> None:
        self._on_frame("depth", raw)

    def on_action(self, msg: InteractionAction) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        if not self._admit("action", stamp, self.on_action, msg):
            return
        phase = int(msg.phase)
        self._arrived("action", stamp)
        was_active = self.tracker.active
        self._check_start(phase, stamp)
        ev, ended = self.tracker.on_action(stamp, phase)
        self._enqueue(ended)
        if ev == "end" or (ev == "start" and was_active):
            self.prev_episode_end_ns = stamp
        if ev == "start":
            self._flush_pending(force=True)
            self._new_episode_state()
            self.episode_wall = time.monotonic()
            self.get_logger().info(f"episode {self.tracker.episode}: t0 = {stamp} ns")
        if self.tracker.active:
            self.episode_actions.append((stamp, phase, float(msg.gripper_width)))
            if self.observer is not None:
                self.observer.on_action(stamp, phase, float(msg.gripper_width))
        self._process()

    def _arrived(self, stream: str, stamp: int) -> None:
        self.gate.arrived(stream, stamp, time.monotonic())

    def on_timer(self) -> None:
        self._process(timer=True)

    # ----------------------------------------------------------------- episode epochs
    def _new_epoch_message(self, stream: str, stamp_ns: int) -> None:
        if stream not in self.gate.moved_on:
            self.gate.move_on(stream, time.monotonic())
            self.get_logger().info(f"{stream} stream went back in time (stamp {stamp_ns} ns): a new episode epoch; "
                                   f"finishing the current episode first")
            if stream == "action" and self.tracker.active:
                # the old episode gets no more actions: every step up to its last one is due
                _, ended = self.tracker.on_action(self.gate.newest.get("action", stamp_ns), InteractionAction.IDLE)
                self._enqueue(ended)

    def _after_hold(self) -> None:
        self._process()

    def _episode_out(self) -> bool:
        """No step left to emit and no step to come."""
        return not self.pending and not self.tracker.active

    def _after_advance(self) -> None:
        self._process()

    def _reset_epoch(self) -> str:
        """Nothing of the finished epoch carries over: frames, poses, widths, gate, superquadric."""
        self.color.clear()
        self.depth.clear()
        self.gripper.clear()
        self.widths.clear()
        self.gate.reset()
        self.prev_episode_end_ns = None
        self.episode_wall = None
        if self.next_fit is not None:
            self.fit, self.fit_stamp, self.fit_wall = self.next_fit
        elif self.fit is not None and self.observer_wall is not None and self.fit_wall <= self.observer_wall:
            self.fit = self.fit_stamp = self.fit_wall = None   # the finished episode's: not this one's
        self.next_fit = None
        self.observer_wall = None
        self._new_episode_state()
        return f"frames, poses, step grid and superquadric ({'a new' if self.fit is not None else 'none'} yet)"

    # ----------------------------------------------------------------- steps
    def _enqueue(self, steps) -> None:
        now = time.monotonic()
        for k, t_k in steps:
            self.pending.append((k, t_k, now))

    # every stream a step needs must have passed t_k (depth, actions, gripper pose and joint
    # states too: at max-rate replay topics arrive out of step with each other)
    STEP_STREAMS = ("color", "depth", "action", "gripper", "joint_states")

    def _process(self, timer: bool = False) -> None:
        self._process_steps()
        self._maybe_advance()

    def _process_steps(self) -> None:
        nc = self.gate.newest.get("color") if "color" not in self.gate.moved_on else None
        if nc is not None and self.tracker.active:
            self._enqueue(self.tracker.due_steps(nc))
        if not self.pending and not self.tracker.active and "action" in self.gate.newest:
            # Between episodes: the next t0 is after the newest (IDLE) action, so frames older
            # than that minus the frame age window can never be used.
            horizon = self.gate.newest["action"] - int(float(self.p.max_frame_age_s) * NS_PER_S)
            self.color.drop_before(horizon)
            self.depth.drop_before(horizon)
        if self.pending and self.observer is None and not self._superquadric_ready():
            return
        now = time.monotonic()
        self.gate.timeout_s = float(self.p.step_timeout_s)
        while self.pending:
            k, t_k, since = self.pending[0]
            # every stream a step needs has passed t_k, or went quiet (core.step_gate)
            if not self.gate.releasable(t_k, since, now):
                return
            self.pending.popleft()
            self._emit(k, t_k)
            # frames older than the next step's age window can never be used again
            horizon = t_k + NS_PER_S // 3 - int(float(self.p.max_frame_age_s) * NS_PER_S)
            self.color.drop_before(horizon)
            self.depth.drop_before(horizon)

    def _flush_pending(self, force: bool) -> None:
        while self.pending:
            k, t_k, _ = self.pending.popleft()
            self._emit(k, t_k)


def main(args=None):
    return run_node(MaskProjectorNode, args, executor="events")


if __name__ == "__main__":
    raise SystemExit(main())
