"""Simulate one grasp-lift-rotate episode: all streams of the input topics in memory (Episode).

simulate_episode orchestrates the parts, each in its own module:
  scene.py       placement of object, grasp and camera (frames and conventions)
  trajectory.py  the 600 Hz time grid, the prescribed tool motion, the resulting poses
  dynamics.py    the trial's physics and the 600 Hz contact dynamics loop
  sensors.py     tactile streams, camera frames and exploration clouds from that motion
Every trial draws from its own random streams (placement, physics, touch, vision, clouds),
all spawned from (seed, object, configuration, repetition): changing one part leaves the
others' draws alone.
"""
from __future__ import annotations

import math
import numpy as np

from ..core.step_grid import NUM_STEPS, step_times_ns
from ..core.catalog import ObjectSpec
from ..core.episode import Episode
from .dynamics import draw_physics, simulate_contact
from .protocol import InteractionConfig
from .render import Renderer
from .scene import IMAGE_H, IMAGE_W, place_trial
from .sensors import FrameMaker, exploration_clouds, render_frames, tactile_streams
from .trajectory import (CAMERA_RATE, GRIPPER_RATE, MOCAP_RATE, SIM_RATE, T0_NS, EpisodePoses, make_timeline,
                         plan_tool_motion)

def simulate_episode(obj: ObjectSpec, config: InteractionConfig, seed: int, repetition: int = 0, *,
                     frame_rate_hz: float = 30.0, duration_scale: float = 1.0,
                     phase_scale: tuple[float, ...] | None = None) -> Episode:
    """Simulate one episode. frame_rate_hz 30 (the camera) or 3 (frames only at the step times t_k);
    duration_scale in [0.05, 1] shortens the protocol (1 = the full 33 s)."""
    if frame_rate_hz not in (30.0, 3.0, 30, 3):
        raise ValueError(f"frame_rate_hz must be 30 (camera rate) or 3 (step grid), got {frame_rate_hz}")
    if not 0.05 <= duration_scale <= 1.0:
        raise ValueError(f"duration_scale must be in [0.05, 1], got {duration_scale}")
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, obj.index, config.config_id, int(repetition)])
    s_place, s_phys, s_tact, s_vis, s_cloud = ss.spawn(5)
    rng_place = np.random.default_rng(s_place)

    tl = make_timeline(duration_scale, phase_scale)   # phase_scale: sim.protocol.random_phase_scale
    place = place_trial(obj, rng_place)
    phys = draw_physics(obj, np.random.default_rng(s_phys))
    plan = plan_tool_motion(tl, config)
    rec = simulate_contact(tl, plan, place, phys, config)
    poses = EpisodePoses(tl, plan, place, rec.gz, rec.obj_motion)

    sel_g, sel_m, sel_a = poses.sample(GRIPPER_RATE), poses.sample(MOCAP_RATE), poses.sample(CAMERA_RATE)
    gripper_pose = poses.tool_poses(sel_g)
    rng_m = np.random.default_rng(s_phys.spawn(1)[0])
    object_pose = poses.object_poses(sel_m)
    object_pose[:, :3] += rng_m.normal(0.0, 0.0002, (sel_m.size, 3))      # motion capture noise
    action = np.stack([rec.finger_width[sel_a], poses.vz_up[sel_a], plan.vb[sel_a]], axis=1).astype(np.float32)

    tactile = tactile_streams(tl.stamps, rec.delta, rec.normal, rec.force, rec.torque, rec.slipping, phys.contacts,
                              phys.share_left, phys.mu_s, np.random.default_rng(s_tact))

    cam = place.camera
    renderer = Renderer(obj, cam.K, cam.T_world_cam, IMAGE_W, IMAGE_H,
                        table_phase=float(rng_place.uniform(0, 2 * np.pi)))
    vis = FrameMaker(renderer, float(rng_place.uniform(0.92, 1.08)), s_vis)
    if frame_rate_hz in (3, 3.0):
        n_steps = min(NUM_STEPS, int(math.floor(tl.bounds[-1] * 3.0 + 1e-9)) + 1)
        frame_stamps = step_times_ns(T0_NS, n_steps)
        frame_n = np.arange(n_steps) * 10
    else:
        frame_n = tl.idx[sel_a] // (SIM_RATE // CAMERA_RATE)
        frame_stamps = tl.stamps[sel_a]
    color, depth, mask = render_frames(vis, frame_n, tl.i_first, poses.obj_T, poses.tool_T, rec.finger_width)
    clouds = exploration_clouds(renderer, poses.obj_T(0), obj, T0_NS, tl.lead, np.random.default_rng(s_cloud))

    stamps = tl.stamps
    info = {"sim_stamps_ns": stamps, "normal_force": rec.normal, "closing_delta": rec.delta,
            "slipping": rec.slipping, "contact_force": rec.force, "contact_torque": rec.torque,
            "finger_width": rec.finger_width, "phase": tl.phase, "mu_contact": phys.mu_s,
            "stiffness_trial": phys.stiffness, "n_slip_events": rec.n_slip_events,
            "lift_distance": plan.lift_distance, "phase_bounds_s": tl.bounds, "tool_beta": plan.beta}
    return Episode(obj=obj, config=config, seed=int(seed), repetition=int(repetition), t0_ns=int(T0_NS),
                   camera=cam, frame_stamps_ns=np.asarray(frame_stamps, dtype=np.int64), color=color,
                   depth=depth, true_mask=mask, clouds=clouds,
                   gripper_stamps_ns=stamps[sel_g].astype(np.int64), gripper_pose=gripper_pose,
                   action_stamps_ns=stamps[sel_a].astype(np.int64), action=action,
                   phase=tl.phase[sel_a].astype(np.uint8), tactile=tactile,
                   mocap_stamps_ns=stamps[sel_m].astype(np.int64), object_pose=object_pose,
                   # the gripper driver's joint state: the finger opening, at the pose's rate
                   width_stamps_ns=stamps[sel_g].astype(np.int64),
                   measured_width=np.asarray(rec.finger_width[sel_g], np.float64), info=info)
