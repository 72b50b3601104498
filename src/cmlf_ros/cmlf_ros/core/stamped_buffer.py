"""A bounded, stamp-ordered history with 'latest at or before t' lookup (ROS-free).

Nodes receive topics in arrival order, which at max-rate replay is not the stamp
order across topics; looking values up by stamp (the rule the offline dataset
builder uses) keeps node output identical to offline processing.
"""
from __future__ import annotations

import bisect
from typing import Any


class StampedBuffer:
    """Keeps the newest `maxlen` (stamp_ns, value) pairs sorted by stamp."""

    def __init__(self, maxlen: int = 2048):
        if maxlen < 1:
            raise ValueError(f"maxlen must be >= 1, got {maxlen}")
        self.maxlen = int(maxlen)
        self._stamps: list[int] = []
        self._values: list[Any] = []

    def __len__(self) -> int:
        return len(self._stamps)

    def clear(self) -> None:
        self._stamps.clear()
        self._values.clear()

    def add(self, stamp_ns: int, value: Any) -> bool:
        """Insert in stamp order; True if the buffer was full and its oldest entry was evicted."""
        i = bisect.bisect_right(self._stamps, int(stamp_ns))
        self._stamps.insert(i, int(stamp_ns))
        self._values.insert(i, value)
        if len(self._stamps) > self.maxlen:
            del self._stamps[0]
            del self._values[0]
            return True
        return False

    def drop_before(self, t_ns: int) -> int:
        """Forget entries stamped before t_ns; returns how many were dropped."""
        i = bisect.bisect_left(self._stamps, int(t_ns))
        del self._stamps[:i]
        del self._values[:i]
        return i

    def at_or_before(self, t_ns: int) -> tuple[int, Any] | None:
        """(stamp, value) of the latest entry with stamp <= t_ns, None if there is none."""
        i = bisect.bisect_right(self._stamps, int(t_ns))
        return (self._stamps[i - 1], self._values[i - 1]) if i else None

    def latest(self) -> tuple[int, Any] | None:
        return (self._stamps[-1], self._values[-1]) if self._stamps else None
