"""A simulated tactile stream as the PapillArray driver publishes it (``papillarray_ros2_v2``).

The simulator's 600 Hz SI streams are resampled to the driver's rate (500 or 1000 Hz), given
the driver's units (mm, N·mm), its controller clock ``tus`` and its header stamps: the host's
receive time, a fraction of a ms late, and, when ``batch`` > 1, one stamp per batch of
samples (the driver reads the sensor in batches). The message definitions below are the
driver's layout; the bag stores them, which is what the offline tools decode with.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rosbags.typesys import get_types_from_msg
from rosbags.typesys.store import Typestore

from ..core.episode import TactileStream
from ..core.papillarray import MM_TO_M, NMM_TO_NM, PACKAGE, SENSOR_STATE_TYPE

PILLAR_STATE_TYPE = f"{PACKAGE}/msg/PillarState"
PILLAR_STATE_MSG = """std_msgs/Header header
int32 id
float32 dx
float32 dy
float32 dz
float32 fx
float32 fy
float32 fz
bool in_contact
int32 slip_state
"""
SENSOR_STATE_MSG = f"""std_msgs/Header header
int64 tus
{PILLAR_STATE_TYPE.replace('/msg/', '/')}[] pillars
float32 gfx
float32 gfy
float32 gfz
float32 gtx
float32 gty
float32 gtz
float32 friction_est
float32 target_grip_force
bool is_sd_active
bool is_ref_loaded
bool is_contact
"""


def register_vendor_types(store: Typestore) -> None:
    """Add PillarState and SensorState to `store` (no-op when it has them)."""
    if SENSOR_STATE_TYPE in store.fielddefs:
        return
    types = get_types_from_msg(PILLAR_STATE_MSG, PILLAR_STATE_TYPE)
    types.update(get_types_from_msg(SENSOR_STATE_MSG, SENSOR_STATE_TYPE))
    store.register(types)


@dataclass(frozen=True)
class DriverModel:
    """How the simulated driver publishes: rate (Hz), samples per header stamp, receive delay
    (ns, uniform in [lo, hi]), the controller clock at the first sample (µs); and its faults:
    every `duplicate_every`-th message published twice, each message lost with `drop_prob`."""

    rate_hz: int = 500
    batch: int = 1
    delay_ns: tuple[int, int] = (200_000, 900_000)
    tus0_us: int = 123_456_789
    duplicate_every: int = 0
    drop_prob: float = 0.0


def resample(stream: TactileStream, rate_hz: int) -> TactileStream:
    """`stream` on a uniform grid at `rate_hz` over its time span: forces, displacements and
    torques linearly interpolated, contact and slip state from the nearest earlier sample."""
    st = stream.stamps_ns.astype(np.int64)
    n = int((st[-1] - st[0]) * rate_hz // 1_000_000_000) + 1
    new = st[0] + (np.arange(n, dtype=np.int64) * 1_000_000_000) // rate_hz
    tf, nf = (st - st[0]).astype(np.float64), (new - st[0]).astype(np.float64)

    def lin(a: np.ndarray) -> np.ndarray:
        flat = a.reshape(a.shape[0], -1).astype(np.float64)
        out = np.empty((n, flat.shape[1]))
        for j in range(flat.shape[1]):
            out[:, j] = np.interp(nf, tf, flat[:, j])
        return out.reshape((n,) + a.shape[1:]).astype(np.float32)

    near = np.clip(np.searchsorted(st, new, side="right") - 1, 0, st.size - 1)
    return TactileStream(sensor_id=stream.sensor_id, frame_id=stream.frame_id, stamps_ns=new,
                         pillar_disp=lin(stream.pillar_disp), pillar_force=lin(stream.pillar_force),
                         in_contact=stream.in_contact[near], slip_state=stream.slip_state[near],
                         global_force=lin(stream.global_force), global_torque=lin(stream.global_torque),
                         is_contact=stream.is_contact[near])


def vendor_messages(stream: TactileStream, store: Typestore, driver: DriverModel, frame_id: str,
                    rng: np.random.Generator) -> list[tuple[int, bytes]]:
    """(header stamp ns, serialized SensorState) of every sample of `stream` at the driver's
    rate, in publish order. `store` must hold the vendor types (:func:`register_vendor_types`)."""
    s = resample(stream, driver.rate_hz)
    T = store.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Pillar, Sensor = T[PILLAR_STATE_TYPE], T[SENSOR_STATE_TYPE]
    n = s.stamps_ns.size
    tus = driver.tus0_us + (s.stamps_ns - s.stamps_ns[0]) // 1000
    recv = s.stamps_ns + rng.integers(driver.delay_ns[0], driver.delay_ns[1] + 1, n)
    if driver.batch > 1:   # one stamp per batch: the receive time of its last sample
        last = np.minimum((np.arange(n) // driver.batch + 1) * driver.batch - 1, n - 1)
        recv = recv[last]
    disp = s.pillar_disp / MM_TO_M
    torque = s.global_torque / NMM_TO_NM
    out = []
    for i in range(n):
        t = int(recv[i])
        hdr = Header(stamp=Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000), frame_id=frame_id)
        pil = [Pillar(header=hdr, id=p, dx=float(disp[i, p, 0]), dy=float(disp[i, p, 1]), dz=float(disp[i, p, 2]),
                      fx=float(s.pillar_force[i, p, 0]), fy=float(s.pillar_force[i, p, 1]),
                      fz=float(s.pillar_force[i, p, 2]), in_contact=bool(s.in_contact[i, p]),
                      slip_state=int(s.slip_state[i, p])) for p in range(9)]
        g, q = s.global_force[i], torque[i]
        msg = Sensor(header=hdr, tus=int(tus[i]), pillars=pil, gfx=float(g[0]), gfy=float(g[1]), gfz=float(g[2]),
                     gtx=float(q[0]), gty=float(q[1]), gtz=float(q[2]), friction_est=-1.0, target_grip_force=-1.0,
                     is_sd_active=False, is_ref_loaded=True, is_contact=bool(s.is_contact[i]))
        raw = bytes(store.serialize_cdr(msg, SENSOR_STATE_TYPE))
        if driver.drop_prob and rng.random() < driver.drop_prob:
            continue
        out.append((t, raw))
        if driver.duplicate_every and i % driver.duplicate_every == driver.duplicate_every - 1:
            out.append((t, raw))
    return out
