"""The three front-end nodes as real processes over DDS, fed by the replay of a simulator bag:
output values are checked against the simulator truth and the core batch functions."""
from __future__ import annotations

import os
import re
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
NODES = ("superquadric_node", "mask_projector_node", "tactile_restructurer_node")
# every console script setup.py declares ("name = module:function" lines)
EXECUTABLE_NAMES = re.findall(r'^\s*"(\w+) = cmlf_ros\.[\w.]+:\w+",$', (SRC / "setup.py").read_text(), flags=re.M)


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_LOGGING_BUFFERED_STREAM"] = "0"
    return env


@pytest.fixture(scope="module")
def simbag(tmp_path_factory):
    from cmlf_ros.sim.bag_writer import write_episode_bag
    from cmlf_ros.core.catalog import get_object
    from cmlf_ros.sim.episode import simulate_episode
    from cmlf_ros.sim.protocol import get_config

    ep = simulate_episode(get_object("cuboid_h150_t2"), get_config(0), seed=1, frame_rate_hz=3.0, duration_scale=0.1)
    return ep, write_episode_bag(ep, tmp_path_factory.mktemp("fe") / "episode")


def expected_steps(ep) -> list[int]:
    from cmlf_ros.core.step_grid import step_time_ns

    st, ph = np.asarray(ep.action_stamps_ns), np.asarray(ep.phase)
    i0 = int(np.flatnonzero(ph != 0)[0])
    t0 = int(st[i0])
    after = np.flatnonzero((ph == 0) & (np.arange(len(ph)) > i0))
    t_end = int(st[after[0]]) if len(after) else int(st[-1])
    return [step_time_ns(t0, k) for k in range(99) if step_time_ns(t0, k) <= t_end]


class Collector:
    def __init__(self):
        import rclpy
        from rclpy.node import Node
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import Image
        from geometry_msgs.msg import PoseStamped
        from visualization_msgs.msg import Marker
        from cmlf_msgs.msg import Superquadric, TactileObservation, VisualObservation
        from cmlf_ros.nodes.qos import latched_qos, reliable_qos

        rclpy.init()
        self.node = Node("frontend_test_collector")
        self.got = {k: [] for k in ("sq", "marker", "pose", "vo", "to", "mask", "diag")}
        n = self.node
        n.create_subscription(Superquadric, "/object/superquadric", lambda m: self.got["sq"].append(m),
                              latched_qos(1))
        n.create_subscription(Marker, "/object/superquadric/marker", lambda m: self.got["marker"].append(m),
                              latched_qos(1))
        n.create_subscription(PoseStamped, "/object/initial_pose", lambda m: self.got["pose"].append(m),
                              latched_qos(1))
        n.create_subscription(VisualObservation, "/cmlf/visual_obs", lambda m: self.got["vo"].append(m),
                              reliable_qos(200))
        n.create_subscription(TactileObservation, "/cmlf/tactile_obs", lambda m: self.got["to"].append(m),
                              reliable_qos(200))
        n.create_subscription(Image, "/object/mask", lambda m: self.got["mask"].append(m), reliable_qos(200))
        n.create_subscription(DiagnosticArray, "/diagnostics", lambda m: self.got["diag"].append(m),
                              reliable_qos(100))
        self.ex = rclpy.executors.SingleThreadedExecutor()
        self.ex.add_node(n)
        self.th = threading.Thread(target=self.ex.spin, daemon=True)
        self.th.start()

    def wait_publishers(self, topics, timeout=20.0):
        t = time.time()
        while time.time() - t < timeout:
            if all(self.node.count_publishers(tp) >= 1 for tp in topics):
                return True
            time.sleep(0.1)
        return False

    def diag_values(self, name):
        out = {}
        for arr in self.got["diag"]:
            for st in arr.status:
                if st.name == name:
                    out = {kv.key: kv.value for kv in st.values}
        return out

    def wait_diag(self, name, pred, timeout=8.0):
        t = time.time()
        while time.time() - t < timeout:
            d = self.diag_values(name)
            if d and pred(d):
                return d
            time.sleep(0.2)
        return self.diag_values(name)

    def close(self):
        import rclpy

        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown()


@pytest.fixture(scope="module")
def pipeline(simbag, tmp_path_factory):
    ep, bag = simbag
    logs = tmp_path_factory.mktemp("logs")
    env = _env()
    procs = {}
    for name in NODES:
        f = open(logs / f"{name}.log", "w")
        # lossless replay (what the pipeline runs): reliable inputs + the replay's QoS overrides
        procs[name] = (subprocess.Popen([sys.executable, "-m", f"cmlf_ros.nodes.{name}", "--ros-args", "-p",
                                         "use_sim_time:=true", "-p", "reliable_inputs:=true"], env=env, stdout=f,
                                        stderr=subprocess.STDOUT), f)
    col = Collector()
    try:
        assert col.wait_publishers(["/cmlf/tactile_obs", "/cmlf/visual_obs", "/object/superquadric", "/object/mask"])
        r = subprocess.run([sys.executable, "-m", "cmlf_ros.tools.replay", str(bag), "-q", "-r", "2",
                            "--qos-profile-overrides-path", str(SRC / "config" / "replay_qos_lossless.yaml"),
                            "--wait-for-subscribers", "/camera/points", "/tactile/left/state", "/tactile/right/state",
                            "/camera/depth/image_raw", "/camera/color/image_raw/compressed", "/gripper/pose",
                            "--wait-timeout", "20"], env=env, capture_output=True, text=True, timeout=90)
        assert r.returncode == 0, r.stderr
        n = len(expected_steps(ep))
        t = time.time()
        while time.time() - t < 15 and (len(col.got["to"]) < n or len(col.got["vo"]) < n):
            time.sleep(0.1)
        time.sleep(1.2)  # one more /diagnostics period
        yield ep, col, procs, logs
    finally:
        for p, _ in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p, f in procs.values():
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
            f.close()
        col.close()


def test_superquadric_node_output(pipeline):
    ep, col, _, _ = pipeline
    from cmlf_ros.core.geometry import pose_to_matrix

    assert len(col.got["sq"]) >= 1
    m = col.got["sq"][-1]
    assert m.header.frame_id == "world" and m.shape_class == ep.obj.shape
    assert abs(2 * m.a3 - ep.obj.height) <= 0.005
    true_c = pose_to_matrix(ep.object_pose[0])[:3, 3]
    assert np.linalg.norm(np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z]) - true_c) <= 0.003
    assert m.num_points > 1000 and 0 < m.fit_rmse < 0.004
    assert col.got["marker"] and len(col.got["marker"][-1].points) % 3 == 0 and col.got["marker"][-1].points
    assert col.got["pose"] and abs(col.got["pose"][-1].pose.position.z - m.a3) < 1e-6
    d = col.wait_diag("superquadric_node", lambda d: int(d["fits"]) >= 1)
    assert int(d["received"]) == 3 and int(d["fits"]) == 1


def test_tactile_node_equals_batch(pipeline):
    ep, col, _, _ = pipeline
    from cmlf_ros.core.tactile_channels import CHANNEL_NAMES, pack_sensor_sample
    from cmlf_ros.core.tactile_restructure import restructure_window
    from cmlf_ros.nodes.conversions import stamp_to_ns

    steps = expected_steps(ep)
    got = col.got["to"]
    assert [stamp_to_ns(m.header.stamp) for m in got] == steps
    L, R = ep.tactile
    sl = pack_sensor_sample(L.pillar_force, L.global_force, L.global_torque)
    sr = pack_sensor_sample(R.pillar_force, R.global_force, R.global_torque)
    for m, t_k in zip(got, steps):
        assert m.rows == 80 and m.cols == 80 and list(m.channel_names) == list(CHANNEL_NAMES)
        assert stamp_to_ns(m.window_start) == t_k - 10**9 // 3
        w = restructure_window(L.stamps_ns, sl, R.stamps_ns, sr, t_k)
        data = np.asarray(m.data, np.float32).reshape(80, 80)
        assert m.missing_samples == w.missing_samples == 0
        assert np.array_equal(data, w.data)
    total = 2 * len(L.stamps_ns)
    d = col.wait_diag("tactile_restructurer_node", lambda d: int(d["received"]) >= total)
    assert int(d["windows"]) == len(steps) and int(d["received"]) == total and int(d["dropped"]) == 0


def test_mask_projector_node_output(pipeline):
    ep, col, _, _ = pipeline
    from cmlf_ros.core.mask_projection import mask_iou
    from cmlf_ros.nodes.arrays import image_to_numpy
    from cmlf_ros.nodes.conversions import stamp_to_ns

    steps = expected_steps(ep)
    vo, masks = col.got["vo"], col.got["mask"]
    assert [stamp_to_ns(m.header.stamp) for m in vo] == steps
    assert len(masks) == len(steps)
    ious = []
    for m, mk, t_k in zip(vo, masks, steps):
        assert m.valid and m.header.frame_id == ep.camera.frame_id
        assert m.gray.encoding == m.depth.encoding == "32FC1" and m.gray.width == m.gray.height == 128
        g = image_to_numpy(m.gray)
        dep = image_to_numpy(m.depth)
        assert 0 <= g.min() and g.max() <= 1 and 0 <= dep.min() and dep.max() <= 1 and np.any(dep > 0)
        assert (m.roi.width, m.roi.height) == (240, 240)
        assert 0.01 < m.mask_coverage < 0.5
        fi = int(np.searchsorted(ep.frame_stamps_ns, t_k, side="right") - 1)
        ious.append(mask_iou(image_to_numpy(mk) > 0, ep.true_mask[fi]))
    assert len({(m.roi.x_offset, m.roi.y_offset) for m in vo}) == 1  # fixed crop within the episode
    assert np.median(ious) >= 0.9 and min(ious) >= 0.75, ious
    # the simulator's own camera_info: the registration against the depth image moves nothing
    d = col.wait_diag("mask_projector_node", lambda d: "principal_point_shift_px" in d)
    assert d.get("principal_point_shift_px") == "0,0", d


def test_nodes_survive_bad_input(pipeline):
    ep, col, procs, logs = pipeline
    from sensor_msgs.msg import Image, PointCloud2
    from cmlf_msgs.msg import PillarState, TactileSensorState
    from cmlf_ros.nodes.arrays import numpy_to_image, xyz_to_pointcloud2
    from cmlf_ros.nodes.qos import reliable_qos

    n = col.node
    pub_img = n.create_publisher(Image, "/camera/color/image_raw", reliable_qos(10))
    pub_pts = n.create_publisher(PointCloud2, "/camera/points", reliable_qos(10))
    pub_tac = n.create_publisher(TactileSensorState, "/tactile/left/state", reliable_qos(10))
    time.sleep(1.0)
    bad = numpy_to_image(np.zeros((4, 4), np.uint16), "mono16", stamp_ns=1, frame_id=ep.camera.frame_id)
    cloud = xyz_to_pointcloud2(np.zeros((10, 3)), frame_id="camera_link")
    tac = TactileSensorState()
    tac.pillars = [PillarState(id=i) for i in range(3)]
    for _ in range(3):
        pub_img.publish(bad)
        pub_pts.publish(cloud)
        pub_tac.publish(tac)
        time.sleep(0.2)
    time.sleep(1.5)
    for name, (p, f) in procs.items():
        assert p.poll() is None, name  # still running
        f.flush()
    text = {name: (logs / f"{name}.log").read_text() for name in NODES}
    assert "encoding 'mono16' not supported" in text["mask_projector_node"]
    assert "frame_id 'camera_link' != world_frame 'world'" in text["superquadric_node"]
    assert "expected 9 pillars" in text["tactile_restructurer_node"]
    for name in NODES:
        assert int(col.wait_diag(name, lambda d: int(d.get("rejected", 0)) >= 1).get("rejected", 0)) >= 1, name


def test_executables_registered():
    env = _env()
    r = subprocess.run(["ros2", "pkg", "executables", "cmlf_ros"], env=env, capture_output=True, text=True, timeout=30)
    # a broken install (no ros2, no ament index entry) fails here rather than reading as skipped
    assert r.returncode == 0, f"ros2 pkg executables cmlf_ros failed: {r.stderr.strip()[:500]}"
    assert set(NODES) <= set(EXECUTABLE_NAMES), EXECUTABLE_NAMES   # setup.py parsed
    listed = set(r.stdout.split())
    for name in EXECUTABLE_NAMES:
        assert name in listed, f"{name} not among the installed executables: {r.stdout}"
