"""The nodes' raw CDR readers (cmlf_ros.cdr, the restructurer's batch decoder) against
rclpy's own serialization: the same numbers as the typed messages, and specific errors on
truncated or foreign bytes."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from cmlf_msgs.msg import PillarState, TactileSensorState
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CompressedImage, Image

from cmlf_ros.core.tactile_restructure import TactileRestructurer
from cmlf_ros import cdr
from cmlf_ros.nodes.tactile_decoder import TactileCdrDecoder, decode_typed


def tactile_msg(rng, stamp_ns: int, sensor_id: int = 0, frame_id: str = "tactile_left",
                pillars: int = 9) -> TactileSensorState:
    m = TactileSensorState()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    m.header.frame_id = frame_id
    m.sensor_id = sensor_id
    for i in range(pillars):
        p = PillarState()
        p.id = i
        p.dx, p.dy, p.dz, p.fx, p.fy, p.fz = (float(v) for v in rng.normal(size=6))
        p.in_contact = bool(i % 2)
        m.pillars.append(p)
    m.gfx, m.gfy, m.gfz, m.gtx, m.gty, m.gtz = (float(v) for v in rng.normal(size=6))
    return m


def test_tactile_batch_decode_equals_typed_decode():
    rng = np.random.default_rng(0)
    msgs = [tactile_msg(rng, 1_000_000_000 + i * 1_666_667, sensor_id=1) for i in range(50)]
    raws = [serialize_message(m) for m in msgs]
    dec = TactileCdrDecoder()
    assert dec.decode_batch(raws) is None          # layout not known until one message is decoded
    one = dec.decode(raws[0])
    stamps, sids, samples = dec.decode_batch(raws)
    for m, st, sid, x in zip(msgs, stamps, sids, samples):
        ts, tsid, tx = decode_typed(m)
        assert (st, sid) == (ts, tsid)
        np.testing.assert_array_equal(x, tx)
    assert one[0] == stamps[0] and samples.shape == (50, 33) and samples.dtype == np.float32
    # the other sensor: a frame_id of another length, padded to the same serialized length
    right = [serialize_message(tactile_msg(rng, 7 + i, sensor_id=1, frame_id="tactile_right")) for i in range(5)]
    assert len(right[0]) == len(raws[0])
    dec.decode(right[0])
    st, _, x = dec.decode_batch(right)
    assert list(st) == [7, 8, 9, 10, 11]
    np.testing.assert_array_equal(x[2], dec.decode(right[2])[2])
    assert dec.decode_batch(raws) is not None   # both layouts stay known


def test_tactile_batch_decode_refuses_mixed_layouts():
    rng = np.random.default_rng(1)
    dec = TactileCdrDecoder()
    good = serialize_message(tactile_msg(rng, 5))
    dec.decode(good)
    eight = serialize_message(tactile_msg(rng, 6, pillars=8))
    # same length as `good` only by accident would be needed to fool it; a different pillar
    # count or frame_id changes the layout, and the batch is refused (decoded one by one)
    assert dec.decode_batch([good, eight]) is None
    with pytest.raises(ValueError, match="expected 9 pillars, got 8"):
        dec.decode(eight)
    with pytest.raises(ValueError, match="truncated"):
        dec.decode(good[:60])


def test_push_many_equals_single_pushes_across_the_ring_end():
    rng = np.random.default_rng(2)
    st = np.arange(0, 700 * 1_666_667, 1_666_667, dtype=np.int64)[:700]
    x = rng.normal(size=(700, 33)).astype(np.float32)
    a, b = TactileRestructurer(capacity=300), TactileRestructurer(capacity=300)
    for i in range(700):
        a.push(0, int(st[i]), x[i])
        a.push(1, int(st[i]), x[i])
    for lo, hi in ((0, 250), (250, 260), (260, 700)):   # wraps the 300-sample ring twice
        b.push_many(0, st[lo:hi], x[lo:hi])
        b.push_many(1, st[lo:hi], x[lo:hi])
    for ra, rb in ((a.left, b.left), (a.right, b.right)):
        np.testing.assert_array_equal(ra.arrays()[0], rb.arrays()[0])
        np.testing.assert_array_equal(ra.arrays()[1], rb.arrays()[1])
        assert ra.latest == rb.latest == int(st[-1])


def test_pose_and_image_headers_match_the_typed_message():
    p = PoseStamped()
    p.header.stamp.sec, p.header.stamp.nanosec = 12, 345
    p.header.frame_id = "world"
    p.pose.position.x, p.pose.position.y, p.pose.position.z = 0.1, -0.2, 0.3
    p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w = 0.0, 0.6, 0.0, 0.8
    stamp, frame, v = cdr.pose_stamped(serialize_message(p))
    assert (stamp, frame) == (12_000_000_345, "world")
    np.testing.assert_array_equal(v, [0.1, -0.2, 0.3, 0.0, 0.6, 0.0, 0.8])

    im = Image()
    im.header.stamp.sec, im.header.stamp.nanosec = 3, 7
    im.header.frame_id = "camera_color_optical_frame"
    im.height, im.width, im.encoding, im.step = 4, 5, "32FC1", 20
    im.data = bytes(80)
    h = cdr.image_header(serialize_message(im))
    assert h == cdr.ImageHeader(3_000_000_007, "camera_color_optical_frame", 4, 5, "32FC1", 20, 80)

    ci = CompressedImage()
    ci.header.frame_id = "cam"
    ci.format = "png"
    ci.data = b"\x89PNG...."
    assert cdr.compressed_image_header(serialize_message(ci)) == (0, "cam", "png")


def test_cdr_errors_say_what_is_wrong():
    im = Image()
    im.height, im.width, im.encoding, im.step = 4, 5, "mono8", 5
    im.data = bytes(20)
    raw = serialize_message(im)
    with pytest.raises(cdr.CdrError, match="truncated"):
        cdr.image_header(raw[:-5])
    with pytest.raises(cdr.CdrError, match="expected 0x0001"):
        cdr.image_header(b"\x00\x00" + raw[2:])
    with pytest.raises(cdr.CdrError, match="too short"):
        cdr.pose_stamped(b"\x00\x01\x00\x00")


def test_tactile_observation_writer_round_trips_through_rclpy():
    import array

    from rclpy.serialization import deserialize_message

    from cmlf_msgs.msg import TactileObservation

    from cmlf_ros.core.tactile_channels import CHANNEL_NAMES

    rng = np.random.default_rng(3)
    data = rng.normal(size=(80, 80)).astype(np.float32)
    for frame in ("tool0", "ab", "x" * 7):          # every padding of the frame_id
        m = TactileObservation()
        m.header.stamp.sec, m.header.stamp.nanosec = 12, 345_678_901
        m.header.frame_id = frame
        m.window_start.sec, m.window_start.nanosec = 12, 12_345_568
        m.rows, m.cols = 80, 80
        m.channel_names = list(CHANNEL_NAMES)
        m.data = array.array("f", data.tobytes())
        m.missing_samples = 7
        w = cdr.TactileObservationWriter(frame, list(CHANNEL_NAMES))
        raw = w.serialize(12_345_678_901, 12_012_345_568, data, 7)
        assert len(raw) == len(serialize_message(m))   # same layout (padding bytes are unspecified)
        back = deserialize_message(raw, TactileObservation)
        assert back == m
        assert np.array_equal(np.asarray(back.data, np.float32).reshape(80, 80), data)
    with pytest.raises(ValueError, match="79 columns, the writer has 80"):
        w.serialize(0, 0, data[:, :79], 0)
