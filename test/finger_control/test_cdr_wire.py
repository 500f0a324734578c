"""The fixed-layout serialized messages decode, with rclpy's own deserializer, to the
messages they stand for (names, frame ids, stamps and every number)."""

from __future__ import annotations

import math
import random

import pytest

from finger_control.cdr_wire import (
    Float64ArrayWire,
    JointStateWire,
    WrenchStampedWire,
    stamp_parts,
)
from finger_control.errors import FingerControlError, WireLayoutError

serialization = pytest.importorskip("rclpy.serialization")
sensor_msgs = pytest.importorskip("sensor_msgs.msg")
std_msgs = pytest.importorskip("std_msgs.msg")
geometry_msgs = pytest.importorskip("geometry_msgs.msg")

NAMES = ("joint1", "joint2", "joint3", "joint4", "joint5")


def _values(rng: random.Random, count: int) -> list[float]:
    return [rng.uniform(-10.0, 10.0) for _ in range(count)]


@pytest.mark.parametrize(
    ("names", "frame_id"),
    [(NAMES, ""), (NAMES, "finger_base"), (("a",), "x"), (("shoulder_pan", "wrist_3_link_xyz"), "odd_len")],
)
def test_joint_state_decodes_to_the_same_message(names: tuple[str, ...], frame_id: str) -> None:
    rng = random.Random(len(names) + len(frame_id))
    wire = JointStateWire(names, frame_id)
    for _ in range(5):
        position, velocity, effort = (_values(rng, len(names)) for _ in range(3))
        sec, nanosec = rng.randrange(0, 2**31), rng.randrange(0, 10**9)
        msg = serialization.deserialize_message(
            wire.encode(sec, nanosec, position, velocity, effort), sensor_msgs.JointState
        )
        assert list(msg.name) == list(names)
        assert msg.header.frame_id == frame_id
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nanosec)
        assert list(msg.position) == position
        assert list(msg.velocity) == velocity
        assert list(msg.effort) == effort


def test_joint_state_is_as_long_as_rclpys_and_keeps_nan() -> None:
    reference = sensor_msgs.JointState()
    reference.name = list(NAMES)
    reference.position = reference.velocity = reference.effort = [0.0] * 5
    wire = JointStateWire(NAMES)
    raw = wire.encode(1, 2, [math.nan] * 5, [0.0] * 5, [math.inf] * 5)
    assert len(raw) == len(serialization.serialize_message(reference))
    msg = serialization.deserialize_message(raw, sensor_msgs.JointState)
    assert all(math.isnan(v) for v in msg.position) and all(math.isinf(v) for v in msg.effort)


@pytest.mark.parametrize(("size", "label"), [(4, None), (18, "a,b,c"), (1, "abcd"), (0, None)])
def test_float64_array_decodes_to_the_same_message(size: int, label: str | None) -> None:
    rng = random.Random(size)
    wire = Float64ArrayWire(size, label)
    values = _values(rng, size)
    msg = serialization.deserialize_message(wire.encode(values), std_msgs.Float64MultiArray)
    assert list(msg.data) == values
    if label is None:
        assert list(msg.layout.dim) == []
    else:
        assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == [(label, size, size)]
    assert msg.layout.data_offset == 0


def test_wrench_decodes_to_the_same_message() -> None:
    wire = WrenchStampedWire("ft_sensor")
    six = [1.5, -2.25, 3.0, 0.125, -0.5, 0.75]
    msg = serialization.deserialize_message(wire.encode(12, 345, six), geometry_msgs.WrenchStamped)
    assert msg.header.frame_id == "ft_sensor"
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 345)
    f, t = msg.wrench.force, msg.wrench.torque
    assert [f.x, f.y, f.z, t.x, t.y, t.z] == six


def test_a_buffer_reused_for_every_message_hands_out_independent_bytes() -> None:
    wire = Float64ArrayWire(2)
    first = wire.encode([1.0, 2.0])
    wire.encode([3.0, 4.0])
    assert list(serialization.deserialize_message(first, std_msgs.Float64MultiArray).data) == [1.0, 2.0]


def test_values_that_do_not_fit_the_layout_are_refused() -> None:
    with pytest.raises(WireLayoutError, match="5 joints"):
        JointStateWire(NAMES).encode(0, 0, [0.0] * 4, [0.0] * 5, [0.0] * 5)
    with pytest.raises(WireLayoutError, match="3 values"):
        Float64ArrayWire(3).encode([1.0, 2.0])
    with pytest.raises(WireLayoutError, match="six values"):
        WrenchStampedWire().encode(0, 0, [0.0] * 5)
    with pytest.raises(WireLayoutError, match="NUL"):
        JointStateWire(("a\x00b",))
    with pytest.raises(FingerControlError):
        JointStateWire(())
    assert issubclass(WireLayoutError, ValueError)


def test_stamp_parts_split_nanoseconds() -> None:
    assert stamp_parts(1_700_000_000_123_456_789) == (1_700_000_000, 123_456_789)
    assert stamp_parts(999) == (0, 999)
