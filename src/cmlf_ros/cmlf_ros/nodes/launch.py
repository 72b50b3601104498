"""Entry points of the node executables: a signal during start-up stops the node quietly.

A node module imports rclpy, numpy, torch or opencv before its ``main`` runs, which takes
seconds on a loaded machine. A SIGINT in that time raised KeyboardInterrupt somewhere inside
an import (a traceback); these entry points import the node module with SIGINT and SIGTERM
set to exit at once (there is nothing to clean up before ``rclpy.init``), then hand the
signals back to their defaults, which ``rclpy.init`` replaces with its own.

    python -m cmlf_ros.nodes.launch superquadric_node --ros-args -p use_sim_time:=true
"""
from __future__ import annotations

import importlib
import os
import signal
import sys

NODES = ("superquadric_node", "mask_projector_node", "tactile_restructurer_node", "filter_node")


def _exit_now(signum: int, _frame) -> None:
    os._exit(128 + signum)   # the shell's code for "stopped by signal N"


def run(module: str, args: list[str] | None = None) -> int:
    """Import ``cmlf_ros.nodes.<module>``, run its ``main(args)`` and exit the process with its
    code (130 on a Ctrl-C between the imports and ``rclpy.init``)."""
    previous = {s: signal.signal(s, _exit_now) for s in (signal.SIGINT, signal.SIGTERM)}
    node_module = importlib.import_module(f"cmlf_ros.nodes.{module}")
    for s, handler in previous.items():
        signal.signal(s, handler)
    try:
        code = int(node_module.main(args) or 0)
    except KeyboardInterrupt:   # between the imports and rclpy.init
        code = 130
    # The node is destroyed and rclpy shut down: skip the interpreter's teardown. Unloading
    # torch and the DDS libraries made the idle filter take 1.1-1.3 s from SIGINT to exit
    # (0.04-0.08 s without; the node's own shutdown is 6 ms). Nothing of a node needs
    # finalising beyond its output.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def superquadric_node() -> int:
    return run("superquadric_node")


def mask_projector_node() -> int:
    return run("mask_projector_node")


def tactile_restructurer_node() -> int:
    return run("tactile_restructurer_node")


def filter_node() -> int:
    return run("filter_node")


if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in NODES:
        print(f"usage: python -m cmlf_ros.nodes.launch {{{','.join(NODES)}}} [--ros-args ...]", file=sys.stderr)
        sys.exit(2)
    sys.exit(run(sys.argv[1], sys.argv[2:]))
