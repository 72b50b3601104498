"""How the offline tools read bags and answer bag problems: the options that say how a rig's bag
carries what the suite reads (the gripper's width joints), one line naming the file and the
problem, and the replay's exit codes (3 not found, 4 unreadable, damaged or an incomplete episode)."""
from __future__ import annotations

import argparse
import sys

from ..bagio.errors import BagError, EpisodeBagError, exit_code
from ..core.width_joint import WIDTH_JOINT, WidthJoint

__all__ = ["BAG_PROBLEMS", "add_width_joint_args", "bag_problem", "warn", "width_joint_from", "width_joint_of"]

# What a tool catches around reading a bag: everything here is the bag's fault, not a bug.
BAG_PROBLEMS = (BagError, EpisodeBagError)


def bag_problem(prog: str, exc: BaseException) -> int:
    """Print ``prog: error: <message>`` on stderr and return the exit code for `exc`."""
    print(f"{prog}: error: {exc}", file=sys.stderr)
    return exit_code(exc)


def warn(prog: str, text: str) -> None:
    """One warning line on stderr."""
    print(f"{prog}: warning: {text}", file=sys.stderr)


def add_width_joint_args(ap: argparse.ArgumentParser) -> None:
    """--width-joints / --width-scale / --width-offset: how /gripper/joint_states carries the finger
    opening (core/width_joint.py; the nodes' width_joints, width_scale, width_offset_m)."""
    ap.add_argument("--width-joints", nargs="+", metavar="JOINT", default=[WIDTH_JOINT],
                    help="joints of /gripper/joint_states whose positions sum to the finger opening "
                         f"(default: {WIDTH_JOINT}; a Franka Hand: panda_finger_joint1 panda_finger_joint2)")
    ap.add_argument("--width-scale", type=float, default=1.0,
                    help="m per unit of the summed width-joint positions (default 1)")
    ap.add_argument("--width-offset", type=float, default=0.0, metavar="M",
                    help="finger opening (m) where the width joints read 0 (default 0)")


def width_joint_from(args: argparse.Namespace) -> WidthJoint:
    """The WidthJoint of :func:`add_width_joint_args`' options; ValueError naming them."""
    try:
        return WidthJoint(tuple(args.width_joints), float(args.width_scale), float(args.width_offset))
    except ValueError as e:
        raise ValueError(f"--width-joints / --width-scale / --width-offset: {e}") from None


def width_joint_of(prog: str, args: argparse.Namespace) -> WidthJoint | None:
    """:func:`width_joint_from`, or None after printing its error as one line."""
    try:
        return width_joint_from(args)
    except ValueError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return None
