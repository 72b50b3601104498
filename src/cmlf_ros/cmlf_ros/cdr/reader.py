"""Cheap readers for the serialized (CDR) messages of the nodes' high-rate inputs (ROS-free).

A typed rclpy subscription deserializes every message into Python objects, including a
copy of every image's pixel array, whether or not the node ever uses the message. At
max-rate replay the nodes receive ~1 k images and ~4 k poses per episode but use one
image per step, so they subscribe raw and read only what they need on arrival: the
header, the image geometry and encoding, or a pose's 7 numbers. The full typed message
of a frame is deserialized (``rclpy.serialization.deserialize_message``) only when a step
uses it.

Layout: XCDR1 (plain CDR), little endian (encapsulation id 0x0001), alignment relative to
the payload after the 4-byte encapsulation header. Every reader raises ``CdrError``, with
what it expected, on a message that is truncated, big endian or otherwise unreadable.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

__all__ = ["ENCAPSULATION_BYTES", "CdrError", "CdrReader", "ImageHeader", "compressed_image_header", "image_header",
           "pose_stamped", "read_header"]

ENCAPSULATION_BYTES = 4
_U32 = struct.Struct("<I")
_I32U32 = struct.Struct("<iI")
_POSE = struct.Struct("<7d")


class CdrError(ValueError):
    """A serialized message that cannot be read (truncated, big endian, bad string)."""


class CdrReader:
    """Sequential reader over one serialized message (offsets relative to the payload)."""

    __slots__ = ("raw", "pos")

    def __init__(self, raw: bytes, what: str = "message"):
        if len(raw) < ENCAPSULATION_BYTES + 12:
            raise CdrError(f"{what}: {len(raw)} bytes, too short for a CDR message with a header")
        if raw[0] != 0 or raw[1] != 1:
            raise CdrError(f"{what}: encapsulation {raw[0]:#04x}{raw[1]:02x}, expected 0x0001 (CDR little endian)")
        self.raw = raw
        self.pos = 0

    def _need(self, n: int) -> int:
        start = ENCAPSULATION_BYTES + self.pos
        if start + n > len(self.raw):
            raise CdrError(f"truncated: needs {start + n} bytes, has {len(self.raw)}")
        return start

    def align(self, n: int) -> None:
        self.pos = (self.pos + n - 1) // n * n

    def u8(self) -> int:
        v = self.raw[self._need(1)]
        self.pos += 1
        return v

    def u32(self) -> int:
        self.align(4)
        v = _U32.unpack_from(self.raw, self._need(4))[0]
        self.pos += 4
        return v

    def string(self) -> str:
        n = self.u32()
        start = self._need(n)
        self.pos += n
        if n == 0:
            return ""
        # a CDR string carries its terminating NUL in the length
        return bytes(self.raw[start:start + n - 1]).decode("utf-8", errors="replace")

    def stamp_ns(self) -> int:
        self.align(4)
        sec, nsec = _I32U32.unpack_from(self.raw, self._need(8))
        self.pos += 8
        return sec * 1_000_000_000 + nsec

    def sequence_length(self) -> int:
        """Length of a sequence<uint8> whose bytes follow; checks they are all there."""
        n = self.u32()
        self._need(n)
        return n


def read_header(r: CdrReader) -> tuple[int, str]:
    """std_msgs/Header -> (stamp ns, frame_id)."""
    return r.stamp_ns(), r.string()


def pose_stamped(raw: bytes) -> tuple[int, str, np.ndarray]:
    """geometry_msgs/PoseStamped -> (stamp ns, frame_id, [x, y, z, qx, qy, qz, qw] (7,) m)."""
    r = CdrReader(raw, "PoseStamped")
    stamp, frame = read_header(r)
    r.align(8)
    v = np.array(_POSE.unpack_from(raw, r._need(_POSE.size)))
    return stamp, frame, v


@dataclass(frozen=True)
class ImageHeader:
    """What the nodes check on arrival of a sensor_msgs/Image (pixels left serialized)."""

    stamp_ns: int
    frame_id: str
    height: int
    width: int
    encoding: str
    step: int
    data_bytes: int


def image_header(raw: bytes) -> ImageHeader:
    """sensor_msgs/Image -> its header, geometry and encoding (the pixel bytes are checked
    to be present, not copied)."""
    r = CdrReader(raw, "Image")
    stamp, frame = read_header(r)
    height, width = r.u32(), r.u32()
    encoding = r.string()
    r.u8()  # is_bigendian
    step = r.u32()
    n = r.sequence_length()
    return ImageHeader(stamp, frame, height, width, encoding, step, n)


def compressed_image_header(raw: bytes) -> tuple[int, str, str]:
    """sensor_msgs/CompressedImage -> (stamp ns, frame_id, format)."""
    r = CdrReader(raw, "CompressedImage")
    stamp, frame = read_header(r)
    fmt = r.string()
    r.sequence_length()
    return stamp, frame, fmt
