"""Episode streams -> the filter's per-step inputs, using only the front end's core functions
(the same ones the nodes call, so training data == what a node feeds the filter).

    vision (T, 2, 128, 128) float32 [gray, depth m], mask_v (T,) bool (VisualObs.valid)
    vis_ref (T, 2) float32 the frame's scene reference grays (VisualObs.reference, NaN: none)
    tactile (T, 80, 80) float32 SI,                   mask_t (T,) bool (some samples in the window)
    action (T, 3) float32 (the InteractionAction at or before t_k; core.measured_action),
    t_k (T,) int64 ns
    phase (T,) uint8 (that action's phase), info["superquadric"] (7,) float64
    [a1, a2, a3 (m), eps1, eps2, fit rmse (m), shape class index] (NaN without a fit),
    info["grasp_ns"] / info["release_ns"] grasp onset and release up to the last t_k (ns, None
    if not found; core.release_detector; absent without a fit),
    info["measured_action"] the step counts of core.measured_action.MeasuredActionCounts

The choices are the nodes' own, because the same core code makes them:
* t0 = stamp of the first non-IDLE action; t_k = step_grid.step_time_ns(t0, k), k < 99.
* vision: core.visual_observer (superquadric of all exploration clouds as published,
  fixed crop, object pose with grasp / release from the actions and, where an action is
  stale, the measured widths; latest frame at or before t_k and newer than t_k - 1/3 s,
  object_mask) - what mask_projector_node runs.
* tactile: pack_sensor_sample per sensor, restructure_window(..., t_k) (== the node's
  streaming TactileRestructurer); missing when all 400 expected input samples are absent.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from .belief.look_evidence import superquadric_vector
from .geometry import pose_to_matrix
from .measured_action import episode_step_actions, episode_streams
from .phases import IDLE
from .step_grid import NUM_STEPS, step_times_ns
from .superquadric import SHAPE_CLASSES
from .tactile_channels import pack_sensor_sample
from .tactile_restructure import WINDOW_INPUT_SAMPLES, restructure_window
from .visual_observer import EpisodeVisualObserver, VisualObserverConfig, fit_exploration_clouds



def _latest(stamps: np.ndarray, t: int) -> int:
    """Index of the latest stamp <= t, -1 if none."""
    return int(np.searchsorted(np.asarray(stamps, np.int64), t, side="right")) - 1


def interaction_start_ns(action_stamps_ns, phase) -> int:
    nz = np.flatnonzero(np.asarray(phase) != IDLE)
    if not len(nz):
        raise ValueError("episode has no non-IDLE action (no palpation onset)")
    return int(np.asarray(action_stamps_ns)[nz[0]])


def episode_features(ep: Any, num_steps: int = NUM_STEPS,
                     visual_cfg: VisualObserverConfig = VisualObserverConfig()) -> dict[str, np.ndarray]:
    """Pure function of an Episode's streams (see module doc)."""
    a_st = np.asarray(ep.action_stamps_ns, np.int64)
    t0 = interaction_start_ns(a_st, ep.phase)
    tks = step_times_ns(t0, num_steps)
    T = len(tks)
    # --- actions: the latest at or before t_k, with the measured width and tool motion where
    #     it is stale (core.measured_action, as filter_node does)
    streams = episode_streams(ep)
    action, phase, action_counts = episode_step_actions(ep, tks, streams=streams)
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
    # --- vision: the mask projector's core (core.visual_observer), fed from arrays
    cam = ep.camera
    vision = np.zeros((T, 2, 128, 128), np.float32)
    mask_v = np.zeros(T, bool)
    vis_ref = np.full((T, 2), np.nan, np.float32)
    info: dict[str, Any] = {"t0_ns": t0, "superquadric": np.full(7, np.nan)}
    try:
        fit = fit_exploration_clouds([np.asarray(p) for _, p in ep.clouds])
    except ValueError:
        fit = None
    if fit is not None:
        obs_v = EpisodeVisualObserver(fit, cam.K, cam.T_world_cam, cam.width, cam.height, visual_cfg,
                                      widths=streams[0])
        for j in np.flatnonzero(a_st >= t0):
            obs_v.on_action(int(a_st[j]), int(ep.phase[j]), float(ep.action[j][0]))
        g_st = np.asarray(ep.gripper_stamps_ns, np.int64)
        poses = [pose_to_matrix(p) for p in ep.gripper_pose]
        f_st = np.asarray(ep.frame_stamps_ns, np.int64)

        def tool_pose(t: int):
            j = _latest(g_st, int(t))
            return (int(g_st[j]), poses[j]) if j >= 0 else None

        for k, tk in enumerate(tks):
            fi = _latest(f_st, int(tk))
            frame = (int(f_st[fi]), np.asarray(ep.color[fi])) if fi >= 0 else None
            depth = (int(f_st[fi]), np.asarray(ep.depth[fi], np.float32)) if fi >= 0 else None
            obs, _, _ = obs_v.observe(int(tk), frame, depth, tool_pose)
            vision[k, 0], vision[k, 1] = obs.gray, obs.depth
            mask_v[k], vis_ref[k] = obs.valid, obs.reference
        info.update(grasp_ns=obs_v.pose_track.grasp_ns, release_ns=obs_v.pose_track.release_ns,
                    principal_point_shift_px=obs_v.registration.shift if obs_v.registration is not None else (0, 0))
        info.update(shape_class=fit.shape_class, fit_height=fit.height, superquadric=superquadric_vector(
            fit.scale, fit.epsilon, fit.rmse, SHAPE_CLASSES.index(fit.shape_class)))
    info["measured_action"] = action_counts.as_dict()
    return {"vision": vision, "tactile": tactile, "action": action, "phase": phase, "mask_v": mask_v,
            "vis_ref": vis_ref, "mask_t": mask_t, "t_k": tks, "info": info}
