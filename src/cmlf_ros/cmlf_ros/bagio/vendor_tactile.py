"""Bags that carry the PapillArray driver's tactile messages (``papillarray_ros2_v2/msg/SensorState``).

The vendor package is not installed where the offline tools run, so its messages are decoded
with the definition the bag stores itself (MCAP schema records, rosbag2 metadata), registered
in a copy of the project's typestore. Which topic is the left (s0) and which the right (s1)
sensor is given by the caller, ``core.papillarray.DEFAULT_TOPICS`` by default
(``/hub_0/sensor_0``, ``/hub_0/sensor_1``), the same default as the tactile restructurer node's.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from ..core.episode import TactileStream
from ..cdr.columns import columns
from ..core.papillarray import (DEFAULT_TOPICS, SENSOR_STATE_TYPE, StampRepair, VendorMessageError, VendorSamples,
                                concat, from_message)
from ..core.tactile_channels import NUM_PILLARS
from .errors import EpisodeBagError
from .sources import TopicInfo
from .typestore import cmlf_msg_definitions

__all__ = ["VendorRead", "bag_typestore", "read_vendor_stream", "vendor_topics"]


def vendor_topics(path, topics: Mapping[str, TopicInfo],
                  mapping: tuple[str, str] | None = None) -> tuple[str, str] | None:
    """(left topic, right topic) of the bag's SensorState streams, or None when it has none.

    EpisodeBagError when it has SensorState topics but not the two of `mapping` (default
    ``DEFAULT_TOPICS``): the message names those it has, so the caller can map them."""
    have = sorted(n for n, i in topics.items() if i.msgtype == SENSOR_STATE_TYPE)
    if not have:
        return None
    want = tuple(mapping or DEFAULT_TOPICS)
    missing = [t for t in want if t not in have]
    if missing:
        raise EpisodeBagError(f"{path}: {SENSOR_STATE_TYPE} on {', '.join(have)}, but not on "
                              f"{', '.join(missing)} (left, right = {want[0]}, {want[1]}); "
                              f"name the two topics with --tactile-topics LEFT RIGHT")
    return want[0], want[1]


def bag_typestore(topics: Mapping[str, TopicInfo]) -> Typestore:
    """Jazzy + cmlf_msgs + every type whose definition the bag stores and the store lacks."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for name, text in cmlf_msg_definitions().items():
        types.update(get_types_from_msg(text, name))
    for info in topics.values():
        if info.msgdef and info.msgtype not in store.fielddefs and info.msgtype not in types:
            try:
                types.update(get_types_from_msg(info.msgdef, info.msgtype))
            except Exception:  # noqa: BLE001 - an unparsable definition: the topic stays undecodable
                continue
    store.register({k: v for k, v in types.items() if k not in store.fielddefs})
    return store


@dataclass
class VendorRead:
    """One sensor's stream of a vendor bag and what reading it met."""

    stream: TactileStream
    malformed: int          # messages that did not decode or had no 9 pillars 0..8 (dropped)
    first_problem: str      # what was wrong with the first of them ("" when none)
    duplicates: int         # messages repeating the previous tus (dropped)
    batched: int            # messages stamped like the one before (re-stamped from tus)
    tus_resets: int

    def note(self, topic: str) -> str | None:
        parts = [f"{n} {what}" for n, what in ((self.duplicates, "duplicate messages (same tus) dropped"),
                                               (self.batched, "batched stamps re-spaced from tus"),
                                               (self.tus_resets, "tus resets")) if n]
        return f"{topic}: " + ", ".join(parts) if parts else None


def read_vendor_stream(path, topic: str, raws: list[bytes], store: Typestore, sensor_id: int,
                       frame_id: str) -> VendorRead:
    """The SI TactileStream of one sensor's serialized SensorState messages, in bag order."""
    if SENSOR_STATE_TYPE not in store.fielddefs:
        raise EpisodeBagError(f"{path}: {topic} is {SENSOR_STATE_TYPE}, but the bag stores no definition of it "
                              f"(a bag recorded without message definitions cannot be decoded here)")
    fast, fast_rows = _columnar(store, raws)
    parts, rows, bad, first = [fast], [fast_rows], 0, ""
    for i in np.setdiff1d(np.arange(len(raws)), fast_rows):     # what the columns did not read
        try:
            msg = store.deserialize_cdr(raws[i], SENSOR_STATE_TYPE)
            parts.append(from_message(msg))
            rows.append(np.array([i]))
        except Exception as e:  # noqa: BLE001 - any damaged message is dropped and counted
            bad += 1
            if not first:
                why = str(e) if isinstance(e, VendorMessageError) else f"undecodable ({type(e).__name__}: {e})"
                first = f"message {i}: {why}"
    v = concat(parts).take(np.argsort(np.concatenate(rows), kind="stable"))   # back in bag order
    repair = StampRepair()
    stamps, keep = repair.update(v.stamps_ns, v.tus)
    v, stamps = v.take(keep), stamps[keep]
    order = np.argsort(stamps, kind="stable")   # the restructurer sorts too; keep the stream ordered
    stream = v.take(order).to_stream(sensor_id, frame_id, stamps[order])   # the suite's sensor frame
    c = repair.counts
    return VendorRead(stream, bad, first, c.duplicates, c.batched, c.tus_resets)


def _columnar(store: Typestore, raws: list[bytes]) -> tuple[VendorSamples, np.ndarray]:
    """The messages with 9 pillars numbered 0..8 in order, read as columns (``cdr.columns``:
    0.1 s instead of 6 s for 42 k messages), and their indices; the rest is left to the
    message-by-message path, which says what is wrong with them."""
    cols, which, layouts = columns(store.fielddefs, SENSOR_STATE_TYPE, raws)
    nine = [k for k, lay in enumerate(layouts) if "pillars.8.fz" in lay.leaves and "pillars.9.fz" not in lay.leaves]
    ok = np.isin(which, nine) if nine else np.zeros(len(raws), bool)
    if not ok.any():
        return concat([]), np.zeros(0, np.int64)
    P = range(NUM_PILLARS)
    ids = np.stack([cols[f"pillars.{p}.id"] for p in P], axis=1)
    ok &= (ids == np.arange(NUM_PILLARS)).all(axis=1)   # other orders: the slow path sorts them
    r = np.flatnonzero(ok)

    def stack(names: list[str], dtype) -> np.ndarray:
        return np.stack([cols[n][r] for n in names], axis=-1).astype(dtype)

    pill = np.stack([stack([f"pillars.{p}.{a}" for a in ("dx", "dy", "dz", "fx", "fy", "fz")], np.float32)
                     for p in P], axis=1)                                     # (n, 9, 6)
    v = VendorSamples(
        stamps_ns=cols["header.stamp.sec"][r].astype(np.int64) * 1_000_000_000 + cols["header.stamp.nanosec"][r],
        tus=cols["tus"][r].astype(np.int64), disp_mm=pill[:, :, :3], force_n=pill[:, :, 3:],
        in_contact=stack([f"pillars.{p}.in_contact" for p in P], bool),
        slip_state=stack([f"pillars.{p}.slip_state" for p in P], np.int8),
        global_force_n=stack(["gfx", "gfy", "gfz"], np.float32),
        global_torque_nmm=stack(["gtx", "gty", "gtz"], np.float32),
        friction_est=cols["friction_est"][r].astype(np.float32), is_contact=cols["is_contact"][r].astype(bool))
    return v, r
