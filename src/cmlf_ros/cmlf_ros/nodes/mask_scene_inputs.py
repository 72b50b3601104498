"""The camera model and the superquadric of the mask projector (``nodes.mask_projector_node``):
camera_info, the camera's world pose and the fit, each checked before it is used, and when the
episode's fit is there (or waited for long enough)."""
from __future__ import annotations

import time

import numpy as np
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo

from cmlf_msgs.msg import Superquadric

from .conversions import msg_to_fit, pose_msg_problem, pose_stamped_to_matrix, stamp_to_ns


class SceneInputs:
    """Mixin of the mask projector: sets ``K``, ``cam_size``, ``cam_frame``, ``T_world_cam`` and
    the fit (``fit``, ``fit_stamp``, ``fit_wall``; ``next_fit`` while an old epoch drains). Needs
    ``p``, ``diag``, ``warn``, ``epochs``, ``prev_episode_end_ns`` and ``episode_wall``."""

    def on_info(self, msg: CameraInfo) -> None:
        K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
        if K[0, 0] <= 0 or K[1, 1] <= 0 or msg.width == 0 or msg.height == 0:
            self.diag.inc("rejected")
            self.warn.warn("info", f"camera_info unusable (fx={K[0, 0]}, fy={K[1, 1]}, {msg.width}x{msg.height})")
            return
        self.K = K
        self.cam_size = (int(msg.width), int(msg.height))
        self.cam_frame = msg.header.frame_id

    def _world_pose_problem(self, msg: PoseStamped | Superquadric) -> tuple[str, str] | None:
        """(warning key, what is wrong) when `msg` is not a finite pose in the world frame."""
        if msg.header.frame_id and msg.header.frame_id != self.p.world_frame:
            return "frame", f"frame_id '{msg.header.frame_id}' != world_frame '{self.p.world_frame}'"
        bad = pose_msg_problem(msg.pose)
        return ("value", bad) if bad else None

    def on_cam_pose(self, msg: PoseStamped) -> None:
        bad = self._world_pose_problem(msg)
        if bad:
            self.diag.inc("rejected")
            self.warn.warn(f"campose_{bad[0]}", f"/camera/pose rejected: {bad[1]}; keeping the previous camera pose")
            return
        self.T_world_cam = pose_stamped_to_matrix(msg)

    def on_superquadric(self, msg: Superquadric) -> None:
        bad = self._world_pose_problem(msg)
        if bad:
            self.diag.inc("rejected")
            self.warn.warn(f"sq_{bad[0]}", f"superquadric rejected: {bad[1]}")
            return
        stamp = stamp_to_ns(msg.header.stamp)
        now = time.monotonic()
        if self.fit_wall is not None and stamp == self.fit_stamp and now - self.fit_wall < 1.0:
            return   # the same sample through the second (latched / volatile) subscription
        if self.epochs.pending:
            self.next_fit = (msg_to_fit(msg), stamp, now)   # for the episode epoch to come
            return
        self.fit = msg_to_fit(msg)
        self.fit_stamp = stamp
        self.fit_wall = now

    def _superquadric_ready(self) -> bool:
        """The episode's superquadric (stamped after the previous episode), camera_info and camera
        pose have arrived, or the wait timed out."""
        have_camera = self.K is not None and self.T_world_cam is not None
        if have_camera and self.fit is not None and (
                self.prev_episode_end_ns is None or self.fit_stamp > self.prev_episode_end_ns):
            return True
        # camera_info / camera pose (latched) can arrive after the first frames at max-rate replay
        return self.episode_wall is not None and time.monotonic() - self.episode_wall >= self.p.superquadric_timeout_s
