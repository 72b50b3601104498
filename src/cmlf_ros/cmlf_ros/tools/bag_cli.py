"""How the offline tools answer bag problems: one line naming the file and the problem, and
the replay's exit codes (3 not found, 4 unreadable, damaged or an incomplete episode)."""
from __future__ import annotations

import sys

from ..bagio.errors import BagError, EpisodeBagError, exit_code

__all__ = ["BAG_PROBLEMS", "bag_problem", "warn"]

# What a tool catches around reading a bag: everything here is the bag's fault, not a bug.
BAG_PROBLEMS = (BagError, EpisodeBagError)


def bag_problem(prog: str, exc: BaseException) -> int:
    """Print ``prog: error: <message>`` on stderr and return the exit code for `exc`."""
    print(f"{prog}: error: {exc}", file=sys.stderr)
    return exit_code(exc)


def warn(prog: str, text: str) -> None:
    """One warning line on stderr."""
    print(f"{prog}: warning: {text}", file=sys.stderr)
