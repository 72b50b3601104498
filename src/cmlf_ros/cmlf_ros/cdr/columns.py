"""Columns of serialized messages of any type, from its definition, in a few numpy calls (ROS-free).

A sensor driver's messages keep one layout from message to message: the same string lengths
and sequence counts, so every primitive field sits at the same byte offset. :func:`layout`
walks the type's definition (a rosbags typestore's ``fielddefs``) over one serialized
message (XCDR1 little endian) and returns the offset of every primitive leaf
(``"pillars.3.fx"``) and of every length prefix; :func:`columns` reads all messages that share
the layout with strided views (a few ms for 40 k messages where message objects take
seconds). Messages whose length prefixes differ from the first one of their size are
returned as not decoded, for the caller's slow path.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .reader import ENCAPSULATION_BYTES, CdrError

__all__ = ["Layout", "columns", "layout"]

_PRIM = {"bool": "u1", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1", "int16": "<i2", "uint16": "<u2",
         "int32": "<i4", "uint32": "<u4", "int64": "<i8", "uint64": "<u8", "float32": "<f4", "float64": "<f8"}
BASE, NAME, ARRAY, SEQUENCE = 1, 2, 3, 4   # rosbags Nodetype values


@dataclass(frozen=True)
class Layout:
    """Absolute offsets (encapsulation header included) of one message's primitive leaves
    (name -> (offset, numpy dtype)) and of its length prefixes ((offset, value), u32)."""

    leaves: dict[str, tuple[int, str]]
    prefixes: tuple[tuple[int, int], ...]
    size: int


def layout(fielddefs, msgtype: str, raw: bytes) -> Layout:
    """The layout of `raw`, a serialized `msgtype`; CdrError when it is not little-endian XCDR1
    or ends before its definition does."""
    if len(raw) < ENCAPSULATION_BYTES or raw[0] != 0 or raw[1] != 1:
        raise CdrError(f"not little-endian CDR ({bytes(raw[:2]).hex()}, expected 0001)")
    E, n = ENCAPSULATION_BYTES, len(raw)
    leaves: dict[str, tuple[int, str]] = {}
    prefixes: list[tuple[int, int]] = []
    pos = 0          # payload offset (alignment is relative to the payload)

    def u32() -> int:
        nonlocal pos
        pos = (pos + 3) // 4 * 4
        if E + pos + 4 > n:
            raise CdrError(f"message ends at {n} B inside a length prefix")
        v = int.from_bytes(raw[E + pos:E + pos + 4], "little")
        prefixes.append((E + pos, v))
        pos += 4
        return v

    def base(t: str, name: str) -> None:
        nonlocal pos
        if t == "string":
            length = u32()     # (not `pos += u32()`: that would add to pos as it was before the prefix)
            pos += length
        elif t in _PRIM:
            size = np.dtype(_PRIM[t]).itemsize
            pos = (pos + size - 1) // size * size
            leaves[name] = (E + pos, _PRIM[t])
            pos += size
        else:
            raise CdrError(f"field {name}: type {t} not supported")
        if E + pos > n:
            raise CdrError(f"message ends at {n} B inside field {name}")

    def element(desc, name: str) -> None:
        kind, arg = desc
        if kind == BASE:
            base(arg[0], name)
        elif kind == NAME:
            walk(arg, name + ".")
        else:
            raise CdrError(f"field {name}: nested arrays not supported")

    def walk(typename: str, prefix: str) -> None:
        for fname, (kind, arg) in fielddefs[typename][1]:
            name = prefix + fname
            if kind in (BASE, NAME):
                element((kind, arg), name)
            elif kind == ARRAY:
                inner, count = arg
                for i in range(count):
                    element(inner, f"{name}.{i}")
            elif kind == SEQUENCE:
                inner, _ = arg
                for i in range(u32()):
                    element(inner, f"{name}.{i}")

    walk(msgtype, "")
    return Layout(leaves, tuple(prefixes), E + pos)


def columns(fielddefs, msgtype: str, raws: list[bytes]) -> tuple[dict[str, np.ndarray], np.ndarray, list[Layout]]:
    """(leaf name -> (N,) column, layout index (N,) int64, the layouts met) for `raws` in order.

    Messages are grouped by size; a group takes the layout of its first message, and a message
    whose length prefixes differ from it (another string length, another pillar count) is not
    decoded (layout index -1; its columns hold 0), nor is one whose layout fails. A leaf that
    only some layouts have is 0 where a layout lacks it."""
    N = len(raws)
    lengths = np.fromiter((len(r) for r in raws), np.int64, N)
    which = np.full(N, -1, np.int64)
    cols: dict[str, np.ndarray] = {}
    layouts: list[Layout] = []
    for L in np.unique(lengths):
        idx = np.flatnonzero(lengths == L)
        try:
            lay = layout(fielddefs, msgtype, raws[idx[0]])
        except (CdrError, KeyError):
            continue
        layouts.append(lay)
        k = len(layouts) - 1
        buf = b"".join(raws[i] for i in idx)
        m, L = idx.size, int(L)
        ok = np.ones(m, bool)
        for off, val in lay.prefixes:
            ok &= np.ndarray((m,), "<u4", buf, off, (L,)) == val
        rows = idx[ok]
        which[rows] = k
        for name, (off, dt) in lay.leaves.items():
            col = cols.get(name)
            if col is None:
                col = cols[name] = np.zeros(N, dt)
            col[rows] = np.ndarray((m,), dt, buf, off, (L,))[ok]
    return cols, which, layouts
