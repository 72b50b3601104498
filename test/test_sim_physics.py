"""Simulator: catalog, protocol, stream rates/stamps, physics orderings and vision (in memory, 3 Hz frames)."""
from __future__ import annotations

import functools

import numpy as np
import pytest

from cmlf_ros.core.geometry import invert, pose_to_matrix, transform_points
from cmlf_ros.core.step_grid import NUM_STEPS, step_times_ns
from cmlf_ros.core.catalog import (PROPERTY_NAMES, PROPERTY_RANGES, SHAPES, aligned_objects, get_object,
                                  surprise_objects)
from cmlf_ros.sim.episode import simulate_episode
from cmlf_ros.core.phases import GRASP, IDLE, LIFT, PALPATION, ROTATE
from cmlf_ros.sim.protocol import configurations, get_config


@functools.lru_cache(maxsize=None)
def ep(object_id: str, config: int = 12, seed: int = 3, scale: float = 0.35, rate: float = 3.0):
    """Cached in-memory episode (half-length protocol unless stated: the properties under test do not need more)."""
    return simulate_episode(get_object(object_id), get_config(config), seed, frame_rate_hz=rate, duration_scale=scale)


def sim_phase(e, ph):
    return e.info["phase"] == ph


# ------------------------------------------------------------------ catalog / protocol
def test_catalog():
    al, su = aligned_objects(), surprise_objects()
    assert len(al) == 75 and len(su) == 6
    assert [o.index for o in al + su] == list(range(81))
    assert len({o.object_id for o in al + su}) == 81
    # the aligned set's cross-modal link: each intrinsic property is a one-to-one function of one
    # thing the camera sees (stiffness of the shape, mass of the height, friction and brightness
    # of the texture), so the look predicts the touch
    for look, prop in (("shape", "stiffness"), ("height", "mass"), ("texture", "friction"), ("texture", "brightness")):
        by_look: dict = {}
        for o in al:
            by_look.setdefault(getattr(o, look), set()).add(getattr(o, prop))
        assert all(len(v) == 1 for v in by_look.values()), (look, prop, by_look)
        assert len(set().union(*by_look.values())) == len(by_look), (look, prop, by_look)
    for o in al + su:
        props = o.properties()
        assert list(props) == list(PROPERTY_NAMES)
        assert props["shape"] == float(SHAPES.index(o.shape)) and props["size"] == o.height
    # the published ranges (normalisation, tolerances) are the span of the aligned objects
    for name in ("size", "stiffness", "mass", "friction"):
        values = [o.properties()[name] for o in al]
        assert PROPERTY_RANGES[name] == (min(values), max(values)), name
    with pytest.raises(ValueError, match="valid ids: cylinder_h120_t0"):
        get_object("banana")
    # each surprise object breaks a link of the aligned set
    aligned_keys = {(o.shape, o.height, o.texture): o for o in al}
    for s in su:
        a = aligned_keys[(s.shape, s.height, s.texture)]
        assert (s.stiffness, s.mass, s.friction, s.brightness) != (a.stiffness, a.mass, a.friction, a.brightness)


def test_configurations():
    cs = configurations()
    assert [c.config_id for c in cs] == list(range(16))
    assert {round(c.grip_force, 3) for c in cs} == {2.5, 2.833, 3.167, 3.5}
    assert len({c.lift_velocity for c in cs}) == 4 and max(c.lift_velocity for c in cs) <= 0.025
    with pytest.raises(ValueError, match="valid configurations: 0..15"):
        get_config(16)
    with pytest.raises(ValueError):
        get_config("x")


# ------------------------------------------------------------------ streams
def test_rates_counts_stamps_frames():
    e = ep("cube_h150_t2", 12, 3, 1.0)
    for s, fid in zip(e.tactile, ("tactile_left", "tactile_right")):
        assert s.frame_id == fid
        st = s.stamps_ns
        rate = (st.size - 1) / ((st[-1] - st[0]) * 1e-9)
        assert abs(rate - 600.0) / 600.0 < 0.005
        d = np.diff(st)
        assert d.min() > 0 and d.max() - d.min() <= 1
        T = st.size
        assert s.pillar_force.shape == (T, 9, 3) and s.pillar_disp.shape == (T, 9, 3)
        assert s.slip_state.dtype == np.int8 and set(np.unique(s.slip_state)) <= {-2, -1, 1, 2, 3}
    for stamps, hz in ((e.gripper_stamps_ns, 100), (e.mocap_stamps_ns, 120), (e.action_stamps_ns, 30)):
        assert np.all(np.diff(stamps) > 0)
        rate = (stamps.size - 1) / ((stamps[-1] - stamps[0]) * 1e-9)
        assert abs(rate - hz) / hz < 0.005
    # t0 = first non-IDLE action; IDLE lead-in and lead-out
    first = np.nonzero(e.phase != IDLE)[0][0]
    assert e.action_stamps_ns[first] == e.t0_ns and first > 0 and e.phase[-1] == IDLE
    assert e.phase[first] == PALPATION
    assert list(dict.fromkeys(e.phase[e.phase != IDLE].tolist())) == [1, 2, 3, 4, 5]
    last = np.nonzero(e.phase != IDLE)[0][-1]
    assert (e.action_stamps_ns[last] - e.t0_ns) * 1e-9 >= 33.0 - 1 / 30 - 1e-9
    assert (e.end_ns - e.t0_ns) * 1e-9 > 33.0
    # 3 Hz mode: exactly the 99 step times
    assert np.array_equal(e.frame_stamps_ns, step_times_ns(e.t0_ns, NUM_STEPS))
    assert e.color.shape == (NUM_STEPS, 240, 640, 3) and e.color.dtype == np.uint8
    assert e.depth.shape == (NUM_STEPS, 240, 640) and e.depth.dtype == np.float32
    assert e.true_mask.shape == (NUM_STEPS, 240, 640)
    # exploration clouds before t0, world frame, near the object
    assert len(e.clouds) >= 3
    c0 = e.object_pose[0, :3]
    for st, pts in e.clouds:
        assert st < e.t0_ns and pts.dtype == np.float32 and pts.shape[1] == 3 and pts.shape[0] > 300
        assert np.median(np.linalg.norm(pts - c0, axis=1)) < 0.1
    assert e.camera.K.shape == (3, 3) and e.camera.T_world_cam.shape == (4, 4)
    assert np.allclose(np.linalg.norm(e.gripper_pose[:, 3:], axis=1), 1.0, atol=1e-6)


def test_same_seed_identical_different_seed_differs():
    a = simulate_episode(get_object("cuboid_h120_t1"), get_config(3), 7, duration_scale=0.1, frame_rate_hz=3.0)
    b = simulate_episode(get_object("cuboid_h120_t1"), get_config(3), 7, duration_scale=0.1, frame_rate_hz=3.0)
    c = simulate_episode(get_object("cuboid_h120_t1"), get_config(3), 8, duration_scale=0.1, frame_rate_hz=3.0)
    for name in ("color", "depth", "true_mask", "gripper_pose", "object_pose", "action", "phase"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert np.array_equal(a.tactile[0].pillar_force, b.tactile[0].pillar_force)
    assert not np.array_equal(a.tactile[0].pillar_force, c.tactile[0].pillar_force)
    assert not np.array_equal(a.color, c.color)
    assert not np.allclose(a.object_pose[0], c.object_pose[0])      # random placement per trial


# ------------------------------------------------------------------ tactile physics
def _force_at_closing(e, delta=0.002, tol=0.0002):
    """Mean measured normal force (both sensors) while the grasp closes through `delta`."""
    sel = sim_phase(e, GRASP) & (np.abs(e.info["closing_delta"] - delta) < tol)
    sel &= np.concatenate([[False], np.diff(e.info["closing_delta"]) > 0])
    assert sel.sum() > 5
    return float(np.mean([s.global_force[sel, 2].mean() for s in e.tactile]))


def test_stiffer_gives_more_normal_force_at_equal_closing():
    soft = _force_at_closing(ep("cylinder_h150_t2"))          # 3 kPa
    stiff = _force_at_closing(ep("surprise_0"))               # 25 kPa cylinder
    assert stiff > 2.0 * soft
    f = [_force_at_closing(ep(f"{s}_h150_t2")) for s in ("cube", "cuboid", "hexagonal_prism")]   # 15, 20, 25 kPa, flat
    assert f[0] < f[1] < f[2]


def test_normal_force_relaxes_while_holding():
    e = ep("cube_h150_t2", 12)
    g = sim_phase(e, GRASP)
    N = e.info["normal_force"]
    d = e.info["closing_delta"]
    hold = g & (np.abs(np.diff(d, prepend=d[0])) < 1e-9) & (d > 0)
    idx = np.nonzero(hold)[0]
    assert idx.size > 300
    assert N[idx[-1]] < 0.95 * N[idx[0]]
    assert N[idx].max() >= 0.98 * get_config(12).grip_force


def _lift_shear(e):
    """Mean total tangential force of both sensors at the end of the lift (object hanging)."""
    b = e.info["phase_bounds_s"]
    t = (e.tactile[0].stamps_ns - e.t0_ns) * 1e-9
    sel = (t > b[3] - 0.45) & (t < b[3] - 0.05)
    return float(sum(-s.global_force[sel, 1].mean() for s in e.tactile))


def test_lift_shear_grows_with_mass():
    shear = [_lift_shear(ep(f"cube_h{h}_t4", 12)) for h in (120, 150, 175)]
    masses = [0.3, 0.5, 0.7]
    assert shear[0] < shear[1] < shear[2]
    for s, m in zip(shear, masses):
        assert abs(s - m * 9.81) < 0.2 * m * 9.81


def test_low_friction_high_load_slips_with_shear_drop():
    slip = ep("cylinder_h175_t0", 0)      # mu 0.1, 0.7 kg, lowest grip force
    grip = ep("cylinder_h175_t4", 0)      # mu 0.8
    lift = sim_phase(slip, LIFT) | sim_phase(slip, ROTATE)
    frac_slip = np.mean([(s.slip_state[lift] == 3).mean() for s in slip.tactile])
    frac_grip = np.mean([(s.slip_state[lift] == 3).mean() for s in grip.tactile])
    assert frac_slip > 0.15 and frac_slip > 3 * frac_grip
    gross_slip = slip.info["slipping"][lift].mean()
    gross_grip = grip.info["slipping"][lift].mean()
    assert slip.info["n_slip_events"] >= 1 and gross_slip > 3 * gross_grip
    # shear drop: the tangential force falls by > 10 % within 50 ms somewhere while lifting
    fy = -(slip.tactile[0].global_force[:, 1] + slip.tactile[1].global_force[:, 1])
    w = 30
    drops = (fy[:-w] - fy[w:])[lift[:-w]]
    assert drops.max() > 0.1 * fy[lift].max()


def test_rotation_torque_grows_with_mass():
    tq = []
    for h in (120, 175):
        e = ep(f"cube_h{h}_t4", 12)
        rot = sim_phase(e, ROTATE)
        tq.append(np.mean([np.abs(s.global_torque[rot, 2]).max() for s in e.tactile]))
        # tangential pillar pattern: under torsion about the normal the outer rows carry opposite
        # x shear, so their difference follows the torque through every turn of the rotation
        for s in e.tactile:
            f = s.pillar_force[rot]                                   # (n, 9, 3), pillar = 3 * row + col
            row_diff = f[:, 6:9, 0].mean(axis=1) - f[:, 0:3, 0].mean(axis=1)
            assert np.corrcoef(row_diff, s.global_torque[rot, 2])[0, 1] > 0.9
    assert tq[1] > 1.5 * tq[0]


def test_contact_patch_depends_on_shape():
    """A curved side loads the centre column more than the side columns; a flat side loads them evenly."""
    def column_ratio(e):
        s = e.tactile[0]
        g = sim_phase(e, GRASP) & s.is_contact
        fz = s.pillar_force[g, :, 2].mean(axis=0)
        return fz[[1, 4, 7]].mean() / fz[[0, 2, 3, 5, 6, 8]].mean()
    assert column_ratio(ep("surprise_0")) > 1.1
    assert abs(column_ratio(ep("cube_h150_t2")) - 1.0) < 0.05


# ------------------------------------------------------------------ vision
def test_taller_covers_more_pixels():
    px = [ep(f"cube_h{h}_t4", scale=0.05).true_mask[0].sum() for h in (120, 150, 175)]
    assert px[0] < px[1] < px[2] and px[0] > 1000


def test_brightness_order():
    g = []
    for t in range(5):
        e = ep(f"cube_h150_t{t}", scale=0.05)
        m = e.true_mask[0]
        gray = e.color[0].astype(float) @ np.array([0.299, 0.587, 0.114])
        g.append(gray[m].mean())
    assert all(a > b + 3 for a, b in zip(g, g[1:])), g


def test_object_moves_with_gripper_and_fingers_occlude():
    e = ep("cube_h150_t2", 15)                                  # fastest lift
    k_lift = int((e.info["phase_bounds_s"][3] - 0.1) * 3)     # end of LIFT
    v0 = np.nonzero(e.true_mask[0].any(axis=1))[0].min()
    v1 = np.nonzero(e.true_mask[k_lift].any(axis=1))[0].min()
    assert v1 < v0 - 5                                           # top edge moved up in the image
    # the object pixels during the grasp are fewer than its unoccluded silhouette before the approach
    k_grasp = int((e.info["phase_bounds_s"][2] - 0.1) * 3)
    assert e.true_mask[k_grasp].sum() < e.true_mask[0].sum()


def test_depth_matches_camera_geometry():
    e = ep("cuboid_h150_t2", scale=0.05)
    K, T = e.camera.K, e.camera.T_world_cam
    d = e.depth[0]
    v, u = np.nonzero(e.true_mask[0] & np.isfinite(d))
    z = d[v, u].astype(float)
    pc = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    pw = transform_points(T, pc)
    po = transform_points(invert(pose_to_matrix(e.object_pose[0])), pw)
    a = np.array(get_object("cuboid_h150_t2").half_extents())
    inside = np.all(np.abs(po) <= a + 0.006, axis=1)
    assert inside.mean() > 0.97
    # the visible faces: points lie on the surface (some coordinate at its bound)
    on_surface = np.any(np.abs(np.abs(po) - a) < 0.006, axis=1)
    assert on_surface.mean() > 0.95
    # table pixels back-project to z = 0
    rows = slice(225, 240)
    dt = d[rows]
    vv, uu = np.nonzero(np.isfinite(dt) & ~e.true_mask[0][rows])
    zz = dt[vv, uu].astype(float)
    vv = vv + 225
    pc = np.stack([(uu - K[0, 2]) / K[0, 0] * zz, (vv - K[1, 2]) / K[1, 1] * zz, zz], axis=1)
    assert np.median(np.abs(transform_points(T, pc)[:, 2])) < 0.003
