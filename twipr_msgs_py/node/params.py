"""ROS parameters of a node, declared from the cores' schema (`twipr_msgs_py.params.schema`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node
from rclpy.parameter import Parameter

from twipr_msgs_py.errors import ParameterError
from twipr_msgs_py.params.file import unflatten
from twipr_msgs_py.params.schema import ParamSpec, Section


class NodeParameterError(ParameterError):
    """A node parameter is missing, of the wrong type or out of its range."""


def _float_range(lo: float | None, hi: float | None) -> FloatingPointRange:
    big = 1e300  # the descriptor needs finite bounds; "unbounded" side = ±1e300
    return FloatingPointRange(
        from_value=float(-big if lo is None else lo),
        to_value=float(big if hi is None else hi),
        step=0.0,
    )


def _int_range(lo: float | None, hi: float | None) -> IntegerRange:
    big = 2**62
    return IntegerRange(
        from_value=int(-big if lo is None else lo), to_value=int(big if hi is None else hi),
        step=1,
    )


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The ROS ParameterDescriptor of a declared parameter (type, description, range)."""
    default = spec.default
    desc = ParameterDescriptor(name=spec.name, description=spec.summary, read_only=True)
    if isinstance(default, bool):
        desc.type = ParameterType.PARAMETER_BOOL
    elif isinstance(default, int):
        desc.type = ParameterType.PARAMETER_INTEGER
        desc.integer_range = [_int_range(spec.min, spec.max)]
    elif isinstance(default, float):
        desc.type = ParameterType.PARAMETER_DOUBLE
        desc.floating_point_range = [_float_range(spec.min, spec.max)]
    elif isinstance(default, str):
        desc.type = ParameterType.PARAMETER_STRING
        if spec.choices:
            desc.additional_constraints = "one of: " + ", ".join(spec.choices)
    elif isinstance(default, (list, tuple)):
        if all(isinstance(v, str) for v in default):
            desc.type = ParameterType.PARAMETER_STRING_ARRAY
        elif all(isinstance(v, bool) for v in default) and default:
            desc.type = ParameterType.PARAMETER_BOOL_ARRAY
        elif all(isinstance(v, int) and not isinstance(v, bool) for v in default) and default:
            desc.type = ParameterType.PARAMETER_INTEGER_ARRAY
        else:
            desc.type = ParameterType.PARAMETER_DOUBLE_ARRAY
        limits = []
        if spec.length is not None:
            limits.append(f"{spec.length} elements")
        if spec.min is not None or spec.max is not None:
            limits.append(f"every element in [{spec.min}, {spec.max}]")
        desc.additional_constraints = ", ".join(limits)
    else:
        raise NodeParameterError(f"parameter {spec.name}: unsupported default {default!r}")
    return desc


_ARRAY_TYPES = {
    ParameterType.PARAMETER_STRING_ARRAY: Parameter.Type.STRING_ARRAY,
    ParameterType.PARAMETER_DOUBLE_ARRAY: Parameter.Type.DOUBLE_ARRAY,
    ParameterType.PARAMETER_INTEGER_ARRAY: Parameter.Type.INTEGER_ARRAY,
    ParameterType.PARAMETER_BOOL_ARRAY: Parameter.Type.BOOL_ARRAY,
}


def _widened(value: Any, desc: ParameterDescriptor) -> Any:
    """`value` as the declared type where YAML or `-p x:=1` gave a compatible one (an
    integer for a float, `[1, 2]` for a float array); anything else unchanged."""
    if desc.type == ParameterType.PARAMETER_DOUBLE and isinstance(value, int) \
            and not isinstance(value, bool):
        return float(value)
    if desc.type == ParameterType.PARAMETER_DOUBLE_ARRAY and value is not None:
        return [float(x) for x in value]
    return value


def _declare(node: Node, name: str, default: Any, desc: ParameterDescriptor) -> Any:
    """Declare one parameter; an override of a compatible type is widened first.

    rclpy rejects an integer override of a float parameter. Then the override is read
    through a dynamically typed probe declaration, widened, and the parameter declared
    with its own type and that value (public rclpy API only).
    """
    try:
        return node.declare_parameter(name, default, desc).value
    except InvalidParameterTypeException:
        pass
    probe = ParameterDescriptor(name=name, dynamic_typing=True)
    given = node.declare_parameter(name, None, probe).value
    node.undeclare_parameter(name)
    value = _widened(given, desc)
    return node.declare_parameter(name, value, desc, ignore_override=True).value


def declare_sections(node: Node, sections: Sequence[type[Section]]) -> dict[str, Any]:
    """Declare every parameter of `sections` (twipr_msgs_py.params.schema) on `node`.

    Each gets the descriptor of its spec (type, description with unit, range, choices);
    `--params-file` / `-p` overrides apply (an integer given for a float parameter is
    accepted). Returns the values as a nested mapping ({"robot": {...}, "seed": 0, ...}),
    ready for the cores' own `from_mapping` loaders.

    Raises
    ------
    NodeParameterError : a value of the wrong type or out of its range, naming it.
    """
    out: dict[str, Any] = {}
    for section in sections:
        for spec in section.specs():
            desc = descriptor(spec)
            default = list(spec.default) if spec.is_array else spec.default
            value_default = _ARRAY_TYPES[desc.type] if spec.is_array and not default \
                else default
            try:
                value = _declare(node, spec.name, value_default, desc)
            except Exception as exc:  # rclpy raises several unrelated exception types
                raise NodeParameterError(f"parameter {spec.name}: {exc}") from exc
            if spec.is_array:
                value = list(value or [])
            try:
                clean = spec.check(value)
            except ParameterError as exc:
                raise NodeParameterError(f"parameter {exc}") from exc
            out[spec.name] = list(clean) if isinstance(clean, tuple) else clean
    return unflatten(out)


def use_sim_time(node: Node, default: bool = True) -> None:
    """Make `node` follow /clock (sim time) when `default` is True.

    A graph node other than the plant always runs on the plant's /clock: lockstep needs
    it, and the graph has no wall-clock mode for them.
    """
    if default and not node.get_parameter("use_sim_time").value:
        node.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, True)])
