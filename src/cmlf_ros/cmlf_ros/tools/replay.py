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

import math
import sys

from cmlf_ros.bagio.errors import BagCorruptError, BagError, BagFormatError, BagNotFoundError
from cmlf_ros.bagio.qos import load_qos_overrides
from cmlf_ros.bagio.reader import BagReader
from cmlf_ros.bagio.replay_cli import (
    EXIT_CORRUPT,
    EXIT_NOT_FOUND,
    EXIT_OK,
    EXIT_USAGE,
    build_parser,
    describe,
    strip_ros_args,
)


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
        try:
            overrides = load_qos_overrides(args.qos_profile_overrides_path) if args.qos_profile_overrides_path else {}
        except BagError as exc:
            print(f"replay: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        from cmlf_ros.nodes.replay_node import play   # rclpy only now: bag errors and --list answer faster

        return play(args, argv, bag, overrides)


if __name__ == "__main__":
    sys.exit(main())
