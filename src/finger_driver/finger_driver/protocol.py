"""Codec of the finger's CAN/VME bridge protocol (``docs/can_protocol.md``).

Pure: no python-can, no rclpy. Both ends use it: the host drivers and the
simulator's bridge emulation. A frame on the wire is a pair
``(can_id, payload)``; :func:`encode` and :func:`decode` convert between such
pairs and the frozen dataclasses below, checking lengths, field ranges and the
CRC-8. :class:`CounterTracker` applies the alive-counter rule on the receiving
side. Scaling between wire integers and SI units lives here too, in one place:
:func:`torque_to_raw` / :func:`raw_to_torque`, :class:`PotCalibration`,
:class:`FtCalibration`.

Worked example (it is also a test)::

    >>> cmd = TorqueCommand((0.5, -0.25, 0.0, 1.0), (True, True, False, True), counter=3)
    >>> can_id, data = encode(cmd)
    >>> hex(can_id), data.hex()
    ('0x100', 'f461f000803e3b25')
    >>> decode(can_id, data) == cmd
    True

Actuator order is always joints 1, 3, 4, 5 (index 0..3).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from typing import Any, Final, TypeAlias

import numpy as np
import numpy.typing as npt

from finger_driver.errors import (
    CalibrationError,
    CrcError,
    FieldRangeError,
    FrameLengthError,
    UnknownFrameIdError,
)

# --------------------------------------------------------------------------- identifiers

TORQUE_COMMAND_ID: Final = 0x100
"""Host to bridge: four joint torques, enable flags, alive counter."""
FEEDBACK_IDS: Final = (0x180, 0x181)
"""Bridge to host: actuators 0, 1 (joints 1, 3) in 0x180; 2, 3 (joints 4, 5) in 0x181."""
FT_FORCE_ID: Final = 0x1C0
"""Bridge to host: F/T force gauge counts (x, y, z)."""
FT_TORQUE_ID: Final = 0x1C1
"""Bridge to host: F/T torque gauge counts (x, y, z)."""
HEARTBEAT_ID: Final = 0x700
"""Bridge to host: bridge state and error counters."""

PROTOCOL_IDS: Final = frozenset({TORQUE_COMMAND_ID, *FEEDBACK_IDS, FT_FORCE_ID, FT_TORQUE_ID, HEARTBEAT_ID})
"""Every identifier of the protocol; any other one is ignored and counted by a receiver."""

FRAME_LENGTHS: Final[Mapping[int, int]] = {
    TORQUE_COMMAND_ID: 8,
    FEEDBACK_IDS[0]: 8,
    FEEDBACK_IDS[1]: 8,
    FT_FORCE_ID: 8,
    FT_TORQUE_ID: 8,
    HEARTBEAT_ID: 6,
}
"""Data length code [bytes] of each identifier, CRC byte included."""

COUNTER_MODULI: Final[Mapping[int, int]] = {
    TORQUE_COMMAND_ID: 16,
    FEEDBACK_IDS[0]: 256,
    FEEDBACK_IDS[1]: 256,
    FT_FORCE_ID: 64,
    FT_TORQUE_ID: 64,
    HEARTBEAT_ID: 256,
}
"""Modulus of the alive counter (or F/T sequence number) of each identifier."""

NUM_ACTUATORS: Final = 4
"""Actuators behind the bridge, in actuator order (joints 1, 3, 4, 5)."""

# --------------------------------------------------------------------------- scaling constants

TORQUE_LSB: Final = 0.001
"""[N*m] one least significant bit of a commanded joint torque."""
_LSB_PER_NM: Final = 1000
TORQUE_RAW_MIN: Final = -2048
"""Smallest signed 12-bit torque [LSB]: -2.048 N*m."""
TORQUE_RAW_MAX: Final = 2047
"""Largest signed 12-bit torque [LSB]: +2.047 N*m."""
TORQUE_MIN: Final = TORQUE_RAW_MIN * TORQUE_LSB
"""[N*m] smallest torque the command frame can carry."""
TORQUE_MAX: Final = TORQUE_RAW_MAX * TORQUE_LSB
"""[N*m] largest torque the command frame can carry."""
POT_COUNTS_MAX: Final = 4095
"""Full scale of the 12-bit potentiometer ADC [counts]; an open wire reads 0 or this."""
FT_COUNTS_MIN: Final = -32768
"""Smallest signed 16-bit F/T gauge reading [counts]."""
FT_COUNTS_MAX: Final = 32767
"""Largest signed 16-bit F/T gauge reading [counts]."""
TEMPERATURE_MIN: Final = -128
"""[degC] smallest motor temperature the feedback frame can carry."""
TEMPERATURE_MAX: Final = 127
"""[degC] largest motor temperature the feedback frame can carry."""
HEARTBEAT_COUNT_MAX: Final = 255
"""Saturation value of the heartbeat's error counters."""

# --------------------------------------------------------------------------- CRC-8


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE: Final = _crc8_table()


def crc8(data: bytes | bytearray | memoryview, init: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 of ``data``: polynomial 0x1D, initial value 0xFF, no
    reflection, final XOR 0xFF.

    >>> hex(crc8(b"123456789"))
    '0x4b'

    Args:
        data: the bytes to protect.
        init: the register's initial value (0xFF for SAE-J1850).

    Returns:
        The CRC, 0..255.
    """
    crc = init
    for byte in data:
        crc = _CRC8_TABLE[crc ^ byte]
    return crc ^ 0xFF


def frame_crc(can_id: int, body: bytes | bytearray | memoryview) -> int:
    """The CRC byte of a protocol frame: :func:`crc8` over the 11-bit identifier as
    two little-endian bytes followed by the payload bytes before the CRC.

    Args:
        can_id: the 11-bit identifier.
        body: the payload without its last (CRC) byte.

    Returns:
        The CRC, 0..255.
    """
    return crc8(bytes((can_id & 0xFF, (can_id >> 8) & 0xFF)) + bytes(body))


# --------------------------------------------------------------------------- enums


class ActuatorStatus(IntFlag):
    """Status bits of one actuator in an :class:`ActuatorFeedback` frame (4 bits)."""

    NONE = 0
    ENABLED = 0x1
    """Drive on."""
    CLAMPED = 0x2
    """The last command was saturated at the joint's torque limit."""
    FAULT = 0x4
    """The bridge sees a motor fault (stalled drive, over-temperature)."""
    NO_RESPONSE = 0x8
    """The bridge lost the actuator's own link: the pot counts are stale."""


class FtStatus(IntFlag):
    """Status bits of an F/T sample (bits 6 and 7 of byte 6, shifted down by 6)."""

    NONE = 0
    SATURATED = 0x1
    """A gauge at its limit, or the load beyond the rated range."""
    FAULT = 0x2
    """Sensor electronics fault."""


_ACTUATOR_STATUS_OF = tuple(ActuatorStatus(bits) for bits in range(16))
"""Every 4-bit actuator status, made once: :func:`decode` indexes it (an ``IntFlag`` call
costs microseconds, several per feedback cycle)."""
_FT_STATUS_OF = tuple(FtStatus(bits) for bits in range(4))
"""Every 2-bit F/T status, made once (as :data:`_ACTUATOR_STATUS_OF`)."""


class BridgeState(IntEnum):
    """The bridge state carried by the :class:`Heartbeat` (byte 0)."""

    BOOT = 0
    """Booting: no feedback yet."""
    READY = 1
    """Motors off, waiting for commands."""
    ACTIVE = 2
    """Commands arriving; drives may be on."""
    WATCHDOG = 3
    """Commands stopped for ``can.watchdog_timeout``: all drives off until re-enabled."""
    FAULT = 4
    """Bridge fault."""


# --------------------------------------------------------------------------- field checks


def _check_int(name: str, value: int, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise FieldRangeError(f"{name} must be an integer in {low}..{high}, got {value!r}")


def _check_len(name: str, values: Sequence[Any], length: int) -> None:
    if len(values) != length:
        raise FieldRangeError(f"{name} must have {length} entries, got {len(values)}")


# --------------------------------------------------------------------------- frames


@dataclass(frozen=True, slots=True)
class TorqueCommand:
    """0x100, host to bridge: the four joint torques and enable flags.

    Attributes:
        torques: joint-side torque [N*m] per actuator (actuator order), each within
            :data:`TORQUE_MIN` .. :data:`TORQUE_MAX`; sent rounded to :data:`TORQUE_LSB`.
        enabled: drive enable flag per actuator.
        counter: alive counter, 0..15.

    Raises:
        FieldRangeError: a torque is not finite or not representable, a tuple has the
            wrong length, or the counter is out of range.
    """

    torques: tuple[float, float, float, float]
    enabled: tuple[bool, bool, bool, bool]
    counter: int

    def __post_init__(self) -> None:
        _check_len("torques", self.torques, NUM_ACTUATORS)
        _check_len("enabled", self.enabled, NUM_ACTUATORS)
        for torque in self.torques:
            torque_to_raw(torque)
        _check_int("counter", self.counter, 0, COUNTER_MODULI[TORQUE_COMMAND_ID] - 1)

    @property
    def can_id(self) -> int:
        """The frame's identifier, 0x100."""
        return TORQUE_COMMAND_ID


@dataclass(frozen=True, slots=True)
class ActuatorFeedback:
    """0x180 / 0x181, bridge to host: pot counts, status and temperature of a pair of
    actuators.

    Attributes:
        pair: 0 for 0x180 (actuators 0, 1: joints 1, 3), 1 for 0x181 (actuators 2, 3:
            joints 4, 5).
        pot_counts: raw 12-bit potentiometer ADC readings [counts], 0..4095.
        status: :class:`ActuatorStatus` of each actuator.
        temperature_c: motor temperature [degC] of each actuator, -128..127.
        counter: alive counter, 0..255.

    Raises:
        FieldRangeError: a field is out of its range or a tuple has the wrong length.
    """

    pair: int
    pot_counts: tuple[int, int]
    status: tuple[ActuatorStatus, ActuatorStatus]
    temperature_c: tuple[int, int]
    counter: int

    def __post_init__(self) -> None:
        _check_int("pair", self.pair, 0, 1)
        _check_len("pot_counts", self.pot_counts, 2)
        _check_len("status", self.status, 2)
        _check_len("temperature_c", self.temperature_c, 2)
        for counts in self.pot_counts:
            _check_int("pot_counts", counts, 0, POT_COUNTS_MAX)
        for status in self.status:
            _check_int("status", int(status), 0, 0xF)
        for temperature in self.temperature_c:
            _check_int("temperature_c", temperature, TEMPERATURE_MIN, TEMPERATURE_MAX)
        _check_int("counter", self.counter, 0, 255)

    @property
    def can_id(self) -> int:
        """The frame's identifier, 0x180 or 0x181."""
        return FEEDBACK_IDS[self.pair]

    @property
    def actuators(self) -> tuple[int, int]:
        """The actuator indices (actuator order) this frame carries."""
        return (2 * self.pair, 2 * self.pair + 1)


@dataclass(frozen=True, slots=True)
class _FtHalf:
    """Fields shared by the two frames of an F/T sample.

    Attributes:
        counts: raw signed 16-bit gauge counts (x, y, z).
        seq: sequence number, 0..63, the same in both frames of one sample.
        status: :class:`FtStatus` of the sample.
    """

    counts: tuple[int, int, int]
    seq: int
    status: FtStatus = field(default=FtStatus.NONE)

    def __post_init__(self) -> None:
        _check_len("counts", self.counts, 3)
        for counts in self.counts:
            _check_int("counts", counts, FT_COUNTS_MIN, FT_COUNTS_MAX)
        _check_int("seq", self.seq, 0, COUNTER_MODULI[FT_FORCE_ID] - 1)
        _check_int("status", int(self.status), 0, 0x3)


@dataclass(frozen=True, slots=True)
class FtForce(_FtHalf):
    """0x1C0, bridge to host: the force gauges (x, y, z) of one F/T sample [counts]."""

    @property
    def can_id(self) -> int:
        """The frame's identifier, 0x1C0."""
        return FT_FORCE_ID


@dataclass(frozen=True, slots=True)
class FtTorque(_FtHalf):
    """0x1C1, bridge to host: the torque gauges (x, y, z) of one F/T sample [counts]."""

    @property
    def can_id(self) -> int:
        """The frame's identifier, 0x1C1."""
        return FT_TORQUE_ID


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """0x700, bridge to host: the bridge's state and error counters.

    Attributes:
        state: the :class:`BridgeState`.
        crc_errors: commands with a bad CRC seen since boot, saturating at 255.
        counter_errors: commands with a repeated alive counter seen since boot,
            saturating at 255.
        boot_count: boots since power-up, modulo 256; a change means the bridge rebooted.
        counter: alive counter, 0..255.

    Raises:
        FieldRangeError: a field is out of its range.
    """

    state: BridgeState
    crc_errors: int
    counter_errors: int
    boot_count: int
    counter: int

    def __post_init__(self) -> None:
        if not isinstance(self.state, BridgeState):
            raise FieldRangeError(f"state must be a BridgeState, got {self.state!r}")
        _check_int("crc_errors", self.crc_errors, 0, HEARTBEAT_COUNT_MAX)
        _check_int("counter_errors", self.counter_errors, 0, HEARTBEAT_COUNT_MAX)
        _check_int("boot_count", self.boot_count, 0, 255)
        _check_int("counter", self.counter, 0, 255)

    @property
    def can_id(self) -> int:
        """The frame's identifier, 0x700."""
        return HEARTBEAT_ID


Frame: TypeAlias = TorqueCommand | ActuatorFeedback | FtForce | FtTorque | Heartbeat
"""Any frame of the protocol."""

# --------------------------------------------------------------------------- torque scaling


def torque_to_raw(torque: float) -> int:
    """Joint torque [N*m] to the signed 12-bit wire value [LSB of 0.001 N*m], rounded
    to the nearest LSB.

    Args:
        torque: joint-side torque [N*m].

    Returns:
        The raw value, -2048..2047.

    Raises:
        FieldRangeError: the torque is not finite or rounds outside -2048..2047.
    """
    if not math.isfinite(torque):
        raise FieldRangeError(f"torque must be finite, got {torque!r}")
    raw = round(torque / TORQUE_LSB)
    if not TORQUE_RAW_MIN <= raw <= TORQUE_RAW_MAX:
        raise FieldRangeError(
            f"torque {torque!r} N*m is beyond the wire range {TORQUE_MIN}..{TORQUE_MAX} N*m"
        )
    return raw


def raw_to_torque(raw: int) -> float:
    """Signed 12-bit wire value [LSB] to joint torque [N*m].

    Divides by 1000 rather than multiplying by :data:`TORQUE_LSB`, so that a torque
    written with three decimals comes back as the very same float.
    """
    return raw / _LSB_PER_NM


def quantize_torque(torque: float) -> float:
    """The torque [N*m] the bridge receives when ``torque`` [N*m] is commanded
    (saturated to the wire range, rounded to :data:`TORQUE_LSB`); NaN raises.

    Raises:
        FieldRangeError: the torque is NaN.
    """
    if math.isnan(torque):
        raise FieldRangeError("torque must not be NaN")
    return raw_to_torque(round(min(max(torque, TORQUE_MIN), TORQUE_MAX) / TORQUE_LSB))


# --------------------------------------------------------------------------- encode


def _seal(can_id: int, body: bytes) -> tuple[int, bytes]:
    return can_id, body + bytes((frame_crc(can_id, body),))


def encode(frame: Frame) -> tuple[int, bytes]:
    """Encode a frame for the wire.

    Args:
        frame: any :data:`Frame` (already validated by its constructor).

    Returns:
        ``(can_id, payload)``, the payload ending in its CRC-8.

    Raises:
        TypeError: ``frame`` is not a protocol frame.
    """
    if isinstance(frame, TorqueCommand):
        word = 0
        for index, torque in enumerate(frame.torques):
            word |= (torque_to_raw(torque) & 0xFFF) << (12 * index)
        flags = sum(1 << index for index, on in enumerate(frame.enabled) if on)
        body = word.to_bytes(6, "little") + bytes((flags | (frame.counter << 4),))
        return _seal(TORQUE_COMMAND_ID, body)
    if isinstance(frame, ActuatorFeedback):
        first = frame.pot_counts[0] | (int(frame.status[0]) << 12)
        second = frame.pot_counts[1] | (int(frame.status[1]) << 12)
        body = (
            first.to_bytes(2, "little")
            + second.to_bytes(2, "little")
            + frame.temperature_c[0].to_bytes(1, "little", signed=True)
            + frame.temperature_c[1].to_bytes(1, "little", signed=True)
            + bytes((frame.counter,))
        )
        return _seal(FEEDBACK_IDS[frame.pair], body)
    if isinstance(frame, (FtForce, FtTorque)):
        body = b"".join(c.to_bytes(2, "little", signed=True) for c in frame.counts)
        body += bytes((frame.seq | (int(frame.status) << 6),))
        return _seal(frame.can_id, body)
    if isinstance(frame, Heartbeat):
        body = bytes(
            (int(frame.state), frame.crc_errors, frame.counter_errors, frame.boot_count, frame.counter)
        )
        return _seal(HEARTBEAT_ID, body)
    raise TypeError(f"not a protocol frame: {frame!r}")


# --------------------------------------------------------------------------- decode


def check_frame(can_id: int, data: bytes | bytearray | memoryview) -> bytes:
    """Check a received frame's identifier, length and CRC.

    Args:
        can_id: the frame's identifier.
        data: the frame's payload, CRC included.

    Returns:
        The payload as ``bytes``.

    Raises:
        UnknownFrameIdError: the identifier is not part of the protocol.
        FrameLengthError: the payload length is not the identifier's DLC.
        CrcError: the CRC byte does not match.
    """
    length = FRAME_LENGTHS.get(can_id)
    if length is None:
        raise UnknownFrameIdError(f"CAN id 0x{can_id:X} is not part of the bridge protocol")
    payload = bytes(data)
    if len(payload) != length:
        raise FrameLengthError(f"frame 0x{can_id:X} must carry {length} bytes, got {len(payload)}")
    expected = frame_crc(can_id, payload[:-1])
    if payload[-1] != expected:
        raise CrcError(f"frame 0x{can_id:X}: CRC 0x{payload[-1]:02X}, expected 0x{expected:02X}")
    return payload


def _signed12(value: int) -> int:
    return value - 0x1000 if value & 0x800 else value


def decode(can_id: int, data: bytes | bytearray | memoryview) -> Frame:
    """Decode a received frame.

    Args:
        can_id: the frame's 11-bit identifier.
        data: the frame's payload, CRC included.

    Returns:
        The decoded :data:`Frame`.

    Raises:
        UnknownFrameIdError: the identifier is not part of the protocol.
        FrameLengthError: the payload length is not the identifier's DLC.
        CrcError: the CRC byte does not match.
        FieldRangeError: a field holds a value the protocol does not define (a bridge
            state beyond ``FAULT``).
    """
    payload = check_frame(can_id, data)
    if can_id == TORQUE_COMMAND_ID:
        word = int.from_bytes(payload[0:6], "little")
        torques = tuple(raw_to_torque(_signed12((word >> (12 * i)) & 0xFFF)) for i in range(NUM_ACTUATORS))
        flags = payload[6]
        enabled = tuple(bool(flags & (1 << i)) for i in range(NUM_ACTUATORS))
        return TorqueCommand(torques, enabled, flags >> 4)  # type: ignore[arg-type]
    if can_id in FEEDBACK_IDS:
        first = int.from_bytes(payload[0:2], "little")
        second = int.from_bytes(payload[2:4], "little")
        return ActuatorFeedback(
            pair=FEEDBACK_IDS.index(can_id),
            pot_counts=(first & 0xFFF, second & 0xFFF),
            status=(_ACTUATOR_STATUS_OF[first >> 12], _ACTUATOR_STATUS_OF[second >> 12]),
            temperature_c=(
                int.from_bytes(payload[4:5], "little", signed=True),
                int.from_bytes(payload[5:6], "little", signed=True),
            ),
            counter=payload[6],
        )
    if can_id in (FT_FORCE_ID, FT_TORQUE_ID):
        counts = (
            int.from_bytes(payload[0:2], "little", signed=True),
            int.from_bytes(payload[2:4], "little", signed=True),
            int.from_bytes(payload[4:6], "little", signed=True),
        )
        kind = FtForce if can_id == FT_FORCE_ID else FtTorque
        return kind(counts, payload[6] & 0x3F, _FT_STATUS_OF[payload[6] >> 6])
    # HEARTBEAT_ID: check_frame accepted nothing else.
    try:
        state = BridgeState(payload[0])
    except ValueError as err:
        raise FieldRangeError(f"heartbeat: unknown bridge state {payload[0]}") from err
    return Heartbeat(state, payload[1], payload[2], payload[3], payload[4])


# --------------------------------------------------------------------------- alive counters


class CounterVerdict(IntEnum):
    """What :meth:`CounterTracker.check` made of a frame's alive counter."""

    FIRST = 0
    """The first frame of this identifier (or the first after :meth:`CounterTracker.reset`): accepted."""
    ACCEPTED = 1
    """The counter advanced by one: accepted."""
    GAP = 2
    """The counter jumped forward (frames lost): accepted, and the gap counted."""
    REPEATED = 3
    """The counter equals the last accepted one (repeated or frozen sender): drop the frame."""

    @property
    def accepted(self) -> bool:
        """Whether the frame is to be used."""
        return self is not CounterVerdict.REPEATED


@dataclass(slots=True)
class CounterStats:
    """Running alive-counter statistics of one identifier.

    Attributes:
        accepted: frames accepted (first, in sequence, or after a gap).
        repeated: frames dropped because their counter repeated the last accepted one.
        gaps: forward jumps seen.
        lost: frames missing across those jumps (sum of ``jump - 1``).
        last: the last accepted counter, ``None`` before the first frame.
    """

    accepted: int = 0
    repeated: int = 0
    gaps: int = 0
    lost: int = 0
    last: int | None = None


def frame_counter(frame: Frame) -> int:
    """The alive counter of any frame (the sequence number of an F/T frame)."""
    if isinstance(frame, (FtForce, FtTorque)):
        return frame.seq
    return frame.counter


class CounterTracker:
    """The receiver's alive-counter rule, per identifier (``docs/can_protocol.md``):
    a counter equal to the last accepted one is dropped and counted as repeated; a
    forward jump is accepted and counted as a gap.

    Not thread-safe; one per receiver.

    >>> tracker = CounterTracker()
    >>> [tracker.check(0x180, c).name for c in (7, 8, 8, 11)]
    ['FIRST', 'ACCEPTED', 'REPEATED', 'GAP']
    >>> tracker.stats(0x180).lost
    2
    """

    def __init__(self) -> None:
        self._stats: dict[int, CounterStats] = {}

    def check(self, can_id: int, counter: int) -> CounterVerdict:
        """Apply the rule to one received counter and update the statistics.

        Args:
            can_id: a protocol identifier.
            counter: the frame's alive counter (F/T: sequence number).

        Returns:
            The verdict; drop the frame when ``not verdict.accepted``.

        Raises:
            UnknownFrameIdError: the identifier is not part of the protocol.
            FieldRangeError: the counter is outside the identifier's modulus.
        """
        modulus = COUNTER_MODULI.get(can_id)
        if modulus is None:
            raise UnknownFrameIdError(f"CAN id 0x{can_id:X} is not part of the bridge protocol")
        _check_int("counter", counter, 0, modulus - 1)
        stats = self._stats.setdefault(can_id, CounterStats())
        if stats.last is None:
            verdict = CounterVerdict.FIRST
        else:
            step = (counter - stats.last) % modulus
            if step == 0:
                stats.repeated += 1
                return CounterVerdict.REPEATED
            if step == 1:
                verdict = CounterVerdict.ACCEPTED
            else:
                verdict = CounterVerdict.GAP
                stats.gaps += 1
                stats.lost += step - 1
        stats.accepted += 1
        stats.last = counter
        return verdict

    def check_frame(self, frame: Frame) -> CounterVerdict:
        """:meth:`check` for a decoded frame."""
        return self.check(frame.can_id, frame_counter(frame))

    def stats(self, can_id: int) -> CounterStats:
        """A copy of the statistics of one identifier (zeros if never seen)."""
        stats = self._stats.get(can_id, CounterStats())
        return CounterStats(stats.accepted, stats.repeated, stats.gaps, stats.lost, stats.last)

    def reset(self, can_id: int | None = None) -> None:
        """Forget the last counter (e.g. after the bridge rebooted) of one identifier,
        or of all; the statistics are kept.

        Args:
            can_id: the identifier, or ``None`` for every one.
        """
        targets = list(self._stats.values()) if can_id is None else [self._stats.get(can_id)]
        for stats in targets:
            if stats is not None:
                stats.last = None

    @property
    def repeated_total(self) -> int:
        """Frames dropped as repeated, summed over identifiers."""
        return sum(s.repeated for s in self._stats.values())

    @property
    def gaps_total(self) -> int:
        """Forward jumps, summed over identifiers."""
        return sum(s.gaps for s in self._stats.values())


# --------------------------------------------------------------------------- pots


@dataclass(frozen=True, slots=True)
class PotCalibration:
    """One joint's potentiometer: ``counts = offset + gain * theta``.

    Attributes:
        offset: ADC reading at theta = 0 [counts].
        gain: [counts/rad], non-zero.
        min_counts: lowest valid reading [counts]; below is a fault (open wire).
        max_counts: highest valid reading [counts]; above is a fault.

    Raises:
        CalibrationError: gain zero or not finite, or an empty / out-of-ADC range.
    """

    offset: float
    gain: float
    min_counts: int = 0
    max_counts: int = POT_COUNTS_MAX

    def __post_init__(self) -> None:
        if not (math.isfinite(self.offset) and math.isfinite(self.gain)) or self.gain == 0.0:
            raise CalibrationError(
                f"pot offset/gain must be finite and gain non-zero: {self.offset}, {self.gain}"
            )
        if not 0 <= self.min_counts < self.max_counts <= POT_COUNTS_MAX:
            raise CalibrationError(f"pot range must satisfy 0 <= min < max <= {POT_COUNTS_MAX}")

    def to_angle(self, counts: float) -> float:
        """ADC reading [counts] to joint angle [rad]."""
        return (counts - self.offset) / self.gain

    def to_counts(self, theta: float) -> float:
        """Joint angle [rad] to the ideal (unrounded, unclamped) ADC reading [counts]."""
        return self.offset + self.gain * theta

    def to_adc(self, theta: float) -> int:
        """Joint angle [rad] to the 12-bit ADC reading [counts]: rounded and clamped to
        0..4095 (the ADC rails, which is also what an out-of-range joint reads)."""
        return int(min(max(round(self.to_counts(theta)), 0), POT_COUNTS_MAX))

    def in_range(self, counts: int) -> bool:
        """Whether a reading [counts] lies within the calibrated range."""
        return self.min_counts <= counts <= self.max_counts

    def angle_limits(self) -> tuple[float, float]:
        """The joint angles [rad] at ``min_counts`` and ``max_counts``, low first."""
        low, high = self.to_angle(self.min_counts), self.to_angle(self.max_counts)
        return (min(low, high), max(low, high))


def _as_list(params: Mapping[str, Any], name: str) -> list[Any]:
    if name not in params:
        raise CalibrationError(f"calibration parameter {name!r} is missing")
    value = params[name]
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise CalibrationError(f"calibration parameter {name!r} must be a list, got {value!r}")
    return list(value)


def pot_calibrations(params: Mapping[str, Any]) -> tuple[PotCalibration, ...]:
    """The four pot calibrations (actuator order) from flat parameters
    ``pots.offset``, ``pots.gain``, ``pots.min_counts``, ``pots.max_counts``
    (``config/hardware.yaml``).

    Raises:
        CalibrationError: a parameter is missing, not a list of four, or invalid.
    """
    columns = [_as_list(params, f"pots.{key}") for key in ("offset", "gain", "min_counts", "max_counts")]
    if any(len(column) != NUM_ACTUATORS for column in columns):
        raise CalibrationError(f"pots.* must list {NUM_ACTUATORS} values (actuator order)")
    try:
        return tuple(
            PotCalibration(float(o), float(g), int(lo), int(hi))
            for o, g, lo, hi in zip(*columns, strict=True)
        )
    except (TypeError, ValueError) as err:
        if isinstance(err, CalibrationError):
            raise
        raise CalibrationError(f"pots.*: {err}") from err


# --------------------------------------------------------------------------- F/T

FloatArray: TypeAlias = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class FtCalibration:
    """The F/T sensor's calibration: ``wrench = calibration @ (counts / counts_per_unit)``
    with ``counts_per_unit = [cpf, cpf, cpf, cpt, cpt, cpt]``.

    The wrench is (Fx, Fy, Fz [N], Tx, Ty, Tz [N*m]) in the sensor frame (axes parallel
    to the base frame), the wrench the fingertip applies to the wall.

    Attributes:
        matrix: 6x6 calibration matrix (dimensionless), invertible.
        counts_per_force: [counts/N].
        counts_per_torque: [counts/(N*m)].
        rated_force: [N] per axis; beyond it the sensor saturates.
        rated_torque: [N*m] per axis.

    Raises:
        CalibrationError: the matrix is not 6x6, finite and invertible, or a scale is
            not positive.
    """

    matrix: FloatArray
    counts_per_force: float
    counts_per_torque: float
    rated_force: float = math.inf
    rated_torque: float = math.inf
    _scale: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        matrix = np.array(self.matrix, dtype=np.float64)
        if matrix.shape != (6, 6) or not np.all(np.isfinite(matrix)):
            raise CalibrationError(f"F/T calibration must be a finite 6x6 matrix, got shape {matrix.shape}")
        if abs(np.linalg.det(matrix)) < 1e-12:
            raise CalibrationError("F/T calibration matrix is singular")
        for name in ("counts_per_force", "counts_per_torque", "rated_force", "rated_torque"):
            if not getattr(self, name) > 0.0:
                raise CalibrationError(f"F/T {name} must be positive, got {getattr(self, name)!r}")
        matrix.setflags(write=False)
        object.__setattr__(self, "matrix", matrix)
        scale = np.array([self.counts_per_force] * 3 + [self.counts_per_torque] * 3)
        scale.setflags(write=False)
        object.__setattr__(self, "_scale", scale)  # counts_per_unit, made once (per-sample path)

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> FtCalibration:
        """From flat parameters ``ft.calibration`` (36 values, row-major),
        ``ft.counts_per_force``, ``ft.counts_per_torque`` and, if present,
        ``ft.rated_force``, ``ft.rated_torque`` (``config/hardware.yaml``).

        Raises:
            CalibrationError: a parameter is missing or invalid.
        """
        values = _as_list(params, "ft.calibration")
        if len(values) != 36:
            raise CalibrationError(f"ft.calibration must hold 36 values (6x6 row-major), got {len(values)}")
        try:
            return cls(
                np.asarray(values, dtype=np.float64).reshape(6, 6),
                float(params["ft.counts_per_force"]),
                float(params["ft.counts_per_torque"]),
                float(params.get("ft.rated_force", math.inf)),
                float(params.get("ft.rated_torque", math.inf)),
            )
        except KeyError as err:
            raise CalibrationError(f"calibration parameter {err.args[0]!r} is missing") from err
        except (TypeError, ValueError) as err:
            if isinstance(err, CalibrationError):
                raise
            raise CalibrationError(f"ft.*: {err}") from err

    @property
    def counts_per_unit(self) -> FloatArray:
        """``[cpf, cpf, cpf, cpt, cpt, cpt]`` [counts/N, counts/(N*m)]."""
        return self._scale.copy()

    def to_wrench(self, counts: Sequence[int] | FloatArray) -> FloatArray:
        """Six gauge readings [counts] (force x, y, z, then torque x, y, z) to the
        wrench (Fx, Fy, Fz [N], Tx, Ty, Tz [N*m]) in the sensor frame.

        Raises:
            CalibrationError: not six readings.
        """
        raw = np.asarray(counts, dtype=np.float64)
        if raw.shape != (6,):
            raise CalibrationError(f"F/T sample must hold 6 gauge readings, got shape {raw.shape}")
        result: FloatArray = self.matrix @ (raw / self._scale)
        return result

    def to_counts(self, wrench: Sequence[float] | FloatArray) -> FloatArray:
        """Inverse of :meth:`to_wrench`: the ideal (unrounded, unclamped) gauge readings
        [counts] that a wrench (N, N*m; sensor frame) produces."""
        w = np.asarray(wrench, dtype=np.float64)
        if w.shape != (6,):
            raise CalibrationError(f"wrench must hold 6 values, got shape {w.shape}")
        result: FloatArray = np.linalg.solve(self.matrix, w) * self.counts_per_unit
        return result

    def beyond_rated(self, wrench: Sequence[float] | FloatArray) -> bool:
        """Whether any axis of a wrench (N, N*m) exceeds the rated range."""
        # Six float compares: numpy's abs/any on a 6-vector cost more (once per F/T sample).
        fx, fy, fz, tx, ty, tz = (float(v) for v in wrench)
        rf, rt = self.rated_force, self.rated_torque
        return abs(fx) > rf or abs(fy) > rf or abs(fz) > rf or abs(tx) > rt or abs(ty) > rt or abs(tz) > rt


def ft_sample_frames(
    counts: Sequence[int], seq: int, status: FtStatus = FtStatus.NONE
) -> tuple[FtForce, FtTorque]:
    """The two frames (force, torque) of one F/T sample.

    Args:
        counts: six gauge readings [counts], force x, y, z then torque x, y, z; each
            is clamped to the int16 range (the ADC rails).
        seq: sequence number, 0..63.
        status: status of the sample.

    Returns:
        ``(FtForce, FtTorque)``.
    """
    clamped = [int(min(max(int(c), FT_COUNTS_MIN), FT_COUNTS_MAX)) for c in counts]
    _check_len("counts", clamped, 6)
    return (
        FtForce((clamped[0], clamped[1], clamped[2]), seq, status),
        FtTorque((clamped[3], clamped[4], clamped[5]), seq, status),
    )
