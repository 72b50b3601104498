"""Object mask from the superquadric projected into the camera (ROS-free, DESIGN.md §6).

The superquadric surface is sampled in the object frame, moved to the world with the
object pose (the fitted initial pose, or after grasp onset the pose carried by the
gripper through a `RigidAttachment`), transformed into the camera optical frame
(REP 103: z forward, x right, y down) with the camera pose, projected with the pinhole
K and rasterised as the filled convex hull of the projected points (the superquadrics
used here are convex, so is their silhouette), dilated by `dilate_px` pixels.

Optionally (`refine_mask_with_depth`) pixels whose measured depth is clearly in front
of the object (e.g. the gripper fingers occluding it) are removed.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .geometry import invert, transform_points
from .superquadric import SuperquadricFit, superquadric_surface_points

_SHIFT = 4  # sub-pixel bits for cv2 polygon filling


def project_points(points_world: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) world points -> (N, 2) pixel coordinates (u right, v down) and (N,) camera depth z."""
    pc = transform_points(invert(np.asarray(T_world_cam, float)), points_world)
    z = pc[:, 2]
    zs = np.where(z > 1e-6, z, np.nan)
    u = K[0, 0] * pc[:, 0] / zs + K[0, 1] * pc[:, 1] / zs + K[0, 2]
    v = K[1, 1] * pc[:, 1] / zs + K[1, 2]
    return np.c_[u, v], z


def _surface_cache(fit: SuperquadricFit, n: int) -> np.ndarray:
    key = (tuple(np.round(fit.scale, 9)), tuple(np.round(fit.epsilon, 9)), n)
    cache = fit.primitive.setdefault("_surface_cache", {}) if isinstance(fit.primitive, dict) else {}
    if key not in cache:
        cache.clear()
        cache[key] = superquadric_surface_points(fit, n)
    return cache[key]


def project_mask(fit: SuperquadricFit, T_world_obj: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                 width: int, height: int, dilate_px: int = 2, *, num_surface_points: int = 1500) -> np.ndarray:
    """(height, width) bool mask of the superquadric silhouette in the image."""
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    P = transform_points(np.asarray(T_world_obj, float), _surface_cache(fit, num_surface_points))
    uv, z = project_points(P, K, T_world_cam)
    ok = (z > 1e-3) & np.isfinite(uv).all(axis=1)
    mask = np.zeros((int(height), int(width)), dtype=np.uint8)
    if np.count_nonzero(ok) < 3:
        return mask.astype(bool)
    uv = uv[ok]
    # keep far-off points from overflowing the fixed-point polygon coordinates
    lim = 4.0 * max(width, height)
    uv = np.clip(uv, -lim, lim)
    hull = cv2.convexHull(np.round(uv * (1 << _SHIFT)).astype(np.int32))
    cv2.fillConvexPoly(mask, hull, 1, lineType=cv2.LINE_8, shift=_SHIFT)
    if dilate_px > 0:
        k = 2 * int(dilate_px) + 1
        mask = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    return mask.astype(bool)


def object_depth_range(fit: SuperquadricFit, T_world_obj: np.ndarray, T_world_cam: np.ndarray,
                       num_surface_points: int = 1500) -> tuple[float, float]:
    """(nearest, farthest) camera depth of the superquadric surface (m)."""
    P = transform_points(np.asarray(T_world_obj, float), _surface_cache(fit, num_surface_points))
    z = transform_points(invert(np.asarray(T_world_cam, float)), P)[:, 2]
    return float(z.min()), float(z.max())


def refine_mask_with_depth(mask: np.ndarray, depth_m: np.ndarray, z_near: float, margin: float = 0.01) -> np.ndarray:
    """Drop mask pixels whose depth is finite and more than `margin` in front of the
    object's nearest surface point (occluders such as the fingers). NaN depth is kept."""
    d = np.asarray(depth_m)
    front = np.isfinite(d) & (d < z_near - margin)
    return mask & ~front


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    inter = np.count_nonzero(a & b)
    union = np.count_nonzero(a | b)
    return float(inter / union) if union else 1.0


@dataclass
class RigidAttachment:
    """Object rigidly attached to the tool from grasp onset (no slip assumed).

    `T_tool_obj` = inv(T_world_tool at onset) @ T_world_obj at onset.
    """

    T_tool_obj: np.ndarray

    @classmethod
    def capture(cls, T_world_tool: np.ndarray, T_world_obj: np.ndarray) -> "RigidAttachment":
        return cls(invert(np.asarray(T_world_tool, float)) @ np.asarray(T_world_obj, float))

    def object_pose(self, T_world_tool_now: np.ndarray) -> np.ndarray:
        return np.asarray(T_world_tool_now, float) @ self.T_tool_obj
