"""The bridge protocol codec, frame by frame, including every error path."""

from __future__ import annotations

import doctest
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from finger_control.params_file import load_params
from finger_driver import protocol
from finger_driver.errors import (
    CalibrationError,
    CanFrameError,
    CrcError,
    FieldRangeError,
    FrameLengthError,
    UnknownFrameIdError,
)
from finger_driver.protocol import (
    FEEDBACK_IDS,
    FT_FORCE_ID,
    FT_TORQUE_ID,
    HEARTBEAT_ID,
    TORQUE_COMMAND_ID,
    ActuatorFeedback,
    ActuatorStatus,
    BridgeState,
    CounterTracker,
    CounterVerdict,
    FtCalibration,
    FtForce,
    FtStatus,
    FtTorque,
    Heartbeat,
    PotCalibration,
    TorqueCommand,
    crc8,
    decode,
    encode,
    frame_crc,
    ft_sample_frames,
    pot_calibrations,
    quantize_torque,
    raw_to_torque,
    torque_to_raw,
)


def _with_crc(can_id: int, body: bytes) -> bytes:
    return body + bytes((frame_crc(can_id, body),))


# ----------------------------------------------------------------------------- CRC


def test_crc8_check_value_of_the_catalogue() -> None:
    # CRC-8/SAE-J1850: check = 0x4B, residue 0xC4 (the register after a message
    # followed by its own CRC, before the final XOR).
    assert crc8(b"123456789") == 0x4B
    assert crc8(b"") == 0x00
    data = b"123456789"
    assert crc8(data + bytes((crc8(data),))) ^ 0xFF == 0xC4


def test_crc8_against_bitwise_definition() -> None:
    def reference(data: bytes) -> int:
        crc = 0xFF
        for byte in data:
            crc ^= byte
            for _ in range(8):
                crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        return crc ^ 0xFF

    rng = np.random.default_rng(1)
    for length in range(12):
        data = bytes(rng.integers(0, 256, length, dtype=np.uint8))
        assert crc8(data) == reference(data)


def test_frame_crc_covers_the_identifier() -> None:
    body = bytes(7)
    assert frame_crc(0x180, body) != frame_crc(0x181, body)
    assert frame_crc(0x100, body) == crc8(b"\x00\x01" + body)


def test_module_doctests() -> None:
    result = doctest.testmod(protocol)
    assert result.attempted >= 4
    assert result.failed == 0


# ----------------------------------------------------------------------------- TorqueCommand


def test_torque_command_wire_layout() -> None:
    cmd = TorqueCommand((0.5, -0.25, 0.0, 1.0), (True, True, False, True), 3)
    can_id, data = encode(cmd)
    assert can_id == TORQUE_COMMAND_ID == 0x100
    assert len(data) == 8
    word = int.from_bytes(data[0:6], "little")
    fields = [(word >> (12 * i)) & 0xFFF for i in range(4)]
    assert fields == [500, (-250) & 0xFFF, 0, 1000]
    assert data[6] == 0b1011 | (3 << 4)
    assert data[7] == crc8(b"\x00\x01" + data[:7])
    assert decode(can_id, data) == cmd


@pytest.mark.parametrize("torque", [-2.048, 2.047, 0.001, -0.001, 1.234])
def test_torque_command_extremes_round_trip(torque: float) -> None:
    cmd = TorqueCommand((torque, -torque if abs(torque) < 2.047 else 0.0, 0.0, torque / 2), (False,) * 4, 15)
    decoded = decode(*encode(cmd))
    assert isinstance(decoded, TorqueCommand)
    assert decoded.torques == pytest.approx(cmd.torques, abs=0.0005)
    assert decoded.counter == 15


@given(
    st.lists(st.integers(-2048, 2047), min_size=4, max_size=4),
    st.lists(st.booleans(), min_size=4, max_size=4),
    st.integers(0, 15),
)
def test_torque_command_round_trip_exact(raw: list[int], enabled: list[bool], counter: int) -> None:
    torques = tuple(raw_to_torque(r) for r in raw)
    cmd = TorqueCommand(torques, tuple(enabled), counter)  # type: ignore[arg-type]
    assert decode(*encode(cmd)) == cmd


def test_torque_scaling() -> None:
    assert torque_to_raw(1.0) == 1000
    assert torque_to_raw(-0.0004) == 0
    assert torque_to_raw(0.0016) == 2
    assert raw_to_torque(-2048) == -2.048
    assert quantize_torque(5.0) == 2.047
    assert quantize_torque(-5.0) == -2.048
    assert quantize_torque(0.12345) == 0.123
    with pytest.raises(FieldRangeError):
        quantize_torque(math.nan)


@pytest.mark.parametrize("torque", [2.048, -2.049, math.nan, math.inf, -math.inf])
def test_torque_command_rejects_unrepresentable_torques(torque: float) -> None:
    with pytest.raises(FieldRangeError):
        TorqueCommand((torque, 0.0, 0.0, 0.0), (True,) * 4, 0)
    with pytest.raises(ValueError):
        torque_to_raw(torque)


def test_torque_command_rejects_bad_shapes_and_counters() -> None:
    with pytest.raises(FieldRangeError):
        TorqueCommand((0.0, 0.0, 0.0), (True,) * 4, 0)  # type: ignore[arg-type]
    with pytest.raises(FieldRangeError):
        TorqueCommand((0.0,) * 4, (True,) * 5, 0)  # type: ignore[arg-type]
    for counter in (-1, 16, True):
        with pytest.raises(FieldRangeError):
            TorqueCommand((0.0,) * 4, (True,) * 4, counter)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- feedback


def test_feedback_wire_layout_and_pairs() -> None:
    frame = ActuatorFeedback(
        pair=1,
        pot_counts=(4095, 17),
        status=(ActuatorStatus.ENABLED | ActuatorStatus.CLAMPED, ActuatorStatus.NO_RESPONSE),
        temperature_c=(-5, 127),
        counter=255,
    )
    can_id, data = encode(frame)
    assert can_id == FEEDBACK_IDS[1] == 0x181
    assert frame.actuators == (2, 3)
    assert int.from_bytes(data[0:2], "little") == 4095 | (0b0011 << 12)
    assert int.from_bytes(data[2:4], "little") == 17 | (0b1000 << 12)
    assert data[4] == 0xFB and data[5] == 127 and data[6] == 255
    decoded = decode(can_id, data)
    assert decoded == frame
    assert isinstance(decoded, ActuatorFeedback)
    assert decoded.status[0] & ActuatorStatus.CLAMPED
    assert isinstance(decoded.status[0], ActuatorStatus)
    first = ActuatorFeedback(0, (0, 2048), (ActuatorStatus.NONE, ActuatorStatus.FAULT), (25, -128), 0)
    assert encode(first)[0] == 0x180
    assert decode(*encode(first)) == first


@pytest.mark.parametrize(
    "kwargs",
    [
        {"pair": 2},
        {"pot_counts": (4096, 0)},
        {"pot_counts": (-1, 0)},
        {"pot_counts": (1, 2, 3)},
        {"status": (ActuatorStatus.NONE, 16)},
        {"temperature_c": (128, 0)},
        {"temperature_c": (-129, 0)},
        {"counter": 256},
    ],
)
def test_feedback_rejects_out_of_range_fields(kwargs: dict[str, object]) -> None:
    fields: dict[str, object] = {
        "pair": 0,
        "pot_counts": (0, 0),
        "status": (ActuatorStatus.NONE, ActuatorStatus.NONE),
        "temperature_c": (0, 0),
        "counter": 0,
    }
    fields.update(kwargs)
    with pytest.raises(FieldRangeError):
        ActuatorFeedback(**fields)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- F/T


def test_ft_frames_wire_layout() -> None:
    force, torque = ft_sample_frames([1, -2, 32767, -32768, 0, 99], 63, FtStatus.SATURATED)
    assert force == FtForce((1, -2, 32767), 63, FtStatus.SATURATED)
    assert torque == FtTorque((-32768, 0, 99), 63, FtStatus.SATURATED)
    can_id, data = encode(force)
    assert can_id == FT_FORCE_ID == 0x1C0
    assert data[0:6] == (1).to_bytes(2, "little") + (-2).to_bytes(2, "little", signed=True) + b"\xff\x7f"
    assert data[6] == 63 | 0x40
    assert decode(can_id, data) == force
    can_id, data = encode(torque)
    assert can_id == FT_TORQUE_ID
    assert decode(can_id, data) == torque
    faulty = FtForce((0, 0, 0), 5, FtStatus.FAULT | FtStatus.SATURATED)
    assert encode(faulty)[1][6] == 5 | 0xC0
    assert decode(*encode(faulty)) == faulty


def test_ft_sample_frames_clamp_to_int16() -> None:
    force, _torque = ft_sample_frames([10**6, -(10**6), 0, 0, 0, 0], 0)
    assert force.counts == (32767, -32768, 0)
    with pytest.raises(FieldRangeError):
        ft_sample_frames([0] * 5, 0)


@pytest.mark.parametrize(
    ("counts", "seq", "status"),
    [((32768, 0, 0), 0, 0), ((0, 0), 0, 0), ((0, 0, 0), 64, 0), ((0, 0, 0), -1, 0), ((0, 0, 0), 0, 4)],
)
def test_ft_rejects_out_of_range_fields(counts: tuple[int, ...], seq: int, status: int) -> None:
    with pytest.raises(FieldRangeError):
        FtForce(counts, seq, FtStatus(status) if status < 4 else status)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- heartbeat


def test_heartbeat_wire_layout() -> None:
    beat = Heartbeat(BridgeState.WATCHDOG, 255, 3, 7, 200)
    can_id, data = encode(beat)
    assert can_id == HEARTBEAT_ID == 0x700
    assert data[:5] == bytes((3, 255, 3, 7, 200))
    assert len(data) == 6
    assert decode(can_id, data) == beat
    for state in BridgeState:
        assert decode(*encode(Heartbeat(state, 0, 0, 0, 0))).state is state  # type: ignore[union-attr]


def test_heartbeat_rejects_bad_fields() -> None:
    with pytest.raises(FieldRangeError):
        Heartbeat(5, 0, 0, 0, 0)  # type: ignore[arg-type]
    with pytest.raises(FieldRangeError):
        Heartbeat(BridgeState.READY, 256, 0, 0, 0)
    with pytest.raises(FieldRangeError):
        Heartbeat(BridgeState.READY, 0, 0, -1, 0)


def test_heartbeat_with_unknown_state_does_not_decode() -> None:
    data = _with_crc(HEARTBEAT_ID, bytes((9, 0, 0, 0, 0)))
    with pytest.raises(FieldRangeError, match="state"):
        decode(HEARTBEAT_ID, data)


# ----------------------------------------------------------------------------- decode errors


def test_unknown_identifier() -> None:
    with pytest.raises(UnknownFrameIdError) as info:
        decode(0x123, bytes(8))
    assert isinstance(info.value, CanFrameError)
    assert isinstance(info.value, KeyError)
    assert str(info.value) == "CAN id 0x123 is not part of the bridge protocol"


@pytest.mark.parametrize("can_id", sorted(protocol.PROTOCOL_IDS))
def test_wrong_length_for_every_identifier(can_id: int) -> None:
    length = protocol.FRAME_LENGTHS[can_id]
    for wrong in (0, length - 1, length + 1):
        with pytest.raises(FrameLengthError):
            decode(can_id, bytes(wrong))


@pytest.mark.parametrize(
    "frame",
    [
        TorqueCommand((0.1, 0.2, 0.3, 0.4), (True,) * 4, 1),
        ActuatorFeedback(0, (100, 200), (ActuatorStatus.ENABLED,) * 2, (30, 31), 9),
        FtForce((1, 2, 3), 4),
        FtTorque((1, 2, 3), 4),
        Heartbeat(BridgeState.ACTIVE, 0, 0, 1, 2),
    ],
)
def test_every_single_bit_flip_is_a_crc_error(frame: protocol.Frame) -> None:
    can_id, data = encode(frame)
    for index in range(len(data)):
        for bit in range(8):
            corrupted = bytearray(data)
            corrupted[index] ^= 1 << bit
            with pytest.raises(CrcError):
                decode(can_id, bytes(corrupted))


def test_identifier_corrupted_into_another_valid_one_fails_the_crc() -> None:
    frame = ActuatorFeedback(0, (100, 200), (ActuatorStatus.ENABLED,) * 2, (30, 31), 9)
    _, data = encode(frame)
    with pytest.raises(CrcError):
        decode(0x181, data)
    _, data = encode(FtForce((1, 2, 3), 4))
    with pytest.raises(CrcError):
        decode(FT_TORQUE_ID, data)


def test_decode_accepts_bytearray_and_memoryview() -> None:
    can_id, data = encode(Heartbeat(BridgeState.READY, 0, 0, 0, 0))
    assert decode(can_id, bytearray(data)) == decode(can_id, memoryview(data))


def test_encode_rejects_other_objects() -> None:
    with pytest.raises(TypeError):
        encode("frame")  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- counters


def test_counter_tracker_rules() -> None:
    tracker = CounterTracker()
    verdicts = [tracker.check(TORQUE_COMMAND_ID, c) for c in (14, 15, 0, 0, 3, 4)]
    assert verdicts == [
        CounterVerdict.FIRST,
        CounterVerdict.ACCEPTED,
        CounterVerdict.ACCEPTED,  # wraps at 16
        CounterVerdict.REPEATED,
        CounterVerdict.GAP,
        CounterVerdict.ACCEPTED,
    ]
    assert [v.accepted for v in verdicts] == [True, True, True, False, True, True]
    stats = tracker.stats(TORQUE_COMMAND_ID)
    assert (stats.accepted, stats.repeated, stats.gaps, stats.lost, stats.last) == (5, 1, 1, 2, 4)


def test_counter_tracker_is_per_identifier_with_its_modulus() -> None:
    tracker = CounterTracker()
    assert tracker.check(FT_FORCE_ID, 63) is CounterVerdict.FIRST
    assert tracker.check(FT_FORCE_ID, 0) is CounterVerdict.ACCEPTED
    assert tracker.check(FT_TORQUE_ID, 0) is CounterVerdict.FIRST
    assert tracker.check(0x180, 255) is CounterVerdict.FIRST
    assert tracker.check(0x180, 0) is CounterVerdict.ACCEPTED
    assert tracker.check(0x181, 0) is CounterVerdict.FIRST
    with pytest.raises(FieldRangeError):
        tracker.check(FT_FORCE_ID, 64)
    with pytest.raises(FieldRangeError):
        tracker.check(TORQUE_COMMAND_ID, 16)
    with pytest.raises(UnknownFrameIdError):
        tracker.check(0x42, 0)
    assert tracker.stats(0x700).accepted == 0


def test_counter_tracker_frozen_sender_and_reset() -> None:
    tracker = CounterTracker()
    beat = Heartbeat(BridgeState.READY, 0, 0, 0, 17)
    assert tracker.check_frame(beat) is CounterVerdict.FIRST
    assert all(tracker.check_frame(beat) is CounterVerdict.REPEATED for _ in range(3))
    assert tracker.repeated_total == 3
    tracker.reset()
    assert tracker.check_frame(beat) is CounterVerdict.FIRST
    tracker.check(0x180, 1)
    tracker.check(0x180, 5)
    tracker.reset(0x180)
    assert tracker.check(0x180, 0) is CounterVerdict.FIRST
    assert tracker.gaps_total == 1
    assert tracker.check_frame(FtTorque((0, 0, 0), 9)) is CounterVerdict.FIRST


# ----------------------------------------------------------------------------- pots


def test_pot_calibration_round_trip_and_range() -> None:
    pot = PotCalibration(offset=2048.0, gain=651.9, min_counts=40, max_counts=4055)
    assert pot.to_angle(pot.to_counts(0.7)) == pytest.approx(0.7, abs=1e-12)
    assert pot.to_adc(0.0) == 2048
    assert pot.to_adc(100.0) == 4095
    assert pot.to_adc(-100.0) == 0
    assert pot.in_range(40) and pot.in_range(4055)
    assert not pot.in_range(0) and not pot.in_range(4095)
    low, high = pot.angle_limits()
    assert low == pytest.approx((40 - 2048) / 651.9) and high == pytest.approx((4055 - 2048) / 651.9)
    negative = PotCalibration(offset=2048.0, gain=-651.9)
    assert negative.angle_limits()[0] < negative.angle_limits()[1]


@pytest.mark.parametrize(
    "args", [(2048.0, 0.0), (math.nan, 1.0), (2048.0, math.inf), (0.0, 1.0, 100, 100), (0.0, 1.0, -1, 10)]
)
def test_pot_calibration_rejects_bad_values(args: tuple[float, ...]) -> None:
    with pytest.raises(CalibrationError):
        PotCalibration(*args)  # type: ignore[arg-type]


def test_calibrations_from_the_hardware_params_file(config_dir: object) -> None:
    params = load_params(f"{config_dir}/hardware.yaml")
    pots = pot_calibrations(params)
    assert len(pots) == 4
    assert pots[0].gain == 651.9 and pots[3].max_counts == 4055
    ft = FtCalibration.from_params(params)
    assert ft.rated_force == 30.0
    wrench = np.array([1.0, 3.0, -2.0, 0.01, -0.02, 0.03])
    counts = ft.to_counts(wrench)
    assert counts[:3] == pytest.approx([1000.0, 3000.0, -2000.0])
    assert ft.to_wrench(np.round(counts).astype(int)) == pytest.approx(wrench, abs=1e-3)
    assert not ft.beyond_rated(wrench)
    assert ft.beyond_rated([0.0, 31.0, 0.0, 0.0, 0.0, 0.0])
    assert ft.beyond_rated([0.0, 0.0, 0.0, 0.0, 0.0, -1.6])


def test_ft_calibration_with_a_coupled_matrix() -> None:
    matrix = np.eye(6)
    matrix[0, 1] = 0.1
    matrix[4, 2] = -0.05
    ft = FtCalibration(matrix, 500.0, 2000.0)
    wrench = np.array([0.5, -1.0, 2.0, 0.0, 0.1, -0.1])
    assert ft.to_wrench(ft.to_counts(wrench)) == pytest.approx(wrench)
    assert not ft.matrix.flags.writeable


@pytest.mark.parametrize(
    "params",
    [
        {},
        {"ft.calibration": [1.0] * 35, "ft.counts_per_force": 1.0, "ft.counts_per_torque": 1.0},
        {"ft.calibration": [0.0] * 36, "ft.counts_per_force": 1.0, "ft.counts_per_torque": 1.0},
        {"ft.calibration": list(np.eye(6).ravel()), "ft.counts_per_force": 0.0, "ft.counts_per_torque": 1.0},
        {"ft.calibration": list(np.eye(6).ravel()), "ft.counts_per_force": 1.0},
        {"ft.calibration": "eye", "ft.counts_per_force": 1.0, "ft.counts_per_torque": 1.0},
        {"ft.calibration": [math.nan] * 36, "ft.counts_per_force": 1.0, "ft.counts_per_torque": 1.0},
    ],
)
def test_ft_calibration_rejects_bad_params(params: dict[str, object]) -> None:
    with pytest.raises(CalibrationError):
        FtCalibration.from_params(params)


def test_ft_calibration_rejects_bad_samples() -> None:
    ft = FtCalibration(np.eye(6), 1.0, 1.0)
    with pytest.raises(CalibrationError):
        ft.to_wrench([0, 0, 0])
    with pytest.raises(CalibrationError):
        ft.to_counts([0.0] * 7)


def test_pot_calibrations_reject_bad_params() -> None:
    good = {
        "pots.offset": [2048.0] * 4,
        "pots.gain": [651.9] * 4,
        "pots.min_counts": [40] * 4,
        "pots.max_counts": [4055] * 4,
    }
    assert len(pot_calibrations(good)) == 4
    for key, value in [("pots.gain", [1.0] * 3), ("pots.offset", "x"), ("pots.gain", ["a"] * 4)]:
        broken = dict(good, **{key: value})
        with pytest.raises(CalibrationError):
            pot_calibrations(broken)
    missing = dict(good)
    del missing["pots.max_counts"]
    with pytest.raises(CalibrationError):
        pot_calibrations(missing)


@given(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8))
def test_decode_of_arbitrary_frames_raises_only_frame_errors(can_id: int, data: bytes) -> None:
    try:
        frame = decode(can_id, data)
    except CanFrameError:
        return
    assert encode(frame) == (can_id, data)


@given(st.sampled_from(sorted(protocol.PROTOCOL_IDS)), st.binary(min_size=5, max_size=7))
def test_frames_with_a_valid_crc_decode_and_re_encode_identically(can_id: int, body: bytes) -> None:
    length = protocol.FRAME_LENGTHS[can_id]
    body = (body + bytes(8))[: length - 1]
    data = _with_crc(can_id, body)
    try:
        frame = decode(can_id, data)
    except FieldRangeError:
        assert can_id == HEARTBEAT_ID and body[0] > max(BridgeState)
        return
    assert encode(frame) == (can_id, data)
