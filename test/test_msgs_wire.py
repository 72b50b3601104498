"""cmlf_msgs on the wire: DDS between processes, and rosbags <-> rclpy CDR agreement."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from rclpy.serialization import deserialize_message, serialize_message

HELPERS = Path(__file__).parent / "helpers"
sys.path.insert(0, str(HELPERS))
from msg_fill import CMLF_TYPES, diff, fill, msg_class  # noqa: E402

from cmlf_ros.bagio.typestore import typestore  # noqa: E402
from cmlf_ros.core import phases  # noqa: E402


def test_every_type_crosses_dds_between_processes():
    pub = subprocess.Popen([sys.executable, str(HELPERS / "msg_exchange.py"), "pub", "7"])
    try:
        out = subprocess.run([sys.executable, str(HELPERS / "msg_exchange.py"), "sub", "7"],
                             capture_output=True, text=True, timeout=60)
    finally:
        pub.terminate()
        pub.wait(timeout=10)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert sorted(report) == sorted(CMLF_TYPES)
    assert report == {n: [] for n in CMLF_TYPES}, report


def to_rosbags(msg, store):
    """Convert an rclpy message into the equivalent rosbags dataclass instance."""
    typename = type(msg).__module__.split(".")[0] + "/msg/" + type(msg).__name__
    cls = store.types[typename]
    kwargs = {"__msgtype__": typename} if "__msgtype__" in cls.__dataclass_fields__ else {}
    for field in msg.get_fields_and_field_types():
        value = getattr(msg, field)
        if hasattr(value, "get_fields_and_field_types"):
            value = to_rosbags(value, store)
        elif isinstance(value, list) and value and hasattr(value[0], "get_fields_and_field_types"):
            value = [to_rosbags(v, store) for v in value]
        elif hasattr(value, "typecode") or type(value).__name__ == "ndarray":
            import numpy as np
            value = np.asarray(value)
        kwargs[field] = value
    kwargs.pop("__msgtype__", None)
    return cls(**kwargs)


def from_rosbags(obj, cls):
    """Convert a rosbags dataclass instance into an rclpy message of class `cls`."""
    msg = cls()
    for (field, _), slot in zip(cls.get_fields_and_field_types().items(), cls.SLOT_TYPES):
        value = getattr(obj, field)
        current = getattr(msg, field)
        if hasattr(current, "get_fields_and_field_types"):
            value = from_rosbags(value, type(current))
        elif isinstance(value, list) and value and hasattr(value[0], "__dataclass_fields__"):
            inner = msg_class(slot.value_type.namespaces[0], slot.value_type.name)
            value = [from_rosbags(v, inner) for v in value]
        setattr(msg, field, value)
    return msg


@pytest.mark.parametrize("name", CMLF_TYPES)
def test_rosbags_serialization_matches_rclpy(name):
    store = typestore()
    cls = msg_class("cmlf_msgs", name)
    msg = fill(cls, seed=3)
    # rosbags -> rclpy
    raw = store.serialize_cdr(to_rosbags(msg, store), f"cmlf_msgs/msg/{name}")
    back = deserialize_message(bytes(raw), cls)
    assert diff(msg, back) == []
    # rclpy -> rosbags (rclpy may leave garbage in alignment padding, so compare values, not bytes)
    wire = serialize_message(msg)
    decoded = store.deserialize_cdr(wire, f"cmlf_msgs/msg/{name}")
    assert diff(msg, from_rosbags(decoded, cls)) == []


def test_typestore_lists_every_cmlf_type_with_definition_from_msg_files():
    store = typestore()
    names = {k.split("/")[-1] for k in store.types if k.startswith("cmlf_msgs/")}
    assert names == set(CMLF_TYPES)
    # constants survive registration (InteractionAction phases)
    action = store.types["cmlf_msgs/msg/InteractionAction"]
    assert (action.IDLE, action.PALPATION, action.ROTATE, action.PLACE) == (0, 1, 4, 5)
    # the ROS-free phase constants of core are the message's
    for i, name in enumerate(phases.PHASE_NAMES):
        assert getattr(action, name) == getattr(phases, name) == i
