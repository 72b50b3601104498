"""Read a recorded episode bag back into the simulator's in-memory ``Episode`` (ROS-free).

This is what lets offline tools (batch inference, evaluation of recorded runs,
the end-to-end tests) feed a *bag* through exactly the same core pre-processing as
the dataset builder feeds an in-memory simulated episode, so node output can be
compared with offline batch inference on the same data.

Topics read (DESIGN.md section 3): /camera/color/image_raw (rgb8/bgr8/mono8) or
.../compressed, /camera/depth/image_raw (32FC1 m or 16UC1 mm),
/camera/color/camera_info, /camera/pose, /camera/points, /gripper/pose,
/gripper/action, /gripper/joint_states (optional: the measured finger opening, read by a
``core.width_joint.WidthJoint``), /tactile/{left,right}/state, /mocap/object_pose and
/ground_truth/object_properties (matched to the catalog to name the object). Instead of the
two /tactile topics a bag may carry the PapillArray driver's ``SensorState`` messages
(:mod:`.vendor_tactile`: decoded from the definition stored in the bag, converted to SI).

The ~40 k tactile messages are decoded in bulk (:mod:`cmlf_ros.cdr.tactile`, the layout the tactile
restructurer node reads): 0.03 s per sensor instead of ~1 s through rosbags' message
objects. Frames go straight into one array per image topic (:class:`FrameStore`). Together:
read_episode of a bundled bag 4.7-6.1 -> 2.0-2.3 s, peak RSS 2.35 -> 1.26 GB, identical arrays.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..cdr import TactileCdrError, decode_tactile
from ..core.papillarray import SENSOR_STATE_TYPE
from ..core.rig_topics import camera_aliases
from ..core.catalog import ObjectSpec, aligned_objects, surprise_objects
from ..core.episode import CameraModel, Episode, TactileStream
from ..core.phases import IDLE
from ..core.width_joint import WidthJoint
from .episode_check import EpisodeCoverage, episode_coverage
from .episode_streams import DEPTH_TOPIC, GROUND_TRUTH_TOPIC, JOINT_STATES_TOPIC, EpisodeStreams
from .episode_streams import ground_truth as _ground_truth
from .episode_streams import header_ns as _stamp
from .errors import EpisodeBagError
from .frames import FrameStore, decode_color, decode_depth, small_page_array, stack_small_pages
from .reader import BagReader
from .typestore import typestore
from .vendor_tactile import bag_typestore, read_vendor_stream, vendor_topics

__all__ = ["COLOR_TOPICS", "DEPTH_TOPIC", "EPISODE_TOPICS", "GROUND_TRUTH_TOPIC", "OPTIONAL_TOPICS",
           "REQUIRED_TOPICS", "EpisodeBagError", "EpisodeRead", "FrameStore", "decode_color", "decode_depth",
           "match_object", "read_action_phases", "read_episode", "read_episode_checked", "read_ground_truth",
           "small_page_array", "stack_small_pages"]

COLOR_TOPICS = ("/camera/color/image_raw", "/camera/color/image_raw/compressed")
TACTILE_TOPICS = ("/tactile/left/state", "/tactile/right/state")


def match_object(props: dict[str, float]) -> ObjectSpec | None:
    """Catalog object whose ground-truth properties equal `props` (None if none does)."""
    for obj in (*aligned_objects(), *surprise_objects()):
        ref = obj.properties()
        if all(abs(float(ref[k]) - float(props.get(k, np.nan))) <= 1e-6 * max(1.0, abs(ref[k])) for k in ref):
            return obj
    return None


def read_ground_truth(path: str | Path) -> dict[str, float]:
    """The bag's /ground_truth/object_properties (name -> mean, SI), the last one recorded;
    {} if it has none. Only that topic is decoded."""
    store = typestore()
    props: dict[str, float] = {}
    with BagReader(path) as bag:
        info = bag.topics.get(GROUND_TRUTH_TOPIC)
        if info is None:
            return props
        if info.msgtype not in OPTIONAL_TOPICS[GROUND_TRUTH_TOPIC]:
            raise EpisodeBagError(f"{path}: {GROUND_TRUTH_TOPIC} has type {info.msgtype}, "
                                  f"expected {OPTIONAL_TOPICS[GROUND_TRUTH_TOPIC][0]}")
        for _, _, raw in bag.messages(topics=[GROUND_TRUTH_TOPIC]):
            try:
                props = _ground_truth(store.deserialize_cdr(raw, info.msgtype))
            except Exception as exc:  # noqa: BLE001 - a damaged message of any kind
                raise EpisodeBagError(f"{path}: {GROUND_TRUTH_TOPIC}: malformed message "
                                      f"({type(exc).__name__}: {exc})") from None
    return props


def read_action_phases(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """/gripper/action of a bag in recorded order: header stamps (n,) int64 ns and phases
    (n,) int64. Only that topic is decoded. EpisodeBagError if the bag has none."""
    store = typestore()
    with BagReader(path) as bag:
        info = bag.topics.get("/gripper/action")
        if info is None:
            raise EpisodeBagError(f"{path}: no /gripper/action topic")
        stamps, phases = [], []
        for _, _, raw in bag.messages(topics=["/gripper/action"]):
            msg = store.deserialize_cdr(raw, info.msgtype)
            stamps.append(_stamp(msg.header))
            phases.append(int(msg.phase))
    return np.asarray(stamps, np.int64), np.asarray(phases, np.int64)


# Topics read_episode decodes, with the types it can decode. A topic outside this table is
# never read, whatever its type; an optional topic whose type differs is ignored (and listed).
REQUIRED_TOPICS = {
    "/gripper/action": ("actions", ("cmlf_msgs/msg/InteractionAction",)),
    "/tactile/left/state": ("left tactile", ("cmlf_msgs/msg/TactileSensorState",)),
    "/tactile/right/state": ("right tactile", ("cmlf_msgs/msg/TactileSensorState",)),
    "/camera/color/camera_info": ("camera intrinsics", ("sensor_msgs/msg/CameraInfo",)),
    "/camera/pose": ("camera pose", ("geometry_msgs/msg/PoseStamped",)),
    DEPTH_TOPIC: ("depth", ("sensor_msgs/msg/Image",)),
}
COLOR_TYPES = {COLOR_TOPICS[0]: ("sensor_msgs/msg/Image",), COLOR_TOPICS[1]: ("sensor_msgs/msg/CompressedImage",)}
OPTIONAL_TOPICS = {
    "/camera/points": ("sensor_msgs/msg/PointCloud2",),
    "/gripper/pose": ("geometry_msgs/msg/PoseStamped",),
    JOINT_STATES_TOPIC: ("sensor_msgs/msg/JointState",),
    "/mocap/object_pose": ("geometry_msgs/msg/PoseStamped",),
    GROUND_TRUTH_TOPIC: ("cmlf_msgs/msg/ObjectProperties",),
}

# Every topic read_episode may read (what a completeness check needs to scan).
EPISODE_TOPICS = [*REQUIRED_TOPICS, *COLOR_TOPICS, *OPTIONAL_TOPICS]


@dataclass
class EpisodeRead:
    """What :func:`read_episode_checked` read: the episode, its ground truth (name -> SI
    mean; {} when the bag has none), its coverage (steps the readable part holds, damage the
    reader met) and notes on topics it ignored."""

    episode: Episode
    truth: dict[str, float]
    coverage: EpisodeCoverage
    notes: list[str] = field(default_factory=list)


def _topics_to_read(path, types: dict[str, str], vendor: tuple[str, str] | None = None
                    ) -> tuple[list[str], str, list[str]]:
    """(topics to decode, the color topic, notes on ignored optional topics); EpisodeBagError
    naming every required topic that is missing or of another type. `vendor`: the (left, right)
    SensorState topics that replace the two /tactile topics."""
    color_topic = next((t for t in COLOR_TOPICS if t in types), None)
    missing, wrong, notes = [], [], []
    required = dict(REQUIRED_TOPICS)
    if vendor is not None:
        for topic in TACTILE_TOPICS:
            del required[topic]
        for topic, side in zip(vendor, ("left", "right")):
            required[topic] = (f"{side} tactile", (SENSOR_STATE_TYPE,))
    for topic, (why, ok) in required.items():
        if topic not in types:
            missing.append(f"{topic} ({why})")
        elif types[topic] not in ok:
            wrong.append(f"{topic} has type {types[topic]}, expected {' or '.join(ok)}")
    if color_topic is None:
        missing.append(" or ".join(COLOR_TOPICS) + " (color)")
    elif types[color_topic] not in COLOR_TYPES[color_topic]:
        wrong.append(f"{color_topic} has type {types[color_topic]}, expected {COLOR_TYPES[color_topic][0]}")
    if missing or wrong:
        raise EpisodeBagError(f"{path}: " + "; ".join(
            (["episode bag lacks " + ", ".join(missing)] if missing else []) + wrong))
    read = [*required, color_topic]
    for topic, ok in OPTIONAL_TOPICS.items():
        if topic not in types:
            continue
        if types[topic] in ok:
            read.append(topic)
        else:
            notes.append(f"{topic} ignored: type {types[topic]}, expected {ok[0]}")
    return read, color_topic, notes


def read_episode(path: str | Path, allow_partial: bool = False,
                 tactile_topics: tuple[str, str] | None = None,
                 width_joint: WidthJoint | None = None) -> tuple[Episode, dict[str, float]]:
    """(Episode, ground-truth properties) of an episode bag: :func:`read_episode_checked`."""
    r = read_episode_checked(path, allow_partial, tactile_topics, width_joint)
    return r.episode, r.truth


def read_episode_checked(path: str | Path, allow_partial: bool = False,
                         tactile_topics: tuple[str, str] | None = None,
                         width_joint: WidthJoint | None = None) -> EpisodeRead:
    """Decode an episode bag into an ``Episode`` plus its ground-truth properties.

    Only the topics of ``REQUIRED_TOPICS`` / ``OPTIONAL_TOPICS`` are read, so a topic of a
    type not installed here does not matter. A message that does not decode is dropped and
    counted (``coverage.damage``). ``Episode.obj`` is the catalog object matching the ground
    truth (None if the bag has none or it matches no catalog entry); ``config``, ``seed``,
    ``repetition`` are not recorded in a bag and are None / -1. ``true_mask`` is empty (F, 0, 0).

    `tactile_topics`: the (left, right) topics of a bag with the PapillArray driver's
    SensorState messages (default ``core.papillarray.DEFAULT_TOPICS``); a bag with both
    /tactile topics is read as before. `width_joint`: how /gripper/joint_states carries the
    finger opening (default: the joint ``gripper_width``); messages without it are counted in
    the notes.

    Errors: BagError (cannot open the bag), EpisodeBagError (a required topic is missing or of
    another type), EpisodeIncompleteError (the readable part ends before the episode does,
    :mod:`.episode_check`) unless `allow_partial`.
    """
    store = typestore()
    malformed: dict[str, int] = {}
    last_read: int | None = None
    with BagReader(path) as bag:
        # a bag recorded with realsense-ros names is read under the suite's names
        alias = camera_aliases(bag.topics)
        back = {v: k for k, v in alias.items()}
        types = {alias.get(name, name): info.msgtype for name, info in bag.topics.items()}
        vendor = None if all(t in types for t in TACTILE_TOPICS) else vendor_topics(path, bag.topics, tactile_topics)
        read, color_topic, notes = _topics_to_read(path, types, vendor)
        side_of = dict(zip(vendor or TACTILE_TOPICS, ("left", "right")))
        vstore = bag_typestore(bag.topics) if vendor else None
        st = EpisodeStreams(bag, back.get(color_topic, color_topic), back.get(DEPTH_TOPIC, DEPTH_TOPIC), width_joint)
        st.color_topic = color_topic
        for topic, t_log, raw in bag.messages(topics=[back.get(t, t) for t in read]):
            topic = alias.get(topic, topic)
            last_read = t_log if last_read is None else max(last_read, t_log)
            if topic in side_of:                   # decoded per sensor after the loop
                st.tac_raw[side_of[topic]].append(raw)
                continue
            try:
                st.add(topic, store.deserialize_cdr(raw, types[topic]), types[topic])
            except Exception:  # noqa: BLE001 - a damaged message of any kind is dropped, counted, reported
                malformed[topic] = malformed.get(topic, 0) + 1
        damage = [str(s) for s in bag.skipped]
    if vendor is None:
        streams = [_tactile_stream(sid, side, st.tac_raw[side], types[f"/tactile/{side}/state"], store, path,
                                   malformed) for sid, side in enumerate(("left", "right"))]
    else:
        streams = []
        for sid, (side, topic) in enumerate(zip(("left", "right"), vendor)):
            vr = read_vendor_stream(path, topic, st.tac_raw[side], vstore, sid, f"tactile_{side}")
            streams.append(vr.stream)
            if vr.malformed:
                malformed[topic] = vr.malformed
                notes.append(f"{topic}: first malformed message: {vr.first_problem}")
            if vr.note(topic):
                notes.append(vr.note(topic))
    damage += [f"{topic}: {n} malformed messages dropped" for topic, n in malformed.items()]
    width_note = st.width_note()
    if width_note:
        notes.append(width_note)
    coverage = episode_coverage(st.act_t, st.phase, last_read, damage=tuple(damage))
    coverage.check(path, allow_partial)
    if st.K is None or st.T_world_cam is None:
        raise EpisodeBagError(f"{path}: no camera_info or camera pose message")
    stamps = sorted(set(st.colors.row) & set(st.depths.row))
    if not stamps:
        raise EpisodeBagError(f"{path}: no color frame with a depth frame of the same stamp")
    phase_a = np.asarray(st.phase, np.uint8)
    active = np.flatnonzero(phase_a != IDLE)
    if active.size == 0:
        raise EpisodeBagError(f"{path}: /gripper/action never leaves IDLE, so the episode has no start (t0)")
    episode = Episode(
        obj=match_object(st.props) if st.props else None, config=None, seed=-1, repetition=-1,
        t0_ns=int(np.asarray(st.act_t, np.int64)[active[0]]),
        camera=CameraModel(width=st.width, height=st.height, K=st.K, T_world_cam=st.T_world_cam,
                           frame_id=st.cam_frame),
        frame_stamps_ns=np.asarray(stamps, np.int64),
        color=st.colors.take(stamps),
        depth=st.depths.take(stamps),
        true_mask=np.zeros((len(stamps), 0, 0), bool),
        clouds=st.clouds,
        gripper_stamps_ns=np.asarray(st.grip_t, np.int64),
        gripper_pose=np.asarray(st.grip, np.float64).reshape(-1, 7),
        action_stamps_ns=np.asarray(st.act_t, np.int64), action=np.asarray(st.act, np.float32).reshape(-1, 3),
        phase=phase_a,
        tactile=(streams[0], streams[1]),
        mocap_stamps_ns=np.asarray(st.mocap_t, np.int64),
        object_pose=np.asarray(st.mocap, np.float64).reshape(-1, 7),
        width_stamps_ns=np.asarray(st.width_t, np.int64) if st.width_t else None,
        measured_width=np.asarray(st.width_m, np.float64) if st.width_t else None,
    )
    return EpisodeRead(episode, st.props, coverage, notes)


def _tactile_stream(sensor_id: int, side: str, raws: list[bytes], msgtype: str, store, path,
                    malformed: dict[str, int] | None = None) -> TactileStream:
    """One sensor's serialized messages -> TactileStream: decoded in bulk (cdr.tactile), or
    message by message with rosbags for what the bulk decoder does not read (big-endian CDR,
    a damaged message: dropped and counted in `malformed` by topic)."""
    try:
        a = decode_tactile(raws)
        return TactileStream(
            sensor_id=sensor_id, frame_id=a.frame_id, stamps_ns=a.stamps_ns,
            pillar_disp=a.disp, pillar_force=a.force, in_contact=a.in_contact, slip_state=a.slip_state,
            global_force=a.global_force, global_torque=a.global_torque, is_contact=a.is_contact)
    except TactileCdrError:
        pass
    d: dict[str, list] = {k: [] for k in ("t", "disp", "force", "contact", "slip", "gf", "gt", "isc")}
    frame = f"tactile_{side}"
    for raw in raws:
        try:
            msg = store.deserialize_cdr(raw, msgtype)
        except Exception:  # noqa: BLE001 - a damaged message of any kind is dropped and counted
            if malformed is not None:
                topic = f"/tactile/{side}/state"
                malformed[topic] = malformed.get(topic, 0) + 1
            continue
        frame = msg.header.frame_id
        d["t"].append(_stamp(msg.header))
        d["disp"].append([[p.dx, p.dy, p.dz] for p in msg.pillars])
        d["force"].append([[p.fx, p.fy, p.fz] for p in msg.pillars])
        d["contact"].append([p.in_contact for p in msg.pillars])
        d["slip"].append([p.slip_state for p in msg.pillars])
        d["gf"].append([msg.gfx, msg.gfy, msg.gfz])
        d["gt"].append([msg.gtx, msg.gty, msg.gtz])
        d["isc"].append(msg.is_contact)
    try:
        return TactileStream(
            sensor_id=sensor_id, frame_id=frame, stamps_ns=np.asarray(d["t"], np.int64),
            pillar_disp=np.asarray(d["disp"], np.float32), pillar_force=np.asarray(d["force"], np.float32),
            in_contact=np.asarray(d["contact"], bool), slip_state=np.asarray(d["slip"], np.int8),
            global_force=np.asarray(d["gf"], np.float32), global_torque=np.asarray(d["gt"], np.float32),
            is_contact=np.asarray(d["isc"], bool))
    except ValueError as e:   # ragged pillar lists
        raise EpisodeBagError(f"{path}: /tactile/{side}/state messages differ in pillar count ({e})") from None
