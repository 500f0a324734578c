"""rclpy glue shared by the recorder and replay nodes (message classes, QoS objects, spin)."""

from __future__ import annotations

import importlib
from typing import Any

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos

from finger_sim.bags.msgtypes import BagTypeError, QosChoice, normalize_msgtype, qos_from_policies


def message_class(msgtype: str) -> Any:
    """The generated Python class of ``pkg/msg/Name`` (its wheel must be installed).

    Raises:
        BagTypeError: no such class.
    """
    pkg, kind, name = normalize_msgtype(msgtype).split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError) as err:
        raise BagTypeError(f"no Python message class for {msgtype}: {err}") from err


def _ns(value: Any) -> int:
    if isinstance(value, Duration):
        return int(value.nanoseconds)
    return int(getattr(value, "nanoseconds", 0))


def qos_from_profile(profile: QoSProfile) -> Qos:
    """An offered rclpy profile (from ``get_publishers_info_by_topic``) as a rosbags Qos."""
    return qos_from_policies(
        history=int(profile.history),
        depth=int(profile.depth),
        reliability=int(profile.reliability),
        durability=int(profile.durability),
        deadline_ns=_ns(profile.deadline),
        lifespan_ns=_ns(profile.lifespan),
        liveliness=int(profile.liveliness),
        lease_ns=_ns(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def profile_from_choice(choice: QosChoice) -> QoSProfile:
    """An rclpy keep-last profile from a :class:`QosChoice`."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=choice.depth,
        reliability=ReliabilityPolicy.RELIABLE if choice.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if choice.transient_local else DurabilityPolicy.VOLATILE,
    )
