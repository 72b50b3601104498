"""The visual observation of one filter step, for the mask projector AND the dataset builder.

One class holds every choice between camera frames and ``VisualObservation``, so the
node (fed message by message) and the offline builder (fed whole arrays) produce the
same numbers:

* the superquadric as it travels in ``cmlf_msgs/Superquadric`` (:func:`as_published`);
* a fixed square crop per episode (``visual_preproc.crop_for_episode``);
* the object pose at t_k (``mask_projection.ObjectPoseTracker``): the initial fit until
  grasp onset (first action with phase >= GRASP), then rigidly attached to the tool pose
  at or before t_k, frozen when the fingers open in PLACE (``core.release_detector``: the
  action's width, the measured one of /gripper/joint_states where the action is stale);
* the frame for t_k: the latest color frame at or before t_k and newer than
  t_k - ``max_frame_age_s``; depth likewise (missing depth: zero channel, unrefined mask);
* while the object is held (grasp onset to release) and depth is there: the attached pose
  corrected for in-grasp slip (``inhand_pose.refine_slip``, tracked from step to step), and
  the mask pixels on the fingers dropped (``inhand_pose.drop_finger_pixels``), both with the
  finger opening at t_k of that same rule;
* the mask: ``mask_projection.object_mask`` (projected silhouette + depth refinement), through
  the camera_info's K with its principal point registered to the camera's pixels
  (``mask_registration``: the image shift that puts the rendered superquadric on the measured
  depth, scored on the frames before grasp onset), which also serves the finger footprint and
  the slip points.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .geometry import matrix_to_pose, pose_to_matrix
from .inhand_pose import FingerGeometry, SlipCorrection, SlipRefineConfig, drop_finger_pixels, refine_slip, slip_points
from .mask_projection import ObjectPoseTracker, render_depth_roi, object_mask
from .mask_registration import MAX_SHIFT_PX, MaskRegistration, shifted_k
from .measured_action import MeasuredActionConfig, StampedLookup
from .release_detector import ReleaseDetector
from .scene_reference import SceneReferenceConfig
from .step_grid import NS_PER_S
from .superquadric import SuperquadricFit, fit_superquadric
from .visual_preproc import CropSpec, VisualObs, crop_for_episode, invalid_observation, make_visual_observation



@dataclass(frozen=True)
class VisualObserverConfig:
    """Defaults of the mask projector's parameters (config/frontend.yaml)."""

    crop_size_px: int = 240            # side of the fixed square crop (pixels)
    lift_margin_m: float = 0.12        # crop centred this much / 2 above the initial object centre (m)
    dilate_px: int = 1                 # mask dilation (pixels)
    refine_with_depth: bool = True     # depth-consistency refinement of the projected mask
    margin_front_m: float = 0.005      # occluder threshold in front of the rendered surface (m)
    margin_back_m: float = 0.015       # background threshold behind it (m)
    release_open_margin_m: float = 0.003   # finger opening in PLACE that releases the object (m)
    max_frame_age_s: float = 1.0 / 3.0     # frames older than this before t_k are not used (s)
    min_coverage: float = 1e-3         # mask coverage of the crop below which the observation is invalid
    refine_slip: bool = True           # correct the attached pose for in-grasp slip from depth
    drop_finger_pixels: bool = True    # drop mask pixels whose depth puts them on a finger
    finger_margin_m: float = 0.002     # margin of the finger footprint test (m)
    finger_half_width_x_m: float = FingerGeometry.half_width_x   # finger footprint in the tool frame (m)
    finger_z_min_m: float = FingerGeometry.z_min
    finger_z_max_m: float = FingerGeometry.z_max
    table_z_m: float = 0.0             # support plane height (world z, m)
    # scene references for texture (core.scene_reference): (x, y, w, h) image fractions, () = off
    reference_low_roi: tuple[float, ...] = SceneReferenceConfig.low_roi
    reference_high_roi: tuple[float, ...] = SceneReferenceConfig.high_roi
    # largest principal point error registered against the depth image (px, core.mask_registration); 0 = off
    register_max_shift_px: int = MAX_SHIFT_PX


def as_published(fit: SuperquadricFit) -> SuperquadricFit:
    """The fit exactly as a consumer of /object/superquadric reconstructs it (pose through a
    quaternion, float64 fields, no primitive details), so offline and node agree bit for bit."""
    return SuperquadricFit(scale=np.array([float(v) for v in fit.scale]),
                           epsilon=np.array([float(v) for v in fit.epsilon]),
                           T_world_obj=pose_to_matrix(matrix_to_pose(fit.T_world_obj)),
                           rmse=float(fit.rmse), num_points=int(fit.num_points), shape_class=str(fit.shape_class))


SUPERQUADRIC_MAX_POINTS = 3000   # points subsampled for the fit (superquadric_node parameter max_points)


def fit_exploration_clouds(clouds: list[np.ndarray], table_z: float = 0.0, seed: int = 0,
                           max_points: int = SUPERQUADRIC_MAX_POINTS) -> SuperquadricFit:
    """The superquadric of one exploration phase: all views (world frame, in stamp order)
    stacked, fitted with a fixed seed, returned :func:`as_published`. Raises ValueError when
    the points do not support a fit."""
    pts = np.concatenate([np.asarray(p, np.float64).reshape(-1, 3) for p in clouds]) if clouds else np.zeros((0, 3))
    return as_published(fit_superquadric(pts, table_z=table_z, rng=int(seed), max_points=int(max_points)))


Lookup = Callable[[int], "tuple[int, object] | None"]   # t_ns -> (stamp, value) latest at or before t


class EpisodeObjectPose:
    """World <- object pose through one episode, from the stamped actions, measured widths and
    tool poses (docs/design.md §6): the fitted pose until grasp onset (first action with phase
    >= GRASP), then rigidly attached to the tool, frozen where the tool left it once the fingers
    open in PLACE (``core.release_detector``: the opening > its minimum since grasp +
    `open_margin_m`, measured where the action is stale). The mask projector, the dataset
    builder and the filter node's published pose all use this one rule."""

    def __init__(self, T_world_obj0: np.ndarray, open_margin_m: float = 0.003,
                 widths: StampedLookup | None = None, cfg: MeasuredActionConfig = MeasuredActionConfig()):
        self.T_world_obj0 = np.asarray(T_world_obj0, np.float64)
        self.open_margin_m = float(open_margin_m)
        self.tracker = ObjectPoseTracker(self.T_world_obj0)
        self.grip = ReleaseDetector(self.open_margin_m, widths, cfg)

    @property
    def grasp_ns(self) -> int | None:
        return self.grip.grasp_ns

    @property
    def release_ns(self) -> int | None:
        """The release found so far (up to the latest instant asked about)."""
        return self.grip.release_ns

    def on_action(self, stamp_ns: int, phase: int, gripper_width: float) -> None:
        """Every action of the episode, in stamp order (ReleaseDetector.on_action)."""
        self.grip.on_action(stamp_ns, phase, gripper_width)

    def held(self, t_ns: int) -> bool:
        """Between grasp onset and release (the fingers are around the object)."""
        return self.grip.held(t_ns)

    def held_s(self, t_ns: int) -> float:
        """Seconds the object has been held (grasp onset to t_ns, or to the release): 0 before grasp."""
        return self.grip.held_s(t_ns)

    def pose(self, t_ns: int, tool_pose: Lookup) -> np.ndarray:
        """World <- object at t_ns; `tool_pose(t)` gives the latest (stamp, 4x4 T_world_tool) <= t.
        Call in non-decreasing t_ns (the grasp and release poses are captured once)."""
        tr = self.tracker
        self.grip.advance(t_ns)
        if self.grasp_ns is not None and t_ns >= self.grasp_ns and not tr.grasped:
            at = tool_pose(self.grasp_ns)
            if at is not None:
                tr.grasp(at[1])
        if self.release_ns is not None and t_ns >= self.release_ns and tr.grasped and not tr.released:
            at = tool_pose(self.release_ns)
            if at is not None:
                tr.release(at[1])
        now = tool_pose(t_ns)
        return tr.pose(now[1] if now is not None else None)


class EpisodeVisualObserver:
    """Per-episode state of the visual pipeline (see the module docstring).

    Feed every /gripper/action with :meth:`on_action` (in stamp order, as recorded), then call
    :meth:`observe` for each step k in order, once every stream has passed t_k. `widths`: the
    measured finger openings (m) by stamp (/gripper/joint_states; None: the rig has none).
    """

    def __init__(self, fit: SuperquadricFit, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int,
                 cfg: VisualObserverConfig = VisualObserverConfig(), widths: StampedLookup | None = None):
        self.fit = fit
        self.K = np.asarray(K, np.float64).reshape(3, 3)
        self.T_world_cam = np.asarray(T_world_cam, np.float64)
        self.width, self.height = int(width), int(height)
        self.cfg = cfg
        self.crop: CropSpec = crop_for_episode(fit.T_world_obj, self.K, self.T_world_cam, self.width, self.height,
                                               size_px=int(cfg.crop_size_px), lift_margin_m=float(cfg.lift_margin_m))
        self.pose_track = EpisodeObjectPose(fit.T_world_obj, open_margin_m=float(cfg.release_open_margin_m),
                                            widths=widths)
        self.slip_cfg = SlipRefineConfig()
        self.fingers = FingerGeometry(float(cfg.finger_half_width_x_m), float(cfg.finger_z_min_m),
                                      float(cfg.finger_z_max_m))
        self.slip = SlipCorrection()
        self.slip_rms_m = float("nan")           # residual of the last slip update (m)
        self._frozen: np.ndarray | None = None   # slip-corrected pose left at the release
        self.registration = MaskRegistration(self.K, self.T_world_cam, float(cfg.table_z_m),
                                             int(cfg.register_max_shift_px)) if cfg.register_max_shift_px > 0 else None
        self.K_image = self.K                    # the K that projects onto the colour pixels (registered)

    def on_action(self, stamp_ns: int, phase: int, gripper_width: float) -> None:
        """Every /gripper/action of the episode, in stamp order (see EpisodeObjectPose)."""
        self.pose_track.on_action(stamp_ns, phase, gripper_width)

    def gripper_width(self, t_ns: int) -> float | None:
        """Finger opening (m) at t_ns: the latest action's width, the measured one where that
        action is stale (ReleaseDetector.width_at); None before any action."""
        return self.pose_track.grip.width_at(t_ns)

    def held(self, t_ns: int) -> bool:
        """Between grasp onset and release (EpisodeObjectPose.held)."""
        return self.pose_track.held(t_ns)

    def object_pose(self, t_ns: int, tool_pose: Lookup) -> np.ndarray:
        """World <- object at t_ns: EpisodeObjectPose.pose, with the slip correction tracked so far
        while held and where the tool left it after the release."""
        T = self.pose_track.pose(t_ns, tool_pose)
        tr = self.pose_track.tracker
        if not self.cfg.refine_slip or tr.attachment is None:
            return T
        if tr.released:
            if self._frozen is None:
                at = tool_pose(self.pose_track.release_ns)
                self._frozen = self.slip.apply(at[1], tr.attachment.T_tool_obj) if at is not None else T
            return self._frozen
        now = tool_pose(t_ns)
        return self.slip.apply(now[1], tr.attachment.T_tool_obj) if now is not None else T

    def _update_slip(self, depth: np.ndarray, T_world_tool: np.ndarray, width: float) -> None:
        """One slip update from the depth image, with the tool pose and finger opening at t_k."""
        tr = self.pose_track.tracker
        if tr.attachment is None or tr.released:
            return
        T_pred = self.slip.apply(T_world_tool, tr.attachment.T_tool_obj)
        pts = slip_points(self.fit, T_pred, T_world_tool, depth, self.K_image, self.T_world_cam, width, self.slip_cfg,
                          table_z=float(self.cfg.table_z_m), geom=self.fingers)
        self.slip, self.slip_rms_m = refine_slip(self.fit, tr.attachment.T_tool_obj, pts, self.slip, self.slip_cfg)

    def observe(self, t_k_ns: int, color: tuple[int, np.ndarray] | None, depth: tuple[int, np.ndarray] | None,
                tool_pose: Lookup) -> tuple[VisualObs, np.ndarray | None, str]:
        """Observation for step t_k from the latest color / depth (stamp, array) at or before t_k.

        color: (H, W, 3) uint8 RGB; depth: (H, W) float32 metres (NaN = no return).
        Returns (observation, full-resolution mask or None, status: "ok", "no_frame", "no_depth").
        """
        max_age = int(self.cfg.max_frame_age_s * NS_PER_S)
        if color is None or color[0] <= t_k_ns - max_age:
            return invalid_observation(self.crop), None, "no_frame"
        rgb = color[1]
        d = depth[1] if depth is not None and depth[0] > t_k_ns - max_age else None
        T_wo = self.object_pose(t_k_ns, tool_pose)   # also captures the attachment at grasp onset
        c = self.cfg
        now, width = tool_pose(t_k_ns), self.gripper_width(t_k_ns)
        # the in-hand steps need depth, the tool pose and the finger opening at t_k
        in_hand = self.held(t_k_ns) and d is not None and now is not None and width is not None
        grasp = self.pose_track.grasp_ns
        if self.registration is not None and d is not None and (grasp is None or t_k_ns < grasp):
            self.registration.add(d, render_depth_roi(self.fit, T_wo, self.K, self.T_world_cam, self.width,
                                                       self.height, 3000))
            self.K_image = shifted_k(self.K, self.registration.shift)
        if in_hand and c.refine_slip:
            self._update_slip(d, now[1], width)
            T_wo = self.object_pose(t_k_ns, tool_pose)
        mask = object_mask(self.fit, T_wo, self.K_image, self.T_world_cam, self.width, self.height, d,
                           dilate_px=int(c.dilate_px), refine=bool(c.refine_with_depth),
                           margin_front=float(c.margin_front_m), margin_back=float(c.margin_back_m))
        if in_hand and c.drop_finger_pixels:
            mask = drop_finger_pixels(mask, d, self.K_image, self.T_world_cam, now[1], width, self.fingers,
                                      float(c.finger_margin_m))
        depth_for_obs = d if d is not None else np.full((self.height, self.width), np.nan, np.float32)
        obs = make_visual_observation(rgb, depth_for_obs, mask, self.crop, min_coverage=float(c.min_coverage),
                                      reference=SceneReferenceConfig(tuple(c.reference_low_roi),
                                                                     tuple(c.reference_high_roi)))
        return obs, mask, "ok" if d is not None else "no_depth"
