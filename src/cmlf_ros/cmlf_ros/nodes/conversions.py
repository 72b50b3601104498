"""Stamps, poses and superquadrics between ROS messages and numpy / core types."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import Pose, PoseStamped

from cmlf_msgs.msg import Superquadric

from ..core.geometry import matrix_to_pose, pose_to_matrix

if TYPE_CHECKING:
    from ..core.superquadric import SuperquadricFit
    from .diagnostics import Diagnostics, ThrottledWarner

NS_PER_S = 1_000_000_000


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time (or rclpy Time) -> int nanoseconds."""
    if hasattr(stamp, "nanoseconds"):
        return int(stamp.nanoseconds)
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> TimeMsg:
    ns = int(ns)
    sec, nsec = divmod(ns, NS_PER_S)
    return TimeMsg(sec=int(sec), nanosec=int(nsec))


def read_tool_pose(raw: bytes, world_frame: str, diag: "Diagnostics", warn: "ThrottledWarner"):
    """Serialized /gripper/pose (PoseStamped) -> (stamp ns, [x y z qx qy qz qw] (7,)), or None
    after counting it rejected and warning (unreadable, or not in `world_frame`)."""
    from .. import cdr

    try:
        stamp, frame, pose = cdr.pose_stamped(raw)
    except cdr.CdrError as e:
        diag.inc("rejected")
        warn.warn("gripdec", f"/gripper/pose unreadable: {e}")
        return None
    if frame and frame != world_frame:
        diag.inc("rejected")
        warn.warn("gripframe", f"/gripper/pose frame_id '{frame}' != '{world_frame}'")
        return None
    bad = pose_problem(pose)
    if bad:
        diag.inc("rejected")
        warn.warn("gripvalue", f"/gripper/pose stamped {stamp} ns rejected: {bad}")
        return None
    return stamp, pose


def pose_problem(pose7) -> str:
    """Why a [x y z qx qy qz qw] pose cannot be used ("" if it can): a non-finite value, or a
    quaternion of (near) zero length, which is no rotation. A non-unit quaternion is normalised
    where it is turned into a matrix."""
    x, y, z, qx, qy, qz, qw = (float(v) for v in pose7)
    if not all(math.isfinite(v) for v in (x, y, z, qx, qy, qz, qw)):
        return f"non-finite value in position ({x}, {y}, {z}) / quaternion ({qx}, {qy}, {qz}, {qw})"
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if n < 1e-6:
        return f"quaternion ({qx}, {qy}, {qz}, {qw}) has length {n:.3g}, not a rotation"
    return ""


def pose_msg_problem(pose: Pose) -> str:
    """pose_problem of a geometry_msgs/Pose."""
    p, q = pose.position, pose.orientation
    return pose_problem((p.x, p.y, p.z, q.x, q.y, q.z, q.w))


def tool_pose_at(poses, t_ns: int):
    """(stamp, 4x4 T_world_tool) of the latest pose at or before t_ns in a StampedBuffer of
    read_tool_pose's (7,) poses, or None: the lookup core.visual_observer expects."""
    got = poses.at_or_before(t_ns)
    return None if got is None else (got[0], pose_to_matrix(got[1]))


def pose_msg_to_matrix(pose: Pose) -> np.ndarray:
    p, q = pose.position, pose.orientation
    return pose_to_matrix(np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w]))


def pose_stamped_to_matrix(msg: PoseStamped) -> np.ndarray:
    """geometry_msgs/PoseStamped (frame <- child) -> (4, 4)."""
    return pose_msg_to_matrix(msg.pose)


def matrix_to_pose_msg(T: np.ndarray) -> Pose:
    v = matrix_to_pose(T)
    m = Pose()
    m.position.x, m.position.y, m.position.z = float(v[0]), float(v[1]), float(v[2])
    m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = (float(x) for x in v[3:7])
    return m


def matrix_to_pose_stamped(T: np.ndarray, stamp_ns: int, frame_id: str) -> PoseStamped:
    m = PoseStamped()
    m.header.stamp = ns_to_stamp(stamp_ns)
    m.header.frame_id = frame_id
    m.pose = matrix_to_pose_msg(T)
    return m


def fit_to_msg(fit: SuperquadricFit, stamp_ns: int, frame_id: str) -> Superquadric:
    """core SuperquadricFit -> cmlf_msgs/Superquadric (what superquadric_node publishes)."""
    m = Superquadric()
    m.header.stamp = ns_to_stamp(stamp_ns)
    m.header.frame_id = frame_id
    m.a1, m.a2, m.a3 = (float(v) for v in fit.scale)
    m.epsilon1, m.epsilon2 = (float(v) for v in fit.epsilon)
    m.pose = matrix_to_pose_msg(fit.T_world_obj)
    m.fit_rmse = float(fit.rmse)
    m.num_points = int(fit.num_points)
    m.shape_class = fit.shape_class
    return m


def msg_to_fit(m: Superquadric) -> SuperquadricFit:
    """cmlf_msgs/Superquadric -> core SuperquadricFit (for consumers such as the mask projector)."""
    from ..core.superquadric import SuperquadricFit

    return SuperquadricFit(scale=np.array([m.a1, m.a2, m.a3]), epsilon=np.array([m.epsilon1, m.epsilon2]),
                           T_world_obj=pose_msg_to_matrix(m.pose), rmse=float(m.fit_rmse),
                           num_points=int(m.num_points), shape_class=str(m.shape_class))
