"""Write a simulated Episode as a rosbag2 directory (MCAP storage, zstd chunks, metadata v9).

Topics (docs/design.md section 3), bag time = header stamp, messages written in time order:

  /camera/color/image_raw/compressed  sensor_msgs/CompressedImage  30 Hz  "rgb8; jpeg compressed bgr8", quality 80
  /camera/depth/image_raw             sensor_msgs/Image 16UC1 (mm, 0 = no return)  30 Hz
  /camera/color/camera_info           sensor_msgs/CameraInfo       latched (transient local)
  /camera/pose                        geometry_msgs/PoseStamped    latched, frame world (world <- optical frame)
  /camera/points                      sensor_msgs/PointCloud2      3 exploration views before t0, xyz float32,
                                                                   frame world
  /gripper/pose                       geometry_msgs/PoseStamped    100 Hz, frame world (world <- tool0)
  /gripper/action                     cmlf_msgs/InteractionAction  30 Hz, frame tool0
  /gripper/joint_states               sensor_msgs/JointState       100 Hz, one joint gripper_width: the
                                                                   measured finger opening (m)
  /tactile/left/state, /tactile/right/state  cmlf_msgs/TactileSensorState  600 Hz, frames tactile_left/right
  /mocap/object_pose                  geometry_msgs/PoseStamped    120 Hz, frame world (world <- object)
  /ground_truth/object_properties     cmlf_msgs/ObjectProperties   latched, std 0

The bag is written into a hidden temporary sibling directory and renamed into place
when complete, so an interrupted run never leaves a bag that looks complete.

A ``BagProfile`` (:mod:`.rig_profile`) records the bag as a lab's rig does instead: the
PapillArray driver's SensorState on its own topics, other topic names, raw colour frames.
"""
from __future__ import annotations

import heapq
import shutil
from io import BytesIO
from pathlib import Path

try:
    from compression import zstd
    from compression.zstd import CompressionParameter as CP
except ImportError:  # Python < 3.14 (rosbags depends on backports.zstd there)
    from backports import zstd
    from backports.zstd import CompressionParameter as CP

import cv2
import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter, write_record, write_uint16, write_uint32, write_uint64

from ..bagio.typestore import typestore
from ..core.catalog import PROPERTY_NAMES, PROPERTY_UNITS
from ..core.episode import Episode
from ..core.width_joint import WIDTH_JOINT
from ..core.papillarray import SENSOR_STATE_TYPE
from .papillarray_writer import register_vendor_types, vendor_messages
from .rig_profile import BagProfile
from .tactile_cdr import tactile_cdr

JPEG_QUALITY = 80
COLOR_TOPIC = "/camera/color/image_raw/compressed"
RAW_COLOR_TOPIC = "/camera/color/image_raw"
JOINT_STATES_TOPIC = "/gripper/joint_states"
TOPICS = {
    COLOR_TOPIC: "sensor_msgs/msg/CompressedImage",
    "/camera/depth/image_raw": "sensor_msgs/msg/Image",
    "/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
    "/camera/pose": "geometry_msgs/msg/PoseStamped",
    "/camera/points": "sensor_msgs/msg/PointCloud2",
    "/gripper/pose": "geometry_msgs/msg/PoseStamped",
    "/gripper/action": "cmlf_msgs/msg/InteractionAction",
    JOINT_STATES_TOPIC: "sensor_msgs/msg/JointState",
    "/tactile/left/state": "cmlf_msgs/msg/TactileSensorState",
    "/tactile/right/state": "cmlf_msgs/msg/TactileSensorState",
    "/mocap/object_pose": "geometry_msgs/msg/PoseStamped",
    "/ground_truth/object_properties": "cmlf_msgs/msg/ObjectProperties",
}
LATCHED = {"/camera/color/camera_info", "/camera/pose", "/ground_truth/object_properties"}
RELIABLE = LATCHED | {"/camera/points", "/gripper/action"}


CHUNK_BYTES = 8 << 20   # MCAP chunk size (uncompressed); rosbags' default is 1 MiB


class _LargeChunkMcapWriter(McapWriter):
    """rosbags' MCAP storage writer with larger chunks.

    Chunks are zstd level 3 with long-distance matching (window 16 MiB), so the static
    background of consecutive 16UC1 depth frames is found again. The file is a
    standard MCAP (chunk size is a writer choice; every reader handles it).
    """

    def __init__(self, path, compression) -> None:
        super().__init__(path, compression)
        if compression == CompressionMode.STORAGE:
            opts = {CP.compression_level: 3, CP.enable_long_distance_matching: 1, CP.window_log: 24}
            self.compressor = lambda x: zstd.compress(x, options=opts)

    def write(self, connection, timestamp: int, data) -> None:
        self.message_start_time = min(timestamp, self.message_start_time)
        self.message_end_time = max(timestamp, self.message_end_time)
        self.channel_stats[connection.id] += 1
        self.chunk.message_start_time = min(timestamp, self.chunk.message_start_time)
        self.chunk.message_end_time = max(timestamp, self.chunk.message_end_time)
        self.chunk.msgs[connection.id].append((timestamp, self.chunk.bio.tell()))
        rec = BytesIO()
        write_uint16(rec, connection.id)
        write_uint32(rec, 0)
        write_uint64(rec, timestamp)
        write_uint64(rec, timestamp)
        rec.write(data)
        write_record(self.chunk.bio, 0x05, rec)
        if self.chunk.bio.tell() > CHUNK_BYTES:
            self.close_chunk()


class _Writer(Writer):
    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _LargeChunkMcapWriter}


def _qos(topic: str) -> Qos:
    zero = QosTime(0, 0)
    return Qos(history=QosHistory.KEEP_LAST, depth=1 if topic in LATCHED else 100,
               reliability=QosReliability.RELIABLE if topic in RELIABLE else QosReliability.BEST_EFFORT,
               durability=QosDurability.TRANSIENT_LOCAL if topic in LATCHED else QosDurability.VOLATILE,
               deadline=zero, lifespan=zero, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=zero, avoid_ros_namespace_conventions=False)


class _Msgs:
    def __init__(self):
        self.ts = typestore()
        T = self.ts.types
        self.Header, self.Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
        self.T = T

    def header(self, stamp_ns: int, frame: str):
        s = int(stamp_ns)
        return self.Header(stamp=self.Time(sec=s // 1_000_000_000, nanosec=s % 1_000_000_000), frame_id=frame)

    def ser(self, msg, typename: str) -> bytes:
        return bytes(self.ts.serialize_cdr(msg, typename))

    def pose_msg(self, pose7):
        T = self.T
        p = [float(v) for v in pose7]
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=p[3], y=p[4], z=p[5], w=p[6]))

    def pose_stamped(self, stamp, frame, pose7) -> bytes:
        msg = self.T["geometry_msgs/msg/PoseStamped"](header=self.header(stamp, frame), pose=self.pose_msg(pose7))
        return self.ser(msg, "geometry_msgs/msg/PoseStamped")


# ---------------------------------------------------------------------------- message streams
def _tagged(msgs: list[tuple[int, bytes]], order: int, topic: str):
    """(stamp, order, topic, bytes) of (stamp, bytes) messages (binds order and topic now)."""
    return ((t, order, topic, d) for t, d in msgs)


def _streams(ep: Episode, M: _Msgs, profile: BagProfile | None = None):
    """Yield one time-ordered iterator of (stamp, order, topic, bytes) per topic (the suite's
    topic names; the writer renames them for a profile)."""
    T = M.T
    t_start = int(min(ep.tactile[0].stamps_ns[0], ep.frame_stamps_ns[0], ep.gripper_stamps_ns[0],
                      min(s for s, _ in ep.clouds) if ep.clouds else 2 ** 62))
    cam = ep.camera
    resize = profile.camera if profile is not None else None
    K = cam.K if resize is None else resize.K(cam.K)
    width, height = (cam.width, cam.height) if resize is None else resize.size(cam.width, cam.height)
    P = np.zeros((3, 4))
    P[:, :3] = K
    info = T["sensor_msgs/msg/CameraInfo"](
        header=M.header(t_start, cam.frame_id), height=height, width=width, distortion_model="plumb_bob",
        d=np.zeros(5), k=K.astype(np.float64).ravel(), r=np.eye(3).ravel(), p=P.ravel(),
        binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
    from ..core.geometry import matrix_to_pose
    latched = [
        ("/camera/color/camera_info", M.ser(info, TOPICS["/camera/color/camera_info"])),
        ("/camera/pose", M.pose_stamped(t_start, "world", matrix_to_pose(cam.T_world_cam))),
    ]
    PE = T["cmlf_msgs/msg/PropertyEstimate"]
    props = ep.obj.properties()
    cov = np.zeros(36)
    gt = T["cmlf_msgs/msg/ObjectProperties"](
        header=M.header(t_start, "world"), step=0, model_id="ground_truth/" + ep.obj.object_id,
        properties=[PE(name=n, unit=u, mean=float(props[n]), std=0.0) for n, u in zip(PROPERTY_NAMES, PROPERTY_UNITS)],
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=M.pose_msg(ep.object_pose[0]), covariance=cov),
        visual_latent_mean=np.zeros(0, np.float32), visual_latent_var=np.zeros(0, np.float32),
        tactile_latent_mean=np.zeros(0, np.float32), tactile_latent_var=np.zeros(0, np.float32),
        visual_observed=False, tactile_observed=False, v2t_prior_weight=0.0, t2v_prior_weight=0.0)
    latched.append(("/ground_truth/object_properties", M.ser(gt, TOPICS["/ground_truth/object_properties"])))
    yield iter([(t_start, k, topic, data) for k, (topic, data) in enumerate(latched)])

    def clouds():
        PF = T["sensor_msgs/msg/PointField"]
        fields = [PF(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")]
        for st, pts in ep.clouds:
            pts = np.ascontiguousarray(pts, dtype="<f4")
            msg = T["sensor_msgs/msg/PointCloud2"](
                header=M.header(st, "world"), height=1, width=pts.shape[0], fields=fields, is_bigendian=False,
                point_step=12, row_step=12 * pts.shape[0], data=pts.view(np.uint8).ravel(), is_dense=True)
            yield (int(st), 10, "/camera/points", M.ser(msg, TOPICS["/camera/points"]))
    yield clouds()

    def color_raw():
        for st, img in zip(ep.frame_stamps_ns, ep.color):
            img = np.ascontiguousarray(img if resize is None else resize.color(img), dtype=np.uint8)
            msg = T["sensor_msgs/msg/Image"](header=M.header(st, cam.frame_id), height=img.shape[0],
                                             width=img.shape[1], encoding="rgb8", is_bigendian=0,
                                             step=img.shape[1] * 3, data=img.ravel())
            yield (int(st), 20, RAW_COLOR_TOPIC, M.ser(msg, "sensor_msgs/msg/Image"))

    def color():
        for st, img in zip(ep.frame_stamps_ns, ep.color):
            img = img if resize is None else resize.color(img)
            ok, enc = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                                   [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            msg = T["sensor_msgs/msg/CompressedImage"](header=M.header(st, cam.frame_id),
                                                       format="rgb8; jpeg compressed bgr8",
                                                       data=np.frombuffer(enc.tobytes(), dtype=np.uint8))
            yield (int(st), 20, COLOR_TOPIC, M.ser(msg, TOPICS[COLOR_TOPIC]))
    yield color_raw() if profile is not None and profile.color_raw else color()

    def depth():
        for st, dep in zip(ep.frame_stamps_ns, ep.depth):
            dep = dep if resize is None else resize.depth(dep)
            mm = np.where(np.isfinite(dep), np.rint(dep * 1000.0), 0.0)
            mm = np.clip(mm, 0, 65535).astype("<u2")
            msg = T["sensor_msgs/msg/Image"](header=M.header(st, cam.frame_id), height=dep.shape[0],
                                             width=dep.shape[1], encoding="16UC1", is_bigendian=0,
                                             step=dep.shape[1] * 2,
                                             data=mm.view(np.uint8).ravel())
            yield (int(st), 21, "/camera/depth/image_raw", M.ser(msg, "sensor_msgs/msg/Image"))
    yield depth()

    yield ((int(st), 30, "/gripper/pose", M.pose_stamped(st, "world", p))
           for st, p in zip(ep.gripper_stamps_ns, ep.gripper_pose))

    IA = T["cmlf_msgs/msg/InteractionAction"]

    def actions():
        for st, a, ph in zip(ep.action_stamps_ns, ep.action, ep.phase):
            msg = IA(header=M.header(st, "tool0"), gripper_width=float(a[0]), lift_velocity=float(a[1]),
                     rotation_velocity=float(a[2]), phase=int(ph))
            yield (int(st), 31, "/gripper/action", M.ser(msg, TOPICS["/gripper/action"]))
    yield actions()

    def joint_states():
        JS = T["sensor_msgs/msg/JointState"]
        for st, w in zip(ep.width_stamps_ns, ep.measured_width):
            msg = JS(header=M.header(st, ""), name=[WIDTH_JOINT], position=np.array([float(w)]),
                     velocity=np.zeros(0), effort=np.zeros(0))
            yield (int(st), 32, JOINT_STATES_TOPIC, M.ser(msg, TOPICS[JOINT_STATES_TOPIC]))
    if ep.measured_width is not None:
        yield joint_states()

    def tactile(k, stream, topic):
        for st, d in zip(stream.stamps_ns, tactile_cdr(stream, stream.frame_id)):
            yield (int(st), 40 + k, topic, d)

    if profile is not None and profile.driver is not None:
        register_vendor_types(M.ts)
        rng = np.random.default_rng(profile.seed)
        for k, (stream, topic) in enumerate(zip(ep.tactile, profile.tactile_topics)):
            msgs = vendor_messages(stream, M.ts, profile.driver, topic.strip("/").replace("/", "_"), rng)
            yield _tagged(msgs, 40 + k, topic)
    else:
        for k, (stream, topic) in enumerate(zip(ep.tactile, ("/tactile/left/state", "/tactile/right/state"))):
            yield tactile(k, stream, topic)

    yield ((int(st), 50, "/mocap/object_pose", M.pose_stamped(st, "world", p))
           for st, p in zip(ep.mocap_stamps_ns, ep.object_pose))


def _topic_types(profile: BagProfile | None, episode: Episode | None = None) -> dict[str, str]:
    """Topic -> type of a bag of `episode` written with `profile` (the suite's names: renamed on
    writing); an episode without measured widths (read from an older bag) has no joint states."""
    types = dict(TOPICS)
    if episode is not None and episode.measured_width is None:
        del types[JOINT_STATES_TOPIC]
    if profile is None:
        return types
    if profile.color_raw:
        del types[COLOR_TOPIC]
        types[RAW_COLOR_TOPIC] = "sensor_msgs/msg/Image"
    if profile.driver is not None:
        for topic, vendor in zip(("/tactile/left/state", "/tactile/right/state"), profile.tactile_topics):
            del types[topic]
            types[vendor] = SENSOR_STATE_TYPE
    return types


def write_episode_bag(episode: Episode, path, *, overwrite: bool = False, profile: BagProfile | None = None) -> Path:
    """Write `episode` as a rosbag2 directory at `path` (MCAP, zstd storage compression, version 9),
    recorded as the rig of `profile` does (default: the suite's own topics and messages)."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (CLI: --overwrite) to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    # written as <parent>/.<name>.partial/<name>, then moved into place: the storage file and the
    # metadata already carry the final name, and a crash leaves only the hidden .partial folder
    wrap = path.parent / f".{path.name}.partial"
    shutil.rmtree(wrap, ignore_errors=True)
    wrap.mkdir(parents=True)
    tmp = wrap / path.name
    M = _Msgs()
    try:
        writer = _Writer(tmp, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        with writer:
            conns = {}
            if profile is not None and profile.driver is not None:
                register_vendor_types(M.ts)
            rename = profile.rename if profile is not None else {}
            for topic, msgtype in _topic_types(profile, episode).items():
                conns[topic] = writer.add_connection(rename.get(topic, topic), msgtype, typestore=M.ts,
                                                     offered_qos_profiles=[_qos(topic)])
            for st, _, topic, data in heapq.merge(*_streams(episode, M, profile), key=lambda x: (x[0], x[1])):
                writer.write(conns[topic], st, data)
        if path.exists():
            shutil.rmtree(path)
        tmp.rename(path)
    finally:
        shutil.rmtree(wrap, ignore_errors=True)
    return path


def bag_size_bytes(path) -> int:
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())

