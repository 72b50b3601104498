"""The camera frames of the mask projector (``nodes.mask_projector_node``), from arrival to the
published observation.

Frames are kept serialized as they arrive (:func:`stored_frame` reads only the header; one
frame in ~10 at 30 Hz is used); a step decodes the color and the depth frame it picked with
:func:`color_rgb` and :func:`depth_m`, which check them against the camera_info size.
A frame to skip raises :class:`FrameError`. :func:`visual_observation_msg` is the step's output.
"""
from __future__ import annotations

import numpy as np
from cmlf_msgs.msg import VisualObservation
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CompressedImage, Image, RegionOfInterest

from .. import cdr
from ..core.visual_preproc import VisualObs
from .arrays import ImageFormatError, compressed_to_numpy, depth_image_to_metres, image_to_rgb, numpy_to_image
from .conversions import ns_to_stamp

COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("32FC1", "16UC1", "mono16")


class FrameError(ValueError):
    """A stored frame the step cannot use; ``key`` names the problem for throttled warnings."""

    def __init__(self, key: str, text: str):
        super().__init__(text)
        self.key = key


def stored_frame(kind: str, raw: bytes) -> tuple[int, str, object]:
    """(stamp ns, frame_id, what to store) of an arriving frame of `kind` ("color", "compressed
    color" or "depth"), from its header only."""
    try:
        if kind == "compressed color":
            stamp, frame_id, _fmt = cdr.compressed_image_header(raw)
            return stamp, frame_id, ("compressed", raw)
        h = cdr.image_header(raw)
    except cdr.CdrError as e:
        raise FrameError(f"{kind}_cdr", f"{kind} image unreadable: {e}") from e
    if kind == "color" and h.encoding not in COLOR_ENCODINGS:
        raise FrameError("color_enc", f"color image encoding '{h.encoding}' not supported (rgb8/bgr8/mono8)")
    if kind == "depth" and h.encoding not in DEPTH_ENCODINGS:
        raise FrameError("depth_enc", f"depth image encoding '{h.encoding}' not supported (32FC1 m / 16UC1 mm)")
    return h.stamp_ns, h.frame_id, ("raw", raw) if kind == "color" else raw


def color_rgb(item: tuple[str, bytes], width: int, height: int) -> np.ndarray:
    """(height, width, 3) uint8 RGB of a stored color frame: ("raw", sensor_msgs/Image CDR) or
    ("compressed", sensor_msgs/CompressedImage CDR)."""
    kind, raw = item
    try:
        rgb = (image_to_rgb(deserialize_message(raw, Image)) if kind == "raw" else
               compressed_to_numpy(deserialize_message(raw, CompressedImage)))
    except (ImageFormatError, ValueError) as e:
        raise FrameError("colordec", f"color frame unusable: {e}") from e
    if rgb.shape[:2] != (height, width):
        raise FrameError("colorsize", f"color frame {rgb.shape[1]}x{rgb.shape[0]} != camera_info {width}x{height}")
    return rgb


def depth_m(raw: bytes, width: int, height: int) -> np.ndarray:
    """(height, width) float32 depth in metres of a stored depth frame (sensor_msgs/Image CDR,
    32FC1 m or 16UC1 mm)."""
    try:
        d = depth_image_to_metres(deserialize_message(raw, Image))
    except ImageFormatError as e:
        raise FrameError("depthdec", f"depth frame unusable: {e}") from e
    if d.shape != (height, width):
        raise FrameError("depthsize", f"depth {d.shape[1]}x{d.shape[0]} != camera_info {width}x{height}")
    return d


def visual_observation_msg(obs: VisualObs, t_k_ns: int, frame_id: str) -> VisualObservation:
    """/cmlf/visual_obs of step t_k: the crop's gray and depth images (32FC1), its ROI, the mask
    coverage, the scene reference grays and whether the observation is valid."""
    stamp = ns_to_stamp(t_k_ns)
    m = VisualObservation()
    m.header.stamp = stamp
    m.header.frame_id = frame_id
    m.gray = numpy_to_image(obs.gray, "32FC1", stamp=stamp, frame_id=frame_id)
    m.depth = numpy_to_image(obs.depth, "32FC1", stamp=stamp, frame_id=frame_id)
    x, y, w, h = (int(v) for v in obs.roi)
    m.roi = RegionOfInterest(x_offset=max(x, 0), y_offset=max(y, 0), width=w, height=h, do_rectify=False)
    m.mask_coverage = float(obs.mask_coverage)
    m.reference_low_gray, m.reference_high_gray = (float(v) for v in obs.reference)
    m.valid = bool(obs.valid)
    return m
