"""cmlf_msgs/TactileSensorState samples as CDR bytes, built with numpy (the bag writer's fast path:
600 Hz x 2 sensors of one episode in one pass instead of a serializer call per message)."""
from __future__ import annotations

import numpy as np


def tactile_cdr(stream, frame_id: str) -> list[bytes]:
    """CDR little-endian bytes of every cmlf_msgs/TactileSensorState sample, built with numpy.

    Layout (offsets from the start of the CDR payload after the 4-byte encapsulation header):
    Header{Time{int32 sec, uint32 nanosec}, string frame_id}, uint8 sensor_id, PillarState[9]
    {uint8 id, float32 dx dy dz fx fy fz, bool in_contact, int8 slip_state}, float32 gfx..gtz, bool.
    Verified against rosbags' serializer in test_sim_bag.py.
    """
    T = stream.stamps_ns.size
    fid = frame_id.encode() + b"\x00"
    # fixed prefix: encapsulation + Time (8) + string length (4) + chars
    off = 0
    layout = []

    def align(n):
        nonlocal off
        pad = (-off) % n
        layout.append(("pad", pad))
        off += pad

    def field(name, size, al):
        nonlocal off
        align(al)
        layout.append((name, size))
        off += size

    field("sec", 4, 4)
    field("nsec", 4, 4)
    field("strlen", 4, 4)
    layout.append(("str", len(fid)))
    off += len(fid)
    field("sensor_id", 1, 1)
    field("seqlen", 4, 4)
    for p in range(9):
        field(f"id{p}", 1, 1)
        for k in range(6):
            field(f"p{p}_{k}", 4, 4)
        field(f"c{p}", 1, 1)
        field(f"s{p}", 1, 1)
    for k in range(6):
        field(f"g{k}", 4, 4)
    field("isc", 1, 1)
    size = off
    arr = np.zeros((T, size), dtype=np.uint8)
    pos = {}
    o = 0
    for name, sz in layout:
        if name != "pad":
            pos[name] = o
        o += sz

    def put(name, values, dtype):
        v = np.ascontiguousarray(np.asarray(values).astype(dtype)).view(np.uint8).reshape(T, -1)
        arr[:, pos[name]:pos[name] + v.shape[1]] = v

    st = stream.stamps_ns.astype(np.int64)
    put("sec", st // 1_000_000_000, "<i4")
    put("nsec", st % 1_000_000_000, "<u4")
    put("strlen", np.full(T, len(fid)), "<u4")
    arr[:, pos["str"]:pos["str"] + len(fid)] = np.frombuffer(fid, dtype=np.uint8)
    put("sensor_id", np.full(T, stream.sensor_id), "u1")
    put("seqlen", np.full(T, 9), "<u4")
    vals = np.concatenate([stream.pillar_disp, stream.pillar_force], axis=2).astype("<f4")  # (T, 9, 6)
    for p in range(9):
        put(f"id{p}", np.full(T, p), "u1")
        # the 6 floats of one pillar are contiguous (4-aligned after the uint8 id + 3 pad)
        v = np.ascontiguousarray(vals[:, p, :]).view(np.uint8).reshape(T, 24)
        arr[:, pos[f"p{p}_0"]:pos[f"p{p}_0"] + 24] = v
        put(f"c{p}", stream.in_contact[:, p], "u1")
        put(f"s{p}", stream.slip_state[:, p], "i1")
    g = np.concatenate([stream.global_force, stream.global_torque], axis=1).astype("<f4")
    arr[:, pos["g0"]:pos["g0"] + 24] = np.ascontiguousarray(g).view(np.uint8).reshape(T, 24)
    put("isc", stream.is_contact, "u1")
    head = b"\x00\x01\x00\x00"
    return [head + row.tobytes() for row in arr]
