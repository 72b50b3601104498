"""Deterministic, fully populated cmlf_msgs instances for wire-format tests.

Every field gets a non-default value derived from its path and a seed, so a
field lost or swapped in transit shows up as a mismatch naming that field.
"""
from __future__ import annotations

import importlib
import zlib
from typing import Any

import numpy as np
from rosidl_parser.definition import (
    AbstractNestedType,
    AbstractSequence,
    AbstractString,
    Array,
    BasicType,
    NamespacedType,
)

CMLF_TYPES = (
    "PillarState",
    "TactileSensorState",
    "TactileObservation",
    "VisualObservation",
    "InteractionAction",
    "Superquadric",
    "PropertyEstimate",
    "ObjectProperties",
)

_INT_RANGES = {
    "int8": (-100, 100), "uint8": (1, 200), "int16": (-3000, 3000), "uint16": (1, 60000),
    "int32": (-10**6, 10**6), "uint32": (1, 10**6), "int64": (-10**9, 10**9), "uint64": (1, 10**9),
    "octet": (1, 250), "char": (1, 120),
}


def msg_class(package: str, name: str) -> type:
    return getattr(importlib.import_module(f"{package}.msg"), name)


def _rng(path: str, seed: int) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(f"{seed}:{path}".encode()))


def _basic(typename: str, rng: np.random.Generator) -> Any:
    if typename == "boolean":
        return True
    if typename in ("float", "double"):
        # exactly representable in float32 so float32 fields compare equal after a round trip
        return float(np.float32(rng.uniform(-100, 100)))
    lo, hi = _INT_RANGES[typename]
    return int(rng.integers(lo, hi))


def _value(slot: Any, path: str, seed: int) -> Any:
    rng = _rng(path, seed)
    if isinstance(slot, BasicType):
        return _basic(slot.typename, rng)
    if isinstance(slot, AbstractString):
        return f"v{seed}-{path}"[:20] if getattr(slot, "has_maximum_size", lambda: False)() else f"v{seed}-{path}"
    if isinstance(slot, NamespacedType):
        return fill(msg_class(slot.namespaces[0], slot.name), seed, path)
    if isinstance(slot, AbstractNestedType):
        n = slot.size if isinstance(slot, Array) else (2 + int(rng.integers(0, 3)))
        if isinstance(slot, AbstractSequence) and getattr(slot, "maximum_size", None):
            n = min(n, slot.maximum_size)
        values = [_value(slot.value_type, f"{path}[{i}]", seed) for i in range(n)]
        if isinstance(slot.value_type, BasicType) and slot.value_type.typename in ("float", "double"):
            dtype = np.float32 if slot.value_type.typename == "float" else np.float64
            return np.array(values, dtype=dtype)
        if isinstance(slot.value_type, BasicType) and slot.value_type.typename in _INT_RANGES:
            if slot.value_type.typename in ("octet", "char"):
                return bytes(values) if slot.value_type.typename == "octet" else values
            return np.array(values, dtype=np.dtype(slot.value_type.typename))
        return values
    raise TypeError(f"unsupported slot type {slot!r} at {path}")


def fill(cls: type, seed: int = 1, path: str = "") -> Any:
    """A `cls` instance with every field set to a non-default value."""
    msg = cls()
    for (field, _), slot in zip(cls.get_fields_and_field_types().items(), cls.SLOT_TYPES):
        value = _value(slot, f"{path}.{field}" if path else field, seed)
        if isinstance(value, bytes) and isinstance(getattr(msg, field), list):
            value = [bytes([b]) for b in value]
        setattr(msg, field, value)
    return msg


def diff(expected: Any, actual: Any, path: str = "") -> list[str]:
    """Field paths whose values differ (empty when equal)."""
    if hasattr(expected, "get_fields_and_field_types"):
        out: list[str] = []
        for field in expected.get_fields_and_field_types():
            out += diff(getattr(expected, field), getattr(actual, field), f"{path}.{field}" if path else field)
        return out
    if isinstance(expected, (list, tuple)) or isinstance(expected, np.ndarray):
        if len(expected) != len(actual):
            return [f"{path} (length {len(expected)} != {len(actual)})"]
        out = []
        for i, (e, a) in enumerate(zip(expected, actual)):
            out += diff(e, a, f"{path}[{i}]")
        return out
    return [] if expected == actual else [f"{path} ({expected!r} != {actual!r})"]
