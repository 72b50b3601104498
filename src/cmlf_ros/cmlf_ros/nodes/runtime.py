"""Running a cmlf node: the executor and spin loop, wall-clock timers, the node clock,
real-time scheduling.

Typical use in a node::

    from .diagnostics import Diagnostics, ThrottledWarner
    from .params import Param, declare_parameters
    from .qos import sensor_qos
    from .runtime import run_node

    class MyNode(Node):
        def __init__(self):
            super().__init__("my_node")
            self.p = declare_parameters(self, {"frame_id": Param("world", "output frame")})
            self.diag = Diagnostics(self, counters=("received", "dropped", "repaired", "rejected"))
            self.warn = ThrottledWarner(self)
            self.create_subscription(Image, "/x", self.cb, sensor_qos())

    def main(args=None):
        return run_node(MyNode, args, executor="events")
"""
from __future__ import annotations

import os
import sys
from typing import Callable, Sequence

import rclpy
from rclpy.node import Node


def create_wall_timer(node: Node, period_s: float, callback):
    """Timer on the steady (wall) clock, independent of use_sim_time (rclpy timers follow the
    node clock, so they stop with a replayed /clock)."""
    from rclpy.clock import Clock, ClockType

    return node.create_timer(float(period_s), callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def now_ns(node: Node) -> int:
    """Node clock (sim time when use_sim_time) in ns."""
    return int(node.get_clock().now().nanoseconds)


# A replayed /clock that moves back, or forward by more than this, is reported.
CLOCK_JUMP_FORWARD_S = 60.0


def watch_clock_jumps(node: Node, diag) -> object:
    """Log and count (``clock_jumps`` in ``diag``) the node clock going back, or more than
    CLOCK_JUMP_FORWARD_S forward (a replayed /clock under use_sim_time: a new bag or a loop).
    The nodes' episode state follows the message stamps (``core.step_gate``), so this only
    reports; the first /clock, which sets sim time from zero, is not a jump. Keep the
    returned handle: the callback lives as long as it does."""
    from rclpy.clock import JumpThreshold
    from rclpy.duration import Duration

    first = [True]

    def on_jump(jump) -> None:
        delta_s = jump.delta.nanoseconds / 1e9
        if first[0] and delta_s > 0:
            first[0] = False
            return
        first[0] = False
        diag.inc("clock_jumps")
        node.get_logger().info(f"node clock jumped {delta_s:+.3f} s (a new replay?); episodes follow the "
                               f"message stamps")

    threshold = JumpThreshold(min_forward=Duration(seconds=CLOCK_JUMP_FORWARD_S),
                              min_backward=Duration(seconds=-1.0), on_clock_change=False)
    return node.get_clock().create_jump_callback(threshold, post_callback=on_jump)


def set_realtime_priority(node: Node, priority: int) -> bool:
    """SCHED_RR at `priority` (1-99) for every thread of this process, DDS receive threads
    included (they exist once the node does); 0 leaves the scheduling alone. Needs
    CAP_SYS_NICE or an rtprio limit; without it, logs a warning and returns False."""
    if priority <= 0:
        return False
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(int(priority)))
    except (OSError, AttributeError, ValueError) as exc:
        node.get_logger().warning(f"realtime_priority {priority}: cannot set SCHED_RR ({exc}); "
                                  f"running with normal scheduling")
        return False
    node.get_logger().info(f"SCHED_RR priority {priority} for {len(tids)} threads")
    return True


def make_executor(kind: str = "single"):
    """'events' -> rclpy.experimental.EventsExecutor (fastest, for 600 Hz topics);
    'single' -> SingleThreadedExecutor. Never the MultiThreadedExecutor at high rate."""
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor()
        except ImportError:  # pragma: no cover - older rclpy
            pass
    return rclpy.executors.SingleThreadedExecutor()


def prime_log_caller_lookup() -> float:
    """Pay rclpy's logging set-up cost now instead of at the first message logged while data
    flows. Every rclpy log call finds its caller with inspect.getframeinfo, whose first use in
    a process resolves the file of every imported module (os.path.realpath each; 16-32 ms for
    the 700-1800 modules the nodes import, measured). Without this, the nodes' "episode 1:
    t0 = ..." line stalled the first step of the first episode by that much. Returns the
    seconds it took."""
    import inspect
    import time

    t = time.perf_counter()
    inspect.getframeinfo(inspect.currentframe())
    return time.perf_counter() - t


class NodeConfigError(ValueError):
    """A node's parameters (or the files they name) do not make a working node: the user's
    mistake, reported by :func:`run_node` as one line, exit code 2."""


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None, *, executor: str = "single") -> int:
    """rclpy.init, build the node, spin until Ctrl-C / shutdown, clean up. Returns 0, or 2 when
    the node's configuration is unusable (:class:`NodeConfigError`, one line on stderr)."""
    import rclpy.executors
    from rclpy.impl.implementation_singleton import rclpy_implementation

    rclpy.init(args=args)
    node = None
    try:
        try:
            node = factory()
        except KeyboardInterrupt:
            return 0
        except NodeConfigError as e:
            print(f"[{getattr(factory, '__name__', 'node')}] error: {e}", file=sys.stderr)
            return 2
        except Exception as e:
            if rclpy.ok():
                raise
            # a signal shut the context down while the node was being built: a clean stop
            print(f"[{getattr(factory, '__name__', 'node')}] stopped during start-up ({type(e).__name__})",
                  file=sys.stderr)
            return 0
        prime_log_caller_lookup()
        ex = make_executor(executor)
        ex.add_node(node)
        try:
            # Loops that come back to check rclpy.ok(): the EventsExecutor's spin() does not
            # return on SIGINT. Its spin_once runs one callback, so at 1200 samples/s it spins
            # on a never-completed future instead (returns every 0.2 s; a subscriber of 42 k tactile
            # messages used 1.86 instead of 2.11 CPU-s, start-up included).
            if executor == "events":
                from rclpy.task import Future

                never = Future()
                while rclpy.ok():
                    ex.spin_until_future_complete(never, timeout_sec=0.2)
            else:
                while rclpy.ok():
                    ex.spin_once(timeout_sec=0.1)
        except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
            pass
        except Exception as e:
            # a SIGINT whose KeyboardInterrupt lands while the events executor converts a callback's
            # argument surfaces as pybind11's conversion error, before rclpy shut the context down
            interrupted = isinstance(e, RuntimeError) and "Unable to convert call argument" in str(e)
            if rclpy.ok() and not interrupted:
                raise
            # SIGTERM shuts the context down under a running wait or callback; that is a clean stop
            print(f"[{getattr(node, 'get_name', lambda: '?')()}] stopped during shutdown: {type(e).__name__}: {e}",
                  file=sys.stderr)
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except (rclpy_implementation.RCLError, rclpy_implementation.InvalidHandle):
                pass   # its handles went with the context
        if rclpy.ok():
            try:
                rclpy.try_shutdown()
            except rclpy_implementation.RCLError:
                pass   # rclpy's signal thread shut the context down between ok() and here
    return 0
