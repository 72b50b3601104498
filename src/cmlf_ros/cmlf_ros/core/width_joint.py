"""The finger opening in a gripper driver's sensor_msgs/JointState (ROS-free).

The suite's own bags carry one joint, ``gripper_width``, whose position is the opening in m.
A lab's driver names its joints its own way and may report one joint per finger or a knuckle
angle; :class:`WidthJoint` says how to read the opening from it:

    width (m) = offset_m + scale * (sum of the positions of `joints`)

* the suite (default): ``joints=("gripper_width",)``;
* a Franka Hand (franka_ros2): ``joints=("panda_finger_joint1", "panda_finger_joint2")``, each
  finger's travel from the centre, so their sum is the opening;
* a driver that reports one knuckle angle (rad): that joint, with the slope and the opening
  at angle 0 from its datasheet (a linear map; the stiffness evidence reads differences of
  the width, the finger footprint of the mask its absolute value).

A message that lacks any of the joints carries no width; the nodes and the bag reader count
such messages and say which joints the message had, so a misnamed joint is not lost silently.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

WIDTH_JOINT = "gripper_width"


@dataclass(frozen=True)
class WidthJoint:
    """`joints` whose positions sum to the opening, times `scale`, plus `offset_m` (m)."""

    joints: tuple[str, ...] = (WIDTH_JOINT,)
    scale: float = 1.0
    offset_m: float = 0.0

    def __post_init__(self) -> None:
        joints = tuple(self.joints)
        object.__setattr__(self, "joints", joints)
        if not joints or any(not isinstance(j, str) or not j.strip() for j in joints):
            raise ValueError(f"width joints: expected one or more non-empty joint names, got {list(joints)!r}")
        if len(set(joints)) != len(joints):
            raise ValueError(f"width joints: {list(joints)!r} names a joint twice")
        for name, v in (("scale", self.scale), ("offset", self.offset_m)):
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"width {name}: expected a finite number, got {v!r}")
        if self.scale == 0.0:
            raise ValueError("width scale: expected a non-zero factor (m per unit of the joint positions), got 0")

    def width(self, names: Sequence[str], positions: Sequence[float]) -> float | None:
        """The opening (m) of one JointState (`names` (N,), `positions` (N,)), or None where a
        joint is missing or a position is not finite. A message without names and with one
        position is read as the single joint, for drivers that leave the name empty."""
        names = list(names)
        if all(j in names for j in self.joints):
            idx = [names.index(j) for j in self.joints]
        elif not names and len(positions) == 1 and len(self.joints) == 1:
            idx = [0]
        else:
            return None
        if any(i >= len(positions) for i in idx):
            return None
        vals = [float(positions[i]) for i in idx]
        if not all(math.isfinite(v) for v in vals):
            return None
        return self.offset_m + self.scale * sum(vals)

    def missing_note(self, names: Sequence[str], topic: str = "/gripper/joint_states") -> str:
        """Why a message with joints `names` gave no width: one line for a warning."""
        shown = list(names)[:8]
        more = f" and {len(names) - 8} more" if len(names) > 8 else ""
        return (f"{topic}: no width joint {list(self.joints)} in the message's joints {shown}{more}: its measured "
                f"finger opening is not used (set width_joints / --width-joints to the driver's joint names)")
