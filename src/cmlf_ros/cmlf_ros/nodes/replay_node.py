"""replay: play a rosbag2 directory, a .mcap or a .db3 file (a `ros2 bag play` for
this workspace, which has no rosbag2_py).

    ros2 run cmlf_ros replay BAG [--rate R | --max-rate] [--loop] [--start-offset S]
        [--playback-duration S] [--topics T ...] [--exclude-topics T ...]
        [--start-paused] [--delay S] [--clock-rate HZ] [--keep-alive]
        [--wait-for-subscribers T[:N] ... | --no-wait] [--wait-timeout S]
        [--reliable-topics T ...] [--qos-profile-overrides-path YAML]
        [--realtime [PRIO]] [--ros-args ...]

* Publishes the recorded raw CDR bytes (no deserialisation) with the QoS offered at
  recording time (reliable unless recorded best effort; transient local when the
  topic was latched; ``--reliable-topics`` / ``--qos-profile-overrides-path`` change
  that per topic), paced on wall time (a monotonic clock), and publishes
  ``/clock`` (rosgraph_msgs/Clock) at ``--clock-rate`` Hz (default 100; 0 = off) with
  the current bag time - also while paused and during ``--delay``.
* Before playing it waits, by default at most 10 s, until the bag's topics have the
  subscribers the four processing nodes make (cmlf_ros.bagio.subscriber_wait), and says
  what had too few; ``--wait-for-subscribers`` names other topics / counts, ``--no-wait``
  starts at once.
* ``--rate 0`` or ``--max-rate``: publish as fast as possible.
* Services: ``~/pause``, ``~/resume``, ``~/toggle_paused`` (std_srvs/Trigger);
  the rate is the ``rate`` parameter (``ros2 param set /replay rate 2.0``, i.e.
  ``/replay/set_parameters``) and also ``~/set_rate`` (rcl_interfaces/srv/SetParameters
  carrying one parameter named ``rate``; 0 = max rate).
* A progress line on stderr (``\\r``-updated on a terminal, one line every few
  seconds otherwise).
* Topics whose type has no Python message package here are skipped and listed, as
  are damaged parts of a bag (see cmlf_ros.bagio.reader).

Exit codes: 0 played to the end (also with skipped topics, unless --strict),
2 usage error, 3 bag not found, 4 bag unreadable / corrupt / nothing to play,
5 --strict and something was skipped, 130 interrupted (SIGINT/SIGTERM), 1 other error.
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import signal
import sys
import threading
import time
from array import array
from pathlib import Path

from cmlf_ros.bagio.player import PlaybackClock, percentile, playback_window
from cmlf_ros.bagio.subscriber_wait import (
    DEFAULT_SETTLE_S,
    DEFAULT_TIMEOUT_S,
    EXPLICIT_TIMEOUT_S,
    SubscriberWait,
    default_wanted,
    parse_wanted,
)
from cmlf_ros.bagio.reader import (
    BagCorruptError,
    BatchQueue,
    ProcessPrefetch,
    BagError,
    BagFormatError,
    BagNotFoundError,
    BagReader,
    Skipped,
    apply_qos_override,
    load_qos_overrides,
    replay_qos,
    select_topics,
)

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_NOT_FOUND, EXIT_CORRUPT, EXIT_STRICT, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 5, 130


def import_msg_class(msgtype: str):
    """The generated Python class for 'pkg/msg/Name' (or 'pkg/Name'), without rosidl_runtime_py."""
    parts = msgtype.split("/")
    if len(parts) == 3:
        pkg, kind, name = parts
    elif len(parts) == 2:
        (pkg, name), kind = parts, "msg"
    else:
        raise ImportError(f"malformed type name {msgtype!r}")
    module = importlib.import_module(f"{pkg}.{kind}")
    try:
        return getattr(module, name)
    except AttributeError:
        raise ImportError(f"{pkg}.{kind} has no type {name}") from None


def strip_ros_args(argv: list[str]) -> list[str]:
    """argv without the ROS arguments (``--ros-args ... [--]``), like rclpy's remove_ros_args,
    without importing rclpy (bag errors and --list answer faster)."""
    out, in_ros = [], False
    for a in argv:
        if a == "--ros-args":
            in_ros = True
        elif in_ros and a == "--":
            in_ros = False
        elif not in_ros:
            out.append(a)
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="replay", description="Play a rosbag2 directory, .mcap or .db3 over ROS 2.",
                                epilog="Exit codes: 0 done, 2 usage, 3 bag not found, 4 unreadable/corrupt, "
                                       "5 --strict with skips, 130 interrupted, 1 other error.")
    p.add_argument("bag", help="rosbag2 directory, .mcap or .db3 file")
    p.add_argument("-r", "--rate", type=float, default=None,
                   help="playback rate factor (default 1.0, or the 'rate' parameter); 0 = max rate")
    p.add_argument("--max-rate", action="store_true", help="publish as fast as possible (same as --rate 0)")
    p.add_argument("-l", "--loop", action="store_true", help="restart at the end until interrupted")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="S", help="skip the first S seconds of the bag")
    p.add_argument("--playback-duration", type=float, default=None, metavar="S",
                   help="play only S seconds of bag time (default: to the end)")
    p.add_argument("--topics", nargs="+", default=None, metavar="T", help="only these topics (names or globs)")
    p.add_argument("--exclude-topics", nargs="+", default=None, metavar="T", help="not these topics (names or globs)")
    p.add_argument("-p", "--start-paused", action="store_true", help="start paused; ~/resume starts")
    p.add_argument("-d", "--delay", type=float, default=0.0, metavar="S",
                   help="wall seconds to wait after creating the publishers (discovery) before playing")
    p.add_argument("--start-on-stdin", action="store_true",
                   help="after the subscriber wait and --delay, play only once a line arrives on stdin (EOF: "
                        "exit without playing); how `pipeline` starts the replay along with the nodes and "
                        "releases it when they are up")
    p.add_argument("--clock-rate", type=float, default=100.0, metavar="HZ",
                   help="publish /clock at HZ Hz of wall time (default 100; 0 = no /clock)")
    p.add_argument("--min-depth", type=int, default=100,
                   help="minimum keep-last depth of every publisher (default 100; recorded depth if larger)")
    p.add_argument("--qos-profile-overrides-path", metavar="YAML", default=None,
                   help="override the offered QoS per topic (rosbag2 format: 'topic: {reliability: reliable, "
                        "durability: volatile, depth: 1000}'; topic keys may be globs)")
    p.add_argument("--reliable-topics", nargs="+", default=None, metavar="T",
                   help="offer these topics (names or globs) reliable even if recorded best effort, so that "
                        "reliable subscribers get flow control (no drops at high rate); compatible with "
                        "best-effort subscribers")
    p.add_argument("--wait-for-subscribers", nargs="+", default=None, metavar="T",
                   help="before playing, wait until each of these topics (played ones, or /clock) has a "
                        "subscriber; TOPIC:N waits for at least N subscribers (e.g. /gripper/action:4 when "
                        "four nodes listen). Default: the subscribers the four processing nodes make "
                        "(see bagio/subscriber_wait.py), at most 10 s")
    p.add_argument("--no-wait", action="store_true",
                   help="start playing at once, without the default wait for the nodes' subscribers")
    p.add_argument("--drain-timeout", type=float, default=60.0, metavar="S",
                   help="at the end, wait up to S s until reliable subscribers acknowledged every message "
                        "(default 60; returns as soon as they have)")
    p.add_argument("--wait-timeout", type=float, default=None, metavar="S",
                   help="give up waiting for subscribers after S s and play anyway (default 30 with "
                        "--wait-for-subscribers, 10 for the default wait)")
    p.add_argument("--realtime", type=int, nargs="?", const=10, default=None, metavar="PRIO",
                   help="run the paced playback thread with SCHED_RR priority PRIO (default 10) for sub-ms "
                        "timing on a loaded machine (needs CAP_SYS_NICE / root; ignored at max rate)")
    p.add_argument("--reader", choices=["auto", "process", "thread", "inline"], default="auto",
                   help="where the bag is read: a separate process (no GIL stalls from chunk decompression: "
                        "precise timing), a thread of this process (fastest at max rate), or inline in the "
                        "playback loop; auto (default) = process when paced, thread at max rate")
    p.add_argument("--no-prefetch", action="store_true", help="same as --reader inline")
    p.add_argument("--keep-alive", action="store_true",
                   help="after the end, stay up (latched topics stay available) until interrupted")
    p.add_argument("--progress-period", type=float, default=None, metavar="S",
                   help="seconds between progress lines (default 0.5 on a terminal, 5 otherwise; 0 = none)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    p.add_argument("--strict", action="store_true", help="exit 5 when any topic or part of the bag was skipped")
    p.add_argument("--list", action="store_true", help="print the bag's topics (type, count, QoS) and exit")
    p.add_argument("--stats-json", metavar="FILE", default=None,
                   help="write playback statistics (counts, msgs/s, timing error percentiles) as JSON")
    p.add_argument("--node-name", default="replay", help="node name (default replay; __node remapping wins)")
    return p


def describe(bag: BagReader) -> str:
    lines = [f"bag: {bag.path}", f"duration: {bag.duration_ns / 1e9:.3f} s, messages: {bag.message_count}",
             f"start: {bag.start_ns} ns, end: {bag.end_ns} ns", "topics:"]
    for t in sorted(bag.topics.values(), key=lambda t: t.name):
        q = ", ".join(f"{p.reliability}/{p.durability}/depth {p.depth}" for p in t.qos) or "no QoS recorded"
        lines.append(f"  {t.name}  [{t.msgtype}]  {t.count} msgs  ({q})")
    if bag.skipped:
        lines.append("skipped: " + "; ".join(map(str, bag.skipped)))
    return "\n".join(lines)


class Prefetcher(BatchQueue):
    """Reads the bag in a background thread, in batches, into a bounded queue, so that
    reading (chunk decompression, a few ms at chunk boundaries) overlaps the waits of paced
    playback instead of delaying the messages behind it. Batches are cut at
    ``max_batch`` messages or ``max_bytes``, at most ``depth`` batches are buffered."""

    def __init__(self, messages, should_stop, max_batch: int = 256, max_bytes: int = 8 << 20, depth: int = 4):
        super().__init__(should_stop, depth)
        self._gen = messages
        self._max_batch, self._max_bytes = max_batch, max_bytes
        self._thread.start()

    def _run(self) -> None:
        batch, nbytes, limit = [], 0, 16  # a small first batch: playback starts sooner
        try:
            for item in self._gen:
                batch.append(item)
                nbytes += len(item[2])
                if len(batch) >= limit or nbytes >= self._max_bytes:
                    if not self._put(batch):
                        return
                    batch, nbytes, limit = [], 0, self._max_batch
            if batch:
                self._put(batch)
        except BaseException as exc:  # noqa: BLE001 - handed to the playback thread
            self.error = exc
        finally:
            self._put(None)

    def close(self) -> None:
        self._drain()


class _Direct:
    """--no-prefetch: read in the playback thread (the first message still before the clock starts)."""

    def __init__(self, messages):
        self._it = iter(messages)
        self._first = None
        self.error = None

    def prime(self) -> None:
        self._first = next(self._it, None)

    def __iter__(self):
        if self._first is not None:
            yield self._first
        yield from self._it

    def close(self) -> None:
        pass


class Progress:
    def __init__(self, period: float, tty: bool):
        self.period_ns = int(period * 1e9)
        self.tty = tty
        self.next = 0
        self.t_start = time.monotonic_ns()

    def show(self, now: int, bag_t: float, total: float, rate: float, paused: bool, count: int, final=False):
        if self.period_ns <= 0 or (now < self.next and not final):
            return
        self.next = now + self.period_ns
        el = max(1e-9, (now - self.t_start) / 1e9)
        state = "PAUSED" if paused else ("max-rate" if rate == 0 or math.isinf(rate) else f"{rate:g}x")
        line = f"[replay] {bag_t:8.3f} / {total:.3f} s  {state:>8}  {count} msgs  ({count / el:.0f} msg/s)"
        if self.tty:
            sys.stderr.write("\r" + line + ("\n" if final else "   "))
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()



BACKPRESSURE_LIMIT_S = 30.0


def _publish_with_backpressure(publish, raw: bytes, should_stop, waits: list) -> bool:
    """Publish; on a keep-all reliable topic whose history is full (a subscriber is behind),
    rmw refuses the sample after its blocking time: wait and retry, so max-rate replay is
    lossless flow control instead of loss. False if it still fails after BACKPRESSURE_LIMIT_S.
    `waits` ([ns in publish, refused attempts]) accumulates where the playback thread waited."""
    deadline = None
    while True:
        try:
            t = time.monotonic_ns()
            publish(raw)
            waits[0] += time.monotonic_ns() - t
            return True
        except Exception as exc:  # noqa: BLE001 - rclpy raises RCLError ("cannot publish data")
            if "cannot publish" not in str(exc):
                raise
            waits[1] += 1
            now = time.monotonic()
            deadline = deadline or now + BACKPRESSURE_LIMIT_S
            if now >= deadline or should_stop():
                return False
            time.sleep(0.002)

def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    args = build_parser().parse_args(strip_ros_args(argv)[1:])
    if args.max_rate:
        args.rate = 0.0
    if args.rate is not None and (args.rate < 0 or math.isnan(args.rate)):
        print(f"replay: error: --rate must be >= 0, got {args.rate}", file=sys.stderr)
        return EXIT_USAGE

    try:
        bag = BagReader(args.bag)
    except BagNotFoundError as exc:
        print(f"replay: error: {exc}", file=sys.stderr)
        return EXIT_NOT_FOUND
    except (BagCorruptError, BagFormatError) as exc:
        print(f"replay: error: bag unreadable: {exc}", file=sys.stderr)
        return EXIT_CORRUPT
    except BagError as exc:
        print(f"replay: error: {exc}", file=sys.stderr)
        return EXIT_CORRUPT
    with bag:
        if args.list:
            print(describe(bag))
            return EXIT_OK
        return _play(args, argv, bag)


def _play(args, argv, bag: BagReader) -> int:
    import rclpy
    from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
    from rcl_interfaces.srv import SetParameters
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import Trigger

    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    state = {"stop": False, "signal": None}
    node = rclpy.create_node(args.node_name)
    log = node.get_logger()
    skipped: list[Skipped] = []
    # The player is the time source: it paces on wall time, even when a shared params file
    # sets use_sim_time for every node (/**).
    if node.get_parameter("use_sim_time").value:
        node.set_parameters([Parameter("use_sim_time", value=False)])

    # ---------------------------------------------------------------- topics & publishers
    selected = select_topics(bag.topics, args.topics, args.exclude_topics)
    if args.topics:
        for pat in args.topics:
            if not select_topics(bag.topics, [pat]):
                skipped.append(Skipped(pat, "requested topic is not in the bag"))
    try:
        overrides = load_qos_overrides(args.qos_profile_overrides_path) if args.qos_profile_overrides_path else {}
    except BagError as exc:
        log.error(str(exc))
        node.destroy_node()
        rclpy.try_shutdown()
        return EXIT_USAGE
    publishers = {}
    raw_publish = {}
    for name in selected:
        info = bag.topics[name]
        if name == "/clock" and args.clock_rate > 0:
            skipped.append(Skipped(name, "recorded /clock replaced by the generated one"))
            continue
        if info.serialization_format not in ("cdr", ""):
            continue  # already listed by the reader
        try:
            cls = import_msg_class(info.msgtype)
        except Exception as exc:  # noqa: BLE001
            skipped.append(Skipped(name, f"unknown message type {info.msgtype} ({exc})"))
            continue
        q = replay_qos(info.qos, args.min_depth)
        if args.reliable_topics and select_topics([name], args.reliable_topics):
            q = apply_qos_override(q, {"reliability": "reliable"})
        for pattern, override in overrides.items():
            if select_topics([name], [pattern]):
                q = apply_qos_override(q, override)
        profile = QoSProfile(
            history=HistoryPolicy.KEEP_ALL if q.history == "keep_all" else HistoryPolicy.KEEP_LAST,
            depth=q.depth,
            reliability=ReliabilityPolicy.BEST_EFFORT if q.reliability == "best_effort" else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if q.latched else DurabilityPolicy.VOLATILE,
        )
        try:
            pub = node.create_publisher(cls, name, profile)
        except Exception as exc:  # noqa: BLE001 - e.g. an invalid topic name
            skipped.append(Skipped(name, f"cannot create publisher: {exc}"))
            continue
        publishers[name] = pub
        # The C-level raw publish: skips Publisher.publish's isinstance checks and handle
        # context manager (about 2x faster per message at max rate).
        inner = getattr(pub, "_Publisher__publisher", None)
        raw_publish[name] = inner.publish_raw if inner is not None and hasattr(inner, "publish_raw") else pub.publish
    for s in skipped + bag.skipped:
        log.warning(f"skipped {s}")
    if not publishers:
        log.error("nothing to play: no readable topic selected")
        node.destroy_node()
        rclpy.try_shutdown()
        return EXIT_CORRUPT

    # ---------------------------------------------------------------- clock, parameter, services
    window = playback_window(bag.start_ns, bag.end_ns, args.start_offset, args.playback_duration)
    end_ns = bag.end_ns if window.stop_ns is None else min(bag.end_ns, window.stop_ns - 1)
    rate_param = node.declare_parameter(
        "rate", 1.0 if args.rate is None else float(args.rate),
        ParameterDescriptor(description="playback rate factor; 0 = max rate",
                            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1000.0)]))
    rate0 = float(args.rate) if args.rate is not None else float(rate_param.value)
    clock = PlaybackClock(window.start_ns, rate=rate0, paused=args.start_paused)

    def on_params(params):
        for prm in params:
            if prm.name == "rate":
                try:
                    value = float(prm.value)
                    clock.set_rate(value)
                except (TypeError, ValueError) as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
                log.info(f"rate set to {value:g}" + (" (max rate)" if value == 0 else ""))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_params)
    if args.rate is not None and rate_param.value != args.rate:
        node.set_parameters([Parameter("rate", value=float(args.rate))])

    def srv_pause(req, res):
        res.success = clock.pause()
        res.message = "paused" if res.success else "already paused"
        return res

    def srv_resume(req, res):
        res.success = clock.resume()
        res.message = "resumed" if res.success else "not paused"
        return res

    def srv_toggle(req, res):
        res.success = True
        res.message = "resumed" if clock.resume() else ("paused" if clock.pause() else "?")
        return res

    def srv_set_rate(req, res):
        prms = [Parameter.from_parameter_msg(p) for p in req.parameters if p.name == "rate"]
        if not prms:
            res.results = [SetParametersResult(successful=False, reason="expected one parameter named 'rate'")]
            return res
        res.results = node.set_parameters(prms[:1])
        return res

    node.create_service(Trigger, "~/pause", srv_pause)
    node.create_service(Trigger, "~/resume", srv_resume)
    node.create_service(Trigger, "~/toggle_paused", srv_toggle)
    node.create_service(SetParameters, "~/set_rate", srv_set_rate)
    clock_pub = None
    if args.clock_rate > 0:
        clock_pub = node.create_publisher(
            Clock, "/clock", QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                        durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST))
    clock_msg = Clock()
    clock_period = int(1e9 / args.clock_rate) if args.clock_rate > 0 else 1 << 62

    def publish_clock(stamp_ns: int) -> None:
        if clock_pub is not None:
            clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(int(stamp_ns), 1_000_000_000)
            clock_pub.publish(clock_msg)

    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spin_thread = threading.Thread(target=_spin, args=(executor, state), daemon=True)
    spin_thread.start()

    def on_signal(signum, _frame):
        if state["stop"]:  # second Ctrl-C: leave now
            os._exit(EXIT_INTERRUPTED)
        state["stop"] = True
        state["signal"] = signum
        clock.wake()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    should_stop = lambda: state["stop"]  # noqa: E731
    # The bag is read in a second thread: hand the GIL over quickly when the playback
    # thread wakes up to publish (default 5 ms would be the timing error).
    sys.setswitchinterval(0.0005)

    tty = sys.stderr.isatty()
    period = args.progress_period if args.progress_period is not None else (0.5 if tty else 5.0)
    progress = Progress(0 if args.quiet else period, tty)
    total_s = (end_ns - window.start_ns) / 1e9
    log.info(f"playing {bag.path} ({len(publishers)} topics, {total_s:.3f} s of bag time, "
             f"rate {'max' if clock.max_rate else f'{clock.rate:g}'}{', paused' if clock.paused else ''})")

    # ---------------------------------------------------------------- wait / delay (publishing /clock)
    def idle(wall_until: int | None, condition=lambda: False, stamp: int = window.start_ns) -> None:
        next_clock = time.monotonic_ns()
        while not state["stop"] and not condition():
            now = time.monotonic_ns()
            if wall_until is not None and now >= wall_until:
                return
            if now >= next_clock:
                publish_clock(stamp)
                next_clock = now + clock_period
            wake = next_clock if wall_until is None else min(next_clock, wall_until)
            time.sleep(max(0.0, min(0.05, (wake - time.monotonic_ns()) / 1e9)))

    waitable = dict(publishers)  # the played topics, and the generated /clock
    if clock_pub is not None:
        waitable["/clock"] = clock_pub
    if args.wait_for_subscribers:
        wanted, ignored = parse_wanted(args.wait_for_subscribers, waitable)
        for spec in ignored:
            log.warning(f"--wait-for-subscribers {spec}: not a played topic, ignored")
        timeout = EXPLICIT_TIMEOUT_S if args.wait_timeout is None else args.wait_timeout
        settle = 0.0
    elif not args.no_wait:
        wanted = default_wanted(publishers)
        timeout = DEFAULT_TIMEOUT_S if args.wait_timeout is None else args.wait_timeout
        settle = DEFAULT_SETTLE_S
    else:
        wanted, timeout, settle = {}, 0.0, 0.0
    if wanted:
        log.info(f"waiting up to {timeout:g} s for subscribers: " + ", ".join(f"{t}:{n}" for t, n in wanted.items()))
        waiter = SubscriberWait(wanted, lambda t: waitable[t].get_subscription_count(), timeout, settle)
        idle(None, waiter.done)
        res = waiter.result()
        if res.missing:
            log.warning(f"too few subscribers after {res.waited_s:.2f} s on {', '.join(res.missing)}; "
                        "playing anyway (what they miss is lost)")
        else:
            log.info(f"subscribers matched after {res.waited_s:.2f} s ({len(wanted)} topics)")
    unheard = sorted(t for t, pub in publishers.items() if t not in wanted and pub.get_subscription_count() == 0)
    if unheard:
        log.info(f"no subscriber (not waited for): {', '.join(unheard)}")
    if args.delay > 0:
        idle(time.monotonic_ns() + int(args.delay * 1e9))
    if args.start_on_stdin and not state["stop"]:
        go, eof = threading.Event(), []

        def read_go() -> None:
            try:
                eof.append(not sys.stdin.readline())
            except (OSError, ValueError):
                eof.append(True)
            go.set()

        threading.Thread(target=read_go, name="start-on-stdin", daemon=True).start()
        t_go = time.monotonic_ns()
        idle(None, go.is_set)
        if eof and eof[0] and not state["stop"]:
            log.error("--start-on-stdin: stdin closed before a start line; not playing")
            state["stop"] = True
        elif go.is_set():
            log.info(f"start line received after {(time.monotonic_ns() - t_go) / 1e9:.2f} s")

    if args.realtime is not None:
        if clock.max_rate:
            log.warning("--realtime ignored at max rate (it would hog a core)")
        else:
            try:
                os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(int(args.realtime)))
                log.info(f"playback thread runs SCHED_RR priority {args.realtime}")
            except (OSError, AttributeError, ValueError) as exc:
                log.warning(f"--realtime: cannot set SCHED_RR ({exc}); continuing with normal scheduling")

    # ---------------------------------------------------------------- the playback loop
    lateness = array("q")  # publish wall time - scheduled wall time (ns), paced messages only
    late_msgs: list = []  # (lateness, index, stamp, topic) of messages more than 1 ms late
    count = 0
    loops = 0
    t_play0 = None
    t_play0_unix = None  # system clock at the first message (to line up with other processes' logs)
    # per topic [ns spent in publish, refused attempts]: with keep-all reliable QoS a slow
    # subscriber shows up here, as the topic the playback thread waited on
    publish_waits: dict[str, list] = {t: [0, 0] for t in publishers}
    monotonic_ns = time.monotonic_ns
    try:
        while not state["stop"]:
            reader = args.reader if not args.no_prefetch else "inline"
            if reader == "auto":  # paced: no GIL-holding decompression in this process
                reader = "thread" if clock.max_rate else "process"
            if reader == "process":
                try:
                    source = ProcessPrefetch(bag.path, list(publishers), None, window.start_ns, window.stop_ns,
                                             should_stop)
                except OSError as exc:
                    log.warning(f"cannot start the bag reader process ({exc}); reading in a thread")
                    reader = "thread"
            if reader != "process":
                messages = bag.messages(list(publishers), None, window.start_ns, window.stop_ns)
                source = Prefetcher(messages, should_stop) if reader == "thread" else _Direct(messages)
            source.prime()  # the first chunk is read before bag time starts running
            clock.jump(window.start_ns)
            if t_play0 is None:
                t_play0 = monotonic_ns()  # playback time excludes opening the bag / the reader
                t_play0_unix = time.time_ns()
            next_house = monotonic_ns()
            for topic, stamp, raw in source:
                if clock.max_rate and not clock.paused:
                    clock.advance(stamp)
                    now = monotonic_ns()
                else:
                    while True:
                        if clock.wait_until(stamp, next_house, should_stop):
                            break
                        if state["stop"]:
                            break
                        now = monotonic_ns()
                        publish_clock(clock.now())
                        progress.show(now, (clock.now() - window.start_ns) / 1e9, total_s, clock.rate, clock.paused, count)
                        next_house = now + clock_period
                    if state["stop"]:
                        break
                    now = monotonic_ns()
                    due = clock.wall_for(stamp)
                    if due is not None:
                        lateness.append(now - due)
                        if now - due > 1_000_000 and len(late_msgs) < 1000:
                            late_msgs.append((now - due, count, stamp, topic))
                if not _publish_with_backpressure(raw_publish[topic], raw, should_stop, publish_waits[topic]):
                    state["dropped"] = state.get("dropped", 0) + 1
                    log.warning(f"{topic}: a subscriber did not take messages for {BACKPRESSURE_LIMIT_S:g} s; "
                                "message dropped")
                count += 1
                if now >= next_house:
                    publish_clock(clock.now())
                    progress.show(now, (stamp - window.start_ns) / 1e9, total_s, clock.rate, clock.paused, count)
                    next_house = now + clock_period
            source.close()
            if source.error is not None:
                raise source.error
            for text in getattr(source, "skipped", []):  # reported by the reader process
                if text not in (str(x) for x in bag.skipped):
                    bag.skipped.append(Skipped("reader", text))
            loops += 1
            if not args.loop:
                break
        elapsed = (monotonic_ns() - (t_play0 or monotonic_ns())) / 1e9
        if not state["stop"]:
            publish_clock(end_ns)
        progress.show(monotonic_ns(), total_s if not state["stop"] else (clock.now() - window.start_ns) / 1e9,
                      total_s, clock.rate, clock.paused, count, final=True)
        # Let reliable subscribers fetch what is still queued before we disappear: at max rate
        # a slow keep-all subscriber can be seconds behind, and what we hold is lost on exit.
        deadline = time.monotonic() + float(args.drain_timeout)
        for pub in publishers.values():
            left = deadline - time.monotonic()
            if left <= 0 or state["stop"]:
                break
            try:
                pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
            except Exception:  # noqa: BLE001 - best effort publishers etc.
                pass
        all_skipped = skipped + bag.skipped
        lat_ms = [x / 1e6 for x in lateness]
        stats = {
            "bag": str(bag.path), "messages": count, "loops": loops, "elapsed_s": elapsed,
            "started_unix_ns": t_play0_unix,
            "msgs_per_s": count / elapsed if elapsed > 0 else float("nan"),
            "bag_seconds": total_s * max(1, loops), "rate": clock.rate,
            "real_time_factor": (total_s * max(1, loops)) / elapsed if elapsed > 0 else float("nan"),
            "timing_error_ms": {"n": len(lat_ms), "p50": percentile(lat_ms, 50), "p99": percentile(lat_ms, 99),
                                "max": max(lat_ms) if lat_ms else float("nan")},
            "latest_messages": [{"late_ms": d / 1e6, "index": i, "bag_time_s": (t - window.start_ns) / 1e9, "topic": tp}
                                for d, i, t, tp in sorted(late_msgs, reverse=True)[:20]],
            "skipped": [str(s) for s in all_skipped], "interrupted": bool(state["stop"]),
            "publish_s": {t: round(w[0] / 1e9, 4) for t, w in sorted(publish_waits.items(), key=lambda kv: -kv[1][0])},
            "publish_refused": {t: w[1] for t, w in publish_waits.items() if w[1]},
        }
        if args.stats_json:
            Path(args.stats_json).write_text(json.dumps(stats, indent=2))
        if all_skipped:
            print("[replay] skipped:\n" + "\n".join(f"  - {s}" for s in all_skipped), file=sys.stderr)
        print(f"[replay] {'interrupted' if state['stop'] else 'done'}: {count} messages in {elapsed:.3f} s "
              f"({stats['msgs_per_s']:.0f} msg/s, {stats['real_time_factor']:.2f}x real time)", file=sys.stderr)
        slow = next(iter(stats["publish_s"].items()), None)
        if clock.max_rate and slow is not None and slow[1] > 0.25 * elapsed:
            print(f"[replay] {slow[1]:.2f} s of it in publish on {slow[0]} (a reliable subscriber that is behind "
                  f"holds the max-rate replay back; --stats-json has every topic)", file=sys.stderr)
        if args.keep_alive and not state["stop"]:
            log.info("playback finished; keeping publishers alive (--keep-alive) until interrupted")
            idle(None, stamp=end_ns)  # /clock stays at the last stamp
            return EXIT_OK
        if state["stop"]:
            return EXIT_INTERRUPTED
        if args.strict and all_skipped:
            return EXIT_STRICT
        return EXIT_OK
    except BagError as exc:
        log.error(f"bag error: {exc}")
        return EXIT_CORRUPT
    finally:
        state["stop"] = True
        spin_thread.join(timeout=2.0)
        executor.shutdown(timeout_sec=1.0)
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001
            pass
        rclpy.try_shutdown()


def _spin(executor, state) -> None:
    try:
        while not state["stop"]:
            executor.spin_once(timeout_sec=0.1)
    except Exception:  # noqa: BLE001 - shutdown races
        pass


if __name__ == "__main__":
    sys.exit(main())
