"""One interaction episode in memory: every input stream of docs/design.md section 3 (ROS-free).

The simulator (`sim.episode.simulate_episode`) makes an Episode and writes it to a bag;
`bagio.episode_reader.read_episode` reads a recorded bag back into one; the offline front end
(`core.episode_features`) turns one into the filter's per-step inputs. Stamps are int64 ns;
poses are (N, 7) [x y z qx qy qz qw] in the world frame, qw >= 0.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .catalog import ObjectSpec


@dataclass
class CameraModel:
    """Pinhole camera: image size (px), intrinsics K (3, 3) and the pose world <- optical frame (4, 4)."""

    width: int
    height: int
    K: np.ndarray
    T_world_cam: np.ndarray
    frame_id: str = "camera_color_optical_frame"


@dataclass
class TactileStream:
    """One sensor's samples (N = number of samples, 9 pillars), in the sensor frame.

    stamps_ns (N,) int64; pillar_disp (N, 9, 3) m and pillar_force (N, 9, 3) N; in_contact (N, 9)
    bool; slip_state (N, 9) int8 (Contactile convention); global_force (N, 3) N; global_torque
    (N, 3) N m; is_contact (N,) bool.
    """

    sensor_id: int
    frame_id: str
    stamps_ns: np.ndarray
    pillar_disp: np.ndarray
    pillar_force: np.ndarray
    in_contact: np.ndarray
    slip_state: np.ndarray
    global_force: np.ndarray
    global_torque: np.ndarray
    is_contact: np.ndarray


@dataclass
class Episode:
    """Every stream of one episode.

    obj: the catalogue object (None for a bag whose ground truth matches none); config: the
    simulator's InteractionConfig (None for a recorded bag); color (F, H, W, 3) uint8 RGB, depth
    (F, H, W) float32 m (NaN = no return) and true_mask (F, H, W) bool at frame_stamps_ns;
    clouds: (stamp, (N, 3) float32 world points) per exploration view; action (A, 3) float32
    [gripper width m, lift velocity m/s, rotation velocity rad/s] and phase (A,) uint8 at
    action_stamps_ns; tactile: (left, right) TactileStream; object_pose: motion capture at
    mocap_stamps_ns; measured_width (J,) float64 m: the finger opening the gripper's driver
    measures (/gripper/joint_states) at width_stamps_ns (J,) int64, None for a bag without it.
    """

    obj: ObjectSpec | None
    config: Any
    seed: int
    repetition: int
    t0_ns: int
    camera: CameraModel
    frame_stamps_ns: np.ndarray
    color: np.ndarray
    depth: np.ndarray
    true_mask: np.ndarray
    clouds: list
    gripper_stamps_ns: np.ndarray
    gripper_pose: np.ndarray
    action_stamps_ns: np.ndarray
    action: np.ndarray
    phase: np.ndarray
    tactile: tuple
    mocap_stamps_ns: np.ndarray
    object_pose: np.ndarray
    width_stamps_ns: np.ndarray | None = None
    measured_width: np.ndarray | None = None
    info: dict = field(default_factory=dict)   # simulator internals (true normal force, slip, ...) for tests

    @property
    def end_ns(self) -> int:
        return int(self.tactile[0].stamps_ns[-1])
