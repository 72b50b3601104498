"""core.superquadric: accuracy on simulator exploration clouds and on analytic partial views
with 10 % uniform outliers; surface sampling and mesh."""
from __future__ import annotations

import numpy as np
import pytest

from cmlf_ros.core.geometry import pose_to_matrix
from cmlf_ros.core.superquadric import SHAPE_CLASSES, fit_superquadric
from cmlf_ros.core.superquadric_geometry import sq_implicit, superquadric_mesh, superquadric_surface_points

R_CYL, A_ELL, H_CUBE, CUBOID, R_HEX = 0.035, 0.040, 0.032, (0.042, 0.028), 0.036


def analytic_cloud(shape, h, *, outlier_frac=0.0, noise=0.001, n_points=3000, seed=0):
    """Partial views (3 cameras around the front half, bottom unseen) of a primitive resting
    on z = 0, 1 mm noise, uniform outliers in a box around it. Returns points, centre, yaw."""
    rng = np.random.default_rng(seed)
    a3 = h / 2
    n = 20000
    if shape == "ellipsoid":
        v = rng.normal(size=(n, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        P = v * [A_ELL, A_ELL, a3]
        N = P / np.array([A_ELL, A_ELL, a3]) ** 2
    else:
        if shape == "cylinder":
            ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
            V = np.c_[R_CYL * np.cos(ang), R_CYL * np.sin(ang)]
        elif shape == "hexagonal_prism":
            ang = np.arange(6) * np.pi / 3
            V = np.c_[R_HEX * np.cos(ang), R_HEX * np.sin(ang)]
        else:
            a, b = (H_CUBE, H_CUBE) if shape == "cube" else CUBOID
            V = np.array([[a, -b], [a, b], [-a, b], [-a, -b]])
        E = np.roll(V, -1, axis=0) - V
        L = np.linalg.norm(E, axis=1)
        ei = rng.choice(len(V), n, p=L / L.sum())
        xy = V[ei] + E[ei] * rng.uniform(0, 1, n)[:, None]
        nx = np.c_[E[ei][:, 1], -E[ei][:, 0]] / L[ei][:, None]
        side = np.c_[xy, rng.uniform(-a3, a3, n)]
        from matplotlib.path import Path
        c = rng.uniform(V.min(0), V.max(0), (n, 2))
        c = c[Path(V).contains_points(c)][: n // 3]
        P = np.r_[side, np.c_[c, np.full(len(c), a3)]]
        N = np.r_[np.c_[nx, np.zeros(n)], np.tile([0, 0, 1.0], (len(c), 1))]
    yaw = rng.uniform(-np.pi, np.pi)
    cs, sn = np.cos(yaw), np.sin(yaw)
    R = np.array([[cs, -sn, 0], [sn, cs, 0], [0, 0, 1]])
    t = np.array([0.55 + rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), a3])
    P, N = P @ R.T + t, N @ R.T
    vis = np.zeros(len(P), bool)
    for az in np.radians([-40.0, 0.0, 40.0]) + np.pi:
        cam = t + 0.45 * np.array([np.cos(az) * 0.8, np.sin(az) * 0.8, 0.55])
        vis |= np.sum(N * (cam - P), axis=1) > 0
    P = P[vis]
    P = P[rng.choice(len(P), min(n_points, len(P)), replace=False)] + rng.normal(0, noise, (min(n_points, len(P)), 3))
    k = int(round(outlier_frac * len(P) / (1 - outlier_frac)))
    if k:
        P = np.r_[P, rng.uniform(t - [0.1, 0.1, a3], t + [0.1, 0.1, a3 + 0.05], (k, 3))]
    return P[rng.permutation(len(P))], t, yaw


@pytest.mark.parametrize("outliers", [0.0, 0.1])
@pytest.mark.parametrize("shape", SHAPE_CLASSES)
def test_analytic_partial_views(shape, outliers):
    for h, seed in ((0.12, 1), (0.175, 2)):
        P, t, _ = analytic_cloud(shape, h, outlier_frac=outliers, seed=seed + (10 if outliers else 0))
        f = fit_superquadric(P, table_z=0.0, rng=0)
        assert f.shape_class == shape, (h, f.primitive["rms"])
        assert abs(f.height - h) <= 0.005
        assert np.linalg.norm(f.centre - t) <= 0.003
        assert np.allclose(f.T_world_obj[:3, 2], [0, 0, 1])  # upright
        assert f.rmse < 0.003 and f.num_points > 1000


@pytest.fixture(scope="module")
def sim_clouds():
    from cmlf_ros.core.catalog import get_object
    from cmlf_ros.sim.episode import simulate_episode
    from cmlf_ros.sim.protocol import get_config

    out = []
    for shape in SHAPE_CLASSES:
        for h in (120, 175):
            obj = get_object(f"{shape}_h{h}_t{(h // 5) % 5}")
            ep = simulate_episode(obj, get_config(h % 16), seed=h, frame_rate_hz=3.0, duration_scale=0.05)
            pts = np.concatenate([np.asarray(p).reshape(-1, 3) for _, p in ep.clouds])
            out.append((obj, pts, pose_to_matrix(ep.object_pose[0])))
    return out


def test_simulator_clouds(sim_clouds):
    for obj, pts, T in sim_clouds:
        f = fit_superquadric(pts, table_z=0.0, rng=0)
        assert f.shape_class == obj.shape, obj.object_id
        assert abs(f.height - obj.height) <= 0.005, obj.object_id
        assert np.linalg.norm(f.centre - T[:3, 3]) <= 0.003, obj.object_id
        # half-extents close to the catalog's (cross-section model; hexagon: circumradius/apothem)
        he = np.array(obj.half_extents())
        a_prim = np.sort(f.primitive["a_xy_primitive"])
        assert np.allclose(a_prim, np.sort(he[:2]), atol=0.004), (obj.object_id, a_prim, he)


def test_fit_is_deterministic_and_rejects_tiny_clouds():
    P, _, _ = analytic_cloud("cuboid", 0.15, outlier_frac=0.1, seed=5)
    a, b = fit_superquadric(P, rng=0), fit_superquadric(P, rng=0)
    assert np.array_equal(a.T_world_obj, b.T_world_obj) and np.array_equal(a.scale, b.scale)
    with pytest.raises(ValueError, match="too few"):
        fit_superquadric(P[:10])
    # points under the table are ignored (support plane), table height honoured
    f = fit_superquadric(P + [0, 0, 0.3], table_z=0.3, rng=0)
    assert abs(f.height - 0.15) < 0.005 and abs(f.centre[2] - 0.375) < 0.005


def test_surface_points_and_mesh():
    P, _, _ = analytic_cloud("ellipsoid", 0.15, seed=3)
    f = fit_superquadric(P, rng=0)
    S = superquadric_surface_points(f, 2000)
    assert 1500 <= S.shape[0] <= 3000
    F = sq_implicit(S[:, 0], S[:, 1], S[:, 2], *f.scale, *f.epsilon)
    assert np.allclose(F, 1.0, atol=1e-6)
    assert np.all(np.abs(S) <= f.scale * (1 + 1e-9))
    M = superquadric_mesh(f, 8, 16)
    assert M.shape == (8 * 16 * 6, 3)
