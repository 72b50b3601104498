"""record: a small rosbag2 recorder (MCAP by default) for chosen topics.

    ros2 run cmlf_ros record -o OUTPUT [--topics /object_properties ...]
        [--storage mcap|sqlite3] [--compression none|zstd] [--overwrite] [--ros-args ...]

* Waits for each topic to appear in the graph (it may come up late), then subscribes
  with a raw subscription (no deserialisation) whose QoS matches the publishers
  (reliable unless one publisher is best effort, transient local when all are) and
  writes the received CDR bytes with rosbags' Writer (bag version 9).
* Each connection stores the offered QoS profiles of the publishers and the full
  message definition (from the rosbags Jazzy typestore with cmlf_msgs registered, or
  from ``share/<pkg>/msg/<Name>.msg`` of an installed package), so the bag reads
  back in rosbags, in the ``mcap`` tools and in ``ros2 bag``.
* The log time of a message is the node clock at reception: sim time when the node
  runs with ``use_sim_time:=true`` (messages that arrive before the first ``/clock`` are
  held back and stamped with it), wall time otherwise.
* Stops on SIGINT/SIGTERM, closes the bag (metadata written) and exits 0.

Exit codes: 0 closed cleanly, 1 error (e.g. cannot write the output), 2 usage.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
import time
from pathlib import Path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="record", description="Record topics to a rosbag2 bag (MCAP).")
    p.add_argument("-o", "--output", required=True, help="bag directory to create (must not exist unless --overwrite)")
    p.add_argument("--topics", nargs="+", default=["/object_properties"], metavar="T",
                   help="topics to record (default /object_properties)")
    p.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    p.add_argument("--compression", choices=["none", "zstd"], default="none",
                   help="zstd: compress the storage (MCAP chunks)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing bag directory at OUTPUT")
    p.add_argument("--depth", type=int, default=1000, help="subscription keep-last depth (default 1000)")
    p.add_argument("--node-name", default="record")
    return p


def _to_rosbags_qos(profile):
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def dur(d):
        ns = int(getattr(d, "nanoseconds", 0) or 0)
        if ns >= 2**63 - 1 or ns < 0:  # "infinite"
            return QosTime(0x7FFFFFFF, 0xFFFFFFFF)
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)

    def enum(cls, v):
        try:
            return cls(int(v))
        except (ValueError, TypeError):
            return cls(0)

    return Qos(
        enum(QosHistory, profile.history), int(profile.depth or 0), enum(QosReliability, profile.reliability),
        enum(QosDurability, profile.durability), dur(profile.deadline), dur(profile.lifespan),
        enum(QosLiveliness, profile.liveliness), dur(profile.liveliness_lease_duration),
        bool(profile.avoid_ros_namespace_conventions),
    )


def _ensure_type(store, msgtype: str) -> bool:
    """Make sure `msgtype` (and what it uses) is in the typestore; look for an installed
    .msg under share/<pkg>/msg of AMENT_PREFIX_PATH. False if unknown."""
    from rosbags.typesys import get_types_from_msg

    if msgtype in store.fielddefs:
        return True
    pkg, _, name = msgtype.split("/")
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        f = Path(prefix) / "share" / pkg / "msg" / f"{name}.msg"
        if f.is_file():
            try:
                store.register(get_types_from_msg(f.read_text(), msgtype))
                store.generate_msgdef(msgtype, ros_version=2)  # fails if a dependency is unknown
                return True
            except Exception:  # noqa: BLE001
                return False
    return False


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    from rclpy.utilities import remove_ros_args

    args = build_parser().parse_args(remove_ros_args(argv)[1:])
    out = Path(args.output)
    if out.exists():
        if not args.overwrite:
            print(f"record: error: output {out} exists (use --overwrite)", file=sys.stderr)
            return 1
        if out.is_dir() and ((out / "metadata.yaml").exists() or not any(out.iterdir())):
            shutil.rmtree(out)
        else:
            print(f"record: error: refusing to overwrite {out}: not a rosbag2 directory", file=sys.stderr)
            return 1
    out.parent.mkdir(parents=True, exist_ok=True)

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    from cmlf_ros.bagio.typestore import typestore
    from cmlf_ros.bagio.msg_types import import_msg_class

    store = typestore()
    writer = Writer(out, version=9,
                    storage_plugin=StoragePlugin.MCAP if args.storage == "mcap" else StoragePlugin.SQLITE3)
    if args.compression == "zstd":
        writer.set_compression(CompressionMode.STORAGE if args.storage == "mcap" else CompressionMode.MESSAGE,
                               CompressionFormat.ZSTD)
    try:
        writer.open()
    except Exception as exc:  # noqa: BLE001
        print(f"record: error: cannot create {out}: {exc}", file=sys.stderr)
        return 1

    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(args.node_name)
    log = node.get_logger()
    clock = node.get_clock()
    stop = [False]
    counts: dict[str, int] = {}
    subs = {}
    given_up: set[str] = set()
    wanted = [node.resolve_topic_name(t) if hasattr(node, "resolve_topic_name") else t for t in args.topics]

    sim_time = bool(node.get_parameter("use_sim_time").value)
    pending: list = []  # sim time, no /clock yet: held back, stamped with the first clock value

    def flush_pending(t: int) -> None:
        for conn, topic, raw in pending:
            writer.write(conn, t, raw)
            counts[topic] += 1
        pending.clear()

    def make_cb(conn, topic):
        write = writer.write

        def cb(raw):
            t = clock.now().nanoseconds
            if t <= 0:
                if sim_time and len(pending) < 100_000:
                    pending.append((conn, topic, raw))
                    return
                t = time.time_ns()
            if pending:
                flush_pending(t)
            write(conn, t, raw)
            counts[topic] += 1
        return cb

    sim_started = [False]

    def discover():
        if sim_time and not sim_started[0]:
            t = clock.now().nanoseconds
            if t > 0:
                sim_started[0] = True
                log.info(f"sim time from /clock: {t / 1e9:.3f} s")
                if pending:
                    flush_pending(t)
        for topic in wanted:
            if topic in subs or topic in given_up:
                continue
            infos = node.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            msgtype = infos[0].topic_type
            try:
                cls = import_msg_class(msgtype)
                known = _ensure_type(store, msgtype)
            except Exception as exc:  # noqa: BLE001
                log.error(f"{topic}: cannot record type {msgtype}: {exc}")
                given_up.add(topic)
                continue
            if not known:
                log.error(f"{topic}: no message definition for {msgtype}; not recorded")
                given_up.add(topic)
                continue
            profiles = [i.qos_profile for i in infos]
            reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in profiles)
            latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=args.depth,
                             reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
            conn = writer.add_connection(topic, msgtype, typestore=store,
                                         offered_qos_profiles=[_to_rosbags_qos(p) for p in profiles])
            counts[topic] = 0
            subs[topic] = node.create_subscription(cls, topic, make_cb(conn, topic), qos, raw=True)
            log.info(f"recording {topic} [{msgtype}] ({'reliable' if reliable else 'best effort'}"
                     f"{', transient local' if latched else ''})")

    def on_signal(signum, _frame):
        stop[0] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    # steady clock: a node-clock timer would stop with the replayed /clock (use_sim_time)
    from rclpy.clock import Clock, ClockType
    node.create_timer(0.2, discover, clock=Clock(clock_type=ClockType.STEADY_TIME))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    discover()
    log.info(f"recording {', '.join(wanted)} to {out}")
    rc = 0
    try:
        while not stop[0]:
            executor.spin_once(timeout_sec=0.1)
        # drain what already arrived
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
    except Exception as exc:  # noqa: BLE001
        log.error(f"recording failed: {exc}")
        rc = 1
    finally:
        if pending:
            t = clock.now().nanoseconds
            if t <= 0:
                log.warning(f"use_sim_time but no /clock received: {len(pending)} messages stamped with wall time")
                t = time.time_ns()
            flush_pending(t)
        try:
            writer.close()
        except Exception as exc:  # noqa: BLE001
            print(f"record: error: closing {out} failed: {exc}", file=sys.stderr)
            rc = 1
        summary = ", ".join(f"{t}: {n}" for t, n in counts.items()) or "no topic seen"
        print(f"[record] wrote {sum(counts.values())} messages to {out} ({summary})", file=sys.stderr)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
