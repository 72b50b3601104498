"""QoS profiles of the cmlf nodes' publishers and subscriptions."""
from __future__ import annotations

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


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
