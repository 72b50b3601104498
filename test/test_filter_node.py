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
from cmlf_msgs.msg import InteractionAction, ObjectProperties, Superquadric, TactileObservation, VisualObservation
from rclpy.node import Node
from std_srvs.srv import Trigger

sys.path.insert(0, str(Path(__file__).parent / "helpers"))
from belief_rows import mass_rows
from tiny_model import NAMES, UNITS, make_tiny_model

from cmlf_ros.core.belief import BeliefTracker, EvidenceReadout, prior_std_floor, superquadric_vector
from cmlf_ros.core.model import CMLFFilter, load_model
from cmlf_ros.core.superquadric import SHAPE_CLASSES
from cmlf_ros.core.step_grid import step_time_ns
from cmlf_ros.nodes.arrays import numpy_to_image
from cmlf_ros.nodes.conversions import ns_to_stamp, stamp_to_ns
from cmlf_ros.nodes.qos import latched_qos, reliable_qos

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


@pytest.fixture(scope="module")
def belief_model_dir(tmp_path_factory):
    """The tiny model with a real evidence read-out (belief.npz), fitted on synthetic rows whose
    mass feature is the held load: the node then publishes the sensing belief."""
    path = make_tiny_model(tmp_path_factory.mktemp("model") / "tiny-belief")
    EvidenceReadout.fit(*mass_rows(np.random.default_rng(0))).save(path / "belief.npz")
    return path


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


# Touch script of the belief test: palpation without contact, a grasp closing with the force
# rising, then a lift carrying MASS_KG (channel blocks of core.tactile_channels: x 0, y 22, z 44;
# per block both pads' global forces at +0, +1 and their nine pillars each from +2).
MASS_KG = 0.55
PHASES = [InteractionAction.PALPATION] * 4 + [InteractionAction.GRASP] * 4 + [InteractionAction.LIFT] * 10


def touch_window(normal_n: float, vertical_load_n: float, rng) -> np.ndarray:
    """(80, 80) float32 window: the normal force and the vertical load shared by the two pads
    and their pillars, over a small sensor bias and noise."""
    w = np.full((80, 80), 0.01) + rng.normal(0, 1e-4, (80, 80))
    for pad in (0, 1):
        w[:, 44 + pad] += normal_n / 2
        w[:, 22 + pad] -= vertical_load_n / 2
        w[:, 46 + 9 * pad: 55 + 9 * pad] += normal_n / 18
        w[:, 24 + 9 * pad: 33 + 9 * pad] -= vertical_load_n / 18
    return w.astype(np.float32)


def touch_script(seed: int):
    """Per step: visual obs, tactile window, action (3,) float32, phase."""
    rng = np.random.default_rng(seed)
    vis, tac, act = [], [], []
    for k, ph in enumerate(PHASES):
        vis.append(np.stack([rng.uniform(0, 1, (128, 128)), rng.uniform(0.4, 0.6, (128, 128))]).astype(np.float32))
        if ph == InteractionAction.PALPATION:
            tac.append(touch_window(0.0, 0.0, rng))
            act.append(np.array([0.09, 0.0, 0.0], np.float32))
        elif ph == InteractionAction.GRASP:
            j = k - 4
            tac.append(touch_window(0.8 * j, 0.0, rng))
            act.append(np.array([0.07 - 0.003 * j, 0.0, 0.0], np.float32))
        else:
            j = k - 8
            tac.append(touch_window(4.0, MASS_KG * 9.81 if j >= 2 else 0.0, rng))
            act.append(np.array([0.055, 0.01 if j >= 1 else 0.0, 0.0], np.float32))
    return vis, tac, act


def superquadric_msg() -> Superquadric:
    m = Superquadric()
    m.header.stamp = ns_to_stamp(T0 - 1_000_000_000)      # fitted during the exploration before t0
    m.header.frame_id = "world"
    m.a1, m.a2, m.a3, m.epsilon1, m.epsilon2, m.fit_rmse = 0.04, 0.03, 0.075, 0.2, 0.2, 0.001
    m.shape_class = Superquadric.CUBOID
    m.pose.orientation.w = 1.0
    m.num_points = 500
    return m


def test_filter_node_publishes_the_sensing_belief_of_its_model(belief_model_dir, ros):
    """With a model that has belief.npz the node publishes the evidence belief (the superquadric
    and the touch, the CMLF read-out as a gated prior): the same numbers as the core tracker fed
    the same inputs, and a mass read from the held load rather than from the untrained look."""
    node, ex = ros
    sq_pub = node.create_publisher(Superquadric, "/object/superquadric", latched_qos())
    # each step's own action is published with its observations: let the step wait for it as a
    # lossless replay does (pipeline.yaml), rather than the live default's 50 ms, which a loaded
    # machine's DDS delivery can exceed (the step then runs with the previous action)
    with running_filter(belief_model_dir, node, ex, "-p", "action_wait_s:=2.0") as (got, pv, pt, pa, output):
        assert wait_for_subscribers(ex, [sq_pub])
        sq = superquadric_msg()
        sq_pub.publish(sq)
        spin_until(ex, lambda: False, 0.5)
        vis, tac, act = touch_script(5)
        # every action first: the comparison below needs each step to have run with its own
        # action, whatever the order in which DDS delivers the three topics on a loaded machine
        for k, ph in enumerate(PHASES):
            pa.publish(action_msg(step_time_ns(T0, k), act[k], ph))
        spin_until(ex, lambda: False, 0.5)
        for k in range(len(PHASES)):
            pt.publish(tactile_msg(k, tac[k]))
            pv.publish(visual_msg(k, vis[k]))
        assert spin_until(ex, lambda: len(got) >= len(PHASES), 60), f"got {len(got)} of {len(PHASES)}"
        spin_until(ex, lambda: False, 0.3)
    assert "no belief.npz" not in output["text"] and "no /object/superquadric" not in output["text"], output["text"]
    assert [m.step for m in got] == list(range(len(PHASES)))

    # offline: the node's calls on the same inputs (core.belief.BeliefTracker over core.model.CMLFFilter)
    loaded = load_model(belief_model_dir)
    f = CMLFFilter(loaded)
    tracker = BeliefTracker(loaded.belief, prior_std_floor(loaded.alignment))
    tracker.set_superquadric(superquadric_vector((sq.a1, sq.a2, sq.a3), (sq.epsilon1, sq.epsilon2), sq.fit_rmse,
                                                 SHAPE_CLASSES.index(sq.shape_class)))
    for k, msg in enumerate(got):
        f.compute_properties = tracker.needs_prior
        out = f.step(vis[k], tac[k], act[k])
        b = tracker.step(vis[k], tac[k], act[k], PHASES[k], out.property_mean, out.property_std, True)
        np.testing.assert_allclose([p.mean for p in msg.properties], b.mean, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose([p.std for p in msg.properties], b.std, rtol=1e-5, atol=1e-6)
        assert msg.v2t_prior_weight == pytest.approx(b.v2t_prior_weight, abs=1e-6)
        assert msg.t2v_prior_weight == pytest.approx(b.t2v_prior_weight, abs=1e-6)

    mass = [next(p for p in m.properties if p.name == "mass") for m in got]
    assert mass[-1].mean == pytest.approx(MASS_KG, abs=0.05)       # the touch read the held load
    assert mass[-1].std < mass[7].std                              # and the held windows narrowed it
    assert got[-1].v2t_prior_weight < 1.0                          # the look's prior no longer rules alone
