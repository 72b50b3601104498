"""Images and point clouds as numpy arrays (no cv_bridge in the wheel environment)."""
from __future__ import annotations

from typing import Iterable

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from sensor_msgs.msg import CompressedImage, Image, PointCloud2, PointField

from .conversions import ns_to_stamp


# encoding -> (numpy dtype, channels)
_ENCODINGS: dict[str, tuple[np.dtype, int]] = {
    "rgb8": (np.dtype(np.uint8), 3),
    "bgr8": (np.dtype(np.uint8), 3),
    "rgba8": (np.dtype(np.uint8), 4),
    "bgra8": (np.dtype(np.uint8), 4),
    "mono8": (np.dtype(np.uint8), 1),
    "8UC1": (np.dtype(np.uint8), 1),
    "mono16": (np.dtype(np.uint16), 1),
    "16UC1": (np.dtype(np.uint16), 1),
    "32FC1": (np.dtype(np.float32), 1),
    "64FC1": (np.dtype(np.float64), 1),
}


class ImageFormatError(ValueError):
    """The message cannot be converted (unknown encoding, inconsistent size or step)."""


def image_to_numpy(msg: Image, expected: Iterable[str] | None = None) -> np.ndarray:
    """sensor_msgs/Image -> (H, W) or (H, W, C) array (a copy-free view when possible).

    Honours `step` row padding and `is_bigendian`. Raises ImageFormatError with a
    specific reason if the encoding is unknown / not in `expected`, or the buffer size
    does not match height × step.
    """
    enc = msg.encoding
    if expected is not None and enc not in tuple(expected):
        raise ImageFormatError(f"encoding '{enc}' not accepted (expected one of {sorted(expected)})")
    if enc not in _ENCODINGS:
        raise ImageFormatError(f"unsupported encoding '{enc}'")
    dtype, ch = _ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row_bytes = w * ch * dtype.itemsize
    if h <= 0 or w <= 0:
        raise ImageFormatError(f"empty image {w}x{h}")
    if step < row_bytes:
        raise ImageFormatError(f"step {step} < width*channels*itemsize {row_bytes}")
    buf = msg.data
    if isinstance(buf, (bytes, bytearray, memoryview)):
        raw = np.frombuffer(buf, dtype=np.uint8)
    else:  # array.array('B') from rclpy
        raw = np.frombuffer(memoryview(buf), dtype=np.uint8)
    if raw.size != h * step:
        raise ImageFormatError(f"data size {raw.size} != height*step {h * step} ({w}x{h} {enc})")
    rows = raw.reshape(h, step)[:, :row_bytes]
    dt = dtype.newbyteorder(">" if msg.is_bigendian else "<") if dtype.itemsize > 1 else dtype
    arr = np.ascontiguousarray(rows).view(dt).reshape((h, w, ch) if ch > 1 else (h, w))
    if dt.byteorder not in ("=", "|") and dt != dtype:
        arr = arr.astype(dtype)
    return arr


def image_to_rgb(msg: Image) -> np.ndarray:
    """Color Image (rgb8/bgr8/rgba8/bgra8/mono8) -> (H, W, 3) uint8 RGB."""
    import cv2

    arr = image_to_numpy(msg, expected=("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC1"))
    enc = msg.encoding
    if enc == "rgb8":
        return arr
    if enc == "bgr8":
        return arr[..., ::-1]
    if enc == "rgba8":
        return arr[..., :3]
    if enc == "bgra8":
        return arr[..., 2::-1]
    return cv2.cvtColor(arr, cv2.COLOR_GRAY2RGB)


def depth_image_to_metres(msg: Image) -> np.ndarray:
    """Depth Image 32FC1 (m) or 16UC1/mono16 (mm, 0 = no return) -> (H, W) float32 m, NaN = none."""
    arr = image_to_numpy(msg, expected=("32FC1", "16UC1", "mono16", "64FC1"))
    if arr.dtype == np.uint16:
        out = arr.astype(np.float32) * np.float32(1e-3)
        out[arr == 0] = np.nan
        return out
    return arr.astype(np.float32, copy=False)


def numpy_to_image(arr: np.ndarray, encoding: str, *, stamp_ns: int | None = None,
                   frame_id: str = "", stamp: TimeMsg | None = None) -> Image:
    """(H, W[, C]) array -> sensor_msgs/Image with the given encoding (rgb8, bgr8, mono8, 32FC1, 16UC1, ...)."""
    if encoding not in _ENCODINGS:
        raise ImageFormatError(f"unsupported encoding '{encoding}'")
    dtype, ch = _ENCODINGS[encoding]
    a = np.ascontiguousarray(arr, dtype=dtype)
    if (ch == 1 and a.ndim != 2) or (ch > 1 and (a.ndim != 3 or a.shape[2] != ch)):
        raise ImageFormatError(f"array shape {a.shape} does not match encoding {encoding}")
    m = Image()
    if stamp is not None:
        m.header.stamp = stamp
    elif stamp_ns is not None:
        m.header.stamp = ns_to_stamp(stamp_ns)
    m.header.frame_id = frame_id
    m.height, m.width = int(a.shape[0]), int(a.shape[1])
    m.encoding = encoding
    m.is_bigendian = 0
    m.step = int(a.shape[1] * ch * dtype.itemsize)
    m.data = a.tobytes()
    return m


def compressed_to_numpy(msg: CompressedImage, mode: str = "rgb") -> np.ndarray:
    """sensor_msgs/CompressedImage (jpeg/png; also 'rgb8; jpeg compressed bgr8' style
    formats) -> (H, W, 3) uint8 RGB (mode 'rgb'), or the decoded array unchanged
    (mode 'unchanged', e.g. 16-bit PNG depth). Raises ImageFormatError if it cannot decode."""
    import cv2

    buf = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if buf.size == 0:
        raise ImageFormatError("empty CompressedImage")
    flag = cv2.IMREAD_UNCHANGED if mode == "unchanged" else cv2.IMREAD_COLOR
    img = cv2.imdecode(buf, flag)
    if img is None:
        raise ImageFormatError(f"cannot decode CompressedImage format '{msg.format}'")
    if mode == "unchanged":
        return img
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def numpy_to_compressed(rgb: np.ndarray, fmt: str = "jpeg", quality: int = 95,
                        stamp_ns: int | None = None, frame_id: str = "") -> CompressedImage:
    """(H, W, 3) uint8 RGB -> CompressedImage (jpeg or png), format 'rgb8; jpeg compressed bgr8'."""
    import cv2

    bgr = cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR)
    ext = ".jpg" if fmt == "jpeg" else ".png"
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == "jpeg" else []
    ok, enc = cv2.imencode(ext, bgr, params)
    if not ok:
        raise ImageFormatError("encode failed")
    m = CompressedImage()
    if stamp_ns is not None:
        m.header.stamp = ns_to_stamp(stamp_ns)
    m.header.frame_id = frame_id
    m.format = f"rgb8; {fmt} compressed bgr8"
    m.data = enc.tobytes()
    return m


# --------------------------------------------------------------------------- point clouds

_PF_DTYPES = {
    PointField.INT8: np.int8, PointField.UINT8: np.uint8, PointField.INT16: np.int16,
    PointField.UINT16: np.uint16, PointField.INT32: np.int32, PointField.UINT32: np.uint32,
    PointField.FLOAT32: np.float32, PointField.FLOAT64: np.float64,
}


def pointcloud2_to_xyz(msg: PointCloud2, *, drop_nonfinite: bool = True) -> np.ndarray:
    """PointCloud2 with float x, y, z fields -> (N, 3) float64 (non-finite points dropped)."""
    fields = {f.name: f for f in msg.fields}
    for k in ("x", "y", "z"):
        if k not in fields:
            raise ValueError(f"PointCloud2 has no '{k}' field")
    n = int(msg.width) * int(msg.height)
    ps = int(msg.point_step)
    names, formats, offsets = [], [], []
    for k in ("x", "y", "z"):
        f = fields[k]
        if f.datatype not in _PF_DTYPES:
            raise ValueError(f"PointCloud2 field '{k}' has unsupported datatype {f.datatype}")
        names.append(k)
        formats.append(np.dtype(_PF_DTYPES[f.datatype]).newbyteorder(">" if msg.is_bigendian else "<"))
        offsets.append(int(f.offset))
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": ps})
    buf = bytes(msg.data) if not isinstance(msg.data, (bytes, bytearray)) else msg.data
    if len(buf) < n * ps:
        raise ValueError(f"PointCloud2 data {len(buf)} B < width*height*point_step {n * ps} B")
    if int(msg.height) > 1 and int(msg.row_step) != int(msg.width) * ps:
        rows = np.frombuffer(buf, np.uint8).reshape(int(msg.height), int(msg.row_step))[:, : int(msg.width) * ps]
        buf = np.ascontiguousarray(rows).tobytes()
    rec = np.frombuffer(buf, dtype=dt, count=n)
    pts = np.stack([rec["x"].astype(np.float64), rec["y"].astype(np.float64), rec["z"].astype(np.float64)], axis=1)
    if drop_nonfinite:
        pts = pts[np.isfinite(pts).all(axis=1)]
    return pts


def xyz_to_pointcloud2(points: np.ndarray, *, stamp_ns: int = 0, frame_id: str = "world") -> PointCloud2:
    """(N, 3) -> PointCloud2 with float32 x, y, z (unorganised, little endian)."""
    pts = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
    m = PointCloud2()
    m.header.stamp = ns_to_stamp(stamp_ns)
    m.header.frame_id = frame_id
    m.height, m.width = 1, int(pts.shape[0])
    m.fields = [PointField(name=k, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, k in enumerate("xyz")]
    m.is_bigendian = False
    m.point_step = 12
    m.row_step = 12 * int(pts.shape[0])
    m.is_dense = bool(np.isfinite(pts).all())
    m.data = pts.tobytes()
    return m
