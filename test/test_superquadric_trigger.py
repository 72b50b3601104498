"""superquadric_node as a real process: with `exploration_views` it fits as soon as that many
views arrived (no palpation onset, no quiet time), and a later view of the same
exploration is counted as dropped instead of starting a second fit."""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src" / "cmlf_ros"
BAG = REPO / "bags" / "cylinder_h120_t0__c05__r0"


def test_fits_on_the_configured_view_count_and_drops_later_views(tmp_path):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node
    from sensor_msgs.msg import PointCloud2

    from cmlf_msgs.msg import Superquadric
    from cmlf_ros.bagio.reader import BagReader
    from cmlf_ros.nodes.qos import input_qos, latched_qos

    with BagReader(BAG) as b:
        views = [bytes(raw) for _, _, raw in b.messages(topics=["/camera/points"])]
    assert len(views) == 3

    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               PYTHONUNBUFFERED="1")
    log = open(tmp_path / "node.log", "w")
    # quiet time far longer than the test: only the view count can trigger the fit
    proc = subprocess.Popen([sys.executable, "-m", "cmlf_ros.nodes.superquadric_node", "--ros-args",
                             "-p", "exploration_views:=2", "-p", "quiet_time_s:=60.0", "-p", "reliable_inputs:=true"],
                            env=env, stdout=log, stderr=subprocess.STDOUT)
    rclpy.init()
    node = Node("sq_trigger_test")
    fits: list = []
    diag: dict = {}

    def on_diag(msg):
        for st in msg.status:
            if st.name.endswith("superquadric_node"):
                diag.update({kv.key: kv.value for kv in st.values})

    node.create_subscription(Superquadric, "/object/superquadric", fits.append, latched_qos(1))
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    pub = node.create_publisher(PointCloud2, "/camera/points", input_qos(True, 10))
    ex = rclpy.executors.SingleThreadedExecutor()
    ex.add_node(node)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()

    def wait(pred, timeout=20.0):
        t = time.time()
        while not pred() and time.time() - t < timeout:
            time.sleep(0.05)
        return pred()

    try:
        assert wait(lambda: pub.get_subscription_count() >= 1), "superquadric_node did not subscribe"
        pub.publish(views[0])
        time.sleep(1.0)
        assert not fits, "fitted after one view with exploration_views = 2"
        pub.publish(views[1])
        assert wait(lambda: len(fits) == 1, 10.0), "no fit within 10 s of the second view"
        assert fits[0].shape_class == "cylinder" and abs(2 * fits[0].a3 - 0.12) <= 0.005
        pub.publish(views[2])
        assert wait(lambda: diag.get("dropped") == "1", 10.0), f"third view not counted as dropped: {diag}"
        assert diag.get("fits") == "1" and diag.get("received") == "3"
        time.sleep(0.5)
        assert len(fits) == 1
    finally:
        proc.terminate()
        proc.wait(timeout=15)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        log.close()
    text = (tmp_path / "node.log").read_text()
    assert "exploration complete, 2 views" in text, text[-2000:]
    assert "view after this exploration was fitted: ignored" in text
