"""The PapillArray driver's tactile layout -> the suite's SI tactile samples (ROS-free).

The vendor's ROS 2 driver (package ``papillarray_ros2_v2``) publishes one ``SensorState`` per
sample and sensor: ``header``, ``int64 tus`` (controller clock, µs), ``PillarState[] pillars``
(9; each ``id``, ``dx dy dz`` mm, ``fx fy fz`` N, ``in_contact``, ``slip_state``), ``gfx gfy gfz``
(N), ``gtx gty gtz`` (N·mm, about the centre pillar's tip), ``friction_est`` (−1 when none),
``target_grip_force``, ``is_sd_active``, ``is_ref_loaded``, ``is_contact``.

The suite's sensor frame is the driver's (z along the sensor normal, compression positive);
its torque reference is the centre of the tip plane, which is where the centre pillar's tip
sits (x = y = 0), so only the units change: mm -> m and N·mm -> N·m.

:class:`StampRepair` gives every sample a stamp on the header clock. A driver that stamps
messages when it publishes them may give several samples one stamp (a USB read returns a
batch); the controller's ``tus`` still spaces them. The stamp of sample i is
``tus_i + offset``, offset the smallest ``header - tus`` of the last ``window`` messages (the
least delayed one). Node and offline tools run the same class over the same message order.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from .episode import TactileStream
from .tactile_channels import NUM_PILLARS, pack_sensor_sample

MM_TO_M: float = 1e-3
NMM_TO_NM: float = 1e-3
PACKAGE = "papillarray_ros2_v2"
SENSOR_STATE_TYPE = f"{PACKAGE}/msg/SensorState"
DEFAULT_TOPICS: tuple[str, str] = ("/hub_0/sensor_0", "/hub_0/sensor_1")  # left (s0), right (s1)


class VendorMessageError(ValueError):
    """A SensorState the suite cannot use; the text says what is wrong and what was expected."""


@dataclass
class VendorSamples:
    """A run of N SensorState messages of one sensor, in the driver's units, pillars by id.

    stamps_ns (N,) int64 header stamps; tus (N,) int64 µs; disp_mm (N, 9, 3); force_n (N, 9, 3);
    in_contact (N, 9) bool; slip_state (N, 9) int8; global_force_n (N, 3); global_torque_nmm
    (N, 3); friction_est (N,) float32 (−1 = none); is_contact (N,) bool.
    """

    stamps_ns: np.ndarray
    tus: np.ndarray
    disp_mm: np.ndarray
    force_n: np.ndarray
    in_contact: np.ndarray
    slip_state: np.ndarray
    global_force_n: np.ndarray
    global_torque_nmm: np.ndarray
    friction_est: np.ndarray
    is_contact: np.ndarray

    def __len__(self) -> int:
        return int(self.stamps_ns.size)

    def take(self, keep: np.ndarray) -> VendorSamples:
        """The messages selected by the bool (N,) or index array `keep`."""
        return VendorSamples(*(getattr(self, f)[keep] for f in self.__dataclass_fields__))

    def samples_si(self) -> np.ndarray:
        """(N, 33) float32 packed samples (``pack_sensor_sample``) in N and N·m."""
        return pack_sensor_sample(self.force_n, self.global_force_n, self.global_torque_nmm * NMM_TO_NM)

    def to_stream(self, sensor_id: int, frame_id: str, stamps_ns: np.ndarray | None = None) -> TactileStream:
        """The suite's TactileStream (SI) of these messages, stamped `stamps_ns` (default: header)."""
        st = self.stamps_ns if stamps_ns is None else stamps_ns
        return TactileStream(
            sensor_id=int(sensor_id), frame_id=frame_id, stamps_ns=np.asarray(st, np.int64),
            pillar_disp=(self.disp_mm * MM_TO_M).astype(np.float32), pillar_force=self.force_n.astype(np.float32),
            in_contact=self.in_contact.astype(bool), slip_state=self.slip_state.astype(np.int8),
            global_force=self.global_force_n.astype(np.float32),
            global_torque=(self.global_torque_nmm * NMM_TO_NM).astype(np.float32),
            is_contact=self.is_contact.astype(bool))


def from_message(msg) -> VendorSamples:
    """One SensorState (a generated rclpy message or a rosbags-deserialized one) -> VendorSamples
    of length 1. VendorMessageError when it has not 9 pillars with ids 0..8 (in any order)."""
    pillars = list(msg.pillars)
    if len(pillars) != NUM_PILLARS:
        raise VendorMessageError(f"{len(pillars)} pillars, expected {NUM_PILLARS}")
    ids = [int(p.id) for p in pillars]
    if sorted(ids) != list(range(NUM_PILLARS)):
        raise VendorMessageError(f"pillar ids {ids}, expected each of 0..{NUM_PILLARS - 1} once")
    order = np.argsort(ids)
    pv = np.array([[p.dx, p.dy, p.dz, p.fx, p.fy, p.fz] for p in pillars], np.float32)[order]
    st = msg.header.stamp
    return VendorSamples(
        stamps_ns=np.array([int(st.sec) * 1_000_000_000 + int(st.nanosec)], np.int64),
        tus=np.array([int(msg.tus)], np.int64),
        disp_mm=pv[None, :, :3], force_n=pv[None, :, 3:],
        in_contact=np.array([[bool(pillars[i].in_contact) for i in order]]),
        slip_state=np.array([[int(pillars[i].slip_state) for i in order]], np.int8),
        global_force_n=np.array([[msg.gfx, msg.gfy, msg.gfz]], np.float32),
        global_torque_nmm=np.array([[msg.gtx, msg.gty, msg.gtz]], np.float32),
        friction_est=np.array([msg.friction_est], np.float32),
        is_contact=np.array([bool(msg.is_contact)]))


def concat(parts: list[VendorSamples]) -> VendorSamples:
    """The messages of `parts` one after another (an empty list gives N = 0)."""
    if not parts:
        z = np.zeros
        return VendorSamples(z(0, np.int64), z(0, np.int64), z((0, 9, 3), np.float32), z((0, 9, 3), np.float32),
                             z((0, 9), bool), z((0, 9), np.int8), z((0, 3), np.float32), z((0, 3), np.float32),
                             z(0, np.float32), z(0, bool))
    return VendorSamples(*(np.concatenate([getattr(p, f) for p in parts]) for f in VendorSamples.__dataclass_fields__))


@dataclass
class StampCounts:
    """What :class:`StampRepair` met: messages that repeat the previous one's ``tus`` (dropped),
    messages stamped like the message before them (batched: re-spaced from ``tus``), and
    ``tus`` going back (a driver restart: the offset is estimated afresh)."""

    duplicates: int = 0
    batched: int = 0
    tus_resets: int = 0


class StampRepair:
    """Per-sensor sample stamps on the header clock from the controller's ``tus`` (module doc).

    ``window`` messages (default 2000: 2-4 s at 500-1000 Hz) bound how long one fast message
    sets the offset, so a drift between the two clocks is followed. Without ``tus`` (always 0)
    the header stamps are used as they are and repeated stamps only counted (``batched``).
    """

    def __init__(self, window: int = 2000):
        self.window = int(window)
        self.counts = StampCounts()
        self.reset()

    def reset(self) -> None:
        """Forget the offset and the last message (a new episode epoch or a driver restart)."""
        self._i = 0
        self._mins: deque[tuple[int, int]] = deque()   # (index, header - tus) increasing in value
        self._last_tus: int | None = None
        self._last_header: int | None = None

    def update(self, header_ns: np.ndarray, tus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(stamps (n,) int64 ns, keep (n,) bool) for the next n messages of this sensor, in
        arrival order; messages with keep False repeat the previous message's ``tus``."""
        header_ns = np.asarray(header_ns, np.int64)
        tus = np.asarray(tus, np.int64)
        out = header_ns.copy()
        keep = np.ones(header_ns.size, bool)
        c = self.counts
        for j in range(header_ns.size):
            h, u = int(header_ns[j]), int(tus[j])
            if self._last_header is not None and h == self._last_header:
                c.batched += 1
            self._last_header = h
            if u == 0:                              # no controller clock: header stamps as they are
                continue
            if self._last_tus is not None:
                if u == self._last_tus:
                    c.duplicates += 1
                    keep[j] = False
                    continue
                if u < self._last_tus:
                    c.tus_resets += 1
                    self._mins.clear()
            self._last_tus = u
            d = h - u * 1000
            while self._mins and self._mins[-1][1] >= d:
                self._mins.pop()
            self._mins.append((self._i, d))
            while self._mins[0][0] <= self._i - self.window:
                self._mins.popleft()
            self._i += 1
            out[j] = u * 1000 + self._mins[0][1]
        return out, keep

