"""Node parameters declared with descriptors (type, description, range, read-only).

    p = declare_parameters(node, {"rate_hz": Param(3.0, "publish rate", min=0.1, max=100.0)})
    p.rate_hz   # kept current when the parameter is set
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.node import Node

from ..core.width_joint import WIDTH_JOINT, WidthJoint
from .runtime import NodeConfigError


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


# how /gripper/joint_states carries the finger opening (core/width_joint.py); the filter node
# and the mask projector read it alike
WIDTH_JOINT_PARAMS: dict[str, Param] = {
    "width_joints": Param([WIDTH_JOINT], "joints of /gripper/joint_states whose positions sum to the "
                                             "finger opening (a Franka Hand: panda_finger_joint1, "
                                             "panda_finger_joint2)", read_only=True),
    "width_scale": Param(1.0, "m per unit of the summed width-joint positions (negative for a knuckle angle "
                              "that grows as the fingers close)", read_only=True),
    "width_offset_m": Param(0.0, "finger opening (m) where the width joints read 0", read_only=True),
}


def width_joint(p: Any) -> WidthJoint:
    """The width joint of declared parameters `p` (:data:`WIDTH_JOINT_PARAMS`); NodeConfigError
    naming the parameters when they do not make one."""
    try:
        return WidthJoint(tuple(p.width_joints), float(p.width_scale), float(p.width_offset_m))
    except ValueError as e:
        raise NodeConfigError(f"parameters width_joints / width_scale / width_offset_m: {e}") from None


# Parameter shared by every node that reads recorded sensor streams.
RELIABLE_INPUTS_PARAM = Param(
    False, "subscribe the sensor streams reliable with a deep queue instead of sensor-data QoS "
           "(best effort). For lossless max-rate bag replay: the replay must offer them reliable too "
           "(config/replay_qos_lossless.yaml)", read_only=True)


def declare_parameters(node: Node, specs: Mapping[str, Param]) -> Params:
    """Declare every parameter with a ParameterDescriptor (type, description, range).
    Out-of-range sets (at start-up from a params file or later) are rejected by rclpy."""
    return Params(node, specs)
