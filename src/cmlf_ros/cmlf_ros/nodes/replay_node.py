"""The replay's ROS side (see :mod:`cmlf_ros.tools.replay` for the executable).

:class:`ReplayNode` holds a raw publisher per played topic with its replay QoS, /clock, the
``rate`` parameter, the pause / resume / set_rate services and the waits before playing;
:func:`play` runs it around the ROS-free playback loop (:class:`bagio.player.Player`) and
:func:`finish` reports.
"""
from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rcl_interfaces.srv import SetParameters
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from cmlf_ros.bagio.errors import BagError
from cmlf_ros.bagio.msg_types import import_msg_class
from cmlf_ros.bagio.player import Player, PlayStats, Progress
from cmlf_ros.bagio.playback_clock import PlaybackClock, playback_window
from cmlf_ros.bagio.prefetch import open_source
from cmlf_ros.bagio.qos import QosProfile, apply_qos_override, replay_qos
from cmlf_ros.bagio.reader import BagReader
from cmlf_ros.bagio.replay_cli import EXIT_CORRUPT, EXIT_INTERRUPTED, EXIT_OK, EXIT_STRICT
from cmlf_ros.bagio.sources import Skipped, select_topics
from cmlf_ros.bagio.subscriber_wait import (
    DEFAULT_SETTLE_S,
    DEFAULT_TIMEOUT_S,
    EXPLICIT_TIMEOUT_S,
    SubscriberWait,
    default_wanted,
    parse_wanted,
)


def rclpy_qos(q: QosProfile) -> QoSProfile:
    """The rclpy profile for a replay QoS."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if q.history == "keep_all" else HistoryPolicy.KEEP_LAST,
        depth=q.depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if q.reliability == "best_effort" else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if q.latched else DurabilityPolicy.VOLATILE,
    )


def publish_refused(exc: Exception) -> bool:
    """rclpy's error for a sample the middleware refused (a full keep-all history)."""
    return "cannot publish" in str(exc)


class ReplayNode(Node):
    """The replay's ROS side: a raw publisher per played topic with its replay QoS, /clock, the
    ``rate`` parameter and the pause / resume / set_rate services, and the waits before
    playing. The playback loop itself is :class:`bagio.player.Player`."""

    def __init__(self, args, bag: BagReader, overrides: dict[str, dict]):
        super().__init__(args.node_name)
        self.args, self.bag = args, bag
        self.stop = False
        self.skipped: list[Skipped] = []
        # The player is the time source: it paces on wall time, even when a shared params file
        # sets use_sim_time for every node (/**).
        if self.get_parameter("use_sim_time").value:
            self.set_parameters([Parameter("use_sim_time", value=False)])
        self.played: dict = {}            # topic -> rclpy Publisher
        self.raw_publish: dict = {}       # topic -> publish(raw bytes)
        self._make_publishers(overrides)
        self.window = playback_window(bag.start_ns, bag.end_ns, args.start_offset, args.playback_duration)
        self.end_ns = bag.end_ns if self.window.stop_ns is None else min(bag.end_ns, self.window.stop_ns - 1)
        rate_param = self.declare_parameter(
            "rate", 1.0 if args.rate is None else float(args.rate),
            ParameterDescriptor(description="playback rate factor; 0 = max rate",
                                floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1000.0)]))
        rate0 = float(args.rate) if args.rate is not None else float(rate_param.value)
        self.clock = PlaybackClock(self.window.start_ns, rate=rate0, paused=args.start_paused)
        self.add_on_set_parameters_callback(self._on_params)
        if args.rate is not None and rate_param.value != args.rate:
            self.set_parameters([Parameter("rate", value=float(args.rate))])
        self.create_service(Trigger, "~/pause", self._srv_pause)
        self.create_service(Trigger, "~/resume", self._srv_resume)
        self.create_service(Trigger, "~/toggle_paused", self._srv_toggle)
        self.create_service(SetParameters, "~/set_rate", self._srv_set_rate)
        self.clock_pub = None
        if args.clock_rate > 0:
            self.clock_pub = self.create_publisher(
                Clock, "/clock", QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST))
        self._clock_msg = Clock()
        self.clock_period_ns = int(1e9 / args.clock_rate) if args.clock_rate > 0 else 1 << 62

    # ---------------------------------------------------------------- publishers
    def _make_publishers(self, overrides: dict[str, dict]) -> None:
        args, bag = self.args, self.bag
        if args.topics:
            for pat in args.topics:
                if not select_topics(bag.topics, [pat]):
                    self.skipped.append(Skipped(pat, "requested topic is not in the bag"))
        for name in select_topics(bag.topics, args.topics, args.exclude_topics):
            info = bag.topics[name]
            if name == "/clock" and args.clock_rate > 0:
                self.skipped.append(Skipped(name, "recorded /clock replaced by the generated one"))
                continue
            if info.serialization_format not in ("cdr", ""):
                continue  # already listed by the reader
            try:
                cls = import_msg_class(info.msgtype)
            except Exception as exc:  # noqa: BLE001 - any import failure: the type is not here
                self.skipped.append(Skipped(name, f"unknown message type {info.msgtype} ({exc})"))
                continue
            q = replay_qos(info.qos, args.min_depth)
            if args.reliable_topics and select_topics([name], args.reliable_topics):
                q = apply_qos_override(q, {"reliability": "reliable"})
            for pattern, override in overrides.items():
                if select_topics([name], [pattern]):
                    q = apply_qos_override(q, override)
            try:
                pub = self.create_publisher(cls, name, rclpy_qos(q))
            except Exception as exc:  # noqa: BLE001 - e.g. an invalid topic name
                self.skipped.append(Skipped(name, f"cannot create publisher: {exc}"))
                continue
            self.played[name] = pub
            # The C-level raw publish (the Publisher's public handle): skips Publisher.publish's
            # isinstance checks and handle context manager, about 2x faster per message at max rate.
            handle = getattr(pub, "handle", None)
            self.raw_publish[name] = handle.publish_raw if hasattr(handle, "publish_raw") else pub.publish

    # ---------------------------------------------------------------- rate and services
    def _on_params(self, params) -> SetParametersResult:
        for prm in params:
            if prm.name == "rate":
                try:
                    value = float(prm.value)
                    self.clock.set_rate(value)
                except (TypeError, ValueError) as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
                self.get_logger().info(f"rate set to {value:g}" + (" (max rate)" if value == 0 else ""))
        return SetParametersResult(successful=True)

    def _srv_pause(self, req, res):
        res.success = self.clock.pause()
        res.message = "paused" if res.success else "already paused"
        return res

    def _srv_resume(self, req, res):
        res.success = self.clock.resume()
        res.message = "resumed" if res.success else "not paused"
        return res

    def _srv_toggle(self, req, res):
        res.success = True
        res.message = "resumed" if self.clock.resume() else ("paused" if self.clock.pause() else "?")
        return res

    def _srv_set_rate(self, req, res):
        prms = [Parameter.from_parameter_msg(p) for p in req.parameters if p.name == "rate"]
        if not prms:
            res.results = [SetParametersResult(successful=False, reason="expected one parameter named 'rate'")]
            return res
        res.results = self.set_parameters(prms[:1])
        return res

    # ---------------------------------------------------------------- clock and waits
    def publish_clock(self, stamp_ns: int) -> None:
        if self.clock_pub is not None:
            self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = divmod(int(stamp_ns), 1_000_000_000)
            self.clock_pub.publish(self._clock_msg)

    def idle(self, wall_until: int | None, condition=lambda: False, stamp: int | None = None) -> None:
        """Wait (publishing /clock at `stamp`, default the window start) until `wall_until`
        (monotonic ns), `condition()` or a stop."""
        stamp = self.window.start_ns if stamp is None else stamp
        next_clock = time.monotonic_ns()
        while not self.stop and not condition():
            now = time.monotonic_ns()
            if wall_until is not None and now >= wall_until:
                return
            if now >= next_clock:
                self.publish_clock(stamp)
                next_clock = now + self.clock_period_ns
            wake = next_clock if wall_until is None else min(next_clock, wall_until)
            time.sleep(max(0.0, min(0.05, (wake - time.monotonic_ns()) / 1e9)))

    def wait_for_subscribers(self) -> None:
        """The subscriber wait of bagio.subscriber_wait (explicit list, the default, or none)."""
        args, log = self.args, self.get_logger()
        waitable = dict(self.played)  # the played topics, and the generated /clock
        if self.clock_pub is not None:
            waitable["/clock"] = self.clock_pub
        if args.wait_for_subscribers:
            wanted, ignored = parse_wanted(args.wait_for_subscribers, waitable)
            for spec in ignored:
                log.warning(f"--wait-for-subscribers {spec}: not a played topic, ignored")
            timeout, settle = (EXPLICIT_TIMEOUT_S if args.wait_timeout is None else args.wait_timeout), 0.0
        elif not args.no_wait:
            wanted = default_wanted(self.played)
            timeout, settle = (DEFAULT_TIMEOUT_S if args.wait_timeout is None else args.wait_timeout), DEFAULT_SETTLE_S
        else:
            wanted, timeout, settle = {}, 0.0, 0.0
        if wanted:
            log.info(f"waiting up to {timeout:g} s for subscribers: "
                     + ", ".join(f"{t}:{n}" for t, n in wanted.items()))
            waiter = SubscriberWait(wanted, lambda t: waitable[t].get_subscription_count(), timeout, settle)
            self.idle(None, waiter.done)
            res = waiter.result()
            if res.missing:
                log.warning(f"too few subscribers after {res.waited_s:.2f} s on {', '.join(res.missing)}; "
                            "playing anyway (what they miss is lost)")
            else:
                log.info(f"subscribers matched after {res.waited_s:.2f} s ({len(wanted)} topics)")
        unheard = sorted(t for t, pub in self.played.items() if t not in wanted and pub.get_subscription_count() == 0)
        if unheard:
            log.info(f"no subscriber (not waited for): {', '.join(unheard)}")

    def wait_start_line(self) -> None:
        """--start-on-stdin: play once a line arrives; EOF first stops without playing."""
        go, eof = threading.Event(), []

        def read_go() -> None:
            try:
                eof.append(not sys.stdin.readline())
            except (OSError, ValueError):
                eof.append(True)
            go.set()

        threading.Thread(target=read_go, name="start-on-stdin", daemon=True).start()
        t_go = time.monotonic_ns()
        self.idle(None, go.is_set)
        if eof and eof[0] and not self.stop:
            self.get_logger().error("--start-on-stdin: stdin closed before a start line; not playing")
            self.stop = True
        elif go.is_set():
            self.get_logger().info(f"start line received after {(time.monotonic_ns() - t_go) / 1e9:.2f} s")

    def set_realtime(self) -> None:
        """--realtime: SCHED_RR for the paced playback thread (never at max rate)."""
        log = self.get_logger()
        if self.clock.max_rate:
            log.warning("--realtime ignored at max rate (it would hog a core)")
            return
        try:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(int(self.args.realtime)))
            log.info(f"playback thread runs SCHED_RR priority {self.args.realtime}")
        except (OSError, AttributeError, ValueError) as exc:
            log.warning(f"--realtime: cannot set SCHED_RR ({exc}); continuing with normal scheduling")

    def drain(self, timeout_s: float) -> None:
        """Let reliable subscribers fetch what is still queued before the replay disappears: at
        max rate a slow keep-all subscriber can be seconds behind, and what we hold is lost on
        exit."""
        deadline = time.monotonic() + float(timeout_s)
        for pub in self.played.values():
            left = deadline - time.monotonic()
            if left <= 0 or self.stop:
                break
            try:
                pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
            except Exception:  # noqa: BLE001 - best effort publishers etc.
                pass


def play(args, argv: list[str], bag: BagReader, overrides: dict[str, dict]) -> int:
    """Create the node, wait, play, report; the exit code."""
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = ReplayNode(args, bag, overrides)
    log = node.get_logger()
    for s in node.skipped + bag.skipped:
        log.warning(f"skipped {s}")
    if not node.played:
        log.error("nothing to play: no readable topic selected")
        node.destroy_node()
        rclpy.try_shutdown()
        return EXIT_CORRUPT
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spin_thread = threading.Thread(target=_spin, args=(executor, node), daemon=True)
    spin_thread.start()

    def on_signal(signum, _frame):
        if node.stop:  # second Ctrl-C: leave now
            os._exit(EXIT_INTERRUPTED)
        node.stop = True
        node.clock.wake()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    # The bag is read in a second thread: hand the GIL over quickly when the playback
    # thread wakes up to publish (default 5 ms would be the timing error).
    sys.setswitchinterval(0.0005)
    clock, window = node.clock, node.window
    total_s = (node.end_ns - window.start_ns) / 1e9
    tty = sys.stderr.isatty()
    period = args.progress_period if args.progress_period is not None else (0.5 if tty else 5.0)
    progress = Progress(0 if args.quiet else period, tty, total_s)
    log.info(f"playing {bag.path} ({len(node.played)} topics, {total_s:.3f} s of bag time, "
             f"rate {'max' if clock.max_rate else f'{clock.rate:g}'}{', paused' if clock.paused else ''})")
    try:
        node.wait_for_subscribers()
        if args.delay > 0:
            node.idle(time.monotonic_ns() + int(args.delay * 1e9))
        if args.start_on_stdin and not node.stop:
            node.wait_start_line()
        if args.realtime is not None:
            node.set_realtime()

        def on_tick(now: int, bag_ns: int, count: int) -> None:
            node.publish_clock(clock.now())
            progress.show(now, (bag_ns - window.start_ns) / 1e9, clock.rate, clock.paused, count)

        reader = "inline" if args.no_prefetch else args.reader
        player = Player(
            clock, node.raw_publish, start_ns=window.start_ns, loop=args.loop, should_stop=lambda: node.stop,
            open_source=lambda: open_source(bag, reader, list(node.played), window.start_ns, window.stop_ns,
                                            lambda: node.stop, clock.max_rate, log.warning),
            on_tick=on_tick, tick_ns=node.clock_period_ns, refused=publish_refused, warn=log.warning)
        stats = player.run()
        for text in player.skipped:  # reported by the reader process
            if text not in (str(x) for x in bag.skipped):
                bag.skipped.append(Skipped("reader", text))
        return finish(node, stats, progress, total_s)
    except BagError as exc:
        log.error(f"bag error: {exc}")
        return EXIT_CORRUPT
    finally:
        node.stop = True
        spin_thread.join(timeout=2.0)
        executor.shutdown(timeout_sec=1.0)
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001 - shutdown races
            pass
        rclpy.try_shutdown()


def finish(node: ReplayNode, stats: PlayStats, progress: Progress, total_s: float) -> int:
    """After playback: the last /clock, drain, the summary and --stats-json; the exit code."""
    args, bag, clock, window = node.args, node.bag, node.clock, node.window
    interrupted = node.stop
    if not interrupted:
        node.publish_clock(node.end_ns)
    shown = total_s if not interrupted else (clock.now() - window.start_ns) / 1e9
    progress.show(time.monotonic_ns(), shown, clock.rate, clock.paused, stats.count, final=True)
    node.drain(args.drain_timeout)
    all_skipped = node.skipped + bag.skipped
    doc = stats.as_dict(str(bag.path), total_s, window.start_ns, clock.rate, [str(s) for s in all_skipped],
                        interrupted)
    if args.stats_json:
        Path(args.stats_json).write_text(json.dumps(doc, indent=2))
    if all_skipped:
        print("[replay] skipped:\n" + "\n".join(f"  - {s}" for s in all_skipped), file=sys.stderr)
    print(f"[replay] {'interrupted' if interrupted else 'done'}: {stats.count} messages in {stats.elapsed_s:.3f} s "
          f"({doc['msgs_per_s']:.0f} msg/s, {doc['real_time_factor']:.2f}x real time)", file=sys.stderr)
    slow = next(iter(doc["publish_s"].items()), None)
    if clock.max_rate and slow is not None and slow[1] > 0.25 * stats.elapsed_s:
        print(f"[replay] {slow[1]:.2f} s of it in publish on {slow[0]} (a reliable subscriber that is behind "
              f"holds the max-rate replay back; --stats-json has every topic)", file=sys.stderr)
    if args.keep_alive and not interrupted:
        node.get_logger().info("playback finished; keeping publishers alive (--keep-alive) until interrupted")
        node.idle(None, stamp=node.end_ns)  # /clock stays at the last stamp
        return EXIT_OK
    if interrupted:
        return EXIT_INTERRUPTED
    if args.strict and all_skipped:
        return EXIT_STRICT
    return EXIT_OK


def _spin(executor, node: ReplayNode) -> None:
    try:
        while not node.stop:
            executor.spin_once(timeout_sec=0.1)
    except Exception:  # noqa: BLE001 - shutdown races
        pass



if __name__ == "__main__":
    # the executable is cmlf_ros.tools.replay; running this module would otherwise do nothing
    raise SystemExit("replay: run `ros2 run cmlf_ros replay` or `python -m cmlf_ros.tools.replay`")
