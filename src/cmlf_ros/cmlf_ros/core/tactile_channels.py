"""80-channel tactile layout of docs/design.md §6 (ROS-free).

One sensor sample is packed as 33 floats, per axis a in (x, y, z):
``[global_force[a], pillar_force[0..8, a], global_torque[a]]`` (11 per axis).
Two sensors (s0 = left, s1 = right) are combined into the 80 model channels: for each
axis x, y, z::

    [global_force s0, global_force s1,
     pillar0..8 force s0, pillar0..8 force s1,
     global_torque s0, global_torque s1]          (22 per axis -> 66)

followed by 14 reserved channels that are always 0. Units: N and N·m (SI).
"""
from __future__ import annotations

import numpy as np

AXES: tuple[str, ...] = ("x", "y", "z")
NUM_PILLARS: int = 9
SENSOR_SAMPLE_SIZE: int = 3 * (1 + NUM_PILLARS + 1)  # 33
NUM_CHANNELS: int = 80
NUM_USED_CHANNELS: int = 66
NUM_RESERVED_CHANNELS: int = NUM_CHANNELS - NUM_USED_CHANNELS  # 14


def _names() -> tuple[str, ...]:
    out: list[str] = []
    for a in AXES:
        out += [f"{a}/global_force/s0", f"{a}/global_force/s1"]
        out += [f"{a}/pillar{i}_force/s0" for i in range(NUM_PILLARS)]
        out += [f"{a}/pillar{i}_force/s1" for i in range(NUM_PILLARS)]
        out += [f"{a}/global_torque/s0", f"{a}/global_torque/s1"]
    out += [f"reserved/{j}" for j in range(NUM_RESERVED_CHANNELS)]
    return tuple(out)


CHANNEL_NAMES: tuple[str, ...] = _names()
assert len(CHANNEL_NAMES) == NUM_CHANNELS

# names of the 33 entries of one packed sensor sample
SAMPLE_NAMES: tuple[str, ...] = tuple(
    n for a in AXES
    for n in ([f"{a}/global_force"] + [f"{a}/pillar{i}_force" for i in range(NUM_PILLARS)] + [f"{a}/global_torque"])
)


def _index_maps() -> tuple[np.ndarray, np.ndarray]:
    """Channel indices receiving sample entries 0..32 of sensor 0 and of sensor 1."""
    s0 = np.empty(SENSOR_SAMPLE_SIZE, dtype=np.int64)
    s1 = np.empty(SENSOR_SAMPLE_SIZE, dtype=np.int64)
    for ai in range(3):
        base_c, base_s = 22 * ai, 11 * ai
        s0[base_s], s1[base_s] = base_c, base_c + 1
        for i in range(NUM_PILLARS):
            s0[base_s + 1 + i] = base_c + 2 + i
            s1[base_s + 1 + i] = base_c + 11 + i
        s0[base_s + 10], s1[base_s + 10] = base_c + 20, base_c + 21
    return s0, s1


SENSOR0_CHANNELS, SENSOR1_CHANNELS = _index_maps()


def pack_sensor_sample(pillar_force, global_force, global_torque) -> np.ndarray:
    """(..., 9, 3), (..., 3), (..., 3) -> (..., 33) float32, per axis [global, 9 pillars, torque]."""
    pf = np.asarray(pillar_force, dtype=np.float32)
    gf = np.asarray(global_force, dtype=np.float32)
    gt = np.asarray(global_torque, dtype=np.float32)
    lead = np.broadcast_shapes(pf.shape[:-2], gf.shape[:-1], gt.shape[:-1])
    out = np.empty(lead + (3, 11), dtype=np.float32)
    out[..., :, 0] = gf
    out[..., :, 1:10] = np.swapaxes(pf, -1, -2)
    out[..., :, 10] = gt
    return out.reshape(lead + (SENSOR_SAMPLE_SIZE,))


def unpack_sensor_sample(sample) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of pack_sensor_sample: (..., 33) -> pillar_force (..., 9, 3), global_force, global_torque."""
    s = np.asarray(sample, dtype=np.float32)
    r = s.reshape(s.shape[:-1] + (3, 11))
    return np.swapaxes(r[..., 1:10], -1, -2).copy(), r[..., 0].copy(), r[..., 10].copy()


def combine_sensors(sample_s0, sample_s1) -> np.ndarray:
    """(..., 33) left, (..., 33) right -> (..., 80) float32 in CHANNEL_NAMES order (reserved = 0)."""
    a = np.asarray(sample_s0, dtype=np.float32)
    b = np.asarray(sample_s1, dtype=np.float32)
    lead = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    out = np.zeros(lead + (NUM_CHANNELS,), dtype=np.float32)
    out[..., SENSOR0_CHANNELS] = a
    out[..., SENSOR1_CHANNELS] = b
    return out
