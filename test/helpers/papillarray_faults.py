"""Publishes what a misconfigured PapillArray rig sends (needs the papillarray_ros2_v2 package):

  python papillarray_faults.py SECONDS
    one SensorState with 8 pillars on /hub_0/sensor_0 (malformed) and SensorState messages on
    /hub_0/sensor_2 (a third sensor, mapped to no side), then keeps the publishers up SECONDS s.
"""
from __future__ import annotations

import sys
import time

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy

from papillarray_ros2_v2.msg import PillarState, SensorState


def main(seconds: float) -> int:
    rclpy.init()
    node = rclpy.create_node("papillarray_faults")
    # reliable: matches a best-effort and a reliable (lossless replay) subscriber alike
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    bad = node.create_publisher(SensorState, "/hub_0/sensor_0", qos)
    third = node.create_publisher(SensorState, "/hub_0/sensor_2", qos)
    end = time.monotonic() + 20.0
    while bad.get_subscription_count() < 1 and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    msg = SensorState(tus=1, pillars=[PillarState(id=i) for i in range(8)])
    for _ in range(3):   # best effort: a few copies, one is enough
        bad.publish(msg)
        time.sleep(0.05)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        third.publish(SensorState(tus=2, pillars=[PillarState(id=i) for i in range(9)]))
        rclpy.spin_once(node, timeout_sec=0.2)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(float(sys.argv[1])))
