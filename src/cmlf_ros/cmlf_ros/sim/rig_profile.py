"""How a rig records its bags: a ``BagProfile`` for ``sim.bag_writer.write_episode_bag``.

The default (no profile) is the suite's own recording: cmlf_msgs/TactileSensorState at
600 Hz on /tactile/{left,right}/state, JPEG colour, /camera/... names. A profile changes what
a lab's drivers change: the PapillArray driver's SensorState on /hub_0/sensor_<n>
(``driver``), realsense-ros topic names (``rename``), raw rgb8 colour (``color_raw``).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from ..core.episode import Episode
from ..core.papillarray import DEFAULT_TOPICS
from .papillarray_writer import DriverModel

# realsense-ros 4.x names (camera_namespace "camera", camera_name "camera", align_depth on)
REALSENSE_TOPICS: Mapping[str, str] = {
    "/camera/color/image_raw": "/camera/camera/color/image_raw",
    "/camera/color/image_raw/compressed": "/camera/camera/color/image_raw/compressed",
    "/camera/depth/image_raw": "/camera/camera/aligned_depth_to_color/image_raw",
    "/camera/color/camera_info": "/camera/camera/color/camera_info",
}


@dataclass(frozen=True)
class BagProfile:
    """What differs from the suite's own recording. `driver`: the PapillArray driver model
    (None: cmlf_msgs tactile); `tactile_topics`: its (left, right) topics; `rename`: suite topic ->
    recorded topic; `color_raw`: raw rgb8 frames instead of JPEG; `seed`: driver delays."""

    name: str = "custom"
    driver: DriverModel | None = None
    tactile_topics: tuple[str, str] = DEFAULT_TOPICS
    rename: Mapping[str, str] = field(default_factory=dict)
    color_raw: bool = False
    seed: int = 0


def papillarray_only(rate_hz: int = 500, batch: int = 1, seed: int = 0) -> BagProfile:
    """The PapillArray driver's tactile messages, everything else as the suite records it."""
    return BagProfile(name="papillarray", driver=DriverModel(rate_hz=rate_hz, batch=batch), seed=seed)


def event_driven_actions(ep: Episode, width_noise_m: float = 0.0, seed: int = 0) -> Episode:
    """`ep` with /gripper/action as a controller that publishes only on a phase change sends
    it: the first action and each one whose phase differs from the one before, the others
    dropped. `width_noise_m`: the width is the gripper's measured one, the command plus
    Gaussian noise of this std (m), as a controller reporting its encoder does."""
    ph = np.asarray(ep.phase)
    keep = np.concatenate([[True], ph[1:] != ph[:-1]])
    action = np.array(ep.action, np.float32)[keep]
    if width_noise_m > 0:
        rng = np.random.default_rng(seed)
        action[:, 0] = np.maximum(action[:, 0] + rng.normal(0.0, width_noise_m, action.shape[0]), 0.0)
    return replace(ep, action_stamps_ns=np.asarray(ep.action_stamps_ns)[keep], action=action, phase=ph[keep])
