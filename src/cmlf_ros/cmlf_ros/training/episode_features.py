"""Episode streams -> the filter's per-step inputs, using only the front end's core functions
(the same ones the nodes call, so training data == what a node feeds the filter).

    vision (T, 2, 128, 128) float32 [gray, depth m], mask_v (T,) bool (VisualObs.valid)
    tactile (T, 80, 80) float32 SI,                   mask_t (T,) bool (some samples in the window)
    action (T, 3) float32 (the InteractionAction at or before t_k), t_k (T,) int64 ns

Choices (the mask projector node must make the same ones):
* t0 = stamp of the first non-IDLE action; t_k = step_grid.step_time_ns(t0, k), k < 99.
* superquadric: core.superquadric.fit_superquadric(all pre-palpation clouds stacked, table_z=0, rng=0).
* crop: core.visual_preproc.crop_for_episode(fit.T_world_obj, K, T_world_cam, W, H) (defaults).
* object pose at t_k: fit.T_world_obj until grasp onset (first action with phase GRASP); from then
  RigidAttachment.capture(T_world_tool(onset), fit.T_world_obj).object_pose(T_world_tool(t_k)),
  T_world_tool(t) = the latest /gripper/pose at or before t.
* mask: project_mask(fit, T_world_obj, K, T_world_cam, W, H) (defaults) refined with
  refine_mask_with_depth(mask, depth, object_depth_range(...)[0]) (drops the fingers in front).
* frame for t_k: the latest frame at or before t_k and newer than t_k - 1/3 s; none -> invalid
  (missing) observation.
* tactile: pack_sensor_sample per sensor, restructure_window(..., t_k); missing when all 400
  expected input samples of the window are absent.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..core.geometry import pose_to_matrix
from ..core.mask_projection import RigidAttachment, object_depth_range, project_mask, refine_mask_with_depth
from ..core.step_grid import NS_PER_S, NUM_STEPS, step_times_ns
from ..core.superquadric import fit_superquadric
from ..core.tactile_channels import pack_sensor_sample
from ..core.tactile_restructure import WINDOW_INPUT_SAMPLES, restructure_window
from ..core.visual_preproc import crop_for_episode, invalid_observation, make_visual_observation

PHASE_IDLE, PHASE_GRASP = 0, 2


def _latest(stamps: np.ndarray, t: int) -> int:
    """Index of the latest stamp <= t, -1 if none."""
    return int(np.searchsorted(np.asarray(stamps, np.int64), t, side="right")) - 1


def interaction_start_ns(action_stamps_ns, phase) -> int:
    nz = np.flatnonzero(np.asarray(phase) != PHASE_IDLE)
    if not len(nz):
        raise ValueError("episode has no non-IDLE action (no palpation onset)")
    return int(np.asarray(action_stamps_ns)[nz[0]])


def episode_features(ep: Any, num_steps: int = NUM_STEPS, refine_with_depth: bool = True) -> dict[str, np.ndarray]:
    """Pure function of an Episode's streams (see module doc)."""
    a_st = np.asarray(ep.action_stamps_ns, np.int64)
    t0 = interaction_start_ns(a_st, ep.phase)
    tks = step_times_ns(t0, num_steps)
    T = len(tks)
    # --- actions
    action = np.zeros((T, 3), np.float32)
    for k, tk in enumerate(tks):
        j = _latest(a_st, int(tk))
        if j >= 0:
            action[k] = ep.action[j]
    # --- touch
    left, right = ep.tactile
    sl = pack_sensor_sample(left.pillar_force, left.global_force, left.global_torque)
    sr = pack_sensor_sample(right.pillar_force, right.global_force, right.global_torque)
    tactile = np.zeros((T, 80, 80), np.float32)
    mask_t = np.zeros(T, bool)
    for k, tk in enumerate(tks):
        w = restructure_window(left.stamps_ns, sl, right.stamps_ns, sr, int(tk))
        tactile[k] = w.data
        mask_t[k] = w.missing_samples < 2 * WINDOW_INPUT_SAMPLES
    # --- vision
    cam = ep.camera
    K, T_wc, W, H = np.asarray(cam.K, float), np.asarray(cam.T_world_cam, float), int(cam.width), int(cam.height)
    pts = np.concatenate([np.asarray(p, float).reshape(-1, 3) for _, p in ep.clouds]) if len(ep.clouds) else \
        np.zeros((0, 3))
    vision = np.zeros((T, 2, 128, 128), np.float32)
    mask_v = np.zeros(T, bool)
    info: dict[str, Any] = {"t0_ns": t0}
    try:
        fit = fit_superquadric(pts, table_z=0.0, rng=0)
    except ValueError:
        fit = None
    if fit is not None:
        crop = crop_for_episode(fit.T_world_obj, K, T_wc, W, H)
        g_st = np.asarray(ep.gripper_stamps_ns, np.int64)
        phase = np.asarray(ep.phase)
        gi = np.flatnonzero(phase == PHASE_GRASP)
        onset = int(a_st[gi[0]]) if len(gi) else None
        attach = None
        if onset is not None:
            j = _latest(g_st, onset)
            if j >= 0:
                attach = RigidAttachment.capture(pose_to_matrix(ep.gripper_pose[j]), fit.T_world_obj)
        f_st = np.asarray(ep.frame_stamps_ns, np.int64)
        for k, tk in enumerate(tks):
            fi = _latest(f_st, int(tk))
            if fi < 0 or f_st[fi] <= tk - NS_PER_S // 3:
                obs = invalid_observation(crop)
            else:
                T_wo = fit.T_world_obj
                if attach is not None and tk >= onset:
                    j = _latest(g_st, int(tk))
                    if j >= 0:
                        T_wo = attach.object_pose(pose_to_matrix(ep.gripper_pose[j]))
                mask = project_mask(fit, T_wo, K, T_wc, W, H)
                depth = np.asarray(ep.depth[fi], np.float32)
                if refine_with_depth:
                    mask = refine_mask_with_depth(mask, depth, object_depth_range(fit, T_wo, T_wc)[0])
                obs = make_visual_observation(np.asarray(ep.color[fi]), depth, mask, crop)
            vision[k, 0], vision[k, 1] = obs.gray, obs.depth
            mask_v[k] = obs.valid
        info.update(shape_class=fit.shape_class, fit_height=fit.height)
    return {"vision": vision, "tactile": tactile, "action": action, "mask_v": mask_v, "mask_t": mask_t,
            "t_k": tks, "info": info}
