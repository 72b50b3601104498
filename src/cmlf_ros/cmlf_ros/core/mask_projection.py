"""Object mask from the superquadric projected into the camera (ROS-free, docs/design.md §6).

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
from .superquadric import SuperquadricFit
from .superquadric_geometry import superquadric_surface_points

_SHIFT = 4  # sub-pixel bits for cv2 polygon filling


def project_points(points_world: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) world points -> (N, 2) pixel coordinates (u right, v down) and (N,) camera depth z."""
    pc = transform_points(invert(np.asarray(T_world_cam, float)), points_world)
    z = pc[:, 2]
    zs = np.where(z > 1e-6, z, np.nan)
    u = K[0, 0] * pc[:, 0] / zs + K[0, 1] * pc[:, 1] / zs + K[0, 2]
    v = K[1, 1] * pc[:, 1] / zs + K[1, 2]
    return np.stack([u, v], axis=1), z


def surface_samples(fit: SuperquadricFit, n: int) -> np.ndarray:
    """Surface samples of `fit` in its frame, cached on the fit per sample count (the mask, the
    z-buffer and the slip fit use different counts for the same fit every frame)."""
    shape = (tuple(np.round(fit.scale, 9)), tuple(np.round(fit.epsilon, 9)))
    cache = fit.primitive.setdefault("_surface_cache", {}) if isinstance(fit.primitive, dict) else {}
    if cache.get("shape") != shape:
        cache.clear()
        cache["shape"] = shape
    if n not in cache:
        cache[n] = superquadric_surface_points(fit, n)
    return cache[n]


def project_mask(fit: SuperquadricFit, T_world_obj: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                 width: int, height: int, dilate_px: int = 2, *, num_surface_points: int = 1500) -> np.ndarray:
    """(height, width) bool mask of the superquadric silhouette in the image."""
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    P = transform_points(np.asarray(T_world_obj, float), surface_samples(fit, num_surface_points))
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
    P = transform_points(np.asarray(T_world_obj, float), surface_samples(fit, num_surface_points))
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


def render_depth_roi(fit: SuperquadricFit, T_world_obj: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                      width: int, height: int, num_surface_points: int = 12000
                      ) -> tuple[np.ndarray, int, int] | None:
    """:func:`render_depth` restricted to the box around the splats: (zb, v0, u0), zb the
    z-buffer of rows v0.. and columns u0.. of the image (float32 m), every pixel outside the
    box is inf; None if nothing projects. The box is the splats' bounding box grown by the
    3 × 3 min filter's reach (clipped to the image), so its values are the full image's."""
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    P = transform_points(np.asarray(T_world_obj, float), surface_samples(fit, num_surface_points))
    uv, z = project_points(P, K, T_world_cam)
    # points behind the camera project to NaN: off-image (-1)
    uvi = np.round(uv if np.isfinite(uv).all() else np.nan_to_num(uv, nan=-1.0)).astype(np.int64)
    u, v = uvi[:, 0], uvi[:, 1]
    ok = (z > 1e-3) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    if not ok.any():
        return None
    u, v, zf = u[ok], v[ok], z[ok].astype(np.float32)
    u0, v0 = max(int(u.min()) - 1, 0), max(int(v.min()) - 1, 0)
    u1, v1 = min(int(u.max()) + 2, int(width)), min(int(v.max()) + 2, int(height))
    w = u1 - u0
    zb = np.full((v1 - v0) * w, np.inf, dtype=np.float32)
    # the nearest splat per pixel; ufunc.at on one flat index is ~6x faster than on (row, col)
    np.minimum.at(zb, (v - v0) * w + (u - u0), zf)
    # min filter closes splat holes; outside the image and the box everything is inf, so the
    # constant border (the "+inf" of erosion) gives the full image's result
    zb = cv2.erode(zb.reshape(v1 - v0, w), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT,
                   borderValue=np.inf)
    return zb, v0, u0


def render_depth(fit: SuperquadricFit, T_world_obj: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                 width: int, height: int, num_surface_points: int = 12000) -> np.ndarray:
    """(H, W) float32 z-buffer of the superquadric (camera z of its nearest surface, inf where
    it does not project): dense surface splats, holes closed by a 3 × 3 min filter."""
    full = np.full((int(height), int(width)), np.inf, dtype=np.float32)
    got = render_depth_roi(fit, T_world_obj, K, T_world_cam, width, height, num_surface_points)
    if got is not None:
        zb, v0, u0 = got
        full[v0:v0 + zb.shape[0], u0:u0 + zb.shape[1]] = zb
    return full


def refine_mask_with_rendered_depth(mask: np.ndarray, depth_m: np.ndarray, fit: SuperquadricFit,
                                    T_world_obj: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                                    margin_front: float = 0.005, margin_back: float | None = 0.015) -> np.ndarray:
    """Depth-consistency refinement of a projected mask.

    Drops mask pixels whose measured depth is more than `margin_front` in front of the
    rendered superquadric surface at that pixel (occluders: fingers, palm) or, unless
    margin_back is None, more than `margin_back` behind it (background seen past the
    silhouette: dilation, fit error). NaN depth and pixels without a rendered surface are kept.
    """
    H, W = mask.shape
    out = np.array(mask, dtype=bool)
    got = render_depth_roi(fit, T_world_obj, K, T_world_cam, W, H)
    if got is None:   # no rendered surface anywhere: nothing to compare with
        return out
    zb, v0, u0 = got
    box = (slice(v0, v0 + zb.shape[0]), slice(u0, u0 + zb.shape[1]))
    d = np.asarray(depth_m)[box]
    fin = np.isfinite(d) & np.isfinite(zb)
    bad = fin & (d < zb - margin_front)
    if margin_back is not None:
        bad |= fin & (d > zb + margin_back)
    out[box] &= ~bad
    return out


class ObjectPoseTracker:
    """World <- object pose through an interaction (docs/design.md §6: rigid attachment, no slip).

    Before grasp onset: the fitted initial pose. `grasp(T_world_tool)` at grasp onset
    captures the offset object <- tool; `release(T_world_tool)` (fingers opening in PLACE)
    freezes the object where the gripper left it. `pose(T_world_tool_now)`. When grasp and
    release happen is decided from the actions by `visual_observer.EpisodeObjectPose`.
    """

    def __init__(self, T_world_obj0: np.ndarray):
        self.T0 = np.asarray(T_world_obj0, float)
        self.attachment: RigidAttachment | None = None
        self.T_frozen: np.ndarray | None = None
        self.grasped = False
        self.released = False

    def grasp(self, T_world_tool: np.ndarray) -> None:
        self.attachment = RigidAttachment.capture(T_world_tool, self.T0)
        self.grasped = True

    def release(self, T_world_tool: np.ndarray) -> None:
        if self.attachment is not None:
            self.T_frozen = self.attachment.object_pose(T_world_tool)
        self.released = True

    def pose(self, T_world_tool_now: np.ndarray | None) -> np.ndarray:
        if self.released and self.T_frozen is not None:
            return self.T_frozen
        if self.attachment is not None and T_world_tool_now is not None:
            return self.attachment.object_pose(T_world_tool_now)
        return self.T0


DEFAULT_DILATE_PX = 1


def object_mask(fit: SuperquadricFit, T_world_obj: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                width: int, height: int, depth_m: np.ndarray | None = None, *,
                dilate_px: int = DEFAULT_DILATE_PX, refine: bool = True,
                margin_front: float = 0.005, margin_back: float | None = 0.015) -> np.ndarray:
    """The mask the mask projector publishes (one entry point for node and dataset builder):
    projected superquadric silhouette dilated by `dilate_px`, then (with a depth image and
    refine=True) depth-consistency refinement against the rendered superquadric surface."""
    m = project_mask(fit, T_world_obj, K, T_world_cam, width, height, dilate_px=dilate_px)
    if refine and depth_m is not None:
        m = refine_mask_with_rendered_depth(m, depth_m, fit, T_world_obj, K, T_world_cam,
                                            margin_front=margin_front, margin_back=margin_back)
    return m
