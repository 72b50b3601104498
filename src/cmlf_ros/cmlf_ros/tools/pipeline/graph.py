"""The pipeline's own view of the ROS graph: which nodes are up, and traffic on the flush topics."""
from __future__ import annotations

import threading
import time

from .config import ProcSpec

__all__ = ["GraphWatcher"]


class GraphWatcher:
    """The pipeline's own view of the ROS graph, in a background thread with its own rclpy
    context (no signal handlers: the pipeline handles SIGINT/SIGTERM itself): which nodes are
    up (:meth:`missing`), and when a message last arrived on any of ``topics`` (raw
    best-effort subscriptions, which match reliable and best-effort publishers alike)."""

    def __init__(self, topics: list[str]):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        self.topics = list(topics)
        self.count = 0
        self.counts = {t: 0 for t in self.topics}
        self.last = time.monotonic()
        self._stop = False
        self._ctx = rclpy.Context()
        rclpy.init(context=self._ctx, signal_handler_options=SignalHandlerOptions.NO)
        self._node = rclpy.create_node("pipeline_graph_watch", context=self._ctx, start_parameter_services=False)
        self._qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
        self._subs: dict = {}
        self._ex = SingleThreadedExecutor(context=self._ctx)
        self._ex.add_node(self._node)
        self._thread = threading.Thread(target=self._run, name="graph-watch", daemon=True)
        self._thread.start()

    def _cb(self, topic: str) -> None:
        self.count += 1
        self.counts[topic] += 1
        self.last = time.monotonic()

    def _discover(self) -> None:
        from cmlf_ros.bagio.msg_types import import_msg_class

        types = dict(self._node.get_topic_names_and_types())
        for t in self.topics:
            if t not in self._subs and types.get(t):
                try:
                    cls = import_msg_class(types[t][0])
                except Exception:  # noqa: BLE001
                    continue
                self._subs[t] = self._node.create_subscription(cls, t, lambda _raw, t=t: self._cb(t), self._qos,
                                                               raw=True)

    def missing(self, procs: list[ProcSpec]) -> list[str]:
        """Processes not ready yet: their node is not in the graph, or (the recorder) it has not
        subscribed yet to a record topic that already has a publisher."""
        try:
            names = {n.lstrip("/") for n in self._node.get_node_names()}
            out = []
            for p in procs:
                if p.ros_node and p.ros_node not in names:
                    out.append(p.name)
                    continue
                for t in p.record_topics:
                    if self._node.count_publishers(t) and not any(
                            i.node_name == p.ros_node for i in self._node.get_subscriptions_info_by_topic(t)):
                        out.append(f"{p.name} ({t})")
                        break
            return out
        except Exception:  # noqa: BLE001
            return []

    def _run(self) -> None:
        next_discover = 0.0
        try:
            while not self._stop:
                if time.monotonic() >= next_discover:
                    self._discover()
                    next_discover = time.monotonic() + 0.2
                self._ex.spin_once(timeout_sec=0.05)
        except Exception:  # noqa: BLE001 - shutdown races
            pass

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2)
        try:
            self._ex.shutdown(timeout_sec=1)
            self._node.destroy_node()
            self._ctx.try_shutdown()
        except Exception:  # noqa: BLE001
            pass
