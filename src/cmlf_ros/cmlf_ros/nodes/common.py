"""Shared rclpy helpers for every cmlf node (front end, replay, filter).

No algorithm lives here: QoS profiles, parameter declaration with descriptors and
ranges, a /diagnostics counter publisher, throttled warnings, message <-> numpy
conversions (no cv_bridge in the wheel environment), stamps and poses, the step-grid
episode tracker fed by /gripper/action, and an executor/spin helper.

Typical use in a node::

    from cmlf_ros.nodes import common as c

    class MyNode(Node):
        def __init__(self):
            super().__init__("my_node")
            self.p = c.declare_parameters(self, {
                "rate_hz": c.Param(3.0, "publish rate", min=0.1, max=100.0),
                "frame_id": c.Param("world", "output frame"),
            })
            self.diag = c.Diagnostics(self, counters=("received", "dropped", "repaired", "rejected"))
            self.warn = c.ThrottledWarner(self)
            self.create_subscription(Image, "/x", self.cb, c.sensor_qos())

    def main(args=None):
        c.run_node(MyNode, args, executor="events")
"""
from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

import rclpy
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseStamped
from sensor_msgs.msg import CompressedImage, Image, PointCloud2, PointField

from ..core.geometry import matrix_to_pose, pose_to_matrix

NS_PER_S = 1_000_000_000

# --------------------------------------------------------------------------- QoS


def create_wall_timer(node: Node, period_s: float, callback):
    """Timer on the steady (wall) clock, independent of use_sim_time (rclpy timers follow the
    node clock, so they stop with a replayed /clock)."""
    from rclpy.clock import Clock, ClockType

    return node.create_timer(float(period_s), callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def sensor_qos(depth: int = 10) -> QoSProfile:
    """Sensor-data QoS: best effort, volatile, keep last `depth` (like qos_profile_sensor_data)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=int(depth),
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def reliable_qos(depth: int = 10) -> QoSProfile:
    """Reliable, volatile, keep last `depth`."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=int(depth),
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def latched_qos(depth: int = 1) -> QoSProfile:
    """Reliable + transient local ("latched"): late joiners get the last `depth` samples.

    A transient-local subscriber also matches a volatile publisher's live data only if the
    publisher is transient local too; for latched inputs (camera_info, camera pose,
    superquadric) subscribe with this profile.
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=int(depth),
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


# Topics that define the step grid are subscribed reliable: a single lost
# /gripper/action at episode start would shift t0 and every step after it.
ACTION_QOS_DEPTH = 1000


def input_qos(reliable: bool, depth: int) -> QoSProfile:
    """Sensor-stream subscription QoS: sensor-data (best effort, keep last `depth`) on a live
    rig; with `reliable`, reliable keep-all: a reader that falls behind at max-rate replay
    buffers instead of losing samples (a keep-last reader or writer overwrites unread ones)."""
    if not reliable:
        return sensor_qos(depth)
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def action_qos(replayed: bool = False) -> QoSProfile:
    """QoS for /gripper/action subscriptions (reliable, deep: see ACTION_QOS_DEPTH).

    `replayed` (the nodes' reliable_inputs): also transient local, matching the lossless
    replay's offer, so a subscriber that matches late still receives the episode's first
    actions (t0) instead of starting its step grid a few actions late."""
    if not replayed:
        return reliable_qos(ACTION_QOS_DEPTH)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=ACTION_QOS_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def subscribe_latched(node: Node, msg_type, topic: str, callback, *, depth: int = 1) -> list:
    """Subscribe a latched-style topic so that it matches any publisher: a reliable +
    transient-local subscription (gets the last sample from a latched publisher, e.g. a
    bag replayed with its recorded QoS) and a best-effort volatile one (matches volatile
    and best-effort publishers too). The callback may see a sample twice; make it idempotent."""
    return [node.create_subscription(msg_type, topic, callback, latched_qos(depth)),
            node.create_subscription(msg_type, topic, callback, sensor_qos(max(depth, 5)))]


# --------------------------------------------------------------------------- parameters


@dataclass
class Param:
    """One declared parameter: default value (its type fixes the parameter type),
    description, optional numeric range (min/max, step 0 = continuous), read-only flag."""

    default: Any
    description: str = ""
    min: float | int | None = None
    max: float | int | None = None
    step: float | int = 0
    read_only: bool = False
    additional_constraints: str = ""


def _ptype(value: Any) -> int:
    if isinstance(value, bool):
        return ParameterType.PARAMETER_BOOL
    if isinstance(value, int):
        return ParameterType.PARAMETER_INTEGER
    if isinstance(value, float):
        return ParameterType.PARAMETER_DOUBLE
    if isinstance(value, str):
        return ParameterType.PARAMETER_STRING
    if isinstance(value, (list, tuple)):
        if len(value) == 0:
            return ParameterType.PARAMETER_STRING_ARRAY
        v0 = value[0]
        if isinstance(v0, bool):
            return ParameterType.PARAMETER_BOOL_ARRAY
        if isinstance(v0, int):
            return ParameterType.PARAMETER_INTEGER_ARRAY
        if isinstance(v0, float):
            return ParameterType.PARAMETER_DOUBLE_ARRAY
        return ParameterType.PARAMETER_STRING_ARRAY
    raise TypeError(f"unsupported parameter default {value!r}")


def make_descriptor(name: str, spec: Param) -> ParameterDescriptor:
    d = ParameterDescriptor(
        name=name,
        type=_ptype(spec.default),
        description=spec.description,
        read_only=bool(spec.read_only),
        additional_constraints=spec.additional_constraints,
    )
    if spec.min is not None or spec.max is not None:
        if d.type == ParameterType.PARAMETER_INTEGER:
            d.integer_range = [IntegerRange(
                from_value=int(spec.min if spec.min is not None else -(2**62)),
                to_value=int(spec.max if spec.max is not None else 2**62),
                step=int(spec.step))]
        elif d.type == ParameterType.PARAMETER_DOUBLE:
            d.floating_point_range = [FloatingPointRange(
                from_value=float(spec.min if spec.min is not None else -1e300),
                to_value=float(spec.max if spec.max is not None else 1e300),
                step=float(spec.step))]
    return d


class Params:
    """Attribute access to declared parameter values, kept current on set_parameters."""

    def __init__(self, node: Node, specs: Mapping[str, Param]):
        self._node = node
        self._specs = dict(specs)
        self._values: dict[str, Any] = {}
        for name, spec in self._specs.items():
            p = node.declare_parameter(name, spec.default, make_descriptor(name, spec))
            self._values[name] = p.value
        node.add_post_set_parameters_callback(self._on_set)

    def _on_set(self, params) -> None:
        for p in params:
            if p.name in self._specs:
                self._values[p.name] = p.value

    def __getattr__(self, name: str) -> Any:
        try:
            return self.__dict__["_values"][name]
        except KeyError as e:
            raise AttributeError(name) from e

    def __getitem__(self, name: str) -> Any:
        return self._values[name]

    def as_dict(self) -> dict[str, Any]:
        return dict(self._values)


# Parameter shared by every node that reads recorded sensor streams.
RELIABLE_INPUTS_PARAM = Param(
    False, "subscribe the sensor streams reliable with a deep queue instead of sensor-data QoS "
           "(best effort). For lossless max-rate bag replay: the replay must offer them reliable too "
           "(config/replay_qos_lossless.yaml)", read_only=True)


def declare_parameters(node: Node, specs: Mapping[str, Param]) -> Params:
    """Declare every parameter with a ParameterDescriptor (type, description, range).
    Out-of-range sets (at start-up from a params file or later) are rejected by rclpy."""
    return Params(node, specs)


# --------------------------------------------------------------------------- diagnostics / warnings


class Diagnostics:
    """Counters published as diagnostic_msgs/DiagnosticArray on /diagnostics at `period_s`.

    `inc("dropped", n)`; `set_value("latency_ms", 1.2)` (or a callable, evaluated at each report:
    for statistics too costly to update per message); level escalates to WARN while a
    `warn_if` counter grew since the last report, `set_error(msg)` forces ERROR until cleared.
    """

    def __init__(self, node: Node, counters: Sequence[str] = ("received", "dropped", "repaired", "rejected"),
                 *, period_s: float = 1.0, hardware_id: str = "cmlf",
                 warn_if: Sequence[str] = ("dropped", "rejected"), topic: str = "/diagnostics"):
        self._node = node
        self.name = f"{node.get_name()}"
        self.hardware_id = hardware_id
        self.counts: dict[str, int] = {c: 0 for c in counters}
        self.values: dict[str, Any] = {}
        self._warn_if = tuple(warn_if)
        self._last_reported = dict(self.counts)
        self._error: str | None = None
        self._message = "ok"
        self._pub = node.create_publisher(DiagnosticArray, topic, reliable_qos(10))
        # steady clock: keeps reporting when a replayed /clock stops or pauses
        self._timer = create_wall_timer(node, float(period_s), self.publish)

    def inc(self, counter: str, n: int = 1) -> None:
        self.counts[counter] = self.counts.get(counter, 0) + int(n)

    def set_value(self, key: str, value: Any) -> None:
        self.values[key] = value

    def set_message(self, msg: str) -> None:
        self._message = msg

    def set_error(self, msg: str | None) -> None:
        self._error = msg

    def build(self) -> DiagnosticArray:
        st = DiagnosticStatus()
        st.name = self.name
        st.hardware_id = self.hardware_id
        grew = [c for c in self._warn_if if self.counts.get(c, 0) > self._last_reported.get(c, 0)]
        if self._error:
            st.level = DiagnosticStatus.ERROR
            st.message = self._error
        elif grew:
            st.level = DiagnosticStatus.WARN
            st.message = "new " + ", ".join(grew)
        else:
            st.level = DiagnosticStatus.OK
            st.message = self._message
        st.values = [KeyValue(key=k, value=str(v)) for k, v in self.counts.items()]
        vals = {k: (v() if callable(v) else v) for k, v in self.values.items()}
        st.values += [KeyValue(key=k, value=(f"{v:.6g}" if isinstance(v, float) else str(v)))
                      for k, v in vals.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self._node.get_clock().now().to_msg()
        arr.status = [st]
        self._last_reported = dict(self.counts)
        return arr

    def publish(self) -> None:
        try:
            self._pub.publish(self.build())
        except Exception:  # shutting down
            pass


class ThrottledWarner:
    """`warn(key, msg)` logs at most once per `period_s` per key (wall time, so it also
    throttles while sim time is paused) and counts suppressed repeats."""

    def __init__(self, node: Node, period_s: float = 5.0):
        self._logger = node.get_logger()
        self._period = float(period_s)
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warn(self, key: str, msg: str, *, level: str = "warn") -> bool:
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self._period:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return False
        n = self._suppressed.pop(key, 0)
        self._last[key] = now
        text = msg + (f" (repeated {n}x since last report)" if n else "")
        getattr(self._logger, level)(text)
        return True

    def error(self, key: str, msg: str) -> bool:
        return self.warn(key, msg, level="error")


# --------------------------------------------------------------------------- stamps


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time (or rclpy Time) -> int nanoseconds."""
    if hasattr(stamp, "nanoseconds"):
        return int(stamp.nanoseconds)
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> TimeMsg:
    ns = int(ns)
    sec, nsec = divmod(ns, NS_PER_S)
    return TimeMsg(sec=int(sec), nanosec=int(nsec))


def now_ns(node: Node) -> int:
    """Node clock (sim time when use_sim_time) in ns."""
    return int(node.get_clock().now().nanoseconds)


# --------------------------------------------------------------------------- poses


def set_realtime_priority(node: Node, priority: int) -> bool:
    """SCHED_RR at `priority` (1-99) for every thread of this process, DDS receive threads
    included (they exist once the node does); 0 leaves the scheduling alone. Needs
    CAP_SYS_NICE or an rtprio limit; without it, logs a warning and returns False."""
    if priority <= 0:
        return False
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(int(priority)))
    except (OSError, AttributeError, ValueError) as exc:
        node.get_logger().warning(f"realtime_priority {priority}: cannot set SCHED_RR ({exc}); "
                                  f"running with normal scheduling")
        return False
    node.get_logger().info(f"SCHED_RR priority {priority} for {len(tids)} threads")
    return True


def read_tool_pose(raw: bytes, world_frame: str, diag: "Diagnostics", warn: "ThrottledWarner"):
    """Serialized /gripper/pose (PoseStamped) -> (stamp ns, [x y z qx qy qz qw] (7,)), or None
    after counting it rejected and warning (unreadable, or not in `world_frame`)."""
    from . import cdr

    try:
        stamp, frame, pose = cdr.pose_stamped(raw)
    except cdr.CdrError as e:
        diag.inc("rejected")
        warn.warn("gripdec", f"/gripper/pose unreadable: {e}")
        return None
    if frame and frame != world_frame:
        diag.inc("rejected")
        warn.warn("gripframe", f"/gripper/pose frame_id '{frame}' != '{world_frame}'")
        return None
    bad = pose_problem(pose)
    if bad:
        diag.inc("rejected")
        warn.warn("gripvalue", f"/gripper/pose stamped {stamp} ns rejected: {bad}")
        return None
    return stamp, pose


def pose_problem(pose7) -> str:
    """Why a [x y z qx qy qz qw] pose cannot be used ("" if it can): a non-finite value, or a
    quaternion of (near) zero length, which is no rotation. A non-unit quaternion is normalised
    where it is turned into a matrix."""
    x, y, z, qx, qy, qz, qw = (float(v) for v in pose7)
    if not all(math.isfinite(v) for v in (x, y, z, qx, qy, qz, qw)):
        return f"non-finite value in position ({x}, {y}, {z}) / quaternion ({qx}, {qy}, {qz}, {qw})"
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if n < 1e-6:
        return f"quaternion ({qx}, {qy}, {qz}, {qw}) has length {n:.3g}, not a rotation"
    return ""


def pose_msg_problem(pose: Pose) -> str:
    """pose_problem of a geometry_msgs/Pose."""
    p, q = pose.position, pose.orientation
    return pose_problem((p.x, p.y, p.z, q.x, q.y, q.z, q.w))


def tool_pose_at(poses, t_ns: int):
    """(stamp, 4x4 T_world_tool) of the latest pose at or before t_ns in a StampedBuffer of
    read_tool_pose's (7,) poses, or None: the lookup core.visual_observer expects."""
    got = poses.at_or_before(t_ns)
    return None if got is None else (got[0], pose_to_matrix(got[1]))


def pose_msg_to_matrix(pose: Pose) -> np.ndarray:
    p, q = pose.position, pose.orientation
    return pose_to_matrix(np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w]))


def pose_stamped_to_matrix(msg: PoseStamped) -> np.ndarray:
    """geometry_msgs/PoseStamped (frame <- child) -> (4, 4)."""
    return pose_msg_to_matrix(msg.pose)


def matrix_to_pose_msg(T: np.ndarray) -> Pose:
    v = matrix_to_pose(T)
    m = Pose()
    m.position.x, m.position.y, m.position.z = float(v[0]), float(v[1]), float(v[2])
    m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = (float(x) for x in v[3:7])
    return m


def matrix_to_pose_stamped(T: np.ndarray, stamp_ns: int, frame_id: str) -> PoseStamped:
    m = PoseStamped()
    m.header.stamp = ns_to_stamp(stamp_ns)
    m.header.frame_id = frame_id
    m.pose = matrix_to_pose_msg(T)
    return m


# --------------------------------------------------------------------------- images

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


# --------------------------------------------------------------------------- step grid / episodes


# EpisodeTracker is ROS-free step-grid logic; it lives in core.step_grid.
from ..core.step_grid import EpisodeTracker  # noqa: E402,F401


# --------------------------------------------------------------------------- executors / main


def make_executor(kind: str = "single"):
    """'events' -> rclpy.experimental.EventsExecutor (fastest, for 600 Hz topics);
    'single' -> SingleThreadedExecutor. Never the MultiThreadedExecutor at high rate."""
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor()
        except Exception:  # pragma: no cover - older rclpy
            pass
    return rclpy.executors.SingleThreadedExecutor()


def prime_log_caller_lookup() -> float:
    """Pay rclpy's logging set-up cost now instead of at the first message logged while data
    flows. Every rclpy log call finds its caller with inspect.getframeinfo, whose first use in
    a process resolves the file of every imported module (os.path.realpath each; 16-32 ms for
    the 700-1800 modules the nodes import, measured). Without this, the nodes' "episode 1:
    t0 = ..." line stalled the first step of the first episode by that much. Returns the
    seconds it took."""
    import inspect
    import time

    t = time.perf_counter()
    inspect.getframeinfo(inspect.currentframe())
    return time.perf_counter() - t


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None, *, executor: str = "single") -> int:
    """rclpy.init, build the node, spin until Ctrl-C / shutdown, clean up. Returns 0."""
    import rclpy.executors  # noqa: F401

    rclpy.init(args=args)
    node = None
    try:
        try:
            node = factory()
        except KeyboardInterrupt:
            return 0
        except Exception as e:  # noqa: BLE001
            if rclpy.ok():
                raise
            # a signal shut the context down while the node was being built: a clean stop
            print(f"[{getattr(factory, '__name__', 'node')}] stopped during start-up ({type(e).__name__})",
                  file=sys.stderr)
            return 0
        prime_log_caller_lookup()
        ex = make_executor(executor)
        ex.add_node(node)
        try:
            # Loops that come back to check rclpy.ok(): the EventsExecutor's spin() does not
            # return on SIGINT. Its spin_once runs one callback, so at 1200 samples/s it spins
            # on a never-completed future instead (returns every 0.2 s; a subscriber of 42 k tactile
            # messages used 1.86 instead of 2.11 CPU-s, start-up included).
            if executor == "events":
                from rclpy.task import Future

                never = Future()
                while rclpy.ok():
                    ex.spin_until_future_complete(never, timeout_sec=0.2)
            else:
                while rclpy.ok():
                    ex.spin_once(timeout_sec=0.1)
        except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
            pass
        except Exception as e:  # noqa: BLE001
            if rclpy.ok():
                raise
            # SIGTERM shuts the context down under a running wait or callback; that is a clean stop
            print(f"[{getattr(node, 'get_name', lambda: '?')()}] stopped during shutdown: {type(e).__name__}: {e}",
                  file=sys.stderr)
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception:
                pass
        if rclpy.ok():
            from rclpy.impl.implementation_singleton import rclpy_implementation

            try:
                rclpy.try_shutdown()
            except rclpy_implementation.RCLError:
                pass   # rclpy's signal thread shut the context down between ok() and here
    return 0


def finite_or(value: float, default: float) -> float:
    return float(value) if math.isfinite(value) else float(default)
