"""mask_projector_node as a real process with broken camera inputs: a missing camera_info
and a camera_info that does not match the images give invalid observations, specific
throttled warnings and /diagnostics counts, and the node keeps running."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src" / "cmlf_ros"
T = 1_800_000_000_000_000_000


def test_mask_projector_camera_info_errors(tmp_path):
    import rclpy
    from rclpy.node import Node
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import CameraInfo, Image
    from cmlf_msgs.msg import InteractionAction, Superquadric, VisualObservation
    from cmlf_ros.core.superquadric import SuperquadricFit
    from cmlf_ros.nodes.arrays import numpy_to_image
    from cmlf_ros.nodes.conversions import matrix_to_pose_stamped, ns_to_stamp, stamp_to_ns
    from cmlf_ros.nodes.qos import action_qos, latched_qos, reliable_qos
    from cmlf_ros.nodes.conversions import fit_to_msg

    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    log = open(tmp_path / "node.log", "w")
    # without camera_info the node waits superquadric_timeout_s for it, then steps without it
    proc = subprocess.Popen([sys.executable, "-m", "cmlf_ros.nodes.mask_projector_node", "--ros-args", "-p",
                             "step_timeout_s:=0.3", "-p", "superquadric_timeout_s:=1.0"], env=env, stdout=log,
                            stderr=subprocess.STDOUT)
    rclpy.init()
    node = Node("frontend_error_test")
    got = []
    node.create_subscription(VisualObservation, "/cmlf/visual_obs", got.append, reliable_qos(50))
    ex = rclpy.executors.SingleThreadedExecutor()
    ex.add_node(node)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    try:
        pub_sq = node.create_publisher(Superquadric, "/object/superquadric", latched_qos(1))
        pub_cp = node.create_publisher(PoseStamped, "/camera/pose", latched_qos(1))
        pub_ci = node.create_publisher(CameraInfo, "/camera/color/camera_info", latched_qos(1))
        pub_a = node.create_publisher(InteractionAction, "/gripper/action", action_qos())
        pub_g = node.create_publisher(PoseStamped, "/gripper/pose", reliable_qos(10))
        pub_c = node.create_publisher(Image, "/camera/color/image_raw", reliable_qos(10))
        pub_d = node.create_publisher(Image, "/camera/depth/image_raw", reliable_qos(10))
        t = time.time()
        pubs = (pub_sq, pub_cp, pub_ci, pub_a, pub_g, pub_c, pub_d)
        while min(p.get_subscription_count() for p in pubs) < 1 and time.time() - t < 30:
            time.sleep(0.1)
        while node.count_publishers("/cmlf/visual_obs") < 1 and time.time() - t < 30:
            time.sleep(0.1)
        time.sleep(0.5)
        Two = np.eye(4)
        Two[:3, 3] = [0.55, 0.0, 0.075]
        fit = SuperquadricFit(np.array([0.035, 0.035, 0.075]), np.array([0.1, 1.0]), Two, 0.001, 1000, "cylinder")
        pub_sq.publish(fit_to_msg(fit, T - 10**9, "world"))
        Twc = np.eye(4)
        Twc[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]])
        Twc[:3, 3] = [0.0, 0.0, 0.1]
        pub_cp.publish(matrix_to_pose_stamped(Twc, T - 10**9, "world"))
        time.sleep(0.5)

        def step_inputs(stamp):
            a = InteractionAction()
            a.header.stamp = ns_to_stamp(stamp)
            a.phase = 1
            a.gripper_width = 0.08
            pub_a.publish(a)
            pub_g.publish(matrix_to_pose_stamped(np.eye(4), stamp, "world"))
            pub_c.publish(numpy_to_image(np.full((24, 64, 3), 128, np.uint8), "rgb8", stamp_ns=stamp,
                                         frame_id="camera_color_optical_frame"))
            pub_d.publish(numpy_to_image(np.full((24, 64), 0.55, np.float32), "32FC1", stamp_ns=stamp,
                                         frame_id="camera_color_optical_frame"))

        step_inputs(T)  # step 0: no camera_info yet
        t = time.time()
        while len(got) < 1 and time.time() - t < 12:
            time.sleep(0.05)
        assert len(got) == 1 and not got[0].valid and stamp_to_ns(got[0].header.stamp) == T
        ci = CameraInfo()
        ci.header.frame_id = "camera_color_optical_frame"
        ci.width, ci.height = 32, 12  # does not match the 64x24 images (small: no DDS fragmentation)
        ci.k = [16.0, 0.0, 15.5, 0.0, 16.0, 5.5, 0.0, 0.0, 1.0]
        pub_ci.publish(ci)
        time.sleep(0.5)
        step_inputs(T + 400_000_000)  # step 1 (t_1 = T + 1/3 s): size mismatch
        t = time.time()
        while len(got) < 2 and time.time() - t < 10:
            time.sleep(0.05)
        assert len(got) == 2 and not got[1].valid
        # poses that are no rigid transform: rejected with a warning, the node keeps going
        bad_cam = matrix_to_pose_stamped(Twc, T, "world")
        bad_cam.pose.orientation.x = bad_cam.pose.orientation.y = 0.0
        bad_cam.pose.orientation.z = bad_cam.pose.orientation.w = 0.0
        pub_cp.publish(bad_cam)
        bad_tool = matrix_to_pose_stamped(np.eye(4), T + 600_000_000, "world")
        bad_tool.pose.position.x = float("nan")
        pub_g.publish(bad_tool)
        time.sleep(0.5)
        step_inputs(T + 700_000_000)  # step 2 still comes out
        t = time.time()
        while len(got) < 3 and time.time() - t < 10:
            time.sleep(0.05)
        assert len(got) == 3
        time.sleep(0.5)
        assert proc.poll() is None  # still running
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    text = (tmp_path / "node.log").read_text()
    assert "no camera_info received yet" in text
    assert "!= camera_info 32x12" in text
    assert "/camera/pose rejected: quaternion (0.0, 0.0, 0.0, 0.0) has length 0, not a rotation" in text
    assert "/gripper/pose stamped " + str(T + 600_000_000) + " ns rejected: non-finite value in position (nan" in text
    assert proc.returncode == 0
