"""Rigid-body helpers shared by simulator, front end and nodes.

Poses are 7-vectors [x, y, z, qx, qy, qz, qw] (metres, unit quaternion, ROS
order) or 4x4 homogeneous matrices T_a_b mapping points in frame b to frame a.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """(7,) [x y z qx qy qz qw] -> (4, 4) homogeneous transform."""
    pose = np.asarray(pose, dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(pose[3:7]).as_matrix()
    T[:3, 3] = pose[:3]
    return T


def matrix_to_pose(T: np.ndarray) -> np.ndarray:
    """(4, 4) homogeneous transform -> (7,) [x y z qx qy qz qw]."""
    T = np.asarray(T, dtype=np.float64)
    out = np.empty(7)
    out[:3] = T[:3, 3]
    out[3:] = Rotation.from_matrix(T[:3, :3]).as_quat()
    return out


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform."""
    R, t = T[:3, :3], T[:3, 3]
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ t
    return Ti


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply (4, 4) T to (N, 3) points."""
    points = np.asarray(points)
    return points @ T[:3, :3].T + T[:3, 3]
