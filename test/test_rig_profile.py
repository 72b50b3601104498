"""`simulate --profile papillarray-realsense` bags: the PapillArray driver's messages, realsense-ros
topic names with raw colour at 960x540, actions only on phase change, phases 0.7-1.5x nominal.
Read offline (infer_bag) and replayed into the mask projector with config/realsense.yaml: one
colour source at a time, and a missing camera_info named in a warning."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src" / "cmlf_ros"
RS = "/camera/camera"


@pytest.fixture(scope="module")
def profile_bag(tmp_path_factory):
    from cmlf_ros.core.catalog import get_object
    from cmlf_ros.sim.protocol import get_config
    from cmlf_ros.sim.rig_profile import record_profile_episode

    path = tmp_path_factory.mktemp("profile") / "episode"
    drawn = record_profile_episode("papillarray-realsense", get_object("cuboid_h150_t2"), get_config(3), 7, 0, path,
                                   duration_scale=0.1, frame_rate_hz=3.0)
    return path, drawn


def test_profile_bag_is_recorded_as_the_rig_does(profile_bag):
    from cmlf_ros.bagio.episode_reader import read_episode_checked
    from cmlf_ros.bagio.reader import BagReader

    bag, drawn = profile_bag
    assert json.loads(Path(f"{bag}.profile.json").read_text()) == drawn
    assert all(0.7 <= f <= 1.5 for f in drawn["phase_scale"]) and drawn["tactile_rate_hz"] in (500, 1000)
    with BagReader(bag) as b:
        types = {n: i.msgtype for n, i in b.topics.items()}
        n_actions = b.topics["/gripper/action"].count
    assert types[f"{RS}/color/image_raw"] == "sensor_msgs/msg/Image"
    assert f"{RS}/aligned_depth_to_color/image_raw" in types and f"{RS}/color/camera_info" in types
    assert types["/hub_0/sensor_0"] == types["/hub_0/sensor_1"] == "papillarray_ros2_v2/msg/SensorState"
    assert not any(t.startswith("/tactile/") or t.startswith("/camera/color") for t in types)
    assert n_actions == 7          # IDLE, the five phases, IDLE: only the phase changes
    e = read_episode_checked(bag).episode
    assert (e.camera.width, e.camera.height) == (960, 540) and e.color.shape[1:] == (540, 960, 3)
    assert e.camera.K[0, 0] == pytest.approx(480.0)
    rate = len(e.tactile[0].stamps_ns) / ((e.tactile[0].stamps_ns[-1] - e.tactile[0].stamps_ns[0]) / 1e9)
    assert rate == pytest.approx(drawn["tactile_rate_hz"], rel=0.02)
    # the episode ends at PLACE -> IDLE: its length follows the drawn phases
    ph, st = e.phase, e.action_stamps_ns
    assert list(ph) == [0, 1, 2, 3, 4, 5, 0]
    assert (st[-1] - st[1]) / 1e9 > 7.0


def test_infer_bag_reads_a_profile_bag(profile_bag, tmp_path):
    from cmlf_ros.tools.infer_bag import main

    bag, _ = profile_bag
    assert main([str(bag), "--json", str(tmp_path / "b.json"), "--every", "50"]) == 0
    b = json.loads((tmp_path / "b.json").read_text())
    vis, tac = np.asarray(b["visual_observed"]), np.asarray(b["tactile_observed"])
    n = int(np.flatnonzero(tac)[-1]) + 1          # the episode's steps (it ends at PLACE -> IDLE)
    assert n > 25 and vis[:n].mean() > 0.8 and tac[:n].mean() > 0.9, (n, vis, tac)


def _run_mask_projector(bag: Path, tmp_path: Path, extra: list[str], exclude: list[str]):
    """The mask projector with config/realsense.yaml (+ `extra` params) fed by the replay of `bag`
    and by a publisher of compressed frames on the realsense compressed topic. Returns (visual
    observations, last /diagnostics values of the node, node log)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import CompressedImage
    from cmlf_msgs.msg import VisualObservation
    from cmlf_ros.nodes.qos import reliable_qos
    from helpers.vendor_ws import vendor_env

    env = vendor_env()
    log = open(tmp_path / "node.log", "w")
    cfg = SRC / "config"
    node = subprocess.Popen([sys.executable, "-m", "cmlf_ros.nodes.mask_projector_node", "--ros-args",
                             "--params-file", str(cfg / "frontend.yaml"), "--params-file", str(cfg / "realsense.yaml"),
                             "-p", "use_sim_time:=true", "-p", "reliable_inputs:=true", "-p", "step_timeout_s:=2.0",
                             "-p", "superquadric_timeout_s:=3.0", *extra], env=env, stdout=log,
                            stderr=subprocess.STDOUT)
    sq = subprocess.Popen([sys.executable, "-m", "cmlf_ros.nodes.superquadric_node", "--ros-args",
                           "-p", "use_sim_time:=true", "-p", "reliable_inputs:=true"], env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    rclpy.init()
    col = rclpy.create_node("rig_profile_test")
    got: dict = {"vo": [], "diag": []}
    col.create_subscription(VisualObservation, "/cmlf/visual_obs", got["vo"].append, reliable_qos(500))
    col.create_subscription(DiagnosticArray, "/diagnostics", got["diag"].append, reliable_qos(100))
    pub = col.create_publisher(CompressedImage, f"{RS}/color/image_raw/compressed", reliable_qos(10))
    stop = threading.Event()

    def spin():
        ex = rclpy.executors.SingleThreadedExecutor()
        ex.add_node(col)
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)
    th = threading.Thread(target=spin, daemon=True)
    th.start()
    try:
        end = time.time() + 30
        while col.count_publishers("/cmlf/visual_obs") < 1 and time.time() < end:
            time.sleep(0.1)
        time.sleep(0.5)
        replay = subprocess.Popen([sys.executable, "-m", "cmlf_ros.tools.replay", str(bag), "-q", "-r", "1",
                                   "--exclude-topics", *exclude, "/hub_0/*",
                                   "--qos-profile-overrides-path", str(cfg / "replay_qos_lossless.yaml"),
                                   "--wait-for-subscribers", f"{RS}/color/image_raw", "/camera/points",
                                   "--wait-timeout", "30"], env=env, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True)
        frame = CompressedImage(format="jpeg", data=bytes([0xFF, 0xD8, 0xFF, 0xD9]))
        frame.header.frame_id = "camera_color_optical_frame"
        while replay.poll() is None:
            if got["vo"]:             # after the raw frames were chosen (color_source auto: the first wins)
                frame.header.stamp = col.get_clock().now().to_msg()
                pub.publish(frame)    # a second colour source: ignored, counted, warned about
            time.sleep(0.2)
        assert replay.returncode == 0, replay.stderr.read()
        time.sleep(3.0)
        assert node.poll() is None, "the node died"
    finally:
        stop.set()
        th.join(5)
        col.destroy_node()
        rclpy.try_shutdown()
        for p in (node, sq):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
        log.close()
    diag = {}
    for arr in got["diag"]:
        for st in arr.status:
            if "mask_projector" in st.name:
                diag = {kv.key: kv.value for kv in st.values}
    return got["vo"], diag, (tmp_path / "node.log").read_text()


def test_mask_projector_on_realsense_topics(profile_bag, tmp_path):
    bag, _ = profile_bag
    vo, diag, text = _run_mask_projector(bag, tmp_path, ["-p", "color_source:=auto"], ["/nothing"])
    assert len(vo) > 20, text[-3000:]
    valid = [m for m in vo if m.valid]
    assert len(valid) >= 0.8 * len(vo), text[-3000:]
    # the crop spans the simulator camera's angle: 240 px at fx 320 -> 360 px at fx 480
    assert {(m.roi.width, m.roi.height) for m in valid} == {(360, 360)}
    assert int(diag["color_ignored"]) > 0 and "color frames arrive on both" in text, text[-3000:]


def test_mask_projector_names_a_missing_camera_info(profile_bag, tmp_path):
    bag, _ = profile_bag
    vo, diag, text = _run_mask_projector(bag, tmp_path, [], [f"{RS}/color/camera_info"])
    assert f"no camera_info received yet on {RS}/color/camera_info" in text, text[-3000:]
    assert vo and not any(m.valid for m in vo)
    # color_source: raw (realsense.yaml) subscribes to raw only and says the compressed one is there too
    assert f"{RS}/color/image_raw/compressed is published too" in text
