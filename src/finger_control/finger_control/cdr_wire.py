"""Serialized ROS messages of a fixed layout, filled in place: what the 1 kHz topics publish.

Pure (no rclpy). ``rclpy``'s ``Publisher.publish`` takes ``bytes`` as an already serialized
message and hands them to the middleware as they are; a message object is first converted
field by field into C and then serialized, which costs this machine 30-60 us of CPU per
``/joint_states`` message (``bench/bench_message_cost.py``, the ``serialized`` rows). The layouts here
never change between cycles (the joint names, the frame id and the array lengths are fixed
when the node starts), so each message is a byte template made once, in which only the
stamp and the numbers are overwritten each cycle.

Encoding: the OMG CDR of ROS 2's ``rmw_fastrtps`` (plain CDR, little endian): a 4-byte
encapsulation header ``00 01 00 00``, then the fields in declaration order, each aligned to
its own size relative to the first byte after that header; a string is a ``uint32`` length
(the terminating NUL included), its bytes and a NUL; a sequence is a ``uint32`` count, then
its elements. Padding bytes are zero. ``test/finger_control/test_cdr_wire.py`` checks every
layout against ``rclpy.serialization.deserialize_message``.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

from finger_control.errors import WireLayoutError

ENCAPSULATION = b"\x00\x01\x00\x00"
"""CDR, little endian, no options."""

_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")


class _Writer:
    """Builds a CDR payload, tracking alignment from the start of the payload."""

    def __init__(self) -> None:
        self.payload = bytearray()

    def align(self, size: int) -> None:
        self.payload.extend(b"\x00" * (-len(self.payload) % size))

    def u32(self, value: int) -> None:
        self.align(4)
        self.payload.extend(_U32.pack(value))

    def string(self, text: str) -> None:
        data = text.encode("utf-8")
        if b"\x00" in data:
            raise WireLayoutError(f"a CDR string cannot hold a NUL: {text!r}")
        self.u32(len(data) + 1)
        self.payload.extend(data + b"\x00")

    def doubles(self, count: int) -> int:
        """A sequence of ``count`` doubles (zeros); returns the offset of the first one
        in the whole message (encapsulation header included)."""
        self.u32(count)
        self.align(8)
        offset = len(ENCAPSULATION) + len(self.payload)
        self.payload.extend(b"\x00" * (8 * count))
        return offset

    def header(self, frame_id: str) -> int:
        """``std_msgs/Header`` with a zero stamp; returns the stamp's offset in the message."""
        self.align(4)
        offset = len(ENCAPSULATION) + len(self.payload)
        self.payload.extend(_STAMP.pack(0, 0))
        self.string(frame_id)
        return offset

    def message(self) -> bytearray:
        return bytearray(ENCAPSULATION) + self.payload


def stamp_parts(nanoseconds: int) -> tuple[int, int]:
    """A ROS time [ns since the clock's epoch] as ``builtin_interfaces/Time`` (sec, nanosec)."""
    sec, nanosec = divmod(int(nanoseconds), 1_000_000_000)
    return sec, nanosec


class JointStateWire:
    """``sensor_msgs/JointState`` with fixed joint names, all three arrays filled.

    Args:
        names: the joint names, in the order of every later :meth:`encode`.
        frame_id: the header's frame id.
    """

    def __init__(self, names: Sequence[str], frame_id: str = "") -> None:
        if not names:
            raise WireLayoutError("a JointState layout needs at least one joint name")
        w = _Writer()
        self._stamp = w.header(frame_id)
        w.u32(len(names))
        for name in names:
            w.string(name)
        count = len(names)
        self._position = w.doubles(count)
        self._velocity = w.doubles(count)
        self._effort = w.doubles(count)
        self._buffer = w.message()
        self._arrays = struct.Struct(f"<{count}d")
        self.size = count
        """The number of joints."""

    def encode(
        self,
        sec: int,
        nanosec: int,
        position: Sequence[float],
        velocity: Sequence[float],
        effort: Sequence[float],
    ) -> bytes:
        """The serialized message: stamp (sec [s], nanosec [ns]), joint angles [rad],
        rates [rad/s] and torques [N*m] in the order of the names.

        Raises:
            WireLayoutError: an array of another length than the names.
        """
        buffer = self._buffer
        pack = self._arrays.pack_into
        try:
            _STAMP.pack_into(buffer, self._stamp, sec, nanosec)
            pack(buffer, self._position, *position)
            pack(buffer, self._velocity, *velocity)
            pack(buffer, self._effort, *effort)
        except struct.error as err:
            raise WireLayoutError(f"JointState of {self.size} joints: {err}") from err
        return bytes(buffer)


class Float64ArrayWire:
    """``std_msgs/Float64MultiArray`` of a fixed length, with at most one layout dimension.

    Args:
        size: the number of values.
        label: the dimension's label; ``None``: no dimension (an empty layout).
        data_offset: the layout's ``data_offset``.
    """

    def __init__(self, size: int, label: str | None = None, data_offset: int = 0) -> None:
        if size < 0:
            raise WireLayoutError(f"a negative array length: {size}")
        w = _Writer()
        if label is None:
            w.u32(0)
        else:
            w.u32(1)
            w.string(label)
            w.u32(size)  # size
            w.u32(size)  # stride
        w.u32(data_offset)
        self._data = w.doubles(size)
        self._buffer = w.message()
        self._values = struct.Struct(f"<{size}d")
        self.size = size
        """The number of values."""

    def encode(self, values: Sequence[float]) -> bytes:
        """The serialized message holding ``values`` (units as the topic says).

        Raises:
            WireLayoutError: another number of values than the layout's.
        """
        try:
            self._values.pack_into(self._buffer, self._data, *values)
        except struct.error as err:
            raise WireLayoutError(f"Float64MultiArray of {self.size} values: {err}") from err
        return bytes(self._buffer)


class WrenchStampedWire:
    """``geometry_msgs/WrenchStamped`` with a fixed frame id.

    Args:
        frame_id: the header's frame id.
    """

    def __init__(self, frame_id: str = "") -> None:
        w = _Writer()
        self._stamp = w.header(frame_id)
        w.align(8)
        self._wrench = len(ENCAPSULATION) + len(w.payload)
        w.payload.extend(b"\x00" * 48)
        self._buffer = w.message()
        self._six = struct.Struct("<6d")

    def encode(self, sec: int, nanosec: int, wrench: Sequence[float]) -> bytes:
        """The serialized message: stamp (sec [s], nanosec [ns]) and (fx, fy, fz [N],
        tx, ty, tz [N*m]) in the header's frame.

        Raises:
            WireLayoutError: not six values.
        """
        buffer = self._buffer
        try:
            _STAMP.pack_into(buffer, self._stamp, sec, nanosec)
            self._six.pack_into(buffer, self._wrench, *wrench)
        except struct.error as err:
            raise WireLayoutError(f"WrenchStamped needs six values: {err}") from err
        return bytes(buffer)

