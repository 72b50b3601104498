"""A camera_info whose principal point is a few pixels off: the mask projector registers the
projected superquadric to the depth image, so a box's lit face stays on the mask
(core.mask_registration, docs/rigs.md)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cmlf_ros.core.belief.evidence import episode_evidence, index
from cmlf_ros.core.catalog import get_object
from cmlf_ros.core.episode_features import episode_features
from cmlf_ros.core.mask_registration import MaskRegistration, shifted_k
from cmlf_ros.core.visual_observer import VisualObserverConfig
from cmlf_ros.sim.episode import simulate_episode
from cmlf_ros.sim.protocol import get_config
from cmlf_ros.sim.rig import Rig
from cmlf_ros.sim.rig_apply import apply_rig

# a camera 1 m above the support plane looking straight down: every pixel's point at depth
# 0.5 m (the object) stands 0.5 m above it, at 1.2 m (far behind) below it
_K = np.array([[100.0, 0.0, 80.0], [0.0, 100.0, 60.0], [0.0, 0.0, 1.0]])
_T_BELOW = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 1.0], [0.0, 0.0, 0.0, 1.0]])
SEED = 3532886586          # a white cube whose lit face is a strip 5 px wide in the image


def _disc(shape: tuple[int, int], centre: tuple[float, float], radius: float) -> np.ndarray:
    v, u = np.mgrid[:shape[0], :shape[1]]
    return (u - centre[0]) ** 2 + (v - centre[1]) ** 2 <= radius ** 2


def test_the_shift_that_puts_the_rendered_surface_on_the_measured_one_is_found():
    H, W = 120, 160
    measured = np.where(_disc((H, W), (83.0, 58.0), 20.0), 0.50, 1.20).astype(np.float32)
    measured[:5] = np.nan                          # no return: never agrees
    zb = np.where(_disc((60, 60), (30.0, 30.0), 20.0), 0.50, np.inf).astype(np.float32)
    reg = MaskRegistration(_K, _T_BELOW, 0.0, 6)
    for _ in range(3):
        reg.add(measured, (zb, 30, 50))            # rendered centre at (80, 60): 3 px left, 2 px low
    assert reg.frames == 3
    assert reg.shift == (3, -2)
    assert shifted_k(np.eye(3) * 100.0, reg.shift)[:2, 2].tolist() == [3.0, -2.0]


def test_a_surface_that_already_agrees_keeps_the_published_camera_info():
    H, W = 120, 160
    measured = np.where(_disc((H, W), (80.0, 60.0), 20.0), 0.50, 1.20).astype(np.float32)
    zb = np.where(_disc((60, 60), (30.0, 30.0), 20.0), 0.50, np.inf).astype(np.float32)
    reg = MaskRegistration(_K, _T_BELOW, 0.0, 6)
    reg.add(measured, (zb, 30, 50))
    assert reg.shift == (0, 0)
    flat = np.full((H, W), 0.5, np.float32)        # nothing to register against: no shift either
    reg = MaskRegistration(_K, _T_BELOW, 0.0, 6)
    reg.add(flat, (zb, 30, 50))
    reg.add(measured, None)
    assert reg.frames == 1 and reg.shift == (0, 0)


def _texture(ep, cfg: VisualObserverConfig) -> tuple[tuple[int, int], float, float]:
    f = episode_features(ep, visual_cfg=cfg)
    e = episode_evidence(f["vision"], f["tactile"], f["action"], f["phase"], f["mask_v"], f["mask_t"],
                         f["info"]["superquadric"], f["vis_ref"])[-1]
    return f["info"]["principal_point_shift_px"], float(e[index("gray_median")]), float(e[index("gray_q75")])


@pytest.fixture(scope="module")
def white_cube():
    return simulate_episode(get_object("cube_h120_t0"), get_config(6), seed=SEED, repetition=0, frame_rate_hz=3.0)


def test_a_principal_point_off_by_4_px_is_registered_and_the_lit_face_read(white_cube):
    on, off = VisualObserverConfig(), replace(VisualObserverConfig(), register_max_shift_px=0)
    shift0, med0, q75_0 = _texture(white_cube, on)
    assert shift0 == (0, 0)                        # the simulator's own camera_info: nothing moves
    assert _texture(white_cube, off)[1:] == (med0, q75_0)
    ep = apply_rig(white_cube, Rig(name="pp", principal_error_px=[3.6, -2.5]), SEED)
    shift, med, q75 = _texture(ep, on)
    assert abs(shift[0] + 3.6) <= 1.0 and abs(shift[1] - 2.5) <= 1.0
    # within a quarter of the gray step between neighbouring textures (0.15 here)
    assert q75 == pytest.approx(q75_0, abs=0.04) and med == pytest.approx(med0, abs=0.04)
    _, _, q75_unregistered = _texture(ep, off)
    assert q75_unregistered < q75_0 - 0.1          # the lit face lost to the table without it
