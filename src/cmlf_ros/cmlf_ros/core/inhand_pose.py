"""The held object in the depth image (ROS-free): which pixels are the fingers, and how far
the object has slipped in the grasp.

docs/design.md §6 attaches the object rigidly to the tool at grasp onset. Two facts of a
parallel-jaw grasp make the depth image more informative than that rule:

* **The fingers are where the gripper says.** Tool y is the finger closing axis
  (``InteractionAction.rotation_velocity`` doc); the pads' inner faces are at
  ``y_tool = ±gripper_width / 2`` and each finger covers a known footprint in tool x and z
  (:class:`FingerGeometry`, from the gripper's description). A measured 3-D point inside
  that footprint and beyond a pad's inner face is a finger, not the object, though its depth
  is within the depth-consistency margin of the rendered surface where the fingers touch the
  object. :func:`drop_finger_pixels` removes those pixels from the mask. (A compressed
  object bulges past the pad planes beside the pads, so the footprint matters: a plain slab
  |y_tool| <= width / 2 would cut the object too.)
* **In-grasp slip is planar.** Pressed between two parallel pads, the object can slide in
  the pad plane (tool x, z) and turn about the pad normal (tool y), not otherwise.
  :func:`refine_slip` fits that 3-DOF correction of the attached pose to the object's
  visible surface points (between the pads, above the table) with a robust least-squares
  fit of the superquadric's radial distance, starting from the previous correction.
  The points used are the visible surface near the predicted object, off the fingers and
  above the table.

Units: metres, radians; depth images (H, W) float32 metres with NaN = no return; poses are
(4, 4) T_a_b (see geometry.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .geometry import invert, transform_points
from .mask_projection import project_points, surface_samples
from .superquadric import SuperquadricFit
from .superquadric_geometry import sq_radial_residual


def backproject(us: np.ndarray, vs: np.ndarray, z: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """(N,) pixel columns, rows and camera depths -> (N, 3) world points (pinhole K, with skew)."""
    K = np.asarray(K, np.float64).reshape(3, 3)
    z = np.asarray(z, np.float64)
    yc = (np.asarray(vs, np.float64) - K[1, 2]) / K[1, 1] * z
    xc = (np.asarray(us, np.float64) - K[0, 2] - K[0, 1] * yc / np.where(z > 0, z, 1.0)) / K[0, 0] * z
    return transform_points(np.asarray(T_world_cam, np.float64), np.stack([xc, yc, z], axis=1))


def mask_pixels(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of a (H, W) mask's set pixels, in np.nonzero's (row-major) order.
    cv2.findNonZero: 40 us against np.nonzero's 400 us for a 640 x 240 mask."""
    m = np.asarray(mask)
    if m.ndim != 2:
        return np.nonzero(m)
    pts = cv2.findNonZero(m.view(np.uint8) if m.dtype == bool else (m != 0).view(np.uint8))
    if pts is None:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    pts = pts.reshape(-1, 2)
    return pts[:, 1].astype(np.intp), pts[:, 0].astype(np.intp)


@dataclass(frozen=True)
class FingerGeometry:
    """Footprint of each finger in the tool frame (m): |x| <= half_width_x, z_min <= z <= z_max
    (tool z points from the palm toward the fingertips), from the pad's inner face
    (|y| = gripper_width / 2) outward. Defaults: the bundled simulator's fingers."""

    half_width_x: float = 0.011
    z_min: float = -0.042
    z_max: float = 0.018


def on_fingers(points_tool: np.ndarray, gripper_width_m: float, geom: FingerGeometry = FingerGeometry(),
               margin_m: float = 0.002) -> np.ndarray:
    """(N,) bool: tool-frame points (N, 3) inside a finger's footprint (grown by margin) and
    beyond its pad's inner face (less margin)."""
    p = np.asarray(points_tool)
    m = float(margin_m)
    return ((np.abs(p[:, 0]) <= geom.half_width_x + m) & (p[:, 2] >= geom.z_min - m) & (p[:, 2] <= geom.z_max + m)
            & (np.abs(p[:, 1]) >= 0.5 * float(gripper_width_m) - m))


def drop_finger_pixels(mask: np.ndarray, depth_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                       T_world_tool: np.ndarray, gripper_width_m: float, geom: FingerGeometry = FingerGeometry(),
                       margin_m: float = 0.002) -> np.ndarray:
    """`mask` without the pixels whose measured point is on a finger (:func:`on_fingers`).
    Pixels without depth are kept."""
    vs, us = mask_pixels(mask)
    d = np.asarray(depth_m)[vs, us]
    ok = np.isfinite(d) & (d > 0)
    if not ok.any():
        return mask
    p = backproject(us[ok], vs[ok], d[ok], K, T_world_cam)
    bad = on_fingers(transform_points(invert(np.asarray(T_world_tool, np.float64)), p), gripper_width_m, geom,
                     margin_m)
    out = np.asarray(mask, bool).copy()
    out[vs[ok][bad], us[ok][bad]] = False
    return out


@dataclass(frozen=True)
class SlipRefineConfig:
    """Parameters of :func:`slip_points` and :func:`refine_slip`. Not node parameters: the defaults
    were tuned on the simulator's episodes (bench_superquadric.py --mask-iou)."""

    roi_margin_px: int = 15          # search region: predicted silhouette's bounding box grown by this
    stride: int = 2                  # every stride-th pixel of it in u and v
    iterations: int = 8              # Gauss-Newton iterations at most
    finger_margin_m: float = 0.004   # points this close to a finger are not used (contact zone)
    table_clearance_m: float = 0.004  # points this close above the table are the table
    max_points: int = 500            # points used (evenly subsampled)
    min_points: int = 60             # fewer usable points: no update
    loss_scale_m: float = 0.002      # soft-L1 scale of the radial residual
    gate_m: float = 0.02             # points farther than this from the predicted surface are ignored
    max_step_m: float = 0.01         # largest translation change per update
    max_step_rad: float = 0.2        # largest rotation change per update
    prior_m: float = 0.008           # pull toward the previous correction (1-sigma, per update)
    prior_rad: float = 0.12


@dataclass
class SlipCorrection:
    """tx, tz (m) and theta (rad): the held object, in the tool frame, translated along x and
    z and turned about the tool-y axis through its own centre, relative to the attached pose."""

    tx: float = 0.0
    tz: float = 0.0
    theta: float = 0.0

    def apply(self, T_world_tool: np.ndarray, T_tool_obj: np.ndarray) -> np.ndarray:
        """World <- object for the attached offset T_tool_obj corrected by this slip."""
        T_tool_obj = corrected_offset(np.asarray(T_tool_obj, np.float64), self.tx, self.tz, self.theta)
        return np.asarray(T_world_tool, np.float64) @ T_tool_obj


def corrected_offset(T_tool_obj: np.ndarray, tx: float, tz: float, th: float) -> np.ndarray:
    """(4, 4) tool <- object offset T_tool_obj moved by (tx, 0, tz) m and turned by th rad about
    tool y through the object's centre (see SlipCorrection)."""
    c, s = np.cos(th), np.sin(th)
    Ry = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    T = T_tool_obj.copy()
    T[:3, :3] = Ry @ T_tool_obj[:3, :3]
    T[:3, 3] = T_tool_obj[:3, 3] + np.array([tx, 0.0, tz])
    return T


def slip_points(fit: SuperquadricFit, T_world_obj_pred: np.ndarray, T_world_tool: np.ndarray,
                depth_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, gripper_width_m: float,
                cfg: SlipRefineConfig = SlipRefineConfig(), table_z: float = 0.0,
                geom: FingerGeometry = FingerGeometry()) -> np.ndarray:
    """(N, 3) tool-frame points of the held object's visible surface: every `stride`-th depth
    pixel of the predicted silhouette's bounding box grown by `roi_margin_px`, off the fingers
    (by finger_margin_m) and the palm side of their base, above the table, within `gate_m` of
    the predicted surface; evenly subsampled to `max_points`."""
    H, W = depth_m.shape
    P = transform_points(np.asarray(T_world_obj_pred, float), surface_samples(fit, 1500))
    uv, z = project_points(P, np.asarray(K, np.float64).reshape(3, 3), T_world_cam)
    uv = uv[(z > 1e-3) & np.isfinite(uv).all(axis=1)]
    if len(uv) == 0:
        return np.zeros((0, 3))
    m, st = int(cfg.roi_margin_px), int(cfg.stride)
    u0, v0 = (max(0, int(np.floor(uv[:, i].min())) - m) for i in (0, 1))
    u1, v1 = min(W, int(np.ceil(uv[:, 0].max())) + m + 1), min(H, int(np.ceil(uv[:, 1].max())) + m + 1)
    if u1 <= u0 or v1 <= v0:
        return np.zeros((0, 3))
    vv, uu = np.mgrid[v0:v1:st, u0:u1:st]
    d = np.asarray(depth_m)[v0:v1:st, u0:u1:st]
    ok = np.isfinite(d) & (d > 0)
    if np.count_nonzero(ok) < cfg.min_points:
        return np.zeros((0, 3))
    pw = backproject(uu[ok], vv[ok], d[ok], K, T_world_cam)
    pw = pw[pw[:, 2] > table_z + cfg.table_clearance_m]
    T_wt = np.asarray(T_world_tool, np.float64)
    pt = transform_points(invert(T_wt), pw)
    # on a finger, or on the palm side of the fingers' base (palm, wrist: the object cannot be there)
    pt = pt[~on_fingers(pt, gripper_width_m, geom, cfg.finger_margin_m) & (pt[:, 2] > geom.z_min + cfg.finger_margin_m)]
    if len(pt) < cfg.min_points:
        return np.zeros((0, 3))
    T_tool_obj = invert(T_wt) @ np.asarray(T_world_obj_pred, np.float64)
    r = sq_radial_residual(transform_points(invert(T_tool_obj), pt), *fit.scale, *fit.epsilon)
    pt = pt[np.abs(r) < cfg.gate_m]
    if len(pt) > cfg.max_points:
        pt = pt[np.linspace(0, len(pt) - 1, cfg.max_points).astype(np.int64)]
    return pt


def _object_coords(T_tool_obj: np.ndarray, x: np.ndarray, points_tool: np.ndarray) -> np.ndarray:
    T = corrected_offset(T_tool_obj, x[0], x[1], x[2])
    return (points_tool - T[:3, 3]) @ T[:3, :3]


def refine_slip(fit: SuperquadricFit, T_tool_obj: np.ndarray, points_tool: np.ndarray, prev: SlipCorrection,
                cfg: SlipRefineConfig = SlipRefineConfig()) -> tuple[SlipCorrection, float]:
    """The slip correction that best puts `points_tool` (N, 3) on the superquadric attached at
    T_tool_obj: iteratively reweighted Gauss-Newton on the radial distance (soft-L1 weights,
    scale annealed down to loss_scale_m) plus a Gaussian pull toward `prev` (prior_m,
    prior_rad), the change bounded per update. Returns it and the RMS radial residual (m) of
    the points within 5 loss scales (`prev` and inf with fewer than min_points points)."""
    n = len(points_tool)
    if n < cfg.min_points:
        return prev, float("inf")
    a, e = fit.scale, fit.epsilon
    T0 = np.asarray(T_tool_obj, np.float64)
    x0 = np.array([prev.tx, prev.tz, prev.theta])
    lim = np.array([cfg.max_step_m, cfg.max_step_m, cfg.max_step_rad])
    # the prior counts like the points it regularises: n points' worth at (loss scale / prior sigma)^2
    prior_info = n * (cfg.loss_scale_m / np.array([cfg.prior_m, cfg.prior_m, cfg.prior_rad])) ** 2
    h = np.array([1e-4, 1e-4, 1e-3])

    def radial(x: np.ndarray) -> np.ndarray:
        return sq_radial_residual(_object_coords(T0, x, points_tool), *a, *e)

    x = x0.copy()
    for it in range(int(cfg.iterations)):
        r = radial(x)
        J = np.stack([(radial(x + h[i] * np.eye(3)[i]) - r) / h[i] for i in range(3)], axis=1)
        # soft-L1 IRLS weights; the scale starts 8x wider and halves each iteration, so that
        # after a sudden slip (most residuals beyond the final scale) the points still pull
        scale = cfg.loss_scale_m * max(1.0, 2.0 ** (3 - it))
        w = 1.0 / np.sqrt(1.0 + (r / scale) ** 2)
        A = (J * w[:, None]).T @ J + np.diag(prior_info)
        b = (J * w[:, None]).T @ r + prior_info * (x - x0)
        try:
            dx = -np.linalg.solve(A, b)
        except np.linalg.LinAlgError:
            break
        x = np.clip(x + dx, x0 - lim, x0 + lim)
        if np.all(np.abs(dx) < h):
            break
    r = radial(x)
    inl = np.abs(r) < 5 * cfg.loss_scale_m
    rms = float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else float("inf")
    return SlipCorrection(float(x[0]), float(x[1]), float(x[2])), rms
