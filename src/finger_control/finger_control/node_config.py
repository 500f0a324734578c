"""Node configuration at the process boundary: checked parameters, one-line errors.

Every node of the stack declares its parameters through :class:`CheckedParameters`
(a mixin before rclpy's ``Node``/``LifecycleNode``). Once a process's ``main()`` has
called :func:`use_arguments` with its command line (``run_node`` and
``control_stack`` do), declaring a parameter:

* applies the node's ``-p name:=value`` and ``-p node:name:=value`` over every params
  file (rcl itself lets a params file's node section beat a bare ``-p``, which goes
  to ``/**``: the documented ``-p bus_kwargs:=...`` would be lost);
* checks EVERY value given for it, also the ones a later file or ``-p`` shadows:
  type (an integer is accepted for a double and widened), range of the descriptor;
  a bad one raises :class:`~finger_control.errors.ParameterConfigError` naming the
  parameter, the value, what is allowed and where it came from.

After the node is built, :func:`check_names` refuses names under a node's own
section (or a bare ``-p``) that the process declares nowhere, suggesting the
nearest declared name. :func:`describe_error` turns any configuration error,
rclpy's included, into that one line. At run time ``set_parameters`` and
``set_parameters_atomically`` widen integers for double parameters too
(``ros2 param set /compliance_controller stiffness.k_yy 800``).
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Iterable, Sequence
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, ParameterValue
from rclpy.node import Node
from rclpy.parameter import Parameter

from finger_control.errors import ParameterConfigError
from finger_control.ros_args import ParamSource, collect_sources, last_source

_SOURCES: list[ParamSource] = []

_T = Parameter.Type
_ALLOWED = {
    _T.BOOL: "true or false",
    _T.INTEGER: "an integer",
    _T.DOUBLE: "a number (double; an integer is accepted)",
    _T.STRING: "a string",
    _T.BOOL_ARRAY: "a list of true/false",
    _T.INTEGER_ARRAY: "a list of integers",
    _T.DOUBLE_ARRAY: "a list of numbers (doubles)",
    _T.STRING_ARRAY: "a list of strings",
    _T.BYTE_ARRAY: "a list of bytes",
}


def use_arguments(argv: Sequence[str]) -> None:
    """Read the process's ``--ros-args`` (call before building the nodes).

    Raises:
        ParamsFileError: a params file is missing or malformed, or a ``-p`` is unusable.
    """
    _SOURCES[:] = collect_sources(argv)


def forget_arguments() -> None:
    """Back to no command line (nodes built afterwards check nothing extra)."""
    _SOURCES.clear()


def sources() -> list[ParamSource]:
    """The values read by :func:`use_arguments`, in order."""
    return list(_SOURCES)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return _is_int(value) or isinstance(value, float)


def _matches(kind: Any, value: Any) -> bool:
    """``value`` (as YAML gives it) is acceptable for a parameter of type ``kind``."""
    scalar = {
        _T.BOOL: lambda v: isinstance(v, bool),
        _T.INTEGER: _is_int,
        _T.DOUBLE: _is_number,
        _T.STRING: lambda v: isinstance(v, str),
    }
    if kind in scalar:
        return bool(scalar[kind](value))
    element = {
        _T.BOOL_ARRAY: _T.BOOL,
        _T.INTEGER_ARRAY: _T.INTEGER,
        _T.DOUBLE_ARRAY: _T.DOUBLE,
        _T.STRING_ARRAY: _T.STRING,
    }.get(kind)
    if element is None:
        return True
    return isinstance(value, (list, tuple)) and all(_matches(element, v) for v in value)


def _range(descriptor: ParameterDescriptor | None) -> tuple[float, float] | None:
    if descriptor is None:
        return None
    for ranges in (descriptor.floating_point_range, descriptor.integer_range):
        if ranges:
            return float(ranges[0].from_value), float(ranges[0].to_value)
    return None


def allowed_text(kind: Any, descriptor: ParameterDescriptor | None) -> str:
    """What a parameter accepts, in words (type, range, constraints)."""
    text = _ALLOWED.get(kind, "any value")
    bounds = _range(descriptor)
    if bounds is not None:
        text += f" in [{bounds[0]:g}, {bounds[1]:g}]"
    if descriptor is not None and descriptor.additional_constraints:
        text += f" ({descriptor.additional_constraints})"
    return text


def _show(value: Any) -> str:
    return repr(list(value)) if isinstance(value, tuple) else repr(value)


def check_value(name: str, kind: Any, descriptor: ParameterDescriptor | None, source: ParamSource) -> None:
    """Raise :class:`ParameterConfigError` when ``source`` does not fit the parameter."""
    value = source.value
    problem = None
    if not _matches(kind, value):
        problem = "expected " + allowed_text(kind, descriptor)
    else:
        bounds = _range(descriptor)
        if bounds is not None and _is_number(value):
            low, high = bounds
            slack = 1e-9 * max(1.0, abs(low), abs(high))
            if not (math.isfinite(value) and low - slack <= value <= high + slack):
                problem = "out of range: expected " + allowed_text(kind, descriptor)
    if problem is not None:
        raise ParameterConfigError(f"parameter {name} = {_show(value)} ({source.origin}): {problem}")


def _static_type(value: Any, descriptor: ParameterDescriptor | None) -> Any:
    """The declared type of a ``declare_parameter(name, value, descriptor)``, or None (dynamic)."""
    if descriptor is not None and descriptor.dynamic_typing:
        return None
    if isinstance(value, Parameter.Type):
        return value
    if isinstance(value, ParameterValue):
        return Parameter.Type(value.type)
    if isinstance(value, Parameter):
        return value.type_
    if value is None:
        return None
    try:
        return Parameter.Type.from_parameter_value(value)
    except TypeError:
        return None


def widen(parameter: Parameter, kind: Any) -> Parameter:
    """An integer (array) value for a double (array) parameter, as a double (array)."""
    if kind == _T.DOUBLE and parameter.type_ == _T.INTEGER:
        return Parameter(parameter.name, _T.DOUBLE, float(parameter.value))
    if kind == _T.DOUBLE_ARRAY and parameter.type_ == _T.INTEGER_ARRAY:
        return Parameter(parameter.name, _T.DOUBLE_ARRAY, [float(v) for v in parameter.value])
    return parameter


class CheckedParameters(Node):  # type: ignore[misc]  # rclpy has no type stubs
    """Mixin for the stack's nodes (list it before ``Node`` / ``LifecycleNode``);
    see the module docstring."""

    _finger_cli_applied = False

    def _apply_command_line(self) -> None:
        """The node's ``-p`` values over its params files (rclpy's own order lets a
        node section beat a bare ``-p``)."""
        self._finger_cli_applied = True
        node = self.get_name()
        for source in _SOURCES:
            if source.from_command_line and source.applies_to(node):
                try:
                    self._parameter_overrides[source.name] = Parameter(source.name, value=source.value)
                except TypeError as err:
                    raise ParameterConfigError(
                        f"parameter {source.name} = {_show(source.value)} ({source.origin}): "
                        f"not a parameter value: {err}"
                    ) from err

    def declare_parameters(
        self, namespace: str, parameters: list[Any], ignore_override: bool = False
    ) -> list[Parameter]:
        """rclpy's ``declare_parameters`` after the checks of the module docstring."""
        if not self._finger_cli_applied:
            self._apply_command_line()
        node = self.get_name()
        for entry in parameters:
            name = namespace + "." + entry[0] if namespace else entry[0]
            value = entry[1] if len(entry) > 1 else None
            descriptor = entry[2] if len(entry) > 2 else None
            kind = _static_type(value, descriptor)
            if kind is None:
                continue
            for source in _SOURCES:
                if source.name == name and source.applies_to(node):
                    check_value(name, kind, descriptor, source)
            override = self._parameter_overrides.get(name)
            if override is not None:
                self._parameter_overrides[name] = widen(override, kind)
        result: list[Parameter] = super().declare_parameters(namespace, parameters, ignore_override)
        return result

    def _widened(self, parameter_list: Iterable[Parameter]) -> list[Parameter]:
        out = []
        for parameter in parameter_list:
            if self.has_parameter(parameter.name):
                kind = self.describe_parameter(parameter.name).type
                out.append(widen(parameter, Parameter.Type(kind)))
            else:
                out.append(parameter)
        return out

    def set_parameters(self, parameter_list: list[Parameter]) -> Any:
        """rclpy's ``set_parameters``, integers widened for double parameters."""
        return super().set_parameters(self._widened(parameter_list))

    def set_parameters_atomically(self, parameter_list: list[Parameter]) -> Any:
        """rclpy's ``set_parameters_atomically``, integers widened for double parameters."""
        return super().set_parameters_atomically(self._widened(parameter_list))


def declared_names(node: Any) -> list[str]:
    """Every parameter name ``node`` declares."""
    return list(node.list_parameters([], 0).names)


def check_names(nodes: Sequence[Any], bare: bool = True) -> None:
    """Refuse values for names nobody declares: under a node's own section (or
    ``-p node:name``) of a node of this process, or (``bare``) a bare ``-p`` no node
    declares. A node calls it on itself (``bare=False``) once it has declared
    everything, before any side effect (a bag created, a port opened); ``main()`` on
    all the nodes of the process.

    Raises:
        ParameterConfigError: the first such name, with the nearest declared one.
    """
    declared = {node.get_name(): set(declared_names(node)) for node in nodes}
    everything = set().union(*declared.values()) if declared else set()
    for source in _SOURCES:
        if source.node is not None and source.node in declared:
            known = declared[source.node]
            owner = source.node
        elif bare and source.node is None and source.from_command_line:
            known = everything
            owner = "/".join(sorted(declared))
        else:
            continue
        if source.name not in known:
            near = difflib.get_close_matches(source.name, sorted(known), n=1, cutoff=0.6)
            hint = f"; did you mean {near[0]}?" if near else ""
            raise ParameterConfigError(
                f"parameter {source.name} = {_show(source.value)} ({source.origin}): "
                f"unknown parameter of {owner}{hint}"
            )


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def describe_error(err: BaseException, node_names: Sequence[str]) -> str:
    """One line for a configuration error: ours as it is; others (rclpy's, a node's own
    validation) with the origin of the parameter they name, when one is found."""
    message = _one_line(str(err))
    if isinstance(err, ParameterConfigError):
        return message
    best: ParamSource | None = None
    for source in _SOURCES:
        if re.search(r"(?<![\w.])" + re.escape(source.name) + r"(?![\w.])", message):
            for node in node_names:
                chosen = last_source(_SOURCES, node, source.name)
                if chosen is not None and (best is None or len(chosen.name) > len(best.name)):
                    best = chosen
    if best is not None:
        message += f" (value {_show(best.value)} from {best.origin})"
    return message
