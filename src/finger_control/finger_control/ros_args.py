"""Where each parameter value of a node process comes from (pure: no rclpy).

A node process gets its values from ``--ros-args`` (``--params-file F`` and
``-p [node:]name:=value``, in command-line order). :func:`collect_sources` reads
the same files and overrides rcl reads, as flat :class:`ParamSource` entries
that remember their origin, so that a bad value is reported with the file and
section (or the command-line argument) it came from, before rclpy would turn it
into a traceback.

Raises :class:`~finger_control.errors.ParamsFileError` (one line) for a missing
or malformed params file or ``-p`` argument.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from finger_control.errors import ParamsFileError

WILDCARD = "/**"


class _RclLoader(yaml.SafeLoader):  # type: ignore[misc]  # PyYAML has no stubs here
    """YAML as rcl types it: ``1e3`` is a double too (YAML 1.1 wants ``1.0e3``)."""


_RclLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _load_yaml(text: str) -> Any:
    return yaml.load(text, Loader=_RclLoader)  # a SafeLoader subclass


#: ``--ros-args`` flags followed by a value we do not use.
_VALUE_FLAGS = frozenset(
    {"-r", "--remap", "--log-level", "-e", "--enclave", "--log-config-file", "--log-file-name"}
)


@dataclass(frozen=True, slots=True)
class ParamSource:
    """One parameter value as given to the process.

    Attributes:
        name: dotted parameter name.
        value: the value as YAML gives it (int, float, bool, str or a list of them).
        node: the node it is addressed to (bare name), or ``None`` for ``/**``.
        origin: where it was given, for messages (``config/driver.yaml, section
            actuator_driver`` or ``command line -p command_timeout:=abc``).
        from_command_line: given with ``-p``.
    """

    name: str
    value: Any
    node: str | None
    origin: str
    from_command_line: bool = False

    def applies_to(self, node_name: str) -> bool:
        """This value reaches the node ``node_name`` (its own section or ``/**``)."""
        return self.node is None or self.node == node_name


def ros_arguments(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """The ``--params-file`` paths and the ``-p`` arguments of ``argv``, in order
    (only the parts between ``--ros-args`` and ``--`` count, as for rcl)."""
    files: list[str] = []
    overrides: list[str] = []
    inside = False
    items = list(argv)
    i = 0
    while i < len(items):
        item = items[i]
        if item == "--ros-args":
            inside = True
        elif item == "--":
            inside = False
        elif inside and item in ("-p", "--param") and i + 1 < len(items):
            overrides.append(items[i + 1])
            i += 1
        elif inside and item == "--params-file" and i + 1 < len(items):
            files.append(items[i + 1])
            i += 1
        elif inside and item in _VALUE_FLAGS:
            i += 1
        i += 1
    return files, overrides


def _flatten(prefix: str, tree: Mapping[Any, Any], out: dict[str, Any]) -> None:
    for key, value in tree.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            _flatten(name, value, out)
        else:
            out[name] = value


def _section_node(key: str) -> str | None:
    """The bare node name a params-file section addresses (``None``: every node)."""
    if key in (WILDCARD, "/**/*", "**"):
        return None
    bare = key
    for prefix in ("/**/", "/"):
        if bare.startswith(prefix):
            bare = bare[len(prefix) :]
    return bare


def _check_list(source: ParamSource) -> ParamSource:
    """rcl takes a list only when all its items are scalars of one type."""
    value = source.value
    if isinstance(value, list):
        kinds = {type(item) for item in value}
        if len(kinds) > 1 or kinds & {list, dict}:
            raise ParamsFileError(
                f"parameter {source.name} = {value!r} ({source.origin}): a list must hold scalars "
                f"of one type (rcl refuses [1, 2.5]: write [1.0, 2.5])"
            )
    return source


def file_sources(path: str | Path) -> list[ParamSource]:
    """The values of one params file, in file order.

    Raises:
        ParamsFileError: the file is missing, is not YAML, or is not a ROS 2 params file.
    """
    path = Path(path)
    try:
        document = _load_yaml(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise ParamsFileError(f"cannot read params file {path}: {err.strerror or err}") from err
    except yaml.YAMLError as err:
        where = getattr(err, "problem_mark", None)
        line = f" (line {where.line + 1})" if where is not None else ""
        what = " ".join(str(p) for p in (getattr(err, "context", None), getattr(err, "problem", None)) if p)
        raise ParamsFileError(
            f"params file {path} is not valid YAML{line}: {what or _first_line(err)}"
        ) from err
    if document is None:
        return []
    if not isinstance(document, Mapping):
        raise ParamsFileError(
            f"params file {path} must map node names (or /**) to 'ros__parameters', "
            f"got a {type(document).__name__}"
        )
    sources: list[ParamSource] = []
    for key, body in document.items():
        if not isinstance(body, Mapping) or "ros__parameters" not in body:
            raise ParamsFileError(f"section {key!r} of params file {path} has no 'ros__parameters' mapping")
        parameters = body["ros__parameters"] or {}
        if not isinstance(parameters, Mapping):
            raise ParamsFileError(f"'ros__parameters' of section {key!r} in {path} is not a mapping")
        flat: dict[str, Any] = {}
        _flatten("", parameters, flat)
        node = _section_node(str(key))
        origin = f"{path}, section {key}"
        sources += [_check_list(ParamSource(name, value, node, origin)) for name, value in flat.items()]
    return sources


def override_source(text: str) -> ParamSource:
    """One ``-p [node:]name:=value`` argument (the value is YAML, as for rcl).

    Raises:
        ParamsFileError: it is not of that form or the value is not YAML.
    """
    head, sep, raw = text.partition(":=")
    if not sep or not head:
        raise ParamsFileError(f"command line -p {text!r}: expected name:=value")
    node: str | None = None
    name = head
    if ":" in head:
        node, name = head.split(":", 1)
        node = _section_node(node)
    if not raw.strip():
        raise ParamsFileError(
            f"command line -p {text!r}: an empty value is refused by rcl; for an empty string "
            f"write -p \"{head}:=''\""
        )
    try:
        value = _load_yaml(raw)
    except yaml.YAMLError as err:
        raise ParamsFileError(f"command line -p {text!r}: the value is not YAML: {_first_line(err)}") from err
    if isinstance(value, Mapping):
        raise ParamsFileError(
            f"command line -p {text!r}: a mapping is not a parameter value (quote a JSON string: "
            f"-p '{name}:=\"{raw}\"', or use key=value,...)"
        )
    return _check_list(ParamSource(name, value, node, f"command line -p {text}", from_command_line=True))


def collect_sources(argv: Sequence[str]) -> list[ParamSource]:
    """Every value ``argv`` gives, files first then the ``-p`` arguments (rclpy
    applies a node's ``-p`` values over its files: see ``finger_control.node_config``).

    Raises:
        ParamsFileError: a params file or a ``-p`` argument is unusable.
    """
    files, overrides = ros_arguments(argv)
    sources: list[ParamSource] = []
    for path in files:
        sources += file_sources(path)
    sources += [override_source(text) for text in overrides]
    return sources


def last_source(sources: Iterable[ParamSource], node_name: str, name: str) -> ParamSource | None:
    """The value of ``name`` that wins for ``node_name``: the last ``-p`` one, else the
    last one of the files."""
    chosen: ParamSource | None = None
    for source in sources:
        wins = chosen is None or source.from_command_line or not chosen.from_command_line
        if source.name == name and source.applies_to(node_name) and wins:
            chosen = source
    return chosen


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return " ".join(text.split("\n")[0].split())
