"""The tactile restructurer with the PapillArray driver's messages (tactile_layout:=papillarray):
real SensorState messages of the test stand-in package (test/vendor_ws) over DDS, from a bag the
simulator recorded as that driver publishes (500 Hz, 4 samples per header stamp, duplicated
messages), plus a malformed message and a third sensor. The node's windows equal the offline
reader's on the same bag; what it met is counted in /diagnostics and warned about."""
from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from helpers.vendor_ws import vendor_env

REPO = Path(__file__).resolve().parents[1]
HELPERS = REPO / "test" / "helpers"
SRC = REPO / "src" / "cmlf_ros"


@pytest.fixture(scope="module")
def vendor_bag(tmp_path_factory):
    from cmlf_ros.core.catalog import get_object
    from cmlf_ros.sim.bag_writer import write_episode_bag
    from cmlf_ros.sim.episode import simulate_episode
    from cmlf_ros.sim.papillarray_writer import DriverModel
    from cmlf_ros.sim.protocol import get_config
    from cmlf_ros.sim.rig_profile import BagProfile

    ep = simulate_episode(get_object("cuboid_h150_t2"), get_config(0), seed=1, frame_rate_hz=3.0, duration_scale=0.1)
    prof = BagProfile(driver=DriverModel(rate_hz=500, batch=4, duplicate_every=50), seed=3)
    return ep, write_episode_bag(ep, tmp_path_factory.mktemp("pa") / "episode", profile=prof)


def _collector(got: dict):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from cmlf_msgs.msg import TactileObservation
    from cmlf_ros.nodes.qos import reliable_qos

    node = rclpy.create_node("papillarray_test_collector")
    node.create_subscription(TactileObservation, "/cmlf/tactile_obs", got["to"].append, reliable_qos(500))
    node.create_subscription(DiagnosticArray, "/diagnostics", got["diag"].append, reliable_qos(100))
    return node


def _spin(node, stop: threading.Event):
    import rclpy

    ex = rclpy.executors.SingleThreadedExecutor()
    ex.add_node(node)
    while not stop.is_set():
        ex.spin_once(timeout_sec=0.05)


def _diag(got: dict, name: str = "tactile_restructurer_node") -> dict[str, str]:
    out: dict[str, str] = {}
    for arr in got["diag"]:
        for st in arr.status:
            if name in st.name:
                out = {kv.key: kv.value for kv in st.values}
    return out


def test_node_reads_papillarray_driver_messages(vendor_bag, tmp_path):
    import rclpy
    from cmlf_ros.bagio.episode_reader import read_episode_checked
    from cmlf_ros.bagio.reader import BagReader
    from cmlf_ros.bagio.vendor_tactile import bag_typestore, read_vendor_stream
    from cmlf_ros.core.episode_features import interaction_start_ns, step_times_ns
    from cmlf_ros.core.tactile_channels import pack_sensor_sample
    from cmlf_ros.core.tactile_restructure import restructure_window
    from cmlf_ros.nodes.conversions import stamp_to_ns

    ep, bag = vendor_bag
    env = vendor_env()
    log = open(tmp_path / "node.log", "w")
    node = subprocess.Popen([sys.executable, "-m", "cmlf_ros.nodes.tactile_restructurer_node", "--ros-args",
                             "-p", "tactile_layout:=papillarray", "-p", "use_sim_time:=true",
                             "-p", "reliable_inputs:=true"], env=env, stdout=log, stderr=subprocess.STDOUT)
    faults = subprocess.Popen([sys.executable, str(HELPERS / "papillarray_faults.py"), "12"], env=env)
    rclpy.init()
    got: dict = {"to": [], "diag": []}
    stop = threading.Event()
    col = _collector(got)
    th = threading.Thread(target=_spin, args=(col, stop), daemon=True)
    th.start()
    try:
        end = time.time() + 30   # the node's output must reach the collector from the first window
        while col.count_publishers("/cmlf/tactile_obs") < 1 and time.time() < end:
            time.sleep(0.1)
        time.sleep(0.5)
        r = subprocess.run([sys.executable, "-m", "cmlf_ros.tools.replay", str(bag), "-q", "-r", "2",
                            "--topics", "/hub_0/sensor_0", "/hub_0/sensor_1", "/gripper/action",
                            "--qos-profile-overrides-path", str(SRC / "config" / "replay_qos_lossless.yaml"),
                            "--wait-for-subscribers", "/hub_0/sensor_0", "/hub_0/sensor_1", "/gripper/action",
                            "--wait-timeout", "30"], env=env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        read = read_episode_checked(bag)
        e = read.episode
        t0 = interaction_start_ns(e.action_stamps_ns, e.phase)
        after = np.flatnonzero((e.phase == 0) & (e.action_stamps_ns > t0))
        t_end = int(e.action_stamps_ns[after[0]]) if after.size else int(e.action_stamps_ns[-1])
        steps = [int(t) for t in step_times_ns(t0) if t <= t_end]
        end = time.time() + 20
        while time.time() < end and (len(got["to"]) < len(steps) or "unmapped_topics" not in _diag(got)
                                     or _diag(got).get("unmapped_topics") == "0"):
            time.sleep(0.2)
        time.sleep(1.2)
        assert node.poll() is None, "the node died"
    finally:
        stop.set()
        th.join(5)
        col.destroy_node()
        rclpy.try_shutdown()
        for p in (node, faults):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
        log.close()
    text = (tmp_path / "node.log").read_text()

    # the windows equal the offline reader's (the same conversion, stamps and restructuring)
    L, R = read.episode.tactile
    sl = pack_sensor_sample(L.pillar_force, L.global_force, L.global_torque)
    sr = pack_sensor_sample(R.pillar_force, R.global_force, R.global_torque)
    by_stamp = {stamp_to_ns(m.header.stamp): m for m in got["to"]}
    assert len(by_stamp) >= len(steps) - 1, f"{len(by_stamp)} windows for {len(steps)} steps\n{text[-3000:]}"
    worst = 0.0
    for t_k in steps:
        if t_k not in by_stamp:
            continue
        w = restructure_window(L.stamps_ns, sl, R.stamps_ns, sr, t_k)
        m = by_stamp[t_k]
        data = np.asarray(m.data, np.float32).reshape(m.rows, m.cols)
        worst = max(worst, float(np.abs(data - w.data).max()))
        assert m.missing_samples == w.missing_samples, t_k
    assert worst < 1e-5, worst
    # forces in N, torques in N·m: the grasp's normal force is a few N, torques < 0.05 N·m
    assert 1.0 < float(np.abs(L.global_force[:, 2]).max()) < 20.0
    assert float(np.abs(L.global_torque).max()) < 0.05

    # what the node met, counted and warned about
    d = _diag(got)
    with BagReader(bag) as b:
        store = bag_typestore(b.topics)
        raws = {t: [raw for _, _, raw in b.messages(topics=[t])] for t in ("/hub_0/sensor_0", "/hub_0/sensor_1")}
    dups = sum(read_vendor_stream(bag, t, rw, store, i, "x").duplicates for i, (t, rw) in enumerate(raws.items()))
    assert dups > 0 and int(d["duplicates"]) == dups, d
    assert int(d["batched"]) > 0
    assert int(d["rejected"]) >= 1 and "malformed SensorState (8 pillars, expected 9)" in text, text[-3000:]
    assert int(d["unmapped_topics"]) == 1 and "/hub_0/sensor_2 is mapped to no sensor" in text


def test_default_layout_points_at_the_papillarray_parameter(tmp_path):
    """A rig started without config/papillarray.yaml: the node says what to set, and keeps running."""
    env = vendor_env()
    log = open(tmp_path / "node.log", "w")
    node = subprocess.Popen([sys.executable, "-m", "cmlf_ros.nodes.tactile_restructurer_node"], env=env,
                            stdout=log, stderr=subprocess.STDOUT)
    try:
        subprocess.run([sys.executable, str(HELPERS / "papillarray_faults.py"), "6"], env=env, timeout=60,
                       capture_output=True)
        assert node.poll() is None, "the node died"
    finally:
        node.send_signal(signal.SIGINT)
        try:
            node.wait(timeout=15)
        except subprocess.TimeoutExpired:
            node.kill()
        log.close()
    text = (tmp_path / "node.log").read_text()
    assert ("papillarray_ros2_v2/msg/SensorState is published on /hub_0/sensor_0, /hub_0/sensor_2, but "
            "tactile_layout is 'cmlf': set tactile_layout:=papillarray") in text, text
