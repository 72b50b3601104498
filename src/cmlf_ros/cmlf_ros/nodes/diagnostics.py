"""/diagnostics counters and throttled warnings of the cmlf nodes."""
from __future__ import annotations

import time
from typing import Any, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node

from .qos import reliable_qos
from .runtime import create_wall_timer

RCLError = rclpy_implementation.RCLError


class Diagnostics:
    """Counters published as diagnostic_msgs/DiagnosticArray on /diagnostics at `period_s`.

    `inc("dropped", n)`; `set_value("latency_ms", 1.2)` (or a callable, evaluated at each report:
    for statistics too costly to update per message); level escalates to WARN while a
    `warn_if` counter grew since the last report, `set_error(msg)` forces ERROR until cleared.
    """

    def __init__(self, node: Node, counters: Sequence[str] = ("received", "dropped", "repaired", "rejected"),
                 *, period_s: float = 1.0, hardware_id: str = "cmlf",
                 warn_if: Sequence[str] = ("dropped", "rejected"), topic: str = "/diagnostics"):
        self._node = node
        self.name = f"{node.get_name()}"
        self.hardware_id = hardware_id
        self.counts: dict[str, int] = {c: 0 for c in counters}
        self.values: dict[str, Any] = {}
        self._warn_if = tuple(warn_if)
        self._last_reported = dict(self.counts)
        self._error: str | None = None
        self._message = "ok"
        self._statuses: dict[str, tuple[int, str, dict[str, Any]]] = {}
        self._pub = node.create_publisher(DiagnosticArray, topic, reliable_qos(10))
        # steady clock: keeps reporting when a replayed /clock stops or pauses
        self._timer = create_wall_timer(node, float(period_s), self.publish)

    def inc(self, counter: str, n: int = 1) -> None:
        self.counts[counter] = self.counts.get(counter, 0) + int(n)

    def set_value(self, key: str, value: Any) -> None:
        self.values[key] = value

    def set_message(self, msg: str) -> None:
        self._message = msg

    def set_error(self, msg: str | None) -> None:
        self._error = msg

    def set_status(self, name: str, warn: bool, message: str, values: dict[str, Any] | None = None) -> None:
        """A further status `<node>: <name>` in every report (e.g. ``rig_consistency``), WARN or OK."""
        self._statuses[name] = (DiagnosticStatus.WARN if warn else DiagnosticStatus.OK, message, dict(values or {}))

    def build(self) -> DiagnosticArray:
        st = DiagnosticStatus()
        st.name = self.name
        st.hardware_id = self.hardware_id
        grew = [c for c in self._warn_if if self.counts.get(c, 0) > self._last_reported.get(c, 0)]
        if self._error:
            st.level = DiagnosticStatus.ERROR
            st.message = self._error
        elif grew:
            st.level = DiagnosticStatus.WARN
            st.message = "new " + ", ".join(grew)
        else:
            st.level = DiagnosticStatus.OK
            st.message = self._message
        st.values = [KeyValue(key=k, value=str(v)) for k, v in self.counts.items()]
        vals = {k: (v() if callable(v) else v) for k, v in self.values.items()}
        st.values += [KeyValue(key=k, value=(f"{v:.6g}" if isinstance(v, float) else str(v)))
                      for k, v in vals.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self._node.get_clock().now().to_msg()
        arr.status = [st]
        for name, (level, message, values) in self._statuses.items():
            extra = DiagnosticStatus(name=f"{self.name}: {name}", hardware_id=self.hardware_id, message=message)
            extra.level = level
            extra.values = [KeyValue(key=k, value=(f"{v:.6g}" if isinstance(v, float) else str(v)))
                            for k, v in values.items()]
            arr.status.append(extra)
        self._last_reported = dict(self.counts)
        return arr

    def publish(self) -> None:
        try:
            self._pub.publish(self.build())
        except RCLError:  # the context is shutting down
            pass


class ThrottledWarner:
    """`warn(key, msg)` logs at most once per `period_s` per key (wall time, so it also
    throttles while sim time is paused) and counts suppressed repeats."""

    def __init__(self, node: Node, period_s: float = 5.0):
        self._logger = node.get_logger()
        self._period = float(period_s)
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warn(self, key: str, msg: str, *, level: str = "warn") -> bool:
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self._period:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return False
        n = self._suppressed.pop(key, 0)
        self._last[key] = now
        text = msg + (f" (repeated {n}x since last report)" if n else "")
        getattr(self._logger, level)(text)
        return True

    def error(self, key: str, msg: str) -> bool:
        return self.warn(key, msg, level="error")
