"""Serialized cmlf_msgs/TactileSensorState -> numpy arrays, without rclpy or rosbags (ROS-free).

A recorded episode holds ~40 k tactile messages (2 sensors x 600 Hz). Deserializing each into
message objects (rosbags) took 4-5 s of an episode's ~7 s decode; the layout of one sensor's
messages never changes, so a run of them is decoded with a few strided numpy views instead.
The tactile restructurer node reads the same layout (:func:`tactile_layout`) for its force
channels.

Layout: XCDR1 (plain CDR), little endian (encapsulation 0x0001); alignment relative to the
payload after the 4-byte encapsulation header. All offsets here are *absolute* byte offsets
into the serialized message (encapsulation header included). Message definition::

    std_msgs/Header header        # int32 sec, uint32 nanosec, string frame_id
    uint8 sensor_id
    PillarState[] pillars         # uint8 id, float32 dx dy dz fx fy fz, bool in_contact, int8 slip_state
    float32 gfx gfy gfz gtx gty gtz
    bool is_contact
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from .reader import ENCAPSULATION_BYTES, CdrError

__all__ = ["TactileArrays", "TactileCdrError", "TactileLayout", "decode_tactile", "read_prefix", "tactile_layout"]

_I32U32 = struct.Struct("<iI")
_U32 = struct.Struct("<I")


class TactileCdrError(CdrError):
    """A serialized TactileSensorState that cannot be read (big endian, truncated, ...)."""


def _align(o: int, n: int) -> int:
    return (o + n - 1) // n * n


@dataclass(frozen=True)
class TactileLayout:
    """Absolute byte offsets of one message layout (fixed by the frame_id length and the
    pillar count). Each pillar's six float32 (dx dy dz fx fy fz, m and N) start at
    ``pillar_floats[i]``; the six global float32 (gfx gfy gfz gtx gty gtz, N and N·m) at
    ``globals_at``."""

    frame_id_bytes: int          # CDR string length (with its NUL)
    n_pillars: int
    sensor_id: int
    n_pillars_at: int            # uint32 sequence length
    pillar_id: np.ndarray        # (P,) int64
    pillar_floats: np.ndarray    # (P,) int64, 4-aligned
    in_contact: np.ndarray       # (P,) int64
    slip_state: np.ndarray       # (P,) int64
    globals_at: int              # 4-aligned
    is_contact: int
    size: int                    # bytes up to and including is_contact


def tactile_layout(frame_id_bytes: int, n_pillars: int) -> TactileLayout:
    """The layout of a message whose frame_id has CDR length `frame_id_bytes` (NUL included)
    and which carries `n_pillars` pillars."""
    E = ENCAPSULATION_BYTES
    o = 8 + 4 + frame_id_bytes                    # payload offsets: stamp (8), string length (4), chars
    sensor_id = o
    o = _align(o + 1, 4)
    n_at = o
    o += 4
    pid, pfl, pic, pss = [], [], [], []
    for _ in range(n_pillars):
        pid.append(o)
        o = _align(o + 1, 4)
        pfl.append(o)
        o += 24
        pic.append(o)
        pss.append(o + 1)
        o += 2
    o = _align(o, 4)
    g = o
    o += 24
    return TactileLayout(frame_id_bytes, n_pillars, E + sensor_id, E + n_at, np.asarray(pid, np.int64) + E,
                         np.asarray(pfl, np.int64) + E, np.asarray(pic, np.int64) + E, np.asarray(pss, np.int64) + E,
                         E + g, E + o, E + o + 1)


def read_prefix(raw: bytes) -> tuple[int, int, int]:
    """(stamp ns, frame_id CDR length, pillar count) of one serialized message, or TactileCdrError."""
    if len(raw) < 16 or raw[0] != 0 or raw[1] != 1:
        raise TactileCdrError(f"not a little-endian CDR TactileSensorState ({len(raw)} B, "
                              f"encapsulation {bytes(raw[:2]).hex() if len(raw) >= 2 else '?'}, expected 0001)")
    sec, nsec = _I32U32.unpack_from(raw, 4)
    slen = _U32.unpack_from(raw, 12)[0]
    n_at = ENCAPSULATION_BYTES + _align(12 + slen + 1, 4)
    if n_at + 4 > len(raw):
        raise TactileCdrError(f"truncated TactileSensorState (frame_id of {slen} B in {len(raw)} B)")
    return sec * 1_000_000_000 + nsec, slen, _U32.unpack_from(raw, n_at)[0]


@dataclass
class TactileArrays:
    """A run of TactileSensorState messages, in their order: N messages, P pillars."""

    stamps_ns: np.ndarray        # (N,) int64
    sensor_id: np.ndarray        # (N,) uint8
    frame_id: str                # of the last message
    pillar_id: np.ndarray        # (N, P) uint8
    disp: np.ndarray             # (N, P, 3) float32 m
    force: np.ndarray            # (N, P, 3) float32 N
    in_contact: np.ndarray       # (N, P) bool
    slip_state: np.ndarray       # (N, P) int8
    global_force: np.ndarray     # (N, 3) float32 N
    global_torque: np.ndarray    # (N, 3) float32 N·m
    is_contact: np.ndarray       # (N,) bool


def decode_tactile(raws: list[bytes]) -> TactileArrays:
    """Decode serialized TactileSensorState messages that all carry the same number of pillars
    (frame_id lengths may differ: messages are grouped by layout and put back in order).
    TactileCdrError names the first message that is not readable or whose pillar count differs."""
    n = len(raws)
    if n == 0:
        raise TactileCdrError("no messages to decode")
    groups: dict[tuple[int, int], list[int]] = {}
    npil = None
    for i, raw in enumerate(raws):
        try:
            _, slen, p = read_prefix(raw)
        except TactileCdrError as e:
            raise TactileCdrError(f"message {i}: {e}") from None
        if npil is None:
            npil = p
        elif p != npil:
            raise TactileCdrError(f"message {i}: {p} pillars, the messages before it {npil}")
        groups.setdefault((len(raw), slen), []).append(i)
    P = int(npil)
    out = TactileArrays(np.empty(n, np.int64), np.empty(n, np.uint8), "", np.empty((n, P), np.uint8),
                        np.empty((n, P, 3), np.float32), np.empty((n, P, 3), np.float32), np.empty((n, P), bool),
                        np.empty((n, P), np.int8), np.empty((n, 3), np.float32), np.empty((n, 3), np.float32),
                        np.empty(n, bool))
    for (L, slen), idx in groups.items():
        lay = tactile_layout(slen, P)
        if L < lay.size:
            raise TactileCdrError(f"message {idx[0]}: truncated TactileSensorState ({L} B < {lay.size} B "
                                  f"for {P} pillars)")
        buf = b"".join(raws[i] for i in idx)
        m = len(idx)
        b = np.frombuffer(buf, np.uint8).reshape(m, L)
        F = np.ndarray((m, L // 4), "<f4", buf, 0, (L, 4))    # every 4-aligned float32 slot
        rows = np.asarray(idx)
        out.stamps_ns[rows] = (np.ndarray((m,), "<i4", buf, 4, (L,)).astype(np.int64) * 1_000_000_000
                               + np.ndarray((m,), "<u4", buf, 8, (L,)))
        out.sensor_id[rows] = b[:, lay.sensor_id]
        out.pillar_id[rows] = b[:, lay.pillar_id]
        fl = F[:, lay.pillar_floats[:, None] // 4 + np.arange(6)]            # (m, P, 6)
        out.disp[rows], out.force[rows] = fl[:, :, :3], fl[:, :, 3:]
        out.in_contact[rows] = b[:, lay.in_contact] != 0
        out.slip_state[rows] = b[:, lay.slip_state].view(np.int8)
        g = F[:, lay.globals_at // 4 + np.arange(6)]
        out.global_force[rows], out.global_torque[rows] = g[:, :3], g[:, 3:]
        out.is_contact[rows] = b[:, lay.is_contact] != 0
    last = raws[-1]
    slen = _U32.unpack_from(last, 12)[0]
    out.frame_id = bytes(last[16:16 + max(slen - 1, 0)]).decode("utf-8", errors="replace")
    return out
