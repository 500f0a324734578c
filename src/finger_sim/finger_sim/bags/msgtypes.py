"""Message types and QoS profiles as a rosbag2 bag stores them (pure: no rclpy).

A rosbag2 bag carries, for every topic, the type name, the message definition text
(``ros2msg`` with the dependent definitions appended after ``=====`` separator lines,
the form rosbag2 and Foxglove/mcap decoders read), the RIHS01 type hash and the
offered QoS profiles. The definitions come from the rosbags type store for ROS 2
Jazzy; a type it does not know is looked up as ``share/<pkg>/msg/<Name>.msg`` under
the install prefixes (the venv's ``share/`` and ``AMENT_PREFIX_PATH``) and registered,
together with the types it depends on.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Sequence
from io import StringIO
from pathlib import Path
from typing import Any, NamedTuple

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from ruamel.yaml import YAML

from finger_sim.errors import BagError

SERIALIZATION_FORMAT = "cdr"
DEFINITION_ENCODING = "ros2msg"


class BagTypeError(BagError, LookupError):
    """A message type's definition cannot be found."""


class TypeInfo(NamedTuple):
    """What a bag stores about one message type.

    Attributes:
        msgtype: full ROS 2 name, ``pkg/msg/Name``.
        msgdef: the definition text with its dependencies (``ros2msg`` encoding).
        rihs01: the type hash, ``RIHS01_<64 hex digits>``.
    """

    msgtype: str
    msgdef: str
    rihs01: str


def normalize_msgtype(name: str) -> str:
    """``pkg/Name`` or ``pkg/msg/Name`` as ``pkg/msg/Name``.

    Raises:
        BagTypeError: the name has neither form.
    """
    parts = name.strip().split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and all(parts):
        return name.strip()
    msg = f"not a ROS 2 message type name: {name!r}"
    raise BagTypeError(msg)


def share_dirs() -> list[Path]:
    """Install prefixes' ``share/`` folders, searched for ``.msg`` files."""
    prefixes = [Path(sys.prefix)]
    prefixes += [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    seen: list[Path] = []
    for prefix in prefixes:
        share = prefix / "share"
        if share.is_dir() and share not in seen:
            seen.append(share)
    return seen


class TypeResolver:
    """Resolves type names to :class:`TypeInfo` and deserialises CDR messages.

    Args:
        extra_share_dirs: more ``share/`` folders to search before the defaults.
    """

    def __init__(self, extra_share_dirs: Sequence[Path] = ()) -> None:
        self.typestore: Any = get_typestore(Stores.ROS2_JAZZY)
        self._share = [*extra_share_dirs, *share_dirs()]
        self._cache: dict[str, TypeInfo] = {}

    def _find_msg_file(self, msgtype: str) -> Path | None:
        pkg, kind, name = msgtype.split("/")
        for share in self._share:
            candidate = share / pkg / kind / f"{name}.msg"
            if candidate.is_file():
                return candidate
        return None

    def _register(self, msgtype: str, depth: int = 0) -> None:
        if msgtype in self.typestore.fielddefs:
            return
        if depth > 32:
            msg = f"type {msgtype} nests too deeply"
            raise BagTypeError(msg)
        path = self._find_msg_file(msgtype)
        if path is None:
            msg = f"no definition for {msgtype} in the type store or under {self._share}"
            raise BagTypeError(msg)
        types = get_types_from_msg(path.read_text(encoding="utf-8"), msgtype)
        for _name, (_consts, fields) in types.items():
            for dep in _field_types(fields):
                if dep != msgtype:
                    self._register(dep, depth + 1)
        self.typestore.register(types)

    def resolve(self, msgtype: str) -> TypeInfo:
        """The stored definition and hash of ``msgtype``.

        Raises:
            BagTypeError: the type is unknown here.
        """
        msgtype = normalize_msgtype(msgtype)
        cached = self._cache.get(msgtype)
        if cached is not None:
            return cached
        try:
            self._register(msgtype)
            msgdef, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
            rihs01 = self.typestore.hash_rihs01(msgtype)
        except BagTypeError:
            raise
        except Exception as err:  # rosbags raises several error types here
            raise BagTypeError(f"cannot build the definition of {msgtype}: {err}") from err
        info = TypeInfo(msgtype, str(msgdef), str(rihs01))
        self._cache[msgtype] = info
        return info

    def register_definition(self, msgtype: str, msgdef: str) -> None:
        """Teach the store a type from a bag's stored definition text (``ros2msg``).

        Raises:
            BagTypeError: the text does not parse.
        """
        msgtype = normalize_msgtype(msgtype)
        if msgtype in self.typestore.fielddefs:
            return
        try:
            types: dict[str, Any] = {}
            parts = msgdef.split("=" * 80 + "\n")
            types.update(get_types_from_msg(parts[0], msgtype))
            for part in parts[1:]:
                head, _, body = part.partition("\n")
                if head.startswith("MSG: "):
                    types.update(get_types_from_msg(body, normalize_msgtype(head[5:].strip())))
            self.typestore.register(types)
        except Exception as err:
            raise BagTypeError(f"cannot parse the stored definition of {msgtype}: {err}") from err

    def deserialize(self, data: bytes | memoryview, msgtype: str) -> Any:
        """The message object of CDR ``data`` (rosbags' dataclass for ``msgtype``)."""
        return self.typestore.deserialize_cdr(data, normalize_msgtype(msgtype))


def _field_types(fields: Iterable[Any]) -> list[str]:
    """Message type names a rosbags field list refers to."""
    out: list[str] = []
    for _name, desc in fields:
        kind, payload = desc
        while kind.name in {"ARRAY", "SEQUENCE"}:
            kind, payload = payload[0]
        if kind.name == "NAME":
            out.append(str(payload))
    return out


# --- QoS -------------------------------------------------------------------------------

_NS = 1_000_000_000


def qos_time(seconds_ns: int) -> QosTime:
    """A rosbags :class:`QosTime` from a duration in ns (``2**63-1`` or more means infinite)."""
    if seconds_ns >= 2**63 - 1 or seconds_ns < 0:
        return QosTime(0x7FFFFFFF, 0xFFFFFFFF)
    return QosTime(seconds_ns // _NS, seconds_ns % _NS)


def make_qos(
    *,
    reliable: bool,
    transient_local: bool = False,
    depth: int = 10,
    keep_all: bool = False,
) -> Qos:
    """A rosbags :class:`Qos` with default deadline, lifespan and liveliness."""
    zero = QosTime(0, 0)
    return Qos(
        history=QosHistory.KEEP_ALL if keep_all else QosHistory.KEEP_LAST,
        depth=depth,
        reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        deadline=zero,
        lifespan=zero,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=zero,
        avoid_ros_namespace_conventions=False,
    )


def qos_to_yaml(profiles: Sequence[Qos]) -> str:
    """The profiles as the YAML string rosbag2 stores per topic (MCAP channel metadata,
    sqlite3 ``topics.offered_qos_profiles``), in the version 9 layout."""
    stream = StringIO()
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    yaml.dump(dump_qos_v9(list(profiles)), stream)
    return stream.getvalue().strip()


def qos_from_yaml(text: str) -> list[Qos]:
    """Profiles back from :func:`qos_to_yaml` (or rosbag2 v8/v9) text; ``[]`` if empty."""
    return list(parse_qos(text)) if text.strip() else []


_INFINITE_NS = 0x7FFFFFFF * _NS + 0xFFFFFFFF


def qos_from_policies(
    *,
    history: int,
    depth: int,
    reliability: int,
    durability: int,
    deadline_ns: int,
    lifespan_ns: int,
    liveliness: int,
    lease_ns: int,
    avoid_ros_namespace_conventions: bool = False,
) -> Qos:
    """A rosbags :class:`Qos` from the integer policy values of an ``rmw_qos_profile_t``
    (rclpy's ``QoSProfile`` enums use the same numbers) and durations in ns.

    Durations at or above the rmw "infinite" value (2**31-1 s + 2**32-1 ns) are stored as
    infinite, as rosbag2 does.
    """

    def span(ns: int) -> QosTime:
        return qos_time(2**63 - 1 if ns >= _INFINITE_NS else ns)

    return Qos(
        history=QosHistory(history),
        depth=int(depth),
        reliability=QosReliability(reliability),
        durability=QosDurability(durability),
        deadline=span(deadline_ns),
        lifespan=span(lifespan_ns),
        liveliness=QosLiveliness(liveliness),
        liveliness_lease_duration=span(lease_ns),
        avoid_ros_namespace_conventions=bool(avoid_ros_namespace_conventions),
    )


class QosChoice(NamedTuple):
    """What a recorder subscription or a replay publisher uses, derived from offered profiles.

    Attributes:
        reliable: reliable (True) or best effort.
        transient_local: transient-local (True) or volatile durability.
        depth: keep-last depth (messages).
    """

    reliable: bool
    transient_local: bool
    depth: int


def subscription_qos(offered: Sequence[Qos], depth: int) -> QosChoice:
    """The recorder's subscription QoS: reliable and transient-local only if every
    publisher offers it (else it could not match them all), as rosbag2 adapts it.

    Args:
        offered: the publishers' profiles (empty: reliable, volatile).
        depth: keep-last depth to use (messages).
    """
    reliable = all(q.reliability == QosReliability.RELIABLE for q in offered)
    transient = bool(offered) and all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered)
    return QosChoice(reliable, transient, depth)


def publisher_qos(recorded: Sequence[Qos], min_depth: int = 10) -> QosChoice:
    """The replay publisher's QoS: the recorded publishers' reliability and durability
    (best effort / volatile if they differed, so every subscriber that matched a
    recorded publisher matches the replay too), keep-last with the largest recorded
    depth, at least ``min_depth``.
    """
    if not recorded:
        return QosChoice(True, False, min_depth)
    reliable = all(q.reliability == QosReliability.RELIABLE for q in recorded)
    transient = all(q.durability == QosDurability.TRANSIENT_LOCAL for q in recorded)
    return QosChoice(reliable, transient, max([min_depth, *(q.depth for q in recorded)]))
