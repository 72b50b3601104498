"""Serialized cmlf_msgs/TactileSensorState to the tactile restructurer's samples
(``nodes.tactile_restructurer_node``): a cached-offset decoder of the raw CDR bytes, several
times cheaper than typed deserialisation of the 9 nested pillars, and the typed fallback."""
from __future__ import annotations

import struct

import numpy as np

from cmlf_msgs.msg import TactileSensorState

from ..cdr import TactileLayout, read_prefix, tactile_layout
from ..core.tactile_channels import SENSOR_SAMPLE_SIZE
from .conversions import stamp_to_ns

_U32 = struct.Struct("<I")


class TactileCdrDecoder:
    """Decode serialized cmlf_msgs/TactileSensorState (XCDR1 little endian) without rclpy.

    The layout only depends on the frame_id length and the pillar count
    (:func:`cmlf_ros.cdr.tactile_layout`, which read_episode decodes bags with), so
    the float offsets are computed once per (len, count) and cached; decoding is one frombuffer +
    fancy index. Returns (stamp_ns, sensor_id, sample (33,) float32 per pack_sensor_sample).
    `decode_batch` does the same for a run of messages of one layout in a few numpy calls.
    """

    def __init__(self):
        self._cache: dict[tuple[int, int], tuple[np.ndarray, TactileLayout]] = {}
        # (serialized length, frame_id length) -> (float slots, sensor_id offset, pillar-count offset)
        self._by_len: dict[tuple[int, int], tuple[np.ndarray, int, int]] = {}

    @staticmethod
    def _layout(slen: int, npil: int) -> tuple[np.ndarray, TactileLayout]:
        """Float32 slots (absolute offset / 4) of pack_sensor_sample's 33 values, and the layout."""
        lay = tactile_layout(slen, npil)
        f, g = lay.pillar_floats[:9] // 4, lay.globals_at // 4
        # sample (33,) per axis a: [gf_a, pillar fx/fy/fz (float 3 + a of each pillar), gt_a]
        idx = np.empty(SENSOR_SAMPLE_SIZE, dtype=np.int64)
        for a in range(3):
            idx[11 * a] = g + a
            idx[11 * a + 1: 11 * a + 10] = f + 3 + a if npil >= 9 else 0
            idx[11 * a + 10] = g + 3 + a
        return idx, lay

    def decode(self, raw: bytes) -> tuple[int, int, np.ndarray]:
        stamp, slen, npil = read_prefix(raw)   # TactileCdrError (a ValueError) says what is wrong
        key = (slen, npil)
        got = self._cache.get(key)
        if got is None:
            if npil != 9:
                raise ValueError(f"expected 9 pillars, got {npil}")
            got = self._cache[key] = self._layout(slen, npil)
        idx, lay = got
        if len(raw) < lay.size:
            raise ValueError(f"truncated TactileSensorState ({len(raw)} B < {lay.size} B)")
        self._by_len.setdefault((len(raw), slen), (idx, lay.sensor_id, lay.n_pillars_at))
        f = np.frombuffer(raw, dtype="<f4", count=len(raw) // 4)
        return stamp, int(raw[lay.sensor_id]), f[idx]

    def decode_batch(self, raws: list[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """decode() of every message, for messages of one known layout (same serialized length,
        frame_id length and 9 pillars: what one sensor publishes): (stamps (n,) int64, sensor ids
        (n,) int64, samples (n, 33) float32). None if they are not; decode() them one by one."""
        n, L = len(raws), len(raws[0])
        if L < 16:
            return None
        slen = _U32.unpack_from(raws[0], 12)[0]
        lay = self._by_len.get((L, slen))
        if lay is None:
            return None
        buf = b"".join(raws)
        if len(buf) != n * L:
            return None
        idx, sid_off, npil_off = lay

        def column(dtype: str, offset: int, cols: int = 1) -> np.ndarray:
            # one value (or `cols` consecutive 4-byte values) at `offset` of every message
            shape, strides = ((n,), (L,)) if cols == 1 else ((n, cols), (L, 4))
            return np.ndarray(shape, dtype=dtype, buffer=buf, offset=offset, strides=strides)

        if not ((column("u1", 0) == 0).all() and (column("u1", 1) == 1).all()
                and (column("<u4", 12) == slen).all() and (column("<u4", npil_off) == 9).all()):
            return None
        stamps = column("<i4", 4).astype(np.int64) * 1_000_000_000 + column("<u4", 8)
        samples = column("<f4", 0, L // 4)[:, idx]
        return stamps, column("u1", sid_off).astype(np.int64), samples


def decode_typed(msg: TactileSensorState) -> tuple[int, int, np.ndarray]:
    """Typed-message fallback producing the same (stamp_ns, sensor_id, sample)."""
    s = np.empty(SENSOR_SAMPLE_SIZE, dtype=np.float32)
    pf = np.array([[p.fx, p.fy, p.fz] for p in msg.pillars], dtype=np.float32)
    g = (msg.gfx, msg.gfy, msg.gfz)
    t = (msg.gtx, msg.gty, msg.gtz)
    for a in range(3):
        s[11 * a] = g[a]
        s[11 * a + 1: 11 * a + 10] = pf[:, a]
        s[11 * a + 10] = t[a]
    return stamp_to_ns(msg.header.stamp), int(msg.sensor_id), s
