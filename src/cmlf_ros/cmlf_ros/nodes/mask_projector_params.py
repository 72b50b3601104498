"""The mask projector's parameters (``nodes.mask_projector_node``): their declarations and the
``core.visual_observer`` configuration made from them."""
from __future__ import annotations

from typing import Any

from ..core.scene_reference import validate_roi
from ..core.step_grid import NUM_STEPS
from ..core.visual_observer import VisualObserverConfig
from .params import RELIABLE_INPUTS_PARAM, WIDTH_JOINT_PARAMS, Param

MASK_PROJECTOR_PARAMS: dict[str, Param] = {
    "color_topic": Param("/camera/color/image_raw", "raw color images", read_only=True),
    "compressed_topic": Param("/camera/color/image_raw/compressed", "compressed color images", read_only=True),
    "color_source": Param("auto", "which color topic is used: raw, compressed, or auto (the first that "
                                  "delivers a frame; frames of the other are ignored and counted)",
                          read_only=True, additional_constraints="auto, raw or compressed"),
    "depth_topic": Param("/camera/depth/image_raw", "depth images (32FC1 m or 16UC1 mm)", read_only=True),
    "camera_info_topic": Param("/camera/color/camera_info", "camera intrinsics", read_only=True),
    "camera_pose_topic": Param("/camera/pose", "world <- camera optical frame", read_only=True),
    "superquadric_topic": Param("/object/superquadric", "fitted superquadric", read_only=True),
    "gripper_pose_topic": Param("/gripper/pose", "world <- tool", read_only=True),
    "action_topic": Param("/gripper/action", "gripper actions", read_only=True),
    "joint_states_topic": Param("/gripper/joint_states", "measured finger opening (sensor_msgs/JointState, "
                                                          "joints width_joints): the release and in-hand width "
                                                          "where the action is stale", read_only=True),
    **WIDTH_JOINT_PARAMS,
    "world_frame": Param("world", "frame of the camera pose, gripper pose and superquadric"),
    "crop_size_px": Param(240, "side of the fixed square crop (pixels, clamped to the image)", min=16, max=8192),
    "lift_margin_m": Param(0.12, "crop centred this much / 2 above the initial object centre (m)",
                           min=0.0, max=2.0),
    "dilate_px": Param(1, "mask dilation (pixels)", min=0, max=50),
    "refine_with_depth": Param(True, "depth-consistency refinement of the projected mask"),
    "margin_front_m": Param(0.005, "occluder threshold in front of the rendered surface (m)", min=0.0, max=1.0),
    "margin_back_m": Param(0.015, "background threshold behind the rendered surface (m)", min=0.0, max=1.0),
    "release_open_margin_m": Param(0.003, "finger opening in PLACE that releases the object (m)",
                                   min=0.0, max=0.1),
    "max_frame_age_s": Param(1.0 / 3.0, "a frame older than this before t_k is not used (s)", min=0.0, max=10.0),
    "step_timeout_s": Param(0.5, "process a step after this much wall time without newer frames (s)",
                            min=0.0, max=30.0),
    "action_wait_s": Param(0.05, "wait at most this long (wall, s) for a /gripper/action stamped at or "
                                 "after t_k before using the latest one before it (a controller that "
                                 "publishes only on phase change)", min=0.0, max=30.0, read_only=True),
    "frame_buffer": Param(1000, "at most this many frames kept per stream; frames too old for the next "
                                "step are dropped as steps are processed", min=2, max=100000),
    "reliable_inputs": RELIABLE_INPUTS_PARAM,
    "qos_depth": Param(300, "image subscription queue depth", min=1, max=10000, read_only=True),
    "num_steps": Param(NUM_STEPS, "steps per episode", min=1, max=100000),
    "superquadric_timeout_s": Param(3.0, "wait this long (wall) for the episode's superquadric before "
                                         "processing steps without it (s)", min=0.0, max=120.0),
    "min_coverage": Param(1e-3, "mask coverage of the crop below which the observation is invalid",
                          min=0.0, max=1.0),
    "refine_slip": Param(True, "correct the attached object pose for in-grasp slip (tool x/z, about tool y) "
                               "from the depth image while the object is held"),
    "drop_finger_pixels": Param(True, "drop mask pixels whose depth puts them on a finger while held"),
    "finger_margin_m": Param(0.002, "margin of the finger footprint test (m)", min=0.0, max=0.05),
    "finger_half_width_x_m": Param(0.011, "finger half-width along tool x (m)", min=0.0, max=0.5),
    "finger_z_min_m": Param(-0.042, "finger base along tool z (palm side, m)", min=-1.0, max=1.0),
    "finger_z_max_m": Param(0.018, "fingertip along tool z (m)", min=-1.0, max=1.0),
    "reference_low_roi": Param([0.0, 0.92, 1.0, 0.08], "scene reference for texture: the table in front of "
                               "the object, [x, y, w, h] fractions of the image (w or h 0: off; docs/rigs.md)",
                               read_only=True),
    "reference_high_roi": Param([0.0, 0.0, 1.0, 0.10], "scene reference for texture: a brighter static background, "
                                "[x, y, w, h] fractions of the image (w or h 0: off)", read_only=True),
    "register_max_shift_px": Param(6, "largest camera_info principal point error (px) registered against the "
                                      "depth image before grasp (core/mask_registration.py; 0: off)",
                                   min=0, max=50),
    "table_z": Param(0.0, "height of the support plane in the world frame (m; as superquadric_node)",
                 min=-5.0, max=5.0),
}


def reference_rois(p: Any) -> tuple[tuple[float, ...], tuple[float, ...], list[str]]:
    """The scene reference regions of parameters `p` (core.scene_reference) and the problems
    found: an invalid region is switched off and named."""
    rois, problems = [], []
    for name in ("reference_low_roi", "reference_high_roi"):
        try:
            rois.append(validate_roi(p[name], name))
        except ValueError as e:
            rois.append(())
            problems.append(f"{e}; that reference is off")
    return rois[0], rois[1], problems


def observer_config(p: Any) -> VisualObserverConfig:
    """The per-episode observer's configuration from the declared parameters `p` (invalid
    reference regions switched off: :func:`reference_rois` names them)."""
    low, high, _ = reference_rois(p)
    return VisualObserverConfig(
        crop_size_px=int(p.crop_size_px), lift_margin_m=float(p.lift_margin_m),
        dilate_px=int(p.dilate_px), refine_with_depth=bool(p.refine_with_depth),
        margin_front_m=float(p.margin_front_m), margin_back_m=float(p.margin_back_m),
        release_open_margin_m=float(p.release_open_margin_m),
        max_frame_age_s=float(p.max_frame_age_s), min_coverage=float(p.min_coverage),
        refine_slip=bool(p.refine_slip), drop_finger_pixels=bool(p.drop_finger_pixels),
        finger_margin_m=float(p.finger_margin_m), finger_half_width_x_m=float(p.finger_half_width_x_m),
        finger_z_min_m=float(p.finger_z_min_m), finger_z_max_m=float(p.finger_z_max_m),
        table_z_m=float(p.table_z), reference_low_roi=low, reference_high_roi=high,
        register_max_shift_px=int(p.register_max_shift_px))
