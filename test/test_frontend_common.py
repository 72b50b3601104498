"""nodes/common.py helpers: image/pointcloud/pose/stamp round trips, episode tracker, params."""
from __future__ import annotations

import numpy as np
import pytest

from cmlf_ros.nodes import common as c


def test_image_roundtrips():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (5, 7, 3), dtype=np.uint8)
    assert np.array_equal(c.image_to_rgb(c.numpy_to_image(rgb, "rgb8")), rgb)
    assert np.array_equal(c.image_to_rgb(c.numpy_to_image(rgb[..., ::-1], "bgr8")), rgb)
    mono = rng.integers(0, 255, (5, 7), dtype=np.uint8)
    assert np.array_equal(c.image_to_numpy(c.numpy_to_image(mono, "mono8")), mono)
    f = rng.random((5, 7)).astype(np.float32)
    assert np.array_equal(c.image_to_numpy(c.numpy_to_image(f, "32FC1")), f)
    mm = rng.integers(0, 3000, (5, 7)).astype(np.uint16)
    mm[0, 0] = 0
    d = c.depth_image_to_metres(c.numpy_to_image(mm, "16UC1"))
    assert np.isnan(d[0, 0]) and np.allclose(d[1:], mm[1:] / 1000.0)
    # padded rows
    m = c.numpy_to_image(mono, "mono8")
    m.step = 8
    m.data = np.pad(mono, ((0, 0), (0, 1))).tobytes()
    assert np.array_equal(c.image_to_numpy(m), mono)
    bad = c.numpy_to_image(mono, "mono8")
    bad.data = bytes(10)
    with pytest.raises(c.ImageFormatError, match="data size"):
        c.image_to_numpy(bad)
    with pytest.raises(c.ImageFormatError, match="not accepted"):
        c.depth_image_to_metres(c.numpy_to_image(mono, "mono8"))
    comp = c.numpy_to_compressed(rgb, "png")
    assert np.array_equal(c.compressed_to_numpy(comp), rgb)


def test_cloud_pose_stamp():
    pts = np.random.default_rng(1).random((50, 3))
    back = c.pointcloud2_to_xyz(c.xyz_to_pointcloud2(pts))
    assert np.allclose(back, pts, atol=1e-6)
    from scipy.spatial.transform import Rotation
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.1, -0.4, 1.2]).as_matrix()
    T[:3, 3] = [0.3, -0.2, 0.1]
    assert np.allclose(c.pose_stamped_to_matrix(c.matrix_to_pose_stamped(T, 5, "world")), T)
    ns = 1_234_567_890_123
    assert c.stamp_to_ns(c.ns_to_stamp(ns)) == ns


def test_episode_tracker():
    tr = c.EpisodeTracker(num_steps=5)
    assert tr.update(100, 0) is None
    assert tr.update(1_000_000_000, 1) == "start"
    assert tr.due_steps(1_000_000_000) == [(0, 1_000_000_000)]
    ks = tr.due_steps(3_000_000_000)
    assert [k for k, _ in ks] == [1, 2, 3, 4]
    assert tr.due_steps(10**12) == []
    assert tr.update(4_000_000_000, 0) == "end"
    assert tr.update(5_000_000_000, 2) == "start" and tr.next_k == 0


def test_params_and_diagnostics():
    import rclpy
    from rclpy.node import Node
    rclpy.init()
    try:
        node = Node("t_common")
        p = c.declare_parameters(node, {"rate": c.Param(3.0, "r", min=0.1, max=10.0),
                                        "n": c.Param(4, "n", min=1, max=8), "s": c.Param("x", "s")})
        assert p.rate == 3.0 and p.n == 4 and p.s == "x"
        from rclpy.parameter import Parameter
        res = node.set_parameters([Parameter("rate", value=20.0)])
        assert not res[0].successful and p.rate == 3.0
        res = node.set_parameters([Parameter("rate", value=5.0)])
        assert res[0].successful and p.rate == 5.0
        d = c.Diagnostics(node)
        d.inc("received", 3)
        d.inc("dropped")
        arr = d.build()
        kv = {k.key: k.value for k in arr.status[0].values}
        assert kv["received"] == "3" and kv["dropped"] == "1" and arr.status[0].level == c.DiagnosticStatus.WARN
        assert d.build().status[0].level == c.DiagnosticStatus.OK
        # a callable value is evaluated at each report (the restructurer's latency p99)
        lat = []
        d.set_value("p99_ms", lambda: max(lat) if lat else float("nan"))
        lat += [1.5, 2.25]
        assert {k.key: k.value for k in d.build().status[0].values}["p99_ms"] == "2.25"
        node.destroy_node()
    finally:
        rclpy.shutdown()
