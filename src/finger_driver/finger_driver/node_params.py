"""Declarative ROS parameters for the driver nodes: a schema, its declaration with
descriptors (description with units, ranges) and the validate/apply callback pair.

A node lists :class:`ParamSpec` entries; :func:`declare` declares them, :func:`values`
reads them back as the flat ``{dotted.name: value}`` mapping the pure cores take
(``finger_control.params_file.load_params`` gives the same mapping from YAML), and
:func:`install_callbacks` validates a whole candidate set in the on-set callback
(no side effect) and applies it in the post-set callback.

Specs without a default (``default=None``) are the shared hardware values of
``config/hardware.yaml`` (``/**``): they are declared typed but unset, so a node
started without that file says so instead of running on made-up calibration.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

_TYPES = {
    "bool": Parameter.Type.BOOL,
    "int": Parameter.Type.INTEGER,
    "double": Parameter.Type.DOUBLE,
    "string": Parameter.Type.STRING,
    "int[]": Parameter.Type.INTEGER_ARRAY,
    "double[]": Parameter.Type.DOUBLE_ARRAY,
}


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter.

    Attributes:
        name: dotted name (``pots.offset``).
        kind: ``bool``, ``int``, ``double``, ``string``, ``int[]`` or ``double[]``.
        default: the default value, or ``None`` for a value that must come from a
            params file (declared typed, unset).
        description: what it is, with its unit in brackets.
        low: smallest value (numbers only), or ``None``.
        high: largest value (numbers only), or ``None``.
        read_only: cannot change after start-up.
    """

    name: str
    kind: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = False

    def descriptor(self) -> ParameterDescriptor:
        """The ROS parameter descriptor."""
        descriptor = ParameterDescriptor(
            name=self.name,
            type=_TYPES[self.kind].value,
            description=self.description,
            read_only=self.read_only,
        )
        if self.low is not None and self.high is not None:
            if self.kind == "double":
                descriptor.floating_point_range = [
                    FloatingPointRange(from_value=float(self.low), to_value=float(self.high), step=0.0)
                ]
            elif self.kind == "int":
                descriptor.integer_range = [
                    IntegerRange(from_value=int(self.low), to_value=int(self.high), step=0)
                ]
        return descriptor


def declare(node: Node, specs: Iterable[ParamSpec]) -> None:
    """Declare every spec on ``node`` (params-file overrides apply)."""
    for spec in specs:
        value = _TYPES[spec.kind] if spec.default is None else spec.default
        node.declare_parameter(spec.name, value, spec.descriptor())


def values(node: Node, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """The specs' current values as a flat mapping; unset ones are left out."""
    result: dict[str, Any] = {}
    for spec in specs:
        try:
            parameter = node.get_parameter(spec.name)
        except ParameterUninitializedException:
            continue
        if parameter.type_ != Parameter.Type.NOT_SET:
            value = parameter.value
            result[spec.name] = list(value) if spec.kind.endswith("[]") else value
    return result


def install_callbacks(
    node: Node,
    specs: Iterable[ParamSpec],
    validate: Callable[[Mapping[str, Any]], str | None],
    apply: Callable[[Mapping[str, Any]], None],
) -> None:
    """Validate-then-apply parameter updates as a whole.

    Args:
        node: the node.
        specs: its parameter schema.
        validate: ``validate(candidate)`` returns ``None`` when the full candidate set
            (current values with the update applied) is acceptable, else the reason.
            Must not have side effects.
        apply: ``apply(current)`` takes the new full set after a successful update.
    """
    specs_list = list(specs)
    kinds = {spec.name: spec.kind for spec in specs_list}

    def on_set(parameters: list[Parameter]) -> SetParametersResult:
        candidate = values(node, specs_list)
        for parameter in parameters:
            kind = kinds.get(parameter.name)
            if kind is not None:
                value = parameter.value
                candidate[parameter.name] = list(value) if kind.endswith("[]") else value
        reason = validate(candidate)
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def post_set(parameters: list[Parameter]) -> None:
        if any(parameter.name in kinds for parameter in parameters):
            apply(values(node, specs_list))

    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(post_set)


BUS_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "interface", "string", "socketcand", "python-can interface (socketcand, virtual, socketcan, ...)"
    ),
    ParamSpec("channel", "string", "can0", "python-can channel (can0, a virtual bus name, ...)"),
    ParamSpec(
        "bitrate", "int", 0, "[bit/s] passed to the interface; 0 = leave the interface's own", 0, 8_000_000
    ),
    ParamSpec(
        "bus_kwargs",
        "string",
        "",
        "extra python-can arguments: JSON object or key=value,... (socketcand: host, port)",
    ),
)
"""Bus parameters, shared with the F/T reader."""
