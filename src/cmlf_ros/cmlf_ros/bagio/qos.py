"""The QoS a bag recorded, and the QoS the replay offers for it (ROS-free).

:class:`QosProfile` is the part of a recorded profile that matters for replay, parsed from
rosbags' ``Qos``, a mapping, or the YAML string rosbag2 writes into metadata.yaml and the MCAP
channel metadata. :func:`replay_qos` is rosbag2's adaptation rule; :func:`load_qos_overrides`
and :func:`apply_qos_override` read and apply rosbag2's ``--qos-profile-overrides-path`` file.
"""
from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import parse_qos

from .errors import BagError

LOG = logging.getLogger(__name__)

__all__ = ["QosProfile", "apply_qos_override", "load_qos_overrides", "replay_qos"]

_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown", 4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown", 4: "best_available"}
_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}


def _enum_name(value: Any, table: dict[int, str]) -> str:
    if hasattr(value, "value"):  # an Enum (rosbags or rclpy)
        value = value.value
    if isinstance(value, int):
        return table.get(value, "unknown")
    return str(value).strip().lower()


@dataclass(frozen=True)
class QosProfile:
    """The parts of a recorded QoS profile that matter for replay."""

    reliability: str = "reliable"  # reliable | best_effort | system_default | ...
    durability: str = "volatile"  # volatile | transient_local | system_default | ...
    history: str = "keep_last"  # keep_last | keep_all | system_default
    depth: int = 10

    @property
    def latched(self) -> bool:
        return self.durability == "transient_local"

    @property
    def reliable(self) -> bool:
        return self.reliability != "best_effort"

    @classmethod
    def from_rosbags(cls, qos: Qos) -> QosProfile:
        return cls(
            reliability=_enum_name(qos.reliability, _RELIABILITY),
            durability=_enum_name(qos.durability, _DURABILITY),
            history=_enum_name(qos.history, _HISTORY),
            depth=int(qos.depth or 0),
        )

    @classmethod
    def from_mapping(cls, item: dict) -> QosProfile:
        return cls(
            reliability=_enum_name(item.get("reliability", 0), _RELIABILITY),
            durability=_enum_name(item.get("durability", 0), _DURABILITY),
            history=_enum_name(item.get("history", 0), _HISTORY),
            depth=int(item.get("depth", 0) or 0),
        )

    @classmethod
    def parse(cls, obj: Any) -> list[QosProfile]:
        """Offered profiles from a rosbags list of ``Qos``, a list of dicts or the YAML
        string that rosbag2 writes (metadata.yaml, MCAP channel metadata)."""
        if not obj:
            return []
        if isinstance(obj, str):
            try:
                obj = parse_qos(obj)
            except Exception:  # noqa: BLE001 - a broken QoS string must not stop replay
                LOG.warning("could not parse offered_qos_profiles %r", obj[:200])
                return []
        out = []
        for item in obj:
            if isinstance(item, Qos):
                out.append(cls.from_rosbags(item))
            elif isinstance(item, dict):
                out.append(cls.from_mapping(item))
            elif isinstance(item, QosProfile):
                out.append(item)
        return out


def replay_qos(offered: Sequence[QosProfile], min_depth: int = 1) -> QosProfile:
    """One profile to offer when replaying a topic recorded with ``offered`` profiles
    (rosbag2's adaptation rule): reliable unless some publisher was best effort,
    transient local only when every publisher was (otherwise volatile); keep-last
    with the largest recorded depth, at least ``min_depth``."""
    if not offered:
        return QosProfile(depth=max(10, min_depth))
    reliability = "best_effort" if any(p.reliability == "best_effort" for p in offered) else "reliable"
    durability = "transient_local" if all(p.latched for p in offered) else "volatile"
    depth = max([p.depth for p in offered] + [1, min_depth])
    return QosProfile(reliability=reliability, durability=durability, history="keep_last", depth=depth)


def load_qos_overrides(path: str | Path) -> dict[str, dict]:
    """QoS overrides in rosbag2's ``--qos-profile-overrides-path`` format: a YAML mapping
    ``topic -> {reliability, durability, history, depth}`` (any subset; strings or ints).
    Topic keys may be shell globs."""
    import yaml

    try:
        doc = yaml.safe_load(Path(path).read_text()) or {}
    except FileNotFoundError:
        raise BagError(f"QoS overrides file not found: {path}") from None
    except yaml.YAMLError as exc:
        raise BagError(f"QoS overrides file {path}: invalid YAML: {exc}") from None
    if not isinstance(doc, dict) or not all(isinstance(v, dict) for v in doc.values()):
        raise BagError(f"QoS overrides file {path}: expected 'topic: {{reliability: ..., depth: ...}}' entries")
    return doc


def apply_qos_override(q: QosProfile, override: dict) -> QosProfile:
    """``q`` with the fields given in ``override`` (rosbag2 override names) replaced."""
    return QosProfile(
        reliability=_enum_name(override["reliability"], _RELIABILITY) if "reliability" in override else q.reliability,
        durability=_enum_name(override["durability"], _DURABILITY) if "durability" in override else q.durability,
        history=_enum_name(override["history"], _HISTORY) if "history" in override else q.history,
        depth=int(override["depth"]) if "depth" in override else q.depth,
    )
