"""The replay's command line (ROS-free): its options, its exit codes, and ``--list``.

Parsing needs no rclpy, so that a bag error or ``--list`` answers before ROS starts.
"""
from __future__ import annotations

import argparse

from .reader import BagReader

__all__ = ["EXIT_CORRUPT", "EXIT_ERROR", "EXIT_INTERRUPTED", "EXIT_NOT_FOUND", "EXIT_OK", "EXIT_STRICT",
           "EXIT_USAGE", "build_parser", "describe", "strip_ros_args"]

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_NOT_FOUND, EXIT_CORRUPT, EXIT_STRICT, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 5, 130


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
