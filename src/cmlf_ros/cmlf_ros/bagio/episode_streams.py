"""The decoded streams of one episode bag, message by message (:class:`EpisodeStreams`, used by
:func:`.episode_reader.read_episode_checked`): frames, clouds, poses, the measured width, actions,
the raw tactile messages (decoded per sensor afterwards), the camera and the ground truth."""
from __future__ import annotations

import numpy as np

from ..core.geometry import pose_to_matrix
from ..core.width_joint import WidthJoint
from .frames import FrameStore, cloud_xyz, decode_color, decode_depth
from .reader import BagReader

DEPTH_TOPIC = "/camera/depth/image_raw"
GROUND_TRUTH_TOPIC = "/ground_truth/object_properties"
JOINT_STATES_TOPIC = "/gripper/joint_states"


def header_ns(header) -> int:
    """A std_msgs/Header's stamp in ns."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def pose7(p) -> np.ndarray:
    """(7,) [x y z qx qy qz qw] of a geometry_msgs/Pose."""
    return np.array([p.position.x, p.position.y, p.position.z,
                     p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w])


def ground_truth(msg) -> dict[str, float]:
    """name -> mean (SI) of a cmlf_msgs/ObjectProperties."""
    return {p.name: float(p.mean) for p in msg.properties}


class EpisodeStreams:
    """The decoded streams of an episode bag, filled message by message (:meth:`add`). A
    message is decoded completely before anything is stored, so one that fails leaves no
    trace."""

    def __init__(self, bag: BagReader, color_topic: str, depth_topic: str = DEPTH_TOPIC,
                 width_joint: WidthJoint | None = None):
        self.color_topic = color_topic
        self.width_joint = width_joint or WidthJoint()
        self.joint_states = 0
        self.joint_names_without_width: list[str] | None = None   # of the first message without the width
        self.colors = FrameStore(color_topic, bag.topics[color_topic].count)
        self.depths = FrameStore(depth_topic, bag.topics[depth_topic].count)
        self.clouds: list[tuple[int, np.ndarray]] = []
        self.grip_t: list[int] = []
        self.grip: list[np.ndarray] = []
        self.width_t: list[int] = []
        self.width_m: list[float] = []
        self.act_t: list[int] = []
        self.act: list[list[float]] = []
        self.phase: list[int] = []
        self.mocap_t: list[int] = []
        self.mocap: list[np.ndarray] = []
        self.tac_raw: dict[str, list[bytes]] = {"left": [], "right": []}
        self.K: np.ndarray | None = None
        self.T_world_cam: np.ndarray | None = None
        self.width = self.height = 0
        self.cam_frame = "camera_color_optical_frame"
        self.props: dict[str, float] = {}

    def add(self, topic: str, msg, msgtype: str) -> None:
        if topic == self.color_topic:
            self.colors.add(header_ns(msg.header), decode_color(msg, msgtype))
            self.cam_frame = msg.header.frame_id or self.cam_frame
        elif topic == DEPTH_TOPIC:
            self.depths.add(header_ns(msg.header), decode_depth(msg))
        elif topic == "/camera/color/camera_info":
            self.K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
            self.width, self.height = int(msg.width), int(msg.height)
        elif topic == "/camera/pose":
            self.T_world_cam = pose_to_matrix(pose7(msg.pose))
        elif topic == "/camera/points":
            self.clouds.append((header_ns(msg.header), cloud_xyz(msg)))
        elif topic == "/gripper/pose":
            t, pose = header_ns(msg.header), pose7(msg.pose)
            self.grip_t.append(t)
            self.grip.append(pose)
        elif topic == JOINT_STATES_TOPIC:
            self.joint_states += 1
            w = self.width_joint.width(msg.name, msg.position)
            if w is not None:
                self.width_t.append(header_ns(msg.header))
                self.width_m.append(w)
            elif self.joint_names_without_width is None:   # no width in it: said in the notes
                self.joint_names_without_width = list(msg.name)
        elif topic == "/gripper/action":
            t, a = header_ns(msg.header), [msg.gripper_width, msg.lift_velocity, msg.rotation_velocity]
            self.act_t.append(t)
            self.act.append(a)
            self.phase.append(int(msg.phase))
        elif topic == "/mocap/object_pose":
            t, pose = header_ns(msg.header), pose7(msg.pose)
            self.mocap_t.append(t)
            self.mocap.append(pose)
        elif topic == GROUND_TRUTH_TOPIC:
            self.props = ground_truth(msg)

    def width_note(self) -> str | None:
        """The messages of /gripper/joint_states that carried no width, or None if every one did."""
        missing = self.joint_states - len(self.width_t)
        if not missing:
            return None
        note = self.width_joint.missing_note(self.joint_names_without_width or [], JOINT_STATES_TOPIC)
        return f"{note} ({missing} of {self.joint_states} messages)"
