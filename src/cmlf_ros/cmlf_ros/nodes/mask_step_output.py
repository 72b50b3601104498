"""The mask projector's output per step (``nodes.mask_projector_node``): the episode's observer
(``core.visual_observer``) built once the camera and the fit are there, the step's frames
decoded, /object/mask and /cmlf/visual_obs published and the slip correction reported."""
from __future__ import annotations

import time

import numpy as np

from ..core.visual_observer import EpisodeVisualObserver
from ..core.visual_preproc import invalid_observation
from .arrays import numpy_to_image
from .camera_frames import FrameError, color_rgb, depth_m, visual_observation_msg
from .conversions import ns_to_stamp, tool_pose_at


class MaskStepOutput:
    """Mixin of the mask projector. Needs the camera and fit of :class:`SceneInputs`, ``cfg``
    (core.visual_observer.VisualObserverConfig), the stamped buffers ``color``, ``depth``,
    ``gripper`` and ``widths``, ``episode_actions``, ``observer`` and ``observer_wall`` (None
    until built here), ``pub_mask``, ``pub_obs``, ``p``, ``diag`` and ``warn``."""

    def _emit(self, k: int, t_k: int) -> None:
        obs, mask, frame_id = self._observe(k, t_k)
        stamp = ns_to_stamp(t_k)
        m = visual_observation_msg(obs, t_k, frame_id)
        if mask is not None and self.pub_mask.get_subscription_count() > 0:  # a full-size image: only when wanted
            self.pub_mask.publish(numpy_to_image(mask.astype(np.uint8) * 255, "mono8", stamp=stamp,
                                                 frame_id=frame_id))
        self.pub_obs.publish(m)
        self.diag.inc("steps")
        if not obs.valid:
            self.diag.inc("invalid_steps")
        self.diag.set_value("last_step", k)
        if self.observer is not None and self.cfg.refine_slip:
            sl = self.observer.slip
            self.diag.set_value("slip_mm", float(np.hypot(sl.tx, sl.tz) * 1e3))
            self.diag.set_value("slip_deg", float(np.degrees(sl.theta)))
            self.diag.set_value("slip_rms_mm", float(self.observer.slip_rms_m * 1e3))
        if self.observer is not None and self.observer.registration is not None:
            du, dv = self.observer.registration.shift
            self.diag.set_value("principal_point_shift_px", f"{du},{dv}")
            if (du, dv) != (0, 0):
                self.warn.warn("ppshift", f"step {k}: the object lies ({du}, {dv}) px from where camera_info "
                                          f"projects it in the depth image; masks are projected with the principal "
                                          f"point moved by that (register_max_shift_px; recalibrate the camera)")

    def _observe(self, k: int, t_k: int):
        frame_id = self.cam_frame or "camera_color_optical_frame"
        crop = self.observer.crop if self.observer is not None else None
        if self.K is None:
            self.warn.warn("noinfo", f"step {k}: no camera_info received yet on {self.p.camera_info_topic} "
                                     f"(camera_info_topic; realsense-ros: config/realsense.yaml): invalid observation")
            return invalid_observation(crop), None, frame_id
        if self.T_world_cam is None:
            self.warn.warn("nopose", f"step {k}: no /camera/pose received yet: invalid observation")
            return invalid_observation(crop), None, frame_id
        if self.fit is None:
            self.warn.warn("nosq", f"step {k}: no /object/superquadric received yet: invalid observation")
            return invalid_observation(crop), None, frame_id
        W, H = self.cam_size
        if self.observer is None:
            self.observer = EpisodeVisualObserver(self.fit, self.K, self.T_world_cam, W, H, self.cfg, self.widths)
            self.observer_wall = time.monotonic()
            for a in self.episode_actions:
                self.observer.on_action(*a)
        color = self._decoded(k, self.color.at_or_before(t_k), color_rgb, W, H)
        depth = self._decoded(k, self.depth.at_or_before(t_k), depth_m, W, H)
        obs, mask, status = self.observer.observe(t_k, color, depth, self._tool_pose)
        if status == "no_frame":
            self.diag.inc("dropped")
            self.warn.warn("noframe", f"step {k}: no usable color frame at or before t_k = {t_k} ns within "
                                      f"{self.p.max_frame_age_s:.3f} s: invalid observation")
        elif status == "no_depth":
            self.diag.inc("repaired")
            self.warn.warn("nodepth", f"step {k}: no usable depth frame; depth channel zero, mask unrefined")
        return obs, mask, frame_id

    def _decoded(self, k: int, got, decode, width: int, height: int):
        """(stamp, decoded frame) of a stored (stamp, frame), None if none or unusable (counted)."""
        if got is None:
            return None
        try:
            return got[0], decode(got[1], width, height)
        except FrameError as e:
            self.diag.inc("rejected")
            self.warn.warn(e.key, f"step {k}: {e}")
            return None

    def _tool_pose(self, t_ns: int):
        return tool_pose_at(self.gripper, t_ns)

