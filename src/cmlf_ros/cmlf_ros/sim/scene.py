"""The scene of one trial: where the object stands, where the gripper grasps it, where the camera is.

Frames and conventions
  world   z up, table top at z = 0; the object stands near (0.55, 0, 0) (+-2 cm, yaw
          25..55 deg), the camera looks along +x from (0, 0, 0.28) towards (0.55, 0, 0.15),
          fx = fy = 320 px at 640 x 240 (90 x 41 deg).
  object  at the object's centre, z up; the grasp axis is object y.
  tool0   gripper TCP between the finger tips; z = approach direction (world down at
          the start), y = finger closing axis = grasp axis (rotation axis of ROTATE),
          x = y cross z. Left finger sits at tool -y, right finger at tool +y.
  camera_color_optical_frame  REP 103 optical (z forward, x right, y down).

The tactile frames are stated in sensors.py, the time grid in trajectory.py.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..core.catalog import ObjectSpec
from ..core.episode import CameraModel

IMAGE_W, IMAGE_H = 640, 240
# camera (per trial: +-5 mm position and ~0.25 deg orientation jitter, published on /camera/pose)
CAMERA_EYE = np.array([0.0, 0.0, 0.28])
CAMERA_TARGET = np.array([0.55, 0.0, 0.15])
CAMERA_K = np.array([[320.0, 0.0, 319.5], [0.0, 320.0, 119.5], [0.0, 0.0, 1.0]])   # HFOV 90 deg, VFOV 41 deg


def rot_y(b: float) -> np.ndarray:
    """Rotation (3, 3) by b rad about y."""
    c, s = math.cos(b), math.sin(b)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation (3, 3) by a rad about z."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Pose (4, 4) world <- optical frame of a camera at `eye` looking at `target`, image x horizontal."""
    f = target - eye
    f = f / np.linalg.norm(f)
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    T = np.eye(4)
    T[:3, :3] = np.stack([right, down, f], axis=1)
    T[:3, 3] = eye
    return T


def small_rotation(rng: np.random.Generator, sigma: float) -> np.ndarray:
    """Random rotation (3, 3) with a rotation vector drawn N(0, sigma^2) per axis (rad)."""
    w = rng.normal(0.0, sigma, 3)
    return cv2.Rodrigues(w.reshape(3, 1))[0]


@dataclass(frozen=True)
class Placement:
    """One trial's geometry at rest, before any contact (metres, world frame unless stated).

    centre0 (3,) object centre; R_obj0 (3, 3) its orientation; r_g_obj / r_c_obj (3,) the grasp
    point and the centre of mass in object coordinates; grasp_width the object's width across
    the pads; R_tool0 (3, 3) the tool orientation at grasp; p_g0 (3,) the TCP at grasp.
    """

    centre0: np.ndarray
    R_obj0: np.ndarray
    r_g_obj: np.ndarray
    r_c_obj: np.ndarray
    grasp_width: float
    R_tool0: np.ndarray
    p_g0: np.ndarray
    camera: CameraModel


def place_trial(obj: ObjectSpec, rng: np.random.Generator) -> Placement:
    """Draw the object's pose, the grasp and the camera jitter of one trial.

    The draws happen in a fixed order on `rng` (the trial's placement stream): a given seed
    gives the same scene however the rest of the simulator changes.
    """
    a1, a2, a3 = obj.half_extents()
    height = obj.height
    psi = math.radians(rng.uniform(25.0, 55.0))
    centre0 = np.array([0.55 + rng.uniform(-0.02, 0.02), rng.uniform(-0.025, 0.025), height / 2])
    R_obj0 = rot_z(psi)
    z_gc = rng.uniform(0.004, 0.014)                              # grasp point above the centre
    ex = rng.normal(0.0, 0.0015)                                  # grasp offset along object x
    r_g_obj = np.array([ex, 0.0, z_gc])
    r_c_obj = np.array([rng.normal(0.0, 0.0015), 0.0, -rng.uniform(0.006, 0.012)])  # COM offset
    w_obj = 2 * a2 + rng.normal(0.0, 0.0004)
    g_axis = R_obj0[:, 1]
    up = np.array([0.0, 0.0, 1.0])
    R_tool0 = np.stack([np.cross(g_axis, -up), g_axis, -up], axis=1)
    p_g0 = centre0 + R_obj0 @ r_g_obj                             # world grasp point (TCP at grasp)
    eye = CAMERA_EYE + rng.normal(0.0, 0.005, 3)
    T_cam = look_at(eye, CAMERA_TARGET)
    T_cam[:3, :3] = T_cam[:3, :3] @ small_rotation(rng, 0.004)
    camera = CameraModel(IMAGE_W, IMAGE_H, CAMERA_K.copy(), T_cam)
    return Placement(centre0=centre0, R_obj0=R_obj0, r_g_obj=r_g_obj, r_c_obj=r_c_obj, grasp_width=w_obj,
                     R_tool0=R_tool0, p_g0=p_g0, camera=camera)
