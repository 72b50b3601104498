"""Bulk decoder of serialized TactileSensorState (cmlf_ros.cdr.tactile): field for field what rosbags
deserializes, for every frame_id alignment; errors that name the message; read_episode's fallback."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cmlf_ros.bagio.episode_reader import _tactile_stream
from cmlf_ros.bagio.reader import BagReader
from cmlf_ros.cdr import TactileCdrError, decode_tactile, tactile_layout
from cmlf_ros.bagio.typestore import typestore
from cmlf_ros.sim.tactile_cdr import tactile_cdr
from cmlf_ros.core.catalog import get_object
from cmlf_ros.sim.episode import simulate_episode
from cmlf_ros.sim.protocol import get_config

REPO = Path(__file__).resolve().parents[1]
TYPE = "cmlf_msgs/msg/TactileSensorState"


@pytest.fixture(scope="module")
def stream():
    e = simulate_episode(get_object("ellipsoid_h120_t3"), get_config(9), 3, duration_scale=0.05, frame_rate_hz=3.0)
    return e.tactile[1]


def _fields(a) -> dict[str, np.ndarray]:
    return {"stamps": a.stamps_ns, "disp": a.disp, "force": a.force, "in_contact": a.in_contact,
            "slip": a.slip_state, "gf": a.global_force, "gt": a.global_torque, "is_contact": a.is_contact}


def test_every_frame_id_length_decodes_to_the_stream(stream):
    """frame_ids of 1..8 characters put the pillar block at every alignment; messages of
    different layouts are interleaved and must come back in their order."""
    n = stream.stamps_ns.size
    frames = ["", "a", "ab", "abc", "abcd", "tactile", "tactile_", "tactile_right"]
    encoded = {f: tactile_cdr(stream, f) for f in frames}
    raws = [encoded[frames[i % len(frames)]][i] for i in range(n)]
    a = decode_tactile(raws)
    assert a.frame_id == frames[(n - 1) % len(frames)]
    assert (a.sensor_id == stream.sensor_id).all() and (a.pillar_id == np.arange(9)).all()
    want = {"stamps": stream.stamps_ns, "disp": stream.pillar_disp, "force": stream.pillar_force,
            "in_contact": stream.in_contact, "slip": stream.slip_state, "gf": stream.global_force,
            "gt": stream.global_torque, "is_contact": stream.is_contact}
    for k, v in _fields(a).items():
        assert v.dtype == np.asarray(want[k]).dtype and np.array_equal(v, want[k]), k
    # the layouts really differ: the pillar block moves with the frame_id length
    assert len({int(tactile_layout(len(f) + 1, 9).pillar_floats[0]) for f in frames}) > 1


def test_matches_rosbags_on_a_committed_bag():
    bag = REPO / "bags" / "cylinder_h120_t0__c05__r0"
    ts = typestore()
    with BagReader(bag) as b:
        raws = [r for _, (_, _, r) in zip(range(3000), b.messages(topics=["/tactile/left/state"]))]
    a = decode_tactile(raws)
    msgs = [ts.deserialize_cdr(r, TYPE) for r in raws]
    assert np.array_equal(a.stamps_ns, [m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec for m in msgs])
    assert np.array_equal(a.disp, np.array([[[p.dx, p.dy, p.dz] for p in m.pillars] for m in msgs], np.float32))
    assert np.array_equal(a.force, np.array([[[p.fx, p.fy, p.fz] for p in m.pillars] for m in msgs], np.float32))
    assert np.array_equal(a.in_contact, [[p.in_contact for p in m.pillars] for m in msgs])
    assert np.array_equal(a.slip_state, [[p.slip_state for p in m.pillars] for m in msgs])
    assert np.array_equal(a.global_torque, np.array([[m.gtx, m.gty, m.gtz] for m in msgs], np.float32))
    assert np.array_equal(a.is_contact, [m.is_contact for m in msgs])
    assert a.frame_id == msgs[-1].header.frame_id == "tactile_left"
    assert set(np.unique(a.slip_state)) <= {-2, -1, 1, 2, 3} and a.in_contact.any() and not a.in_contact.all()


def test_errors_name_the_message(stream):
    raws = tactile_cdr(stream, "tactile_right")[:20]
    with pytest.raises(TactileCdrError, match="message 7: truncated"):
        decode_tactile(raws[:7] + [raws[7][:60]] + raws[8:])
    with pytest.raises(TactileCdrError, match=r"message 3: truncated TactileSensorState \(\d+ B < \d+ B for 9"):
        decode_tactile(raws[:3] + [raws[3][:-8]] + raws[4:])
    big = bytearray(raws[5])
    big[1] = 0
    with pytest.raises(TactileCdrError, match="message 5: not a little-endian"):
        decode_tactile(raws[:5] + [bytes(big)] + raws[6:])
    with pytest.raises(TactileCdrError, match="no messages"):
        decode_tactile([])


def test_read_episode_falls_back_to_rosbags_for_big_endian(stream):
    """A big-endian recording is not for the bulk decoder: the stream is read message by
    message with rosbags instead, with the same result."""
    ts = typestore()
    little = tactile_cdr(stream, "tactile_right")[:50]
    big = [bytes(ts.serialize_cdr(ts.deserialize_cdr(r, TYPE), TYPE, little_endian=False)) for r in little]
    assert big[0][1] == 0                                     # really big endian
    ref = _tactile_stream(1, "right", little, TYPE, ts, "x")
    got = _tactile_stream(1, "right", big, TYPE, ts, "x")
    for f in ("stamps_ns", "pillar_disp", "pillar_force", "in_contact", "slip_state", "global_force",
              "global_torque", "is_contact"):
        assert np.array_equal(getattr(got, f), getattr(ref, f)), f
    assert got.frame_id == ref.frame_id == "tactile_right"
