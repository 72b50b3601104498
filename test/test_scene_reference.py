"""Texture read through the scene references: another camera's exposure, gain and gamma do not
pass for another texture (core.scene_reference, docs/rigs.md)."""
from __future__ import annotations

import numpy as np
import pytest

from cmlf_ros.core.belief.evidence import EVIDENCE_NAMES, episode_evidence, index
from cmlf_ros.core.belief.rig_check import GAIN_ONLY_TEXTURE_STD, UNREFERENCED_TEXTURE_STD, check_rig
from cmlf_ros.core.catalog import get_object
from cmlf_ros.core.episode_features import episode_features
from cmlf_ros.core.scene_reference import (NOMINAL_HIGH_GRAY, NOMINAL_LOW_GRAY, SceneReferenceConfig, nominal_gray,
                                           reference_grays, validate_roi)
from cmlf_ros.sim.episode import simulate_episode
from cmlf_ros.sim.protocol import get_config
from cmlf_ros.sim.rig import Rig
from cmlf_ros.sim.rig_apply import apply_rig


def test_a_power_law_camera_maps_back_to_the_nominal_gray():
    lo0, hi0, obj0 = NOMINAL_LOW_GRAY, NOMINAL_HIGH_GRAY, np.array([0.05, 0.3, 0.9])
    for gain, gamma in ((1.0, 1.0), (0.7, 1.4), (1.1, 0.75), (0.85, 1.25)):   # references unclipped
        ref = gain * np.array([lo0, hi0]) ** gamma
        assert nominal_gray(gain * obj0 ** gamma, ref) == pytest.approx(obj0, rel=1e-9)


def test_a_missing_or_clipped_reference_corrects_less_and_never_fails():
    g = np.array([0.2, 0.5])
    assert nominal_gray(g, None) == pytest.approx(g)
    assert nominal_gray(g, np.array([np.nan, np.nan])) == pytest.approx(g)
    # background clipped by the sensor: gain only, from the table
    assert nominal_gray(g, np.array([0.31, 0.999])) == pytest.approx(g * NOMINAL_LOW_GRAY / 0.31)


def test_reference_regions_skip_the_object_mask():
    rgb = np.full((100, 200, 3), 120, np.uint8)
    rgb[:10] = 200
    mask = np.zeros((100, 200), bool)
    rgb[90:, :150], mask[90:, :150] = 0, True    # the object covers most of the table strip
    ref = reference_grays(rgb, mask, SceneReferenceConfig((0.0, 0.9, 1.0, 0.1), (0.0, 0.0, 1.0, 0.1)))
    assert ref.tolist() == pytest.approx([120 / 255, 200 / 255], abs=1e-6)
    off = reference_grays(rgb, None, SceneReferenceConfig((), (0.0, 0.0, 1.0, 0.1)))
    assert np.isnan(off[0]) and off[1] == pytest.approx(200 / 255)


def test_a_bad_region_is_named():
    assert validate_roi([0.0, 0.9, 0.0, 0.1], "reference_low_roi") == ()
    with pytest.raises(ValueError, match=r"reference_low_roi must be \[x, y, w, h\].*got \[0.5, 0.9, 0.8, 0.1\]"):
        validate_roi([0.5, 0.9, 0.8, 0.1], "reference_low_roi")
    with pytest.raises(ValueError, match="reference_high_roi"):
        validate_roi([0.0, 0.0, 1.0], "reference_high_roi")


def _texture_gray(ep, use_reference: bool) -> float:
    f = episode_features(ep)
    e = episode_evidence(f["vision"], f["tactile"], f["action"], f["phase"], f["mask_v"], f["mask_t"],
                         f["info"]["superquadric"], f["vis_ref"] if use_reference else None)
    return float(e[-1, index("gray_median")]), e[-1]


def test_texture_gray_holds_across_cameras_through_the_references():
    """One simulated episode seen by the nominal camera and by three other cameras of the
    documented range: read through the references, the object's median gray moves by at most
    0.03; read in each camera's own levels it moves by more than 0.08 on at least one."""
    ep = simulate_episode(get_object("cylinder_h150_t0"), get_config(3), seed=4, frame_rate_hz=3.0)
    base, ev = _texture_gray(ep, True)
    base_raw = _texture_gray(ep, False)[0]
    assert ev[index("ref_frames")] == ev[index("n_frames")] > 5
    cams = [Rig(exposure=0.85, gamma=1.3, camera_gain=0.8, white_balance=[1.05, 1.0, 0.93], pixel_noise_dn=3.0),
            Rig(exposure=1.2, gamma=0.75, camera_gain=1.0, white_balance=[0.95, 1.0, 1.06], pixel_noise_dn=2.0),
            Rig(exposure=1.0, gamma=1.15, camera_gain=1.2, pixel_noise_dn=1.0)]
    raw_moves = []
    for rig in cams:
        shifted = apply_rig(ep, rig, 4)
        assert abs(_texture_gray(shifted, True)[0] - base) <= 0.03
        raw_moves.append(abs(_texture_gray(shifted, False)[0] - base_raw))
    assert max(raw_moves) > 0.08


def test_frames_without_a_usable_reference_widen_texture_and_say_so():
    e = np.zeros(len(EVIDENCE_NAMES))
    e[index("n_frames")], e[index("ref_low")], e[index("ref_high")] = 12, np.nan, np.nan
    c = check_rig(e, {}, mass=0.3)
    assert set(c.causes) == {"visual_texture"} and "no usable scene reference" in c.summary()
    assert c.extra[2] == pytest.approx(UNREFERENCED_TEXTURE_STD)
    e[index("ref_low")] = 0.7     # the table alone: the gain is corrected, the gamma is not
    c = check_rig(e, {}, mass=0.3)
    assert "gain only" in c.summary() and c.extra[2] == pytest.approx(GAIN_ONLY_TEXTURE_STD)
    e[index("ref_frames")] = 12
    assert check_rig(e, {}, mass=0.3).consistent
    # a rig calibrated on such frames reads texture in its own levels on purpose
    e[index("ref_frames")] = 0
    assert check_rig(e, {}, mass=0.3, reference={"unreferenced_texture": 1.0}).consistent
