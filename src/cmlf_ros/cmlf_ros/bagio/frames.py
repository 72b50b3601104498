"""Decoding an episode bag's images and clouds into arrays, and where those arrays live (ROS-free).

An episode's frames are ~1.1 GB: :class:`FrameStore` writes each decoded frame straight into
one preallocated array per image topic, in :func:`small_page_array` memory (4 kB pages, not
transparent huge pages; see there why).
"""
from __future__ import annotations

import mmap

import cv2
import numpy as np

from .errors import EpisodeBagError

__all__ = ["FrameStore", "cloud_xyz", "decode_color", "decode_depth", "small_page_array", "stack_small_pages"]


def small_page_array(shape: tuple[int, ...], dtype) -> np.ndarray:
    """An uninitialised array of `shape` that is not backed by transparent huge pages.

    Why: an episode's frames are ~1.1 GB. On VMs that hand free memory back to the host (the
    2-core dev machines: virtio-balloon free page reporting), a fresh 2 MB huge page costs ~7 ms
    to fault in; the same bytes in 4 kB pages are cheap. Measured there: stacking 1051 color +
    1051 depth frames took 10-13 s (9-11 s of it system time) and 0.6 s with huge pages off;
    read_episode of a bundled bag 20.9 -> 8.6 s. Elsewhere it costs nothing measurable. Pages
    of it that are never written are never backed."""
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape)) * dtype.itemsize
    if nbytes < (64 << 20) or not hasattr(mmap, "MADV_NOHUGEPAGE"):
        return np.empty(shape, dtype)
    buf = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)   # private: copy-on-write in forks
    buf.madvise(mmap.MADV_NOHUGEPAGE)
    return np.frombuffer(buf, dtype=dtype).reshape(shape)   # keeps `buf` alive as its base


def stack_small_pages(arrays: list[np.ndarray]) -> np.ndarray:
    """np.stack(arrays) into :func:`small_page_array` memory."""
    if not arrays:
        return np.stack(arrays)
    first = np.asarray(arrays[0])
    out = small_page_array((len(arrays), *first.shape), first.dtype)
    np.stack(arrays, out=out)
    return out


class FrameStore:
    """One image topic's decoded frames, written straight into one preallocated
    :func:`small_page_array` (room for `capacity` frames, the topic's message count), so that
    an episode's ~1.1 GB of frames is neither held twice nor copied again when stacked."""

    def __init__(self, topic: str, capacity: int):
        self.topic, self.capacity = topic, max(int(capacity), 1)
        self.frames: np.ndarray | None = None
        self.row: dict[int, int] = {}            # stamp -> row (the last frame of a stamp wins)
        self.n = 0

    def add(self, stamp_ns: int, frame: np.ndarray) -> None:
        if self.frames is None:
            self.frames = small_page_array((self.capacity, *frame.shape), frame.dtype)
        elif frame.shape != self.frames.shape[1:]:
            raise EpisodeBagError(f"{self.topic}: frame {self.n} is {frame.shape[1]}x{frame.shape[0]}, "
                                  f"the first was {self.frames.shape[2]}x{self.frames.shape[1]}")
        if self.n == len(self.frames):                 # more frames than the bag's count said
            grown = small_page_array((2 * len(self.frames), *self.frames.shape[1:]), self.frames.dtype)
            grown[: self.n] = self.frames
            self.frames = grown
        self.frames[self.n] = frame
        self.row[int(stamp_ns)] = self.n
        self.n += 1

    def take(self, stamps: list[int]) -> np.ndarray:
        """The frames of `stamps` in that order: a view when they are the stored frames in
        stored order (a recorded episode), else a copy."""
        rows = np.fromiter((self.row[t] for t in stamps), np.int64, len(stamps))
        if len(rows) == self.n and np.array_equal(rows, np.arange(self.n)):
            return self.frames[: self.n]
        out = small_page_array((len(rows), *self.frames.shape[1:]), self.frames.dtype)
        np.take(self.frames, rows, axis=0, out=out)
        return out


def decode_color(msg, msgtype: str) -> np.ndarray:
    """sensor_msgs Image (rgb8/bgr8/mono8) or CompressedImage -> (H, W, 3) uint8 RGB."""
    if msgtype.endswith("CompressedImage"):
        bgr = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise EpisodeBagError(f"cannot decode CompressedImage (format {msg.format!r})")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    h, w, enc = int(msg.height), int(msg.width), msg.encoding
    data = np.frombuffer(bytes(msg.data), np.uint8)
    if enc in ("rgb8", "bgr8"):
        img = data.reshape(h, int(msg.step))[:, : w * 3].reshape(h, w, 3)
        return img if enc == "rgb8" else img[..., ::-1].copy()
    if enc in ("mono8", "8UC1"):
        return np.repeat(data.reshape(h, int(msg.step))[:, :w, None], 3, axis=2)
    raise EpisodeBagError(f"color image encoding {enc!r} not supported (rgb8, bgr8, mono8)")


def decode_depth(msg) -> np.ndarray:
    """32FC1 (m) or 16UC1 (mm, 0 = no return) -> (H, W) float32 metres, NaN = no return
    (32FC1: a read-only view of the message's bytes)."""
    h, w, enc = int(msg.height), int(msg.width), msg.encoding
    data = bytes(msg.data)
    if enc == "32FC1":
        return np.frombuffer(data, "<f4").reshape(h, int(msg.step) // 4)[:, :w]
    if enc in ("16UC1", "mono16"):
        mm = np.frombuffer(data, "<u2").reshape(h, int(msg.step) // 2)[:, :w]
        out = mm.astype(np.float32) * np.float32(1e-3)
        out[mm == 0] = np.nan
        return out
    raise EpisodeBagError(f"depth encoding {enc!r} not supported (32FC1 m or 16UC1 mm)")


def cloud_xyz(msg) -> np.ndarray:
    """PointCloud2 with float32 x, y, z fields -> (N, 3) float32 (non-finite points dropped)."""
    offs = {f.name: int(f.offset) for f in msg.fields}
    if not {"x", "y", "z"} <= set(offs):
        raise EpisodeBagError(f"PointCloud2 without x/y/z fields (has {sorted(offs)})")
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    buf = np.frombuffer(bytes(msg.data), np.uint8)[: n * step].reshape(n, step)
    xyz = np.stack([buf[:, offs[a]: offs[a] + 4].copy().view("<f4")[:, 0] for a in "xyz"], axis=1)
    return xyz[np.isfinite(xyz).all(axis=1)]
