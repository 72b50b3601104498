"""filter_node as a real process: step pairing, predict-only steps, values, reset, new episodes."""
from __future__ import annotations

import contextlib

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from cmlf_msgs.msg import InteractionAction, ObjectProperties, TactileObservation, VisualObservation
from rclpy.node import Node
from std_srvs.srv import Trigger

sys.path.insert(0, str(Path(__file__).parent / "helpers"))
from tiny_model import NAMES, UNITS, make_tiny_model

from cmlf_ros.core.model import CMLFFilter, load_model
from cmlf_ros.core.step_grid import step_time_ns
from cmlf_ros.nodes.arrays import numpy_to_image
from cmlf_ros.nodes.conversions import ns_to_stamp, stamp_to_ns
from cmlf_ros.nodes.qos import reliable_qos

T0 = 1_765_000_000_000_000_000
N_STEPS = 6
SKIP_VISUAL = {3}          # step 3 never gets a visual observation


def observations(seed: int):
    rng = np.random.default_rng(seed)
    vis = [np.stack([rng.uniform(0, 1, (128, 128)), rng.uniform(0, 1, (128, 128))]).astype(np.float32)
           for _ in range(N_STEPS)]
    tac = [rng.normal(0, 1, (80, 80)).astype(np.float32) for _ in range(N_STEPS)]
    act = [np.array([0.08 - 0.001 * k, 0.01 * (k % 2), 0.0], np.float32) for k in range(N_STEPS)]
    return vis, tac, act


def visual_msg(k, img):
    m = VisualObservation()
    m.header.stamp = ns_to_stamp(step_time_ns(T0, k))
    m.header.frame_id = "camera_color_optical_frame"
    m.gray = numpy_to_image(img[0], "32FC1")
    m.depth = numpy_to_image(img[1], "32FC1")
    m.valid = True
    return m


def tactile_msg(k, win):
    m = TactileObservation()
    m.header.stamp = ns_to_stamp(step_time_ns(T0, k))
    m.rows, m.cols = 80, 80
    m.data = win.ravel().tolist()
    return m


def action_msg(stamp_ns, act, phase):
    m = InteractionAction()
    m.header.stamp = ns_to_stamp(stamp_ns)
    m.gripper_width, m.lift_velocity, m.rotation_velocity = (float(x) for x in act)
    m.phase = phase
    return m


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    return make_tiny_model(tmp_path_factory.mktemp("model") / "tiny-w-cm")


@pytest.fixture
def ros():
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = Node("filter_test_driver", context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    yield node, ex
    node.destroy_node()
    rclpy.shutdown(context=ctx)


def wire(node):
    """The test's side of the filter's topics: (received beliefs, visual, tactile, action publishers)."""
    got: list[ObjectProperties] = []
    node.create_subscription(ObjectProperties, "/object_properties", got.append, reliable_qos(100))
    pv = node.create_publisher(VisualObservation, "/cmlf/visual_obs", reliable_qos(100))
    pt = node.create_publisher(TactileObservation, "/cmlf/tactile_obs", reliable_qos(100))
    pa = node.create_publisher(InteractionAction, "/gripper/action", reliable_qos(100))
    return got, pv, pt, pa


def start_filter(model_dir, *extra):
    cmd = ["ros2", "run", "cmlf_ros", "filter_node", "--ros-args", "-p", f"model:={model_dir}",
           "-p", "step_timeout:=4.0", *extra]  # > Fast DDS reliable repair (heartbeat) delays
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def spin_until(ex, cond, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not cond():
        ex.spin_once(timeout_sec=0.05)
    return cond()


def wait_for_subscribers(ex, pubs, timeout=30.0):
    return spin_until(ex, lambda: all(p.get_subscription_count() > 0 for p in pubs), timeout)


@contextlib.contextmanager
def running_filter(model_dir, node, ex, *extra):
    """filter_node as a process, wired to the test node: yields (beliefs, visual, tactile,
    action publishers, output) once it subscribed; output["text"] holds the node's
    stdout + stderr after it was stopped."""
    got, pv, pt, pa = wire(node)
    proc = start_filter(model_dir, *extra)
    output = {"text": ""}
    try:
        assert wait_for_subscribers(ex, [pv, pt, pa]), "filter_node did not subscribe"
        yield got, pv, pt, pa, output
    finally:
        proc.terminate()
        output["text"], _ = proc.communicate(timeout=20)
        output["returncode"] = proc.returncode


def test_filter_node_steps_pairs_and_matches_offline_filter(model_dir, ros):
    node, ex = ros
    with running_filter(model_dir, node, ex) as (got, pv, pt, pa, output):
        assert spin_until(ex, lambda: node.count_publishers("/object_properties") > 0, 10)
        vis, tac, act = observations(1)
        pa.publish(action_msg(T0, act[0], InteractionAction.PALPATION))
        spin_until(ex, lambda: False, 0.3)
        for k in range(N_STEPS):
            pa.publish(action_msg(step_time_ns(T0, k) if k else T0 + 1, act[k], InteractionAction.PALPATION))
            # tactile first, vision later and out of order: the node pairs by stamp
            pt.publish(tactile_msg(k, tac[k]))
        for k in reversed(range(N_STEPS)):
            if k not in SKIP_VISUAL:
                pv.publish(visual_msg(k, vis[k]))
        assert spin_until(ex, lambda: len(got) >= N_STEPS, 30), f"got {len(got)} of {N_STEPS}"
        spin_until(ex, lambda: False, 0.3)
        assert [m.step for m in got] == list(range(N_STEPS))
        assert [m.visual_observed for m in got] == [k not in SKIP_VISUAL for k in range(N_STEPS)]
        assert all(m.tactile_observed for m in got), [m.tactile_observed for m in got]
        assert [stamp_to_ns(m.header.stamp) for m in got] == [step_time_ns(T0, k) for k in range(N_STEPS)]
        assert [p.name for p in got[0].properties] == list(NAMES)
        assert [p.unit for p in got[0].properties] == list(UNITS)
        assert got[0].model_id == "tiny-w-cm"
        # offline: the same inputs through the same core filter
        f = CMLFFilter(load_model(model_dir))
        for k, msg in enumerate(got):
            out = f.step(None if k in SKIP_VISUAL else vis[k], tac[k], act[k])
            np.testing.assert_allclose([p.mean for p in msg.properties], out.property_mean, rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose([p.std for p in msg.properties], out.property_std, rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(msg.tactile_latent_mean, out.tactile_latent_mean, rtol=1e-5, atol=1e-6)
            assert msg.t2v_prior_weight == pytest.approx(out.t2v_prior_weight, abs=1e-6)
        assert 0.0 < got[-1].t2v_prior_weight <= 1.0

        # ~/reset brings the belief back to the prior: the next step equals a fresh filter's step 0
        cli = node.create_client(Trigger, "/filter_node/reset")
        assert cli.wait_for_service(timeout_sec=10)
        fut = cli.call_async(Trigger.Request())
        assert spin_until(ex, fut.done, 10) and fut.result().success
        got.clear()
        vis2, tac2, act2 = observations(2)
        k = N_STEPS
        pa.publish(action_msg(step_time_ns(T0, k), act2[0], InteractionAction.GRASP))
        pt.publish(tactile_msg(k, tac2[0]))
        pv.publish(visual_msg(k, vis2[0]))
        assert spin_until(ex, lambda: len(got) >= 1, 20)
        fresh = CMLFFilter(load_model(model_dir)).step(vis2[0], tac2[0], act2[0])
        np.testing.assert_allclose([p.mean for p in got[0].properties], fresh.property_mean, rtol=1e-5, atol=1e-6)
        assert got[0].step == k
    assert output["returncode"] in (0, -15), output["text"]


def test_filter_node_keeps_running_on_bad_observations(model_dir, ros):
    node, ex = ros
    with running_filter(model_dir, node, ex) as (got, pv, pt, pa, output):
        vis, tac, act = observations(3)
        pa.publish(action_msg(T0, act[0], InteractionAction.PALPATION))
        spin_until(ex, lambda: False, 0.3)
        bad = tactile_msg(0, tac[0])
        bad.data = bad.data[:100]                      # wrong size
        pt.publish(bad)
        v = visual_msg(0, vis[0])
        v.gray.encoding = "rgb8"                       # wrong encoding
        pv.publish(v)
        nan_win = tac[1].copy()
        nan_win[5, 5] = np.nan                         # non-finite values
        pt.publish(tactile_msg(1, nan_win))
        pv.publish(visual_msg(1, vis[1]))
        pt.publish(tactile_msg(2, tac[2]))
        pv.publish(visual_msg(2, vis[2]))
        assert spin_until(ex, lambda: len(got) >= 3, 30), f"got {len(got)}"
        assert [(m.visual_observed, m.tactile_observed) for m in got] == [(False, False), (True, False), (True, True)]
    out = output["text"]
    assert "rejected" in out and "expected one of ['32FC1']" in out, out
    assert "rows*cols = 80*80 = 6400" in out, out
    assert "NaN/inf" in out, out


def test_missing_model_directory_fails_with_its_path(tmp_path):
    missing = tmp_path / "no_model_here"
    out = subprocess.run(["ros2", "run", "cmlf_ros", "filter_node", "--ros-args", "-p", f"model:={missing}"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert str(missing) in out.stdout + out.stderr


def test_observations_arriving_before_the_first_action_are_kept(model_dir, ros):
    """At max-rate replay an observation can overtake its episode's first action."""
    node, ex = ros
    with running_filter(model_dir, node, ex) as (got, pv, pt, pa, _output):
        vis, tac, act = observations(4)
        pt.publish(tactile_msg(0, tac[0]))
        pv.publish(visual_msg(0, vis[0]))
        spin_until(ex, lambda: False, 0.5)
        pa.publish(action_msg(T0, act[0], InteractionAction.PALPATION))
        assert spin_until(ex, lambda: len(got) >= 1, 20)
        assert got[0].step == 0 and got[0].visual_observed and got[0].tactile_observed
