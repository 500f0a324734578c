"""Plain-pytest tests of the F/T reader's pure core, frame by frame with the codec."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from finger_control.params_file import load_params
from finger_driver.ft_core import FtConfig, FtConfigError, FtCore, FtFault, WrenchSample
from finger_driver.protocol import (
    FT_FORCE_ID,
    ActuatorFeedback,
    ActuatorStatus,
    FtCalibration,
    FtStatus,
    encode,
    ft_sample_frames,
)

DT = 0.002  # [s] one F/T sample at 500 Hz


@pytest.fixture
def params(config_dir: Path) -> dict[str, object]:
    return load_params(config_dir / "hardware.yaml")


@pytest.fixture
def config(params: dict[str, object]) -> FtConfig:
    return FtConfig.from_params(params)


class Sensor:
    """A test-side F/T bridge: builds the frame pairs with the codec and feeds the core."""

    def __init__(self, core: FtCore) -> None:
        self.core = core
        self.now = 0.0
        self.seq = 0
        self.wrench = np.array([0.5, 2.0, -0.3, 0.01, -0.02, 0.005])
        self.status = FtStatus.NONE
        self.samples: list[WrenchSample] = []

    def counts(self) -> list[int]:
        return [round(c) for c in self.core.config.calibration.to_counts(self.wrench)]

    def frames(self, seq: int | None = None) -> list[tuple[int, bytes]]:
        force, torque = ft_sample_frames(self.counts(), self.seq if seq is None else seq, self.status)
        return [encode(force), encode(torque)]

    def feed(self, can_id: int, data: bytes) -> WrenchSample | None:
        out = self.core.on_frame(can_id, data, self.now)
        if out is not None:
            self.samples.append(out)
        return out

    def sample(self) -> WrenchSample | None:
        self.now += DT
        out = None
        for can_id, data in self.frames():
            out = self.feed(can_id, data)
        self.seq = (self.seq + 1) % 64
        return out

    def run(self, n: int) -> WrenchSample | None:
        out = None
        for _ in range(n):
            out = self.sample() or out
        return out


@pytest.fixture
def sensor(config: FtConfig) -> Sensor:
    return Sensor(FtCore(config))


def test_config_from_hardware_yaml(config: FtConfig) -> None:
    assert config.ft_rate == 500.0 and config.cutoff == 0.0
    assert config.tare_samples == 50


@pytest.mark.parametrize(("name", "value"), [("cutoff", -1.0), ("cutoff", 300.0), ("stale_timeout", 0.0)])
def test_config_rejects_bad_values(params: dict[str, object], name: str, value: float) -> None:
    with pytest.raises(FtConfigError):
        FtConfig.from_params({**params, name: value})


def test_config_rejects_bad_matrix(params: dict[str, object]) -> None:
    with pytest.raises(FtConfigError):
        FtConfig.from_params({**params, "ft.calibration": [0.0] * 36})


def test_pairs_and_calibrates(sensor: Sensor) -> None:
    out = sensor.sample()
    assert out is not None and out.seq == 0 and not out.saturated
    assert out.wrench == pytest.approx(tuple(sensor.wrench), abs=1e-3)


def test_non_identity_calibration(params: dict[str, object]) -> None:
    matrix = np.eye(6)
    matrix[0, 1] = 0.1
    matrix[4, 3] = -0.2
    core = FtCore(FtConfig.from_params({**params, "ft.calibration": matrix.ravel().tolist()}))
    s = Sensor(core)
    out = s.sample()
    assert out is not None
    raw = np.array(s.counts()) / core.config.calibration.counts_per_unit
    assert out.wrench == pytest.approx(tuple(matrix @ raw), rel=1e-12)


def test_force_frame_alone_publishes_nothing(sensor: Sensor) -> None:
    can_id, data = sensor.frames()[0]
    assert sensor.feed(can_id, data) is None


def test_mismatched_seq_dropped_as_unpaired(sensor: Sensor) -> None:
    sensor.feed(*sensor.frames(seq=5)[0])
    assert sensor.feed(*sensor.frames(seq=6)[1]) is None
    assert sensor.core.snapshot(sensor.now).unpaired == 2
    sensor.feed(*sensor.frames(seq=7)[0])
    sensor.feed(*sensor.frames(seq=8)[0])  # force again: the first one is an orphan
    assert sensor.core.snapshot(sensor.now).unpaired == 3


def test_sequence_gaps_counted(sensor: Sensor) -> None:
    sensor.run(3)
    sensor.seq = (sensor.seq + 4) % 64
    sensor.run(2)
    snap = sensor.core.snapshot(sensor.now)
    assert snap.seq_gaps == 1 and snap.lost_samples == 4 and snap.samples == 5


def test_sequence_wraps_without_gap(sensor: Sensor) -> None:
    sensor.run(130)
    assert sensor.core.snapshot(sensor.now).seq_gaps == 0


def test_repeated_seq_dropped(sensor: Sensor) -> None:
    sensor.sample()
    sensor.seq = 0
    assert sensor.sample() is None
    assert sensor.core.snapshot(sensor.now).counter_errors == 2


def test_bad_crc_and_length_counted(sensor: Sensor) -> None:
    can_id, data = sensor.frames()[0]
    sensor.feed(can_id, data[:-1] + bytes((data[-1] ^ 1,)))
    sensor.feed(can_id, data[:4])
    snap = sensor.core.snapshot(sensor.now)
    assert snap.crc_errors == 1 and snap.malformed == 1


def test_unknown_ids_counted_protocol_ids_ignored(sensor: Sensor) -> None:
    sensor.feed(0x42, b"\x01")
    sensor.feed(*encode(ActuatorFeedback(0, (1, 2), (ActuatorStatus.NONE,) * 2, (0, 0), 0)))  # type: ignore[arg-type]
    assert sensor.core.snapshot(sensor.now).unknown_ids == 1


def test_lowpass_first_order(params: dict[str, object]) -> None:
    cutoff = 10.0
    core = FtCore(FtConfig.from_params({**params, "cutoff": cutoff}))
    s = Sensor(core)
    s.wrench = np.zeros(6)
    s.run(3)
    s.wrench = np.array([1.0, 0, 0, 0, 0, 0])
    outs = [s.sample() for _ in range(3)]
    alpha = 1.0 - math.exp(-2 * math.pi * cutoff * DT)
    for k, out in enumerate(outs, start=1):
        assert out is not None
        assert out.wrench[0] == pytest.approx(1.0 - (1.0 - alpha) ** k, rel=1e-9)
    final = s.run(200)
    assert final is not None and final.wrench[0] == pytest.approx(1.0, abs=1e-6)


def test_lowpass_off_passes_through(sensor: Sensor) -> None:
    sensor.run(2)
    sensor.wrench = sensor.wrench + 1.0
    out = sensor.sample()
    assert out is not None and out.wrench[1] == pytest.approx(sensor.wrench[1], abs=1e-3)


@pytest.mark.parametrize("how", ["bit", "rated", "rail"])
def test_saturation_latches(sensor: Sensor, how: str) -> None:
    sensor.run(2)
    if how == "bit":
        sensor.status = FtStatus.SATURATED
    elif how == "rated":
        sensor.wrench = np.array([0.0, 31.0, 0.0, 0.0, 0.0, 0.0])  # beyond 30 N rated
    else:
        sensor.wrench = np.array([0.0, 0.0, 0.0, 4.0, 0.0, 0.0])  # 40000 counts: int16 rail
    out = sensor.sample()
    assert out is not None and out.saturated  # still published
    assert sensor.core.faults == FtFault.SATURATED
    assert not sensor.core.reset().ok  # still saturated
    sensor.status = FtStatus.NONE
    sensor.wrench = np.zeros(6)
    out = sensor.sample()
    assert out is not None and not out.saturated
    assert sensor.core.faults == FtFault.SATURATED  # latched
    snap = sensor.core.snapshot(sensor.now)
    assert snap.saturated_samples == 1 and "saturated" in snap.fault_reason
    assert sensor.core.reset().ok and sensor.core.faults == FtFault.NONE


def test_sensor_fault_bit_latches_and_is_not_published(sensor: Sensor) -> None:
    sensor.status = FtStatus.FAULT
    assert sensor.sample() is None
    assert sensor.core.faults == FtFault.SENSOR_FAULT
    sensor.status = FtStatus.NONE
    assert sensor.sample() is not None
    assert sensor.core.reset().ok


def test_stale_after_timeout(sensor: Sensor, config: FtConfig) -> None:
    assert sensor.core.stale  # nothing yet
    sensor.run(2)
    assert not sensor.core.stale
    assert not sensor.core.on_tick(sensor.now + 0.5 * config.stale_timeout)
    assert sensor.core.on_tick(sensor.now + 1.1 * config.stale_timeout)
    assert sensor.core.stale and not sensor.core.on_tick(sensor.now + 1.0)  # reported once
    snap = sensor.core.snapshot(sensor.now + 1.0)
    assert snap.stale and snap.stale_events == 1 and snap.sample_age == pytest.approx(1.0)
    sensor.now += 1.0
    sensor.seq = (sensor.seq + 20) % 64
    assert sensor.sample() is not None and not sensor.core.stale  # resumes on fresh data
    assert sensor.core.snapshot(sensor.now).seq_gaps == 0  # a restart is no gap


def test_tare_success(sensor: Sensor, config: FtConfig) -> None:
    sensor.run(config.tare_samples)
    result = sensor.core.tare()
    assert result.ok, result.message
    assert sensor.core.snapshot(sensor.now).tare_offset == pytest.approx(tuple(sensor.wrench), abs=1e-3)
    out = sensor.sample()
    assert out is not None and out.wrench == pytest.approx((0.0,) * 6, abs=1e-12)


def test_tare_rejected_when_window_short(sensor: Sensor, config: FtConfig) -> None:
    sensor.run(config.tare_samples - 1)
    result = sensor.core.tare()
    assert not result.ok and "samples" in result.message


def test_tare_rejected_when_stale(sensor: Sensor) -> None:
    assert "stale" in sensor.core.tare().message


def test_tare_rejected_when_not_steady(sensor: Sensor, config: FtConfig) -> None:
    rng = np.random.default_rng(1)
    base = sensor.wrench.copy()
    for _ in range(config.tare_samples):
        sensor.wrench = base + np.array([0.0, rng.normal(0.0, 0.5), 0.0, 0.0, 0.0, 0.0])
        sensor.sample()
    result = sensor.core.tare()
    assert not result.ok and "Fy std" in result.message and "not steady" in result.message
    assert sensor.core.snapshot(sensor.now).tare_offset == (0.0,) * 6


def test_tare_rejected_with_saturated_sample_in_window(sensor: Sensor, config: FtConfig) -> None:
    sensor.run(config.tare_samples)
    sensor.status = FtStatus.SATURATED
    sensor.sample()
    sensor.status = FtStatus.NONE
    result = sensor.core.tare()
    assert not result.ok and "saturated" in result.message


def test_snapshot_counts(sensor: Sensor) -> None:
    sensor.run(4)
    snap = sensor.core.snapshot(sensor.now)
    assert snap.samples == 4 and snap.published == 4 and snap.frames_received == 8
    assert snap.last_wrench == pytest.approx(tuple(sensor.wrench), abs=1e-3)
    assert FT_FORCE_ID == 0x1C0
    assert isinstance(sensor.core.config.calibration, FtCalibration)


def test_reconfigure_keeps_tare_and_resizes_window(params: dict[str, object], sensor: Sensor) -> None:
    sensor.run(60)
    assert sensor.core.tare().ok
    offset = sensor.core.snapshot(sensor.now).tare_offset
    sensor.core.reconfigure(FtConfig.from_params({**params, "tare_window": 0.02, "cutoff": 20.0}))
    assert sensor.core.snapshot(sensor.now).tare_offset == offset
    assert sensor.core.config.tare_samples == 10
    assert sensor.core.tare().ok  # the newest 10 samples are still in the window
