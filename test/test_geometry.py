"""core.geometry: the quaternion <-> matrix conversions are scipy's (the nodes no longer import
scipy.spatial for them), on random rotations and on the ones where the branch changes."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cmlf_ros.core.geometry import matrix_to_pose, pose_to_matrix, quat_to_rotation, rotation_to_quat


def _quats() -> np.ndarray:
    rng = np.random.default_rng(7)
    q = rng.normal(size=(3000, 4))
    special = np.vstack([np.eye(4), -np.eye(4), np.full((1, 4), 0.5),
                         [[0, 0, np.sqrt(0.5), np.sqrt(0.5)], [1e-9, 0, 0, 1], [1, 1e-9, 0, 0]]])
    return np.vstack([special, q, 1e-3 * q[:20], 1e3 * q[:20]])   # unnormalised too


def test_quaternion_to_matrix_is_scipys():
    for q in _quats():
        np.testing.assert_allclose(quat_to_rotation(q), Rotation.from_quat(q).as_matrix(), rtol=0, atol=2e-15)


def test_matrix_to_quaternion_is_scipys_with_its_sign():
    for q in _quats():
        R = Rotation.from_quat(q).as_matrix()
        np.testing.assert_allclose(rotation_to_quat(R), Rotation.from_matrix(R).as_quat(), rtol=0, atol=2e-15)


def test_pose_round_trip_and_bad_quaternions():
    p = np.array([0.3, -0.2, 0.1, *Rotation.from_euler("xyz", [0.1, -0.4, 2.9]).as_quat()])
    T = pose_to_matrix(p)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(matrix_to_pose(T), p, atol=1e-15)
    for bad in ([0, 0, 0, 0], [np.nan, 0, 0, 1], [np.inf, 0, 0, 1]):
        with pytest.raises(ValueError, match="has no rotation"):
            quat_to_rotation(bad)
