"""Reading and writing serialized (CDR) messages without rclpy or rosbags (ROS-free).

The nodes subscribe their high-rate inputs raw and read only what they need
(:mod:`.reader`: headers, image geometry, poses); recorded tactile streams are decoded in bulk
with the layout the tactile restructurer reads (:mod:`.tactile`); the restructurer writes its
windows directly (:mod:`.writer`). Every reader raises :class:`CdrError` (a ValueError), with
what it expected, on a message it cannot read. Layout everywhere: XCDR1 (plain CDR), little
endian (encapsulation 0x0001), alignment relative to the payload after the 4-byte
encapsulation header.
"""
from .reader import (
    ENCAPSULATION_BYTES,
    CdrError,
    CdrReader,
    ImageHeader,
    compressed_image_header,
    image_header,
    pose_stamped,
    read_header,
)
from .tactile import TactileArrays, TactileCdrError, TactileLayout, decode_tactile, read_prefix, tactile_layout
from .writer import TactileObservationWriter

__all__ = [
    "ENCAPSULATION_BYTES",
    "CdrError",
    "CdrReader",
    "ImageHeader",
    "TactileArrays",
    "TactileCdrError",
    "TactileLayout",
    "TactileObservationWriter",
    "compressed_image_header",
    "decode_tactile",
    "image_header",
    "pose_stamped",
    "read_header",
    "read_prefix",
    "tactile_layout",
]
