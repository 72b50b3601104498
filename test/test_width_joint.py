"""A lab's gripper driver names its own joints: the finger opening from sensor_msgs/JointState
(core/width_joint.py) offline (`infer_bag --width-joints`, the bag reader) and in the nodes
(`width_joints` parameters), and a message without the width joint counted and named, not
dropped silently."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cmlf_ros.core.width_joint import WidthJoint

FRANKA = ("panda_finger_joint1", "panda_finger_joint2")
REPO = Path(__file__).resolve().parents[1]


def test_the_width_is_the_scaled_sum_of_the_named_joints():
    assert WidthJoint().width(["finger_1", "gripper_width"], [0.01, 0.05]) == 0.05
    assert WidthJoint().width([], [0.04]) == 0.04                   # a driver that leaves the name empty
    franka = WidthJoint(FRANKA)
    assert franka.width(["panda_finger_joint2", "panda_finger_joint1"], [0.02, 0.015]) == pytest.approx(0.035)
    knuckle = WidthJoint(("finger_joint",), scale=-0.1, offset_m=0.085)    # 0 rad open, 0.8 rad closed
    assert knuckle.width(["finger_joint"], [0.8]) == pytest.approx(0.005)


def test_a_message_without_every_width_joint_gives_no_width():
    franka = WidthJoint(FRANKA)
    assert franka.width(["panda_finger_joint1"], [0.02]) is None    # the other finger is missing
    assert franka.width([], [0.04]) is None                        # an unnamed joint is not two fingers
    assert WidthJoint().width(["finger_1", "finger_2"], [0.01, 0.02]) is None
    assert WidthJoint().width(["gripper_width"], [float("nan")]) is None
    assert WidthJoint().width(["gripper_width"], []) is None
    note = franka.missing_note(["gripper_width"])
    assert "['panda_finger_joint1', 'panda_finger_joint2']" in note and "['gripper_width']" in note


@pytest.mark.parametrize("kwargs, expected", [
    ({"joints": ()}, "expected one or more non-empty joint names"),
    ({"joints": ("a", "")}, "expected one or more non-empty joint names"),
    ({"joints": ("a", "a")}, "names a joint twice"),
    ({"scale": 0.0}, "expected a non-zero factor"),
    ({"offset_m": float("inf")}, "width offset: expected a finite number"),
])
def test_a_width_joint_that_cannot_read_a_width_is_refused(kwargs, expected):
    with pytest.raises(ValueError, match=expected):
        WidthJoint(**kwargs)


# ---------------------------------------------------------------------------- offline
@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """A simulated episode bag (its joint states name the suite's gripper_width) and a copy whose
    joint states are a Franka Hand's: two fingers, each half the opening."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin

    from cmlf_ros.bagio.reader import BagReader
    from cmlf_ros.bagio.typestore import typestore
    from cmlf_ros.core.catalog import get_object
    from cmlf_ros.sim import bag_writer as bw
    from cmlf_ros.sim.episode import simulate_episode
    from cmlf_ros.sim.protocol import get_config

    d = tmp_path_factory.mktemp("width_joint")
    ep = simulate_episode(get_object("cylinder_h120_t0"), get_config(0), seed=5, frame_rate_hz=3.0)
    good = bw.write_episode_bag(ep, d / "cylinder_h120_t0__c00__r0")
    franka = d / "franka__c00__r0"
    ts = typestore()
    JS = "sensor_msgs/msg/JointState"
    writer = bw._Writer(franka, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with BagReader(good) as bag, writer:
        conns = {name: writer.add_connection(name, info.msgtype, typestore=ts) for name, info in bag.topics.items()}
        for topic, t, raw in bag.messages():
            if topic == "/gripper/joint_states":
                m = ts.deserialize_cdr(raw, JS)
                half = float(m.position[0]) / 2.0
                raw = ts.serialize_cdr(ts.types[JS](header=m.header, name=list(FRANKA),
                                                    position=np.array([half, half]), velocity=np.zeros(0),
                                                    effort=np.zeros(0)), JS)
            writer.write(conns[topic], t, raw)
    return good, franka


def test_the_bag_reader_reads_the_named_joints_and_says_when_none_are_there(bags):
    from cmlf_ros.bagio.episode_reader import read_episode_checked

    good, franka = bags
    ref = read_episode_checked(good)
    assert ref.episode.measured_width is not None and len(ref.episode.measured_width) > 1000
    assert not any("width joint" in n for n in ref.notes)
    plain = read_episode_checked(franka)            # default: gripper_width, which this bag does not have
    assert plain.episode.measured_width is None
    n = len(ref.episode.measured_width)
    assert [x for x in plain.notes if "width joint" in x] == [
        f"/gripper/joint_states: no width joint ['gripper_width'] in the message's joints {list(FRANKA)}: its "
        f"measured finger opening is not used (set width_joints / --width-joints to the driver's joint names) "
        f"({n} of {n} messages)"]
    named = read_episode_checked(franka, width_joint=WidthJoint(FRANKA))
    np.testing.assert_allclose(named.episode.measured_width, ref.episode.measured_width, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(named.episode.width_stamps_ns, ref.episode.width_stamps_ns)
    assert not any("width joint" in x for x in named.notes)


def test_infer_bag_takes_the_width_joints_and_warns_without_them(bags, tmp_path):
    good, franka = bags
    env_cmd = [sys.executable, "-m", "cmlf_ros.tools.infer_bag"]
    plain = subprocess.run([*env_cmd, str(franka), "--every", "99"], capture_output=True, text=True, timeout=300)
    assert plain.returncode == 0, plain.stderr
    assert "infer_bag: warning:" in plain.stderr and "no width joint ['gripper_width']" in plain.stderr
    named = subprocess.run([*env_cmd, str(franka), "--every", "99", "--width-joints", *FRANKA],
                           capture_output=True, text=True, timeout=300)
    assert named.returncode == 0 and "width joint" not in named.stderr, named.stderr
    bad = subprocess.run([*env_cmd, str(franka), "--width-scale", "0"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert bad.stderr.strip() == ("infer_bag: error: --width-joints / --width-scale / --width-offset: width scale: "
                                  "expected a non-zero factor (m per unit of the joint positions), got 0")


# ---------------------------------------------------------------------------- the nodes
def _joint_states_without_width(extra: list[str], publish_names: tuple[str, ...]) -> tuple[int, str]:
    """The mask projector started with `extra` parameters, fed ten JointStates naming
    `publish_names`: its joint_states_without_width counter in /diagnostics, and its log."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from cmlf_ros.nodes.qos import reliable_qos

    proc = subprocess.Popen([sys.executable, "-m", "cmlf_ros.nodes.mask_projector_node", "--ros-args",
                             "-p", "reliable_inputs:=true", *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("width_joint_test", context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    counts: list[int] = []

    def on_diag(arr):
        for st in arr.status:
            if st.name == "mask_projector_node":
                counts.append(int({kv.key: kv.value for kv in st.values}["joint_states_without_width"]))

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, reliable_qos(10))
    pub = node.create_publisher(JointState, "/gripper/joint_states", reliable_qos(100))
    try:
        end = time.monotonic() + 60
        while pub.get_subscription_count() == 0 and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.1)
        assert pub.get_subscription_count() > 0, "mask_projector_node did not subscribe"
        for i in range(10):
            msg = JointState(name=list(publish_names), position=[0.02] * len(publish_names))
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1_765_000_000, i * 10_000_000
            pub.publish(msg)
        seen = len(counts)
        end = time.monotonic() + 20
        while time.monotonic() < end and not (len(counts) > seen + 2 and counts[-1] == counts[-2]):
            ex.spin_once(timeout_sec=0.1)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
    return counts[-1], out


def test_a_node_counts_and_names_joint_states_without_its_width_joint():
    count, log = _joint_states_without_width([], FRANKA)
    assert count == 10, log[-2000:]
    assert "no width joint ['gripper_width'] in the message's joints ['panda_finger_joint1', " \
           "'panda_finger_joint2']" in log, log[-2000:]
    count, log = _joint_states_without_width(["-p", f"width_joints:=[{FRANKA[0]},{FRANKA[1]}]"], FRANKA)
    assert count == 0 and "no width joint" not in log, log[-2000:]


def test_a_node_with_width_parameters_that_read_no_width_stops_with_one_line(tmp_path):
    out = subprocess.run([sys.executable, "-m", "cmlf_ros.nodes.filter_node", "--ros-args",
                          "-p", "width_scale:=0.0"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert out.stderr.strip().splitlines()[-1] == (
        "[FilterNode] error: parameters width_joints / width_scale / width_offset_m: width scale: expected a "
        "non-zero factor (m per unit of the joint positions), got 0")
    # a params file for every node (/**), as the pipeline hands its parameters to each process
    params = tmp_path / "rig.yaml"
    params.write_text("/**:\n  ros__parameters:\n    width_joints: [panda_finger_joint1, panda_finger_joint1]\n")
    out = subprocess.run([sys.executable, "-m", "cmlf_ros.nodes.mask_projector_node", "--ros-args",
                          "--params-file", str(params)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert out.stderr.strip().splitlines()[-1] == (
        "[MaskProjectorNode] error: parameters width_joints / width_scale / width_offset_m: width joints: "
        "['panda_finger_joint1', 'panda_finger_joint1'] names a joint twice")
