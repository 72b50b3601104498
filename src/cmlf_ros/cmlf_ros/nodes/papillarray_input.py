"""The PapillArray driver's SensorState topics as the tactile restructurer's input (thin adapter).

``tactile_layout:=papillarray`` makes the restructurer subscribe to two ``papillarray_ros2_v2/
msg/SensorState`` topics (``papillarray_left_topic``, ``papillarray_right_topic``; the driver's
``/hub_0/sensor_0`` and ``/hub_0/sensor_1`` by default) with sensor-data QoS. The side comes
from the topic. Each message is converted to SI (``core.papillarray``), re-stamped from
``tus`` (``StampRepair``) and handed to the node as one packed sample.

Checked and counted in /diagnostics, each with its own warning, and the node keeps running:
a message without 9 pillars 0..8 (``rejected``), a message repeating the previous ``tus``
(``duplicates``), samples stamped like the one before (``batched``, re-spaced), ``tus``
going back (``tus_resets``), and a SensorState topic in the graph that is mapped to no side
(``unmapped_topics``, checked once a second).
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np
from rclpy.node import Node

from ..bagio.msg_types import import_msg_class
from ..core.papillarray import SENSOR_STATE_TYPE, StampRepair, VendorMessageError, from_message

__all__ = ["PapillarrayInput"]

COUNTERS = ("duplicates", "batched", "tus_resets", "unmapped_topics")


class PapillarrayInput:
    """Subscriptions to both sensors' SensorState topics; `deliver(sid, msg, stamp_ns, sample)`
    gets each usable message with its repaired stamp and its (33,) SI sample."""

    def __init__(self, node: Node, topics: tuple[str, str], qos, diag, warn,
                 deliver: Callable[[int, object, int, np.ndarray], None]):
        try:
            msg_class = import_msg_class(SENSOR_STATE_TYPE)
        except ImportError as e:
            raise RuntimeError(f"tactile_layout 'papillarray' needs the driver's message package "
                               f"(papillarray_ros2_v2) in this environment: {e}; build it and source its "
                               f"install/setup.bash") from None
        self.node, self.topics, self.diag, self.warn, self.deliver = node, tuple(topics), diag, warn, deliver
        self.repair = [StampRepair(), StampRepair()]
        self._seen = [0, 0, 0]                      # duplicates, batched, tus_resets already counted
        self._unmapped: set[str] = set()
        for sid, topic in enumerate(self.topics):
            node.create_subscription(msg_class, topic, lambda m, s=sid: self.on_msg(s, m), qos)
        node.create_timer(1.0, self.check_graph)

    def reset(self) -> None:
        """A new episode epoch: the stamp offsets are estimated afresh."""
        for r in self.repair:
            r.reset()

    def on_msg(self, sid: int, msg) -> None:
        topic = self.topics[sid]
        try:
            v = from_message(msg)
        except VendorMessageError as e:
            self.diag.inc("received")
            self.diag.inc("rejected")
            self.warn.warn(f"vendor{sid}", f"{topic}: malformed SensorState ({e}): message dropped")
            return
        rep = self.repair[sid]
        before = (rep.counts.batched, rep.counts.tus_resets)
        stamps, keep = rep.update(v.stamps_ns, v.tus)
        self._count()
        if rep.counts.batched > before[0]:
            self.warn.warn(f"batched{sid}", f"{topic}: SensorState stamped like the message before it (the driver "
                                            f"publishes samples in batches): re-stamped from tus")
        if rep.counts.tus_resets > before[1]:
            self.warn.warn(f"tus{sid}", f"{topic}: tus went back from the message before it (driver restart?): "
                                        f"the stamp offset is estimated afresh")
        if not keep[0]:
            self.diag.inc("received")
            self.warn.warn(f"dup{sid}", f"{topic}: SensorState repeats tus {int(v.tus[0])} of the message "
                                        f"before it: dropped (counted as duplicates)")
            return
        self.deliver(sid, msg, int(stamps[0]), v.samples_si()[0])

    def _count(self) -> None:
        """Add what both sensors' StampRepair counted since the last call to /diagnostics."""
        total = [sum(getattr(r.counts, f) for r in self.repair) for f in ("duplicates", "batched", "tus_resets")]
        for name, n, seen in zip(COUNTERS, total, self._seen):
            if n > seen:
                self.diag.inc(name, n - seen)
        self._seen = total

    def check_graph(self) -> None:
        """Warn once per topic about SensorState publishers on topics mapped to no side."""
        for name, types in self.node.get_topic_names_and_types():
            if SENSOR_STATE_TYPE in types and name not in self.topics and name not in self._unmapped:
                self._unmapped.add(name)
                self.diag.inc("unmapped_topics")
                self.node.get_logger().warn(
                    f"{SENSOR_STATE_TYPE} on {name} is mapped to no sensor (papillarray_left_topic = "
                    f"{self.topics[0]}, papillarray_right_topic = {self.topics[1]}): ignored; map it with "
                    f"one of these parameters if it is a gripper sensor")


def warn_about_vendor_topics(node: Node, warn) -> None:
    """For tactile_layout 'cmlf': warn once a second while the graph has the PapillArray driver's
    SensorState topics, which this layout does not read (a rig started without the params file)."""
    def check() -> None:
        found = sorted(n for n, types in node.get_topic_names_and_types() if SENSOR_STATE_TYPE in types)
        if found:
            warn.warn("vendor_layout", f"{SENSOR_STATE_TYPE} is published on {', '.join(found)}, but "
                                       f"tactile_layout is 'cmlf': set tactile_layout:=papillarray "
                                       f"(config/papillarray.yaml) to read it")
    node.create_timer(1.0, check)
