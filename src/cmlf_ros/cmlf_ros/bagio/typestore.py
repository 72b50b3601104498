"""A rosbags typestore for ROS 2 Jazzy with the cmlf_msgs types registered.

The cmlf_msgs definitions are read from the package's own ``.msg`` files, so the
bag tools and the generated rclpy classes share one source of truth. They are
looked up in every ``share/cmlf_msgs/msg`` on ``AMENT_PREFIX_PATH`` (an installed
workspace) and then in the source tree (``src/cmlf_msgs/msg``).
"""
from __future__ import annotations

import functools
import os
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

PACKAGE = "cmlf_msgs"
_SOURCE_MSG_DIR = Path(__file__).resolve().parents[3] / PACKAGE / "msg"


def msg_dir() -> Path:
    """Directory holding cmlf_msgs/*.msg: an installed share/ first, the source tree second."""
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        candidate = Path(prefix) / "share" / PACKAGE / "msg"
        if candidate.is_dir():
            return candidate
    if _SOURCE_MSG_DIR.is_dir():
        return _SOURCE_MSG_DIR
    raise FileNotFoundError(
        f"cmlf_msgs .msg files not found: looked in share/{PACKAGE}/msg of every "
        f"AMENT_PREFIX_PATH entry and in {_SOURCE_MSG_DIR}; build the workspace and "
        "source install/setup.bash (or tools/env.sh)"
    )


def cmlf_msg_definitions() -> dict[str, str]:
    """Map 'cmlf_msgs/msg/Name' -> .msg text for every message of the package."""
    folder = msg_dir()
    defs = {f"{PACKAGE}/msg/{p.stem}": p.read_text() for p in sorted(folder.glob("*.msg"))}
    if not defs:
        raise FileNotFoundError(f"no .msg files in {folder}")
    return defs


@functools.lru_cache(maxsize=1)
def typestore() -> Typestore:
    """The ROS 2 Jazzy typestore with all cmlf_msgs types registered (cached)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for name, text in cmlf_msg_definitions().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store
