"""Node helpers (nodes/arrays, conversions, params, diagnostics): image, point cloud, pose and
stamp round trips, the episode tracker, parameters."""
from __future__ import annotations

import numpy as np
import pytest

from diagnostic_msgs.msg import DiagnosticStatus

from cmlf_ros.core.step_grid import EpisodeTracker
from cmlf_ros.nodes.arrays import (ImageFormatError, compressed_to_numpy, depth_image_to_metres, image_to_numpy,
                                   image_to_rgb, numpy_to_compressed, numpy_to_image, pointcloud2_to_xyz,
                                   xyz_to_pointcloud2)
from cmlf_ros.nodes.conversions import matrix_to_pose_stamped, ns_to_stamp, pose_stamped_to_matrix, stamp_to_ns
from cmlf_ros.nodes.diagnostics import Diagnostics
from cmlf_ros.nodes.params import Param, declare_parameters


def test_image_roundtrips():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (5, 7, 3), dtype=np.uint8)
    assert np.array_equal(image_to_rgb(numpy_to_image(rgb, "rgb8")), rgb)
    assert np.array_equal(image_to_rgb(numpy_to_image(rgb[..., ::-1], "bgr8")), rgb)
    mono = rng.integers(0, 255, (5, 7), dtype=np.uint8)
    assert np.array_equal(image_to_numpy(numpy_to_image(mono, "mono8")), mono)
    f = rng.random((5, 7)).astype(np.float32)
    assert np.array_equal(image_to_numpy(numpy_to_image(f, "32FC1")), f)
    mm = rng.integers(0, 3000, (5, 7)).astype(np.uint16)
    mm[0, 0] = 0
    d = depth_image_to_metres(numpy_to_image(mm, "16UC1"))
    assert np.isnan(d[0, 0]) and np.allclose(d[1:], mm[1:] / 1000.0)
    # padded rows
    m = numpy_to_image(mono, "mono8")
    m.step = 8
    m.data = np.pad(mono, ((0, 0), (0, 1))).tobytes()
    assert np.array_equal(image_to_numpy(m), mono)
    bad = numpy_to_image(mono, "mono8")
    bad.data = bytes(10)
    with pytest.raises(ImageFormatError, match="data size"):
        image_to_numpy(bad)
    with pytest.raises(ImageFormatError, match="not accepted"):
        depth_image_to_metres(numpy_to_image(mono, "mono8"))
    comp = numpy_to_compressed(rgb, "png")
    assert np.array_equal(compressed_to_numpy(comp), rgb)


def test_cloud_pose_stamp():
    pts = np.random.default_rng(1).random((50, 3))
    back = pointcloud2_to_xyz(xyz_to_pointcloud2(pts))
    assert np.allclose(back, pts, atol=1e-6)
    from scipy.spatial.transform import Rotation
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.1, -0.4, 1.2]).as_matrix()
    T[:3, 3] = [0.3, -0.2, 0.1]
    assert np.allclose(pose_stamped_to_matrix(matrix_to_pose_stamped(T, 5, "world")), T)
    ns = 1_234_567_890_123
    assert stamp_to_ns(ns_to_stamp(ns)) == ns


def test_episode_tracker():
    tr = EpisodeTracker(num_steps=5)
    assert tr.update(100, 0) is None
    assert tr.update(1_000_000_000, 1) == "start"
    assert tr.due_steps(1_000_000_000) == [(0, 1_000_000_000)]
    ks = tr.due_steps(3_000_000_000)
    assert [k for k, _ in ks] == [1, 2, 3, 4]
    assert tr.due_steps(10**12) == []
    assert tr.update(4_000_000_000, 0) == "end"
    assert tr.update(5_000_000_000, 2) == "start" and tr.next_k == 0


def test_an_ending_idle_releases_the_steps_up_to_its_stamp():
    tr = EpisodeTracker(num_steps=10)
    assert tr.on_action(100, 0) == (None, [])                      # IDLE before any episode
    assert tr.on_action(1_000_000_000, 1) == ("start", [])
    assert tr.due_steps(1_400_000_000) == [(0, 1_000_000_000), (1, 1_333_333_333)]
    # the last sensor stamp seen was 1.4 s; the episode ends at 2.1 s: steps 2..3 (t_k <= 2.1 s) are due
    assert tr.on_action(2_100_000_000, 0) == ("end", [(2, 1_666_666_666), (3, 2_000_000_000)])
    assert tr.on_action(2_200_000_000, 0) == (None, [])            # a second IDLE releases nothing
    assert tr.due_steps(10**12) == []                               # nor does anything after the end
    assert tr.on_action(3_000_000_000, 2) == ("start", []) and tr.next_k == 0


def test_params_and_diagnostics():
    import rclpy
    from rclpy.node import Node
    rclpy.init()
    try:
        node = Node("t_common")
        p = declare_parameters(node, {"rate": Param(3.0, "r", min=0.1, max=10.0),
                                        "n": Param(4, "n", min=1, max=8), "s": Param("x", "s")})
        assert p.rate == 3.0 and p.n == 4 and p.s == "x"
        from rclpy.parameter import Parameter
        res = node.set_parameters([Parameter("rate", value=20.0)])
        assert not res[0].successful and p.rate == 3.0
        res = node.set_parameters([Parameter("rate", value=5.0)])
        assert res[0].successful and p.rate == 5.0
        d = Diagnostics(node)
        d.inc("received", 3)
        d.inc("dropped")
        arr = d.build()
        kv = {k.key: k.value for k in arr.status[0].values}
        assert kv["received"] == "3" and kv["dropped"] == "1" and arr.status[0].level == DiagnosticStatus.WARN
        assert d.build().status[0].level == DiagnosticStatus.OK
        # a callable value is evaluated at each report (the restructurer's latency p99)
        lat = []
        d.set_value("p99_ms", lambda: max(lat) if lat else float("nan"))
        lat += [1.5, 2.25]
        assert {k.key: k.value for k in d.build().status[0].values}["p99_ms"] == "2.25"
        node.destroy_node()
    finally:
        rclpy.shutdown()


def test_steps_per_episode_follows_the_front_end_rule():
    """What the pipeline counts from a bag's actions to know the filter has published all."""
    from cmlf_ros.core.step_grid import NS_PER_S, steps_per_episode

    t0 = 1_700_000_000 * NS_PER_S
    hz = NS_PER_S // 30
    # episode 1: 40 s of 30 Hz non-IDLE actions (more than 99 steps' worth), then IDLE
    s1 = [t0 + i * hz for i in range(1200)]
    # episode 2: starts 5 s later, 2.0 s of actions, ended by an IDLE action at +2.5 s:
    # steps at 0, 1/3, ..., 7/3 s are due by the IDLE (t_7 = 2.333 s <= 2.5 s)
    t1 = s1[-1] + 5 * NS_PER_S
    s2 = [t1 + i * hz for i in range(60)]
    # episode 3: cut off by the end of the stream after 1.03 s (steps at 0, 1/3, 2/3, 1 s)
    t2 = t1 + 10 * NS_PER_S
    s3 = [t2 + i * hz for i in range(32)]
    stamps = [t0 - NS_PER_S] + s1 + [s1[-1] + hz] + s2 + [t1 + 5 * NS_PER_S // 2] + s3
    phases = [0] + [1] * len(s1) + [0] + [3] * len(s2) + [0] + [2] * len(s3)
    assert steps_per_episode(stamps, phases) == [99, 8, 4]
    assert steps_per_episode(stamps, phases, num_steps=50) == [50, 8, 4]
    assert steps_per_episode([t0, t0 + NS_PER_S], [0, 0]) == []      # never leaves IDLE
