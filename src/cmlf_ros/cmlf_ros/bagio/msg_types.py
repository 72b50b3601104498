"""The generated Python message class for a ROS type name, without rosidl_runtime_py (used by
the replay, the recorder and the pipeline's graph watch to make raw publishers and
subscriptions of any recorded type)."""
from __future__ import annotations

import importlib

__all__ = ["import_msg_class"]


def import_msg_class(msgtype: str) -> type:
    """The class for 'pkg/msg/Name' (or 'pkg/Name'); ImportError when no package here has it."""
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
