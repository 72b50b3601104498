"""The wire format between the bag reader process and the replay (:mod:`.prefetch`), ROS-free.

A frame is ``kind (1 byte) + u32 body length (LE) + body``:

* kind ``B``, a batch of messages: ``u32 n + u16[n] topic index + i64[n] log time (ns) +
  u32[n] payload size + the n payloads``;
* kind ``C``, a control message: JSON ``[what, value]``. The reader sends
  ``["topics", [name, ...]]`` first (a batch's topic index refers to it),
  ``["end", [skipped, ...]]`` last, or ``["error", text]`` instead.

:func:`write_frame` / :func:`read_frame` move frames, :func:`encode_batch` /
:func:`decode_batch` and :func:`encode_control` / :func:`decode_control` make and read their
bodies: the one place where the format is written down.
"""
from __future__ import annotations

import json
import struct
from array import array
from collections.abc import Callable, Sequence
from typing import Any, BinaryIO

__all__ = ["BATCH", "CONTROL", "decode_batch", "decode_control", "encode_batch", "encode_control",
           "read_frame", "write_frame"]

BATCH, CONTROL = b"B", b"C"
_HEAD = struct.Struct("<cI")
_COUNT = struct.Struct("<I")


def write_frame(out: BinaryIO, kind: bytes, body: bytes) -> None:
    """Write one frame (the body is not copied)."""
    out.write(_HEAD.pack(kind, len(body)))
    out.write(body)


def read_frame(read: Callable[[int], bytes]) -> tuple[bytes, bytes]:
    """(kind, body) of the next frame; `read(n)` returns exactly n bytes or raises EOFError."""
    kind, size = _HEAD.unpack(read(_HEAD.size))
    return kind, read(size)


def encode_batch(messages: Sequence[tuple[int, int, bytes]]) -> bytes:
    """Body of a batch frame from ``(topic index, log time ns, payload)`` tuples."""
    index = array("H", [m[0] for m in messages])
    stamps = array("q", [m[1] for m in messages])
    sizes = array("I", [len(m[2]) for m in messages])
    return b"".join([_COUNT.pack(len(messages)), index.tobytes(), stamps.tobytes(), sizes.tobytes(),
                     *(m[2] for m in messages)])


def decode_batch(body: bytes, names: Sequence[str]) -> list[tuple[str, int, bytes]]:
    """``(topic, log time ns, payload)`` of a batch body; `names` from the ``topics`` control
    message. ValueError (or IndexError) when the body does not hold what it says."""
    (n,) = _COUNT.unpack_from(body, 0)
    o = _COUNT.size
    index, stamps, sizes = array("H"), array("q"), array("I")
    for arr in (index, stamps, sizes):
        end = o + arr.itemsize * n
        if end > len(body):
            raise ValueError(f"batch of {n} messages cut short at byte {len(body)}")
        arr.frombytes(body[o:end])
        o = end
    if o + sum(sizes) != len(body):
        raise ValueError(f"batch payloads take {len(body) - o} bytes, their sizes say {sum(sizes)}")
    out = []
    for i in range(n):
        out.append((names[index[i]], stamps[i], body[o:o + sizes[i]]))
        o += sizes[i]
    return out


def encode_control(what: str, value: Any) -> bytes:
    """Body of a control frame."""
    return json.dumps([what, value]).encode()


def decode_control(body: bytes) -> tuple[str, Any]:
    """(what, value) of a control body."""
    what, value = json.loads(body)
    return what, value
