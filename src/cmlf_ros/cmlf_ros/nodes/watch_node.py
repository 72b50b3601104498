"""watch: print the live belief on /object_properties as a table, one row per filter step.

    ros2 run cmlf_ros watch [--topic /object_properties] [--count N] [--timeout S]

A header (episode, model, column titles) starts every episode; each row is one step with
`mean ± std` per property and which modalities were fused (V visual, T tactile). The table
itself is core.belief_table's, the same as belief_report's. Exit status: 0 after Ctrl-C or
--count beliefs, 1 when nothing arrived within --timeout seconds.
"""
from __future__ import annotations

import argparse
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from cmlf_msgs.msg import ObjectProperties

from ..core.belief_table import LiveBeliefPrinter
from .qos import reliable_qos

TOPIC = "/object_properties"


class WatchNode(Node):
    """Subscribes the belief topic (reliable, keep-last 100: what filter_node offers) and prints rows."""

    def __init__(self, topic: str = TOPIC, out=sys.stdout):
        super().__init__("watch")
        self.printer = LiveBeliefPrinter()
        self.out = out
        self.create_subscription(ObjectProperties, topic, self.on_belief, reliable_qos(100))

    def on_belief(self, msg: ObjectProperties) -> None:
        props = msg.properties
        lines = self.printer.lines(msg.step, msg.model_id, [p.name for p in props], [p.unit for p in props],
                                   [p.mean for p in props], [p.std for p in props],
                                   bool(msg.visual_observed), bool(msg.tactile_observed))
        print("\n".join(lines), file=self.out, flush=True)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="watch", description=__doc__.split("\n\n")[0])
    p.add_argument("--topic", default=TOPIC, help=f"belief topic (default {TOPIC})")
    p.add_argument("--count", type=int, default=0, help="exit after this many beliefs (default 0: run until Ctrl-C)")
    p.add_argument("--timeout", type=float, default=0.0,
                   help="exit with status 1 when no belief arrived within this many seconds (default 0: wait)")
    return p


def main(args: list[str] | None = None) -> int:
    argv = remove_ros_args(list(sys.argv if args is None else ["watch", *args]))[1:]
    opts = _parser().parse_args(argv)
    if opts.count < 0 or opts.timeout < 0:
        print("watch: error: --count and --timeout must be >= 0", file=sys.stderr)
        return 2
    rclpy.init(args=None if args is None else ["watch", *args])
    node = WatchNode(opts.topic)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    print(f"watching {opts.topic} (Ctrl-C to stop)", flush=True)
    start = time.monotonic()
    rc = 0
    try:
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.1)
            if opts.count and node.printer.beliefs >= opts.count:
                break
            if opts.timeout and not node.printer.beliefs and time.monotonic() - start > opts.timeout:
                print(f"watch: no belief on {opts.topic} within {opts.timeout:g} s "
                      "(is filter_node running, on this ROS_DOMAIN_ID?)", file=sys.stderr)
                rc = 1
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
