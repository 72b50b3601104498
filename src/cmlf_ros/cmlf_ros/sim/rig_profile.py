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
from ..core.rig_topics import REALSENSE_TOPICS
from .papillarray_writer import DriverModel



@dataclass(frozen=True)
class CameraResize:
    """The simulator's frames at another resolution: scaled by `scale` (colour bilinear, depth
    nearest, so no depth is invented) and padded with `pad_rows` rows above and below (colour
    edge-replicated, depth 0 = no return); the intrinsics follow. 1.5 and 90 rows: 640x240 ->
    960x540, a realsense colour mode."""

    scale: float = 1.5
    pad_rows: int = 90

    def size(self, width: int, height: int) -> tuple[int, int]:
        return int(round(width * self.scale)), int(round(height * self.scale)) + 2 * self.pad_rows

    def K(self, K: np.ndarray) -> np.ndarray:
        """Intrinsics of the resized image (pixel centres at integers: u' = s u + (s - 1) / 2)."""
        s = self.scale
        out = np.array(K, np.float64).reshape(3, 3).copy()
        out[0, 0] *= s
        out[1, 1] *= s
        out[0, 2] = s * out[0, 2] + (s - 1) / 2
        out[1, 2] = s * out[1, 2] + (s - 1) / 2 + self.pad_rows
        return out

    def color(self, img: np.ndarray) -> np.ndarray:
        import cv2

        w, h = self.size(img.shape[1], img.shape[0])
        big = cv2.resize(img, (w, h - 2 * self.pad_rows), interpolation=cv2.INTER_LINEAR)
        return cv2.copyMakeBorder(big, self.pad_rows, self.pad_rows, 0, 0, cv2.BORDER_REPLICATE)

    def depth(self, d: np.ndarray) -> np.ndarray:
        """(H, W) float32 m (NaN = no return) at the new size, NaN in the padding."""
        import cv2

        w, h = self.size(d.shape[1], d.shape[0])
        big = cv2.resize(np.asarray(d, np.float32), (w, h - 2 * self.pad_rows), interpolation=cv2.INTER_NEAREST)
        return cv2.copyMakeBorder(big, self.pad_rows, self.pad_rows, 0, 0, cv2.BORDER_CONSTANT, value=float("nan"))


@dataclass(frozen=True)
class BagProfile:
    """What differs from the suite's own recording. `driver`: the PapillArray driver model
    (None: cmlf_msgs tactile); `tactile_topics`: its (left, right) topics; `rename`: suite topic ->
    recorded topic; `color_raw`: raw rgb8 frames instead of JPEG; `camera`: another image size;
    `seed`: driver delays."""

    name: str = "custom"
    driver: DriverModel | None = None
    tactile_topics: tuple[str, str] = DEFAULT_TOPICS
    rename: Mapping[str, str] = field(default_factory=dict)
    color_raw: bool = False
    camera: CameraResize | None = None
    seed: int = 0


def papillarray_only(rate_hz: int = 500, batch: int = 1, seed: int = 0) -> BagProfile:
    """The PapillArray driver's tactile messages, everything else as the suite records it."""
    return BagProfile(name="papillarray", driver=DriverModel(rate_hz=rate_hz, batch=batch), seed=seed)


def with_width_noise(ep: Episode, width_noise_m: float, rng: np.random.Generator) -> Episode:
    """`ep` with the gripper encoder's noise on its measured widths (/gripper/joint_states):
    Gaussian of std `width_noise_m` (m) per sample, clipped at 0 (unchanged without them)."""
    if ep.measured_width is None or width_noise_m <= 0:
        return ep
    w = np.asarray(ep.measured_width, np.float64)
    return replace(ep, measured_width=np.maximum(w + rng.normal(0.0, width_noise_m, w.shape), 0.0))


def event_driven_actions(ep: Episode, width_noise_m: float = 0.0, seed: int = 0) -> Episode:
    """`ep` with /gripper/action as a controller that publishes only on a phase change sends
    it: the first action and each one whose phase differs from the one before, the others
    dropped. `width_noise_m` > 0: the width is the gripper's measured one, as a controller
    reporting its encoder sends it: the measured widths (/gripper/joint_states) get this noise
    (std, m; :func:`with_width_noise`) and each action carries the latest of them at or before
    its stamp (an episode without measured widths: the command plus noise of this std)."""
    ph = np.asarray(ep.phase)
    keep = np.concatenate([[True], ph[1:] != ph[:-1]])
    action = np.array(ep.action, np.float32)[keep]
    stamps = np.asarray(ep.action_stamps_ns)[keep]
    if width_noise_m > 0:
        rng = np.random.default_rng(seed)
        if ep.measured_width is not None:
            ep = with_width_noise(ep, width_noise_m, rng)
            j = np.searchsorted(np.asarray(ep.width_stamps_ns), stamps, side="right") - 1
            action[:, 0] = np.asarray(ep.measured_width)[np.maximum(j, 0)]
        else:
            action[:, 0] = np.maximum(action[:, 0] + rng.normal(0.0, width_noise_m, action.shape[0]), 0.0)
    return replace(ep, action_stamps_ns=stamps, action=action, phase=ph[keep])


PROFILE_NAMES = ("papillarray-realsense",)


def papillarray_realsense(rng: np.random.Generator, seed: int = 0) -> BagProfile:
    """A lab rig: the PapillArray driver at 500 or 1000 Hz (drawn; batched header stamps at
    1000 Hz), realsense-ros 4.x topic names, raw rgb8 colour at 960x540."""
    rate = int(rng.choice([500, 1000]))
    return BagProfile(name="papillarray-realsense", driver=DriverModel(rate_hz=rate, batch=4 if rate == 1000 else 1),
                      rename=REALSENSE_TOPICS, color_raw=True, camera=CameraResize(1.5, 90), seed=seed)


def record_profile_episode(profile_name: str, obj, config, seed: int, repetition: int, path, *,
                           duration_scale: float = 1.0, frame_rate_hz: float = 30.0, overwrite: bool = False,
                           rig=None, rig_seed: int = 0, actions: str = "on-change") -> dict:
    """Simulate one episode as the rig `profile_name` runs and records it: each phase 0.7-1.5x
    its nominal length, the gripper's measured width on /gripper/joint_states (0.5 mm encoder
    noise), actions only on phase change with that measured width (`actions` "30hz": every
    action, with the command, as a 30 Hz controller sends them), and the profile's drivers;
    `rig` (a :class:`.rig.Rig`) the sensors' errors, at the sampling rate of the profile's driver.
    Returns what was drawn (also written to <path>.profile.json)."""
    import json
    from pathlib import Path

    from .bag_writer import write_episode_bag
    from .episode import simulate_episode
    from .protocol import random_phase_scale

    if profile_name not in PROFILE_NAMES:
        raise ValueError(f"unknown profile {profile_name!r}; profiles: {', '.join(PROFILE_NAMES)}")
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, obj.index, config.config_id, int(repetition), 22])
    rng = np.random.default_rng(ss)
    scale = random_phase_scale(rng)
    prof = papillarray_realsense(rng, seed=int(rng.integers(2**31)))
    ep = simulate_episode(obj, config, seed, repetition, frame_rate_hz=frame_rate_hz, duration_scale=duration_scale,
                          phase_scale=scale)
    if rig is not None and not rig.is_nominal:
        import dataclasses

        from .rig_apply import apply_rig
        ep = apply_rig(ep, dataclasses.replace(rig, rate_hz=600, stamp_jitter_s=0.0), rig_seed)
    if actions == "on-change":
        ep = event_driven_actions(ep, width_noise_m=0.0005, seed=prof.seed)
        what = "event-driven, measured width (0.5 mm noise)"
    elif actions == "30hz":
        ep = with_width_noise(ep, 0.0005, np.random.default_rng(prof.seed))
        what = "30 Hz, commanded width"
    else:
        raise ValueError(f"actions: 'on-change' or '30hz', got {actions!r}")
    write_episode_bag(ep, path, overwrite=overwrite, profile=prof)
    drawn = {"profile": profile_name, "phase_scale": list(scale), "tactile_rate_hz": prof.driver.rate_hz,
             "tactile_batch": prof.driver.batch, "image_size": list(prof.camera.size(ep.camera.width,
                                                                                     ep.camera.height)),
             "actions": what, "joint_states": "measured width (0.5 mm noise), 100 Hz"}
    Path(f"{path}.profile.json").write_text(json.dumps(drawn, indent=1))
    return drawn
