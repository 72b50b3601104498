"""Publisher / subscriber processes for the cmlf_msgs DDS round-trip test.

  python msg_exchange.py pub SEED   publishes a filled message of every cmlf_msgs type on /wire/<Type>
  python msg_exchange.py sub SEED   waits for one of each, compares every field, prints a JSON report
"""
from __future__ import annotations

import json
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy

from msg_fill import CMLF_TYPES, diff, fill, msg_class

QOS = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                 durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)


def pub(seed: int, seconds: float = 30.0) -> int:
    rclpy.init()
    node = rclpy.create_node("wire_pub")
    pubs = {n: node.create_publisher(msg_class("cmlf_msgs", n), f"/wire/{n}", QOS) for n in CMLF_TYPES}
    for name, p in pubs.items():
        p.publish(fill(msg_class("cmlf_msgs", name), seed))
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:  # transient local: late joiners still get them
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    rclpy.try_shutdown()
    return 0


def sub(seed: int, timeout: float = 25.0) -> int:
    rclpy.init()
    node = rclpy.create_node("wire_sub")
    got: dict[str, object] = {}
    subs = [node.create_subscription(msg_class("cmlf_msgs", n), f"/wire/{n}",
                                     lambda m, n=n: got.setdefault(n, m), QOS) for n in CMLF_TYPES]
    end = time.monotonic() + timeout
    while len(got) < len(CMLF_TYPES) and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    report = {n: (diff(fill(msg_class("cmlf_msgs", n), seed), got[n]) if n in got else ["not received"])
              for n in CMLF_TYPES}
    print(json.dumps(report))
    del subs
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    mode, seed = sys.argv[1], int(sys.argv[2])
    sys.exit(pub(seed) if mode == "pub" else sub(seed))
