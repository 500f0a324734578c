"""Read ROS 2 params files (``/**: ros__parameters: ...``) without ROS.

The pure core (kinematics, plant, controller) is configured from the same
YAML files the nodes get with ``--ros-args --params-file``. Nested mappings
are flattened with dots, exactly as ROS 2 names the parameters
(``geometry: {l1: 0.05}`` becomes ``geometry.l1``).
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from finger_control.errors import ParamsFileError

WILDCARD = "/**"


def _flatten(prefix: str, tree: Mapping[str, Any], out: dict[str, Any]) -> None:
    for key, value in tree.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            _flatten(name, value, out)
        else:
            out[name] = value


def _node_keys(node_name: str) -> tuple[str, ...]:
    bare = node_name.lstrip("/")
    return (bare, "/" + bare)


def load_params(paths: str | Path | Iterable[str | Path], node_name: str | None = None) -> dict[str, Any]:
    """Parameters a node named ``node_name`` would get from these files.

    Args:
        paths: one params file or several, applied in order (later wins).
        node_name: the node's name; ``None`` reads only the ``/**`` section.

    Returns:
        A flat mapping from dotted parameter name to value.

    Raises:
        ParamsFileError: a file is missing, is not YAML, or is not a params file.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    merged: dict[str, Any] = {}
    for entry in paths:
        path = Path(entry)
        try:
            document = yaml.safe_load(path.read_text(encoding="utf-8"))
        except OSError as err:
            raise ParamsFileError(f"cannot read params file {path}: {err}") from err
        except yaml.YAMLError as err:
            raise ParamsFileError(f"params file {path} is not valid YAML: {err}") from err
        if document is None:
            continue
        if not isinstance(document, Mapping):
            raise ParamsFileError(f"params file {path} must map node names to 'ros__parameters'")
        sections = [WILDCARD]
        if node_name is not None:
            sections.extend(_node_keys(node_name))
        for section in sections:
            body = document.get(section)
            if body is None:
                continue
            if not isinstance(body, Mapping) or "ros__parameters" not in body:
                raise ParamsFileError(f"section {section!r} of {path} has no 'ros__parameters'")
            _flatten("", body["ros__parameters"] or {}, merged)
    return merged


def require(params: Mapping[str, Any], name: str, source: str = "params") -> Any:
    """``params[name]``, or a :class:`ParamsFileError` naming what is missing."""
    try:
        return params[name]
    except KeyError as err:
        raise ParamsFileError(f"{source}: required parameter {name!r} is missing") from err


def default_config_dir() -> Path:
    """The project's ``config/`` folder.

    The source checkout's when running from one, else the install prefix's
    ``share/finger_control/config`` (pip or colcon), else the ament index's.

    Raises:
        ParamsFileError: none of these exists.
    """
    checkout = Path(__file__).resolve().parents[3] / "config"
    if (checkout / "finger.yaml").is_file():
        return checkout
    installed = Path(sys.prefix) / "share" / "finger_control" / "config"
    if installed.is_dir():
        return installed
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError as err:
        raise ParamsFileError("cannot locate the finger_control config directory") from err
    try:
        return Path(get_package_share_directory("finger_control")) / "config"
    except PackageNotFoundError as err:
        raise ParamsFileError("cannot locate the finger_control config directory") from err
