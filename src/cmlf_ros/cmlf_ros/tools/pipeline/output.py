"""The pipeline's own lines (``[pipeline] ...``) and its children's, one writer at a time."""
from __future__ import annotations

import sys
import threading

__all__ = ["print_lock", "say"]

print_lock = threading.Lock()


def say(msg: str) -> None:
    with print_lock:
        sys.stdout.write(f"[pipeline] {msg}\n")
        sys.stdout.flush()
