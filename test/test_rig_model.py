"""Rigs other than the simulator's: the rig model (sim/rig.py, sim/rig_apply.py), the estimator's
tare, bounds and rig check (core/belief), and the calibration's fit (core/belief/rig_calibration.py),
on data whose rig is known."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from cmlf_ros.core.belief.bounds import DEPTH_SCALE_STD, bound_belief, published_ranges
from cmlf_ros.core.belief.evidence import EVIDENCE_NAMES, index
from cmlf_ros.core.belief.rig_calibration import RigCalibration
from cmlf_ros.core.belief.rig_check import LIMITS, check_rig
from cmlf_ros.core.belief.touch_evidence import TouchEvidence
from cmlf_ros.core.phases import GRASP, LIFT, PALPATION, PLACE
from cmlf_ros.core.catalog import get_object
from cmlf_ros.sim.episode import simulate_episode
from cmlf_ros.sim.protocol import get_config
from cmlf_ros.sim.rig import RANGES, Rig, draw_rig, load_rig, nominal_rig, rig_named, save_rig
from cmlf_ros.sim.rig_apply import apply_rig

sys.path.insert(0, str(Path(__file__).parent / "helpers"))
from touch_windows import window



@pytest.fixture(scope="module")
def episode():
    return simulate_episode(get_object("cube_h150_t2"), get_config(3), seed=5, frame_rate_hz=3.0, duration_scale=0.5)


def test_random_rigs_are_reproducible_and_inside_the_documented_ranges():
    a, b = draw_rig(11), draw_rig(11)
    assert a == b and a != draw_rig(12)
    for seed in range(20):
        r = draw_rig(seed)
        assert RANGES["gamma"][0] <= r.gamma <= RANGES["gamma"][1]
        assert RANGES["camera_gain"][0] <= r.camera_gain <= RANGES["camera_gain"][1]
        assert np.abs(r.array("bias_n")).max() <= 0.1
        assert r.rate_hz in (500, 600, 1000)
        assert abs(r.clock_offset_s) <= 0.02
    gains = np.concatenate([draw_rig(s).array("gain").ravel() for s in range(20)])
    assert 0.08 < np.std(np.log(gains)) < 0.12          # sigma 10 % per pillar-axis
    only_gain = draw_rig(11, ("gain",))
    assert only_gain.shift_kinds() == ["gain"] and only_gain.gain == a.gain
    assert nominal_rig().is_nominal and nominal_rig().shift_kinds() == []


def test_rig_yaml_round_trips_and_names_a_bad_key(tmp_path):
    r = draw_rig(3)
    back = load_rig(save_rig(r, tmp_path / "rig.yaml"))
    assert np.allclose(back.array("gain"), r.array("gain")) and back.rate_hz == r.rate_hz
    (tmp_path / "bad.yaml").write_text("gamma: 1.2\nexposure_time: 3\n")
    with pytest.raises(ValueError, match=r"unknown rig parameter\(s\) \['exposure_time'\]"):
        load_rig(tmp_path / "bad.yaml")
    (tmp_path / "shape.yaml").write_text("gain: [1.0, 1.0]\n")
    with pytest.raises(ValueError, match="'gain' must be finite with shape"):
        load_rig(tmp_path / "shape.yaml")
    with pytest.raises(ValueError, match="needs a rig seed"):
        rig_named("random")


def test_a_rig_records_gains_rate_camera_and_clock_as_drawn(episode):
    rig = draw_rig(4)
    shifted = apply_rig(episode, rig, seed=1)
    assert apply_rig(episode, nominal_rig(), seed=1) is episode
    left, left0 = shifted.tactile[0], episode.tactile[0]
    period = np.median(np.diff(left.stamps_ns)) / 1e9
    assert period == pytest.approx(1.0 / rig.rate_hz, rel=0.02)
    # per pillar-axis: the recorded force is the true one through that pillar's gain
    p = int(np.argmax(left0.pillar_force[:, :, 2].max(axis=0)))       # the most loaded pillar
    t = np.interp(left.stamps_ns, left0.stamps_ns, left0.pillar_force[:, p, 2])
    loaded = t > 0.3 * t.max()
    assert loaded.sum() > 100
    slope = np.polyfit(t[loaded], left.pillar_force[loaded, p, 2], 1)[0]
    assert slope == pytest.approx(rig.array("gain")[0, p, 2], rel=0.05)
    assert np.allclose(left.global_force, left.pillar_force.sum(axis=1), atol=1e-4)
    dt = (shifted.frame_stamps_ns - episode.frame_stamps_ns) / 1e9
    assert np.allclose(dt, rig.clock_offset_s, atol=1e-9)
    v = episode.color.astype(float) / 255
    response = rig.camera_gain * rig.white_balance[1] * (rig.exposure ** (1 / 2.2) * v[..., 1]) ** rig.gamma
    expect = np.clip(response, 0, 1)
    assert np.abs(shifted.color[..., 1] / 255 - expect).mean() < 0.02
    assert shifted.camera.K[0, 0] == pytest.approx(episode.camera.K[0, 0] * (1 + rig.focal_error[0]))


def protocol(offset, drift_after: float = 0.0, noise: float = 1e-4) -> np.ndarray:
    """The evidence vector (NUM_EVIDENCE,) of a scripted touch protocol, no frames."""
    te = TouchEvidence()
    for _ in range(6):
        te.add(window(offset=offset, noise=noise), np.array([0.09, 0, 0]), PALPATION)
    for j in range(6):
        te.add(window(0.8 * j, offset=offset, noise=noise), np.array([0.07 - 0.003 * j, 0, 0]), GRASP)
    for j in range(12):
        te.add(window(4.0, 0.5 * 9.81 if j >= 2 else 0.0, offset=offset, noise=noise),
               np.array([0.055, 0.01 if j >= 1 else 0.0, 0]), LIFT)
    for _ in range(4):
        te.add(window(offset=offset + drift_after, noise=noise), np.array([0.09, 0, 0]), PLACE)
    touch = te.features()
    return np.concatenate([touch, np.zeros(len(EVIDENCE_NAMES) - len(touch))])


def test_the_tare_removes_a_residual_offset_that_used_to_hide_the_first_contact():
    """A rig whose tare left +0.05 N on every pillar-axis: 0.9 N summed over the 18 normal
    channels, far above the 0.08 N contact threshold. Taring from the first unloaded window
    gives the same evidence as a zero-offset rig."""
    offset = np.zeros(80)
    offset[np.r_[2:20, 24:42, 46:64]] = 0.05
    offset[[0, 1, 22, 23, 44, 45]] = 0.45
    clean, shifted = protocol(0.0), protocol(offset)
    for name in ("held_load_kg", "log_k_at_1N", "log_k_at_2N", "levels_reached", "n_held"):
        assert shifted[index(name)] == pytest.approx(clean[index(name)], rel=1e-3, abs=1e-3), name
    assert clean[index("held_load_kg")] == pytest.approx(0.5, abs=0.01)
    assert shifted[index("tare_offset_n")] == pytest.approx(math.sqrt((54 * 0.05 ** 2) / 54), rel=0.01)


def test_drift_after_the_release_is_measured_and_warns_for_mass():
    drift = np.zeros(80)
    drift[np.r_[2:20, 24:42, 46:64]] = 0.3
    e = protocol(0.0, drift_after=drift)
    assert e[index("drift_n")] == pytest.approx(0.3, rel=0.01)
    check = check_rig(e, {}, mass=0.5)
    assert not check.consistent and "mass" in check.causes and "drift 0.3 N" in check.summary()
    assert check.extra[4] == pytest.approx(0.3 * math.sqrt(18) / 9.81, rel=1e-3)
    quiet = check_rig(protocol(0.0), {}, mass=0.5)
    assert quiet.consistent and quiet.summary() == "rig consistent"


def test_noise_beyond_the_calibrated_level_names_stiffness_and_friction():
    e = np.zeros(len(EVIDENCE_NAMES))
    e[index("tare_noise_n")] = 2 * LIMITS["noise_n"]
    c = check_rig(e, {"friction": 0.5}, mass=0.3)
    assert set(c.causes) == {"stiffness", "friction"}
    assert "outside the training range" in " ".join(c.causes["friction"])


def test_no_published_mean_leaves_its_range_and_a_moved_mean_says_so():
    ranges = published_ranges(np.array([[0, 4], [0.12, 0.175], [0, 1], [3e3, 25e3], [0.3, 0.7], [0.1, 0.8]]))
    assert ranges[5].tolist() == pytest.approx([0.0, 0.975])
    mean, std = [2.0, 0.15, 1.02, 1e4, 0.3, 625.0], [0.1, 0.002, 0.01, 500, 0.01, 0.12]
    moved = bound_belief(mean, std, ranges)
    assert moved == [False, False, True, False, False, True]
    assert mean[2] == 1.0 and std[2] == pytest.approx(0.02)
    assert mean[5] == pytest.approx(0.975) and std[5] == pytest.approx(0.975)   # "I do not know"
    mean, std = [2.0, 0.15, 0.5, 1e4, math.nan, 0.3], [0.1] * 6
    bound_belief(mean, std, ranges)
    assert math.isfinite(mean[4]) and ranges[4, 0] <= mean[4] <= ranges[4, 1]
    assert DEPTH_SCALE_STD == pytest.approx(0.01155, abs=1e-5)


def test_calibration_learns_a_rig_offset_and_slope_and_rescales_the_std():
    rng = np.random.default_rng(3)
    n = 20
    t = np.column_stack([np.zeros(n), rng.uniform(0.12, 0.175, n), rng.uniform(0, 1, n),
                         np.log(rng.uniform(3e3, 25e3, n)), rng.uniform(0.3, 0.7, n), rng.uniform(0.1, 0.8, n)])
    # the rig reads mass 8 % high plus 20 g, with 5 g noise, against a trained std of 30 g
    z = t.copy()
    z[:, 4] = 1.08 * t[:, 4] + 0.02 + rng.normal(0, 0.005, n)
    sig = np.full((n, 6), 0.03)
    labels = np.full((n, 6), np.nan)
    labels[:, 4] = t[:, 4]
    one = RigCalibration.fit(z[:1], sig[:1], labels[:1])
    assert one.slope[4] == 1.0 and one.offset[4] == pytest.approx((t[0, 4] - z[0, 4]) / 2)
    cal = RigCalibration.fit(z, sig, labels)
    pred = cal.offset[4] + cal.slope[4] * z[:, 4]
    assert np.sqrt(np.mean((pred - t[:, 4]) ** 2)) < 0.01 < np.sqrt(np.mean((z[:, 4] - t[:, 4]) ** 2))
    assert 0.25 <= cal.std_scale[4] < 0.6            # 30 g trained std; the calibrated error is ~5-10 g
    # a property whose error is mostly the episode's (30 pseudo-episodes) keeps most of its std
    slow = RigCalibration.fit(z[:10], sig[:10], labels[:10], shrinkage=np.full(6, 30.0))
    assert slow.std_scale[4] > 0.85
    assert cal.episodes.tolist() == [0, 0, 0, 0, n, 0] and cal.slope[2] == 1.0   # unlabelled: untouched


def test_a_few_episodes_narrow_the_std_only_where_the_error_is_the_rigs():
    """Below AFFINE_MIN episodes the offset's predictive std: a size error that is mostly the
    rig's depth scale (0.2 pseudo-episodes) loses ~45 % of its std after one episode, a
    friction error that is mostly the grasp's (50) keeps it."""
    rng = np.random.default_rng(5)
    t = np.column_stack([np.zeros(3), rng.uniform(0.12, 0.175, 3), np.full(3, 0.5), np.full(3, 9.0),
                         np.full(3, 0.5), rng.uniform(0.1, 0.8, 3)])
    z = t.copy()
    z[:, 1] *= 1.015                                  # the rig's depth scale reads 1.5 % large
    sig = np.full((3, 6), 0.01)
    k = np.array([0.2, 0.2, 50, 30, 3.5, 50])
    one = RigCalibration.fit(z[:1], sig[:1], t[:1], z[:1, 1], k, size_std_fraction=DEPTH_SCALE_STD)
    assert one.std_scale[1] == pytest.approx(0.553, abs=0.002)
    assert one.size_std_fraction == pytest.approx(DEPTH_SCALE_STD * 0.553, rel=0.005)   # 0.64 % of the size
    assert one.std_scale[5] > 0.999 and one.std_scale[4] == pytest.approx(0.975, abs=0.002)
    three = RigCalibration.fit(z, sig, t, z[:, 1], k, size_std_fraction=DEPTH_SCALE_STD)
    assert three.std_scale[1] == pytest.approx(0.468, abs=0.002)
    # the offset takes out 3 / 3.2 of the mean error: what is left is below 0.6 % of the size
    assert np.abs(three.offset[1] + three.slope[1] * z[:, 1] - t[:, 1]).max() < 0.006 * t[:, 1].max()
    assert RigCalibration.fit(z[:1], sig[:1], t[:1]).size_std_fraction is None   # no floor given: none set


def test_calibration_file_errors_name_the_field(tmp_path):
    p = tmp_path / "rig_calibration.json"
    RigCalibration(offset=np.array([0, 0, 0.1, 0, 0, 0.0])).save(p)
    assert RigCalibration.load(p).offset[2] == pytest.approx(0.1)
    p.write_text('{"format": "cmlf-rig-calibration/1", "properties": {"mass": {"offset": 0.1}}}')
    with pytest.raises(ValueError, match="properties.mass needs numeric offset, slope and std_scale"):
        RigCalibration.load(p)
    p.write_text('{"format": "x"}')
    with pytest.raises(ValueError, match="field 'format' is 'x'"):
        RigCalibration.load(p)


def test_a_nominal_rig_is_the_default_everywhere():
    assert Rig() == nominal_rig() and rig_named("nominal").is_nominal


def test_a_drift_seen_after_the_release_corrects_the_held_load():
    """The vertical shear channels drift linearly by 0.6 N (summed) from the tare to the release:
    while held the load reads up to 0.06 kg light; once the released sensors show the drift,
    the held load is corrected back to the mass."""
    drift = np.zeros(80)
    drift[[22, 23]] = 0.3                  # both sensors' global y: the pads' summed vertical shear
    te = TouchEvidence()
    k, total = 0, 28
    plan = [(PALPATION, 0.0, 0.0)] * 6 + [(GRASP, 0.8 * j, 0.0) for j in range(6)] + \
        [(LIFT, 4.0, 0.5 * 9.81 if j >= 2 else 0.0) for j in range(12)] + [(PLACE, 0.0, 0.0)] * 4
    held = []
    for phase, normal, load in plan:
        w = window(normal, load, offset=drift * k / (total - 1))
        width = 0.07 - 0.003 * min(max(k - 6, 0), 5) if phase != PLACE else 0.09
        te.add(w, np.array([width, 0.01 if phase == LIFT and k > 12 else 0.0, 0]), phase)
        if phase == LIFT:
            held.append(te.features()[index("held_load_kg")])
        k += 1
    assert held[-1] < 0.5 - 0.02                          # drifted while held (before the release)
    assert te.features()[index("held_load_kg")] == pytest.approx(0.5, abs=0.005)
