"""Rigid-body helpers shared by simulator, front end and nodes.

Poses are 7-vectors [x, y, z, qx, qy, qz, qw] (metres, unit quaternion, ROS
order) or 4x4 homogeneous matrices T_a_b mapping points in frame b to frame a.
"""
from __future__ import annotations

import numpy as np


def quat_to_rotation(q: np.ndarray) -> np.ndarray:
    """(4,) [qx qy qz qw] -> (3, 3) rotation matrix; the quaternion is normalised first.

    The arithmetic of scipy's ``Rotation.from_quat(q).as_matrix()`` (equality is tested),
    without importing scipy.spatial: 0.4-0.5 s of every node's start-up went to that import,
    and one call costs ~3 us here against ~60 us."""
    x, y, z, w = (float(v) for v in np.asarray(q, np.float64).reshape(4))
    n = (x * x + y * y + z * z + w * w) ** 0.5
    if not 0.0 < n < float("inf"):   # NaN fails both comparisons
        raise ValueError(f"quaternion {[x, y, z, w]} has no rotation (norm {n})")
    x, y, z, w = x / n, y / n, z / n, w / n
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return np.array([[x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw)],
                     [2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw)],
                     [2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2]])


def rotation_to_quat(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> (4,) unit [qx qy qz qw], by the largest of the diagonal and the
    trace (numerically safe for any rotation), with the sign scipy's ``from_matrix`` gives."""
    m = np.asarray(R, np.float64).reshape(3, 3)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    decision = (m[0, 0], m[1, 1], m[2, 2], tr)
    c = max(range(4), key=decision.__getitem__)
    q = [0.0, 0.0, 0.0, 0.0]
    if c != 3:
        i, j, k = c, (c + 1) % 3, (c + 2) % 3
        q[i] = 1 - tr + 2 * m[i, i]
        q[j] = m[j, i] + m[i, j]
        q[k] = m[k, i] + m[i, k]
        q[3] = m[k, j] - m[j, k]
    else:
        q[0] = m[2, 1] - m[1, 2]
        q[1] = m[0, 2] - m[2, 0]
        q[2] = m[1, 0] - m[0, 1]
        q[3] = 1 + tr
    n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]) ** 0.5
    return np.array(q) / n


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """(7,) [x y z qx qy qz qw] -> (4, 4) homogeneous transform."""
    pose = np.asarray(pose, dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = quat_to_rotation(pose[3:7])
    T[:3, 3] = pose[:3]
    return T


def matrix_to_pose(T: np.ndarray) -> np.ndarray:
    """(4, 4) homogeneous transform -> (7,) [x y z qx qy qz qw]."""
    T = np.asarray(T, dtype=np.float64)
    out = np.empty(7)
    out[:3] = T[:3, 3]
    out[3:] = rotation_to_quat(T[:3, :3])
    return out


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform."""
    R, t = T[:3, :3], T[:3, 3]
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ t
    return Ti


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply (4, 4) T to (N, 3) points. (A contiguous R^T and an in-place add: 57 -> 31 us for
    5000 points, same bits; the mask projector calls this ~9 times per step.)"""
    T = np.asarray(T)
    out = np.asarray(points) @ np.ascontiguousarray(T[:3, :3].T)
    out += T[:3, 3]
    return out
