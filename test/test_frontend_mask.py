"""core.mask_projection + core.visual_preproc: IoU against the simulator's true mask per
phase (before and after grasp), rigid attachment / release, visual observation layout."""
from __future__ import annotations

import numpy as np
import pytest

from cmlf_ros.core.phases import PHASE_NAMES
from cmlf_ros.core.geometry import pose_to_matrix
from cmlf_ros.core.mask_projection import (RigidAttachment, mask_iou, project_mask, project_points)
from cmlf_ros.core.visual_observer import (EpisodeObjectPose, EpisodeVisualObserver, VisualObserverConfig,
                                           fit_exploration_clouds)
from cmlf_ros.core.visual_preproc import (OBS_SIZE, CropSpec, clamp_crop, crop_for_episode, depth_mm_to_m,
                                          invalid_observation, make_visual_observation)



def _latest(st, t):
    return int(np.searchsorted(st, t, side="right") - 1)


def tool_lookup(ep):
    """The observer's tool-pose lookup over a simulated episode's /gripper/pose stream."""
    g = ep.gripper_stamps_ns

    def tool(t):
        i = _latest(g, t)
        return None if i < 0 else (int(g[i]), pose_to_matrix(ep.gripper_pose[i]))

    return tool


def episode_observer(ep, cfg: VisualObserverConfig = VisualObserverConfig()) -> EpisodeVisualObserver:
    """The mask projector's core for a simulated episode, every action fed (as the node feeds it)."""
    fit = fit_exploration_clouds([np.asarray(p).reshape(-1, 3) for _, p in ep.clouds])
    ob = EpisodeVisualObserver(fit, ep.camera.K, ep.camera.T_world_cam, ep.camera.width, ep.camera.height, cfg)
    for st, a, ph in zip(ep.action_stamps_ns, ep.action, ep.phase):
        ob.on_action(int(st), int(ph), float(a[0]))
    return ob


def episode_masks(ep, cfg: VisualObserverConfig = VisualObserverConfig()):
    """The mask the mask projector publishes for every frame of a simulated episode (its core,
    core.visual_observer, fed from arrays as the dataset builder feeds it) against the
    simulator's true visible-object mask: (fit, events, [(phase, IoU) per frame])."""
    ob = episode_observer(ep, cfg)
    tool = tool_lookup(ep)
    a_st, ph = ep.action_stamps_ns, ep.phase
    out = []
    for fi, st in enumerate(ep.frame_stamps_ns):
        st = int(st)
        _, m, _ = ob.observe(st, (st, ep.color[fi]), (st, ep.depth[fi]), tool)
        out.append((int(ph[max(0, _latest(a_st, st))]), mask_iou(m, ep.true_mask[fi])))
    pt = ob.pose_track
    events = [e for e, t in (("grasp", pt.grasp_ns), ("release", pt.release_ns)) if t is not None]
    return ob.fit, events, out


@pytest.fixture(scope="module")
def episodes():
    from cmlf_ros.core.catalog import get_object
    from cmlf_ros.sim.episode import simulate_episode
    from cmlf_ros.sim.protocol import get_config

    return [simulate_episode(get_object(o), get_config(5), seed=3, frame_rate_hz=3.0, duration_scale=0.2)
            for o in ("cuboid_h150_t2", "hexagonal_prism_h120_t1")]


def test_mask_iou_per_phase(episodes):
    allv, before, after = [], [], []
    for ep in episodes:
        _, events, res = episode_masks(ep)
        assert events == ["grasp", "release"]
        for p, iou in res:
            allv.append(iou)
            (before if p <= 1 else after).append(iou)
        per_phase = {PHASE_NAMES[p]: round(float(np.median([i for q, i in res if q == p])), 3)
                     for p in {q for q, _ in res}}
        print(ep.obj.object_id, per_phase)
    # the design's mask target (median IoU >= 0.9, docs/performance.md) holds in every phase,
    # also while the fingers cover part of the object
    assert np.median(allv) >= 0.9
    assert np.median(before) >= 0.9
    assert np.median(after) >= 0.9
    # and the finger-pixel removal and the slip correction are what hold it there once grasped
    plain = VisualObserverConfig(refine_slip=False, drop_finger_pixels=False)
    after_plain = [iou for ep in episodes for p, iou in episode_masks(ep, plain)[2] if p > 1]
    assert np.median(after) > np.median(after_plain)


def test_projection_of_a_known_point():
    K = np.array([[300.0, 0, 320], [0, 300, 120], [0, 0, 1]])
    T = np.eye(4)
    uv, z = project_points(np.array([[0.1, -0.05, 1.0]]), K, T)
    assert np.allclose(uv, [[350.0, 105.0]]) and np.allclose(z, 1.0)


def _cylinder_scene():
    """A 6 cm x 12 cm cylinder at the origin, seen end-on from 0.6 m (fx = fy = 300)."""
    from cmlf_ros.core.superquadric import SuperquadricFit

    fit = SuperquadricFit(scale=np.array([0.03, 0.03, 0.06]), epsilon=np.array([0.1, 1.0]),
                          T_world_obj=np.eye(4), rmse=0.0, num_points=0, shape_class="cylinder")
    K = np.array([[300.0, 0, 320], [0, 300, 120], [0, 0, 1]])
    Twc = np.eye(4)
    Twc[:3, 3] = [0, 0, -0.6]
    return fit, K, Twc


def test_mask_follows_attachment_and_release():
    fit, K, Twc = _cylinder_scene()
    tool0 = np.eye(4)
    tool0[:3, 3] = [0, 0, 0.1]
    moved, far = tool0.copy(), tool0.copy()
    moved[:3, 3] += [0.05, 0, 0]
    far[:3, 3] += [0.05, 0.2, 0]

    def tool(t):  # the tool: at tool0, moved 5 cm in x from 2 s, then 20 cm in y from 5 s
        return t, (tool0 if t < 2_000_000_000 else moved if t < 5_000_000_000 else far)

    ep = EpisodeObjectPose(np.eye(4), open_margin_m=0.003)
    for t_s, phase, width in ((0.0, 1, 0.08), (1.0, 2, 0.08), (2.0, 3, 0.07), (3.0, 3, 0.06), (3.5, 3, 0.061),
                              (4.0, 5, 0.0605), (4.5, 5, 0.066)):
        ep.on_action(int(t_s * 1e9), phase, width)
    # grasp at the first GRASP action; release once PLACE opens 3 mm past the narrowest width
    assert (ep.grasp_ns, ep.release_ns) == (1_000_000_000, 4_500_000_000)
    assert np.allclose(ep.pose(500_000_000, tool), np.eye(4))
    assert np.allclose(ep.pose(3_000_000_000, tool)[:3, 3], [0.05, 0, 0])
    assert np.allclose(ep.pose(6_000_000_000, tool)[:3, 3], [0.05, 0, 0])  # stays where it was put down
    assert ep.held_s(6_000_000_000) == 3.5
    T_far = ep.pose(6_000_000_000, tool)
    m0 = project_mask(fit, np.eye(4), K, Twc, 640, 240, dilate_px=0)
    m1 = project_mask(fit, T_far, K, Twc, 640, 240, dilate_px=0)
    xs0, xs1 = np.nonzero(m0)[1], np.nonzero(m1)[1]
    # 5 cm shift seen end-on between depth 0.54 (near cap) and 0.66 m (far cap)
    assert 0.05 * 300 / 0.66 - 1 < xs1.mean() - xs0.mean() < 0.05 * 300 / 0.54 + 1
    # diameter 0.06 m: the near cap at 0.54 m is 33 px wide
    assert abs((xs0.max() - xs0.min() + 1) - 0.06 * 300 / 0.54) <= 2
    d = project_mask(fit, np.eye(4), K, Twc, 640, 240, dilate_px=2)
    assert d.sum() > m0.sum() and (d | m0).sum() == d.sum()
    ra = RigidAttachment.capture(tool0, np.eye(4))
    assert np.allclose(ra.object_pose(tool0), np.eye(4))


def _reference_zbuffer(fit, T, K, Twc, W, H):
    """The z-buffer by its definition, on the whole image: nearest splat per pixel, then a
    3 x 3 min filter over the image with no surface outside it."""
    import cv2

    from cmlf_ros.core.geometry import transform_points
    from cmlf_ros.core.mask_projection import surface_samples

    uv, z = project_points(transform_points(T, surface_samples(fit, 12000)), K, Twc)
    u, v = np.round(np.nan_to_num(uv, nan=-1.0)).astype(np.int64).T
    ok = (z > 1e-3) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    zb = np.full((H, W), np.inf, np.float32)
    for uu, vv, zz in zip(u[ok], v[ok], z[ok].astype(np.float32)):
        zb[vv, uu] = min(zb[vv, uu], zz)
    return cv2.erode(zb, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=np.inf)


@pytest.mark.parametrize("shift", [(0.0, 0.0, 0.0), (0.62, 0.0, 0.0), (-0.66, 0.05, 0.0), (0.0, 0.0, -1.0)],
                         ids=["centre", "past the right edge", "past the left edge", "behind the camera"])
def test_rendered_depth_is_the_nearest_surface_and_inf_elsewhere(shift):
    from cmlf_ros.core.mask_projection import render_depth

    fit, K, Twc = _cylinder_scene()
    T = np.eye(4)
    T[:3, 3] = shift
    zb = render_depth(fit, T, K, Twc, 640, 240)
    ref = _reference_zbuffer(fit, T, K, Twc, 640, 240)
    assert zb.shape == (240, 640) and zb.dtype == np.float32
    assert np.array_equal(zb, ref)
    # no surface: inf, also on the image border (a finite value there would count as a surface)
    assert np.isinf(zb[:, 0]).all() or shift[0] < 0
    if shift == (0.0, 0.0, 0.0):
        assert np.isinf(zb[0]).all() and np.isinf(zb[-1]).all() and np.isinf(zb[:, -1]).all()
        near = zb[np.isfinite(zb)]
        assert abs(near.min() - 0.54) < 2e-3   # the near cap, 6 cm in front of the centre at 0.6 m


def test_depth_refinement_keeps_an_object_cut_by_the_image_edge():
    """Mask pixels in the image's first column whose depth matches the rendered surface stay:
    the refinement removes occluders and background, not the object where the frame cuts it."""
    from cmlf_ros.core.mask_projection import refine_mask_with_rendered_depth, render_depth

    fit, K, Twc = _cylinder_scene()
    T = np.eye(4)
    T[:3, 3] = [-0.64, 0.0, 0.0]   # centre 20 px left of the image: the silhouette crosses column 0
    mask = project_mask(fit, T, K, Twc, 640, 240, dilate_px=0)
    zb = render_depth(fit, T, K, Twc, 640, 240)
    depth = np.where(np.isfinite(zb), zb, np.float32(2.0)).astype(np.float32)  # the object, table behind
    assert mask[:, 0].sum() > 10
    out = refine_mask_with_rendered_depth(mask, depth, fit, T, K, Twc)
    assert out[:, 0].sum() >= mask[:, 0].sum() - 2      # kept (but for pixels outside the splats)
    # and a finger 10 cm in front of the object inside the silhouette is removed
    occluded = depth.copy()
    occluded[100:110, :] = 0.44
    out2 = refine_mask_with_rendered_depth(mask, occluded, fit, T, K, Twc)
    assert not out2[100:110].any() and out2[:100].sum() == out[:100].sum()


def test_visual_observation():
    H, W = 240, 640
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = np.full((H, W), 0.7, np.float32)
    depth[100:110, 300:310] = np.nan
    depth[0:10, :] = 3.0
    mask = np.zeros((H, W), bool)
    mask[80:160, 290:350] = True
    crop = clamp_crop(320, 120, 240, W, H)
    assert crop == CropSpec(200, 0, 240)
    o = make_visual_observation(rgb, depth, mask, crop)
    assert o.gray.shape == o.depth.shape == (OBS_SIZE, OBS_SIZE)
    assert o.gray.dtype == np.float32 and 0 <= o.gray.min() and o.gray.max() <= 1
    assert o.depth.max() <= 0.7 + 1e-6 and np.all(np.isfinite(o.depth))
    assert o.roi == (200, 0, 240, 240) and o.valid
    assert o.mask_coverage == pytest.approx(80 * 60 / 240**2)
    # outside the mask everything is zero
    s = OBS_SIZE / 240
    assert np.all(o.gray[: int(80 * s) - 1] == 0) and np.all(o.depth[:, : int(90 * s) - 1] == 0)
    # the crop never rescales with the object: a smaller mask -> smaller footprint
    small = np.zeros_like(mask)
    small[100:140, 300:330] = True
    o2 = make_visual_observation(rgb, depth, small, crop)
    assert np.count_nonzero(o2.depth) < np.count_nonzero(o.depth) / 2
    assert not make_visual_observation(rgb, depth, np.zeros_like(mask), crop).valid
    inv = invalid_observation(crop)
    assert not inv.valid and inv.gray.shape == (OBS_SIZE, OBS_SIZE)
    mm = np.array([[0, 1000, 65535]], np.uint16)
    m = depth_mm_to_m(mm)
    assert np.isnan(m[0, 0]) and m[0, 1] == pytest.approx(1.0) and m[0, 2] == pytest.approx(65.535)
    with pytest.raises(ValueError, match="sizes differ"):
        make_visual_observation(rgb[:10], depth, mask, crop)


def test_crop_for_episode_is_fixed_and_inside():
    K = np.array([[320.0, 0, 319.5], [0, 320, 119.5], [0, 0, 1]])
    Twc = np.eye(4)
    Twc[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # optical z along world x
    Twc[:3, 3] = [-0.15, 0, 0.1]
    T0 = np.eye(4)
    T0[:3, 3] = [0.55, 0.1, 0.075]
    c = crop_for_episode(T0, K, Twc, 640, 240, size_px=200)
    assert c.size == 200 and 0 <= c.x <= 440 and 0 <= c.y <= 40
    uv, _ = project_points(T0[:3, 3][None], K, Twc)
    assert abs(c.x + 100 - uv[0, 0]) <= 1
    assert crop_for_episode(T0, K, Twc, 640, 240, size_px=1000).size == 240  # clamped to the image


def test_episode_object_pose_attaches_at_grasp_and_stays_where_released():
    """The rule shared by the mask projector, the dataset builder and filter_node's pose."""
    from cmlf_ros.core.stamped_buffer import StampedBuffer
    from cmlf_ros.core.visual_observer import EpisodeObjectPose

    T0 = np.eye(4)
    T0[:3, 3] = [0.5, 0.0, 0.06]
    tools = StampedBuffer(100)

    def tool_at(z: float, yaw: float = 0.0) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
        T[:3, 3] = [0.5, 0.0, z]
        return T

    s = 1_000_000_000
    for t, z, yaw in ((0, 0.10, 0.0), (1, 0.06, 0.0), (2, 0.06, 0.0), (3, 0.16, 0.0), (4, 0.16, 0.5),
                      (5, 0.16, 0.5), (6, 0.30, 0.5)):
        tools.add(t * s, tool_at(z, yaw))
    track = EpisodeObjectPose(T0, open_margin_m=0.003)
    # PALPATION, GRASP (fingers close to 0.05), LIFT, ROTATE, PLACE: open to 0.06 at t = 5 s
    for t, phase, width in ((0, 1, 0.08), (2, 2, 0.05), (3, 3, 0.05), (4, 4, 0.05), (5, 5, 0.06), (6, 5, 0.08)):
        track.on_action(t * s, phase, width)
    look = tools.at_or_before
    assert track.grasp_ns == 2 * s and track.release_ns == 5 * s
    np.testing.assert_allclose(track.pose(1 * s, look), T0)            # before grasp: the fit
    lifted = track.pose(3 * s, look)                                   # held: follows the tool up 0.10 m
    np.testing.assert_allclose(lifted[:3, 3], [0.5, 0.0, 0.16], atol=1e-12)
    turned = track.pose(4 * s, look)
    np.testing.assert_allclose(turned[:3, :3], tool_at(0.16, 0.5)[:3, :3], atol=1e-12)
    placed = track.pose(6 * s, look)                                   # released at 5 s: stays when the tool leaves
    np.testing.assert_allclose(placed, track.pose(5 * s, look))
    assert placed[2, 3] == pytest.approx(0.16)
    assert track.held_s(1 * s) == 0.0 and track.held_s(4 * s) == pytest.approx(2.0)
    assert track.held_s(6 * s) == pytest.approx(3.0)                   # holding ends at the release


@pytest.fixture(scope="module")
def slipping_episode():
    """A full-length episode whose grasp slips in ROTATE (~10 mm and ~10 degrees in one event)."""
    from cmlf_ros.core.catalog import get_object
    from cmlf_ros.sim.episode import simulate_episode
    from cmlf_ros.sim.protocol import get_config

    ep = simulate_episode(get_object("cylinder_h120_t0"), get_config(3), seed=7, frame_rate_hz=3.0)
    assert ep.info["n_slip_events"] >= 1
    return ep


def _held_pose_errors(ep, cfg):
    """Per held frame: (centre error vs mocap (m), error of the turn about tool y since grasp (rad))."""
    from cmlf_ros.core.geometry import invert

    ob, tool = episode_observer(ep, cfg), tool_lookup(ep)
    ms = ep.mocap_stamps_ns

    def mocap(t):
        return pose_to_matrix(ep.object_pose[_latest(ms, t)])

    def turn(T_tool_obj, T_tool_obj0):
        R = T_tool_obj[:3, :3] @ T_tool_obj0[:3, :3].T
        return np.arctan2(R[0, 2], R[2, 2])

    out, ref = [], None
    for fi, st in enumerate(ep.frame_stamps_ns):
        st = int(st)
        ob.observe(st, (st, ep.color[fi]), (st, ep.depth[fi]), tool)
        if not ob.held(st):
            continue
        g = ob.pose_track.grasp_ns
        if ref is None:
            ref = (invert(tool(g)[1]) @ mocap(g), invert(tool(g)[1]) @ ob.object_pose(g, tool))
        Tt = invert(tool(st)[1])
        est, true = Tt @ ob.object_pose(st, tool), Tt @ mocap(st)
        out.append((np.linalg.norm(est[:3, 3] - true[:3, 3]), turn(est, ref[1]) - turn(true, ref[0])))
    return np.array(out)


def test_slip_correction_tracks_the_object_through_a_slip(slipping_episode):
    err = _held_pose_errors(slipping_episode, VisualObserverConfig())
    rigid = _held_pose_errors(slipping_episode, VisualObserverConfig(refine_slip=False))
    print("centre error mm: corrected max %.1f, rigid max %.1f; turn error deg: corrected max %.1f, rigid max %.1f"
          % (1e3 * err[:, 0].max(), 1e3 * rigid[:, 0].max(), np.degrees(np.abs(err[:, 1])).max(),
             np.degrees(np.abs(rigid[:, 1])).max()))
    assert rigid[:, 0].max() > 0.008 and np.degrees(np.abs(rigid[:, 1])).max() > 5.0   # the slip is real
    # measured: max 4.0 mm (the step of the slip, recovered within ~4 steps), median 0.9 mm
    assert err[:, 0].max() <= 0.005 and np.median(err[:, 0]) <= 0.0015
    assert np.degrees(np.abs(err[:, 1])).max() <= 2.0


def test_slip_refinement_recovers_a_known_slip_among_outliers():
    from cmlf_ros.core.inhand_pose import SlipCorrection, SlipRefineConfig, corrected_offset, refine_slip
    from cmlf_ros.core.mask_projection import surface_samples
    from cmlf_ros.core.superquadric import SuperquadricFit
    from cmlf_ros.core.geometry import transform_points

    rng = np.random.default_rng(0)
    fit = SuperquadricFit(scale=np.array([0.03, 0.025, 0.06]), epsilon=np.array([0.3, 0.8]), T_world_obj=np.eye(4),
                          rmse=0.0, num_points=0, shape_class="cuboid")
    T_tool_obj = np.eye(4)
    T_tool_obj[:3, 3] = [0.0, 0.0, 0.01]
    true = SlipCorrection(0.004, -0.006, np.radians(8.0))
    P = surface_samples(fit, 1500)
    P = P[P[:, 0] > -0.01]                      # one side visible
    pts = transform_points(corrected_offset(T_tool_obj, true.tx, true.tz, true.theta), P)
    pts = pts + rng.normal(0.0, 0.0005, pts.shape)
    pts = np.r_[pts, rng.uniform(-0.08, 0.08, (len(pts) // 5, 3))]   # 20 % outliers
    cfg = SlipRefineConfig()
    got = SlipCorrection()
    for _ in range(6):   # the pull toward the previous correction: a few steps to converge
        got, rms = refine_slip(fit, T_tool_obj, pts, got, cfg)
    assert abs(got.tx - true.tx) < 1e-3 and abs(got.tz - true.tz) < 1e-3
    assert abs(np.degrees(got.theta - true.theta)) < 0.5
    assert rms < 0.0015
    # too few points: the previous correction is kept
    assert refine_slip(fit, T_tool_obj, pts[:cfg.min_points - 1], got, cfg) == (got, float("inf"))


def test_finger_footprint_separates_fingers_from_an_object_bulging_past_the_pads():
    from cmlf_ros.core.inhand_pose import FingerGeometry, on_fingers

    g = FingerGeometry(half_width_x=0.011, z_min=-0.042, z_max=0.018)
    width = 0.05
    pts = np.array([[0.0, 0.027, 0.0],      # on the right finger (beyond the pad face, in its footprint)
                    [0.005, -0.03, -0.03],  # on the left finger
                    [0.02, 0.028, 0.0],     # object bulging past the pad plane beside the finger
                    [0.0, 0.01, 0.0],       # object between the pads
                    [0.0, 0.027, 0.04]])    # below the fingertips
    assert on_fingers(pts, width, g, margin_m=0.002).tolist() == [True, True, False, False, False]
