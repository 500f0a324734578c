"""Diagnostics content of the drivers, built from core snapshots (no ROS)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from finger_control.params_file import load_params
from finger_driver.actuator_core import ActuatorDriverConfig, ActuatorDriverCore
from finger_driver.driver_reports import FrameTiming, Level, actuator_reports, ft_reports
from finger_driver.ft_core import FtConfig, FtCore
from finger_driver.protocol import (
    ActuatorFeedback,
    ActuatorStatus,
    BridgeState,
    Heartbeat,
    encode,
    ft_sample_frames,
)


def _core(config_dir: Path) -> ActuatorDriverCore:
    core = ActuatorDriverCore(ActuatorDriverConfig.from_params(load_params(config_dir / "hardware.yaml")))
    core.on_frame(*encode(Heartbeat(BridgeState.READY, 0, 0, 1, 0)), 0.0)
    for k in range(3):
        for pair in (0, 1):
            frame = ActuatorFeedback(pair, (2048, 2100), (ActuatorStatus.NONE,) * 2, (31, 32), k)  # type: ignore[arg-type]
            core.on_frame(*encode(frame), 0.001 * (k + 1))
    return core


def values(report: object) -> dict[str, str]:
    return dict(report.values)  # type: ignore[attr-defined]


def test_unconfigured_driver_reports_one_status() -> None:
    reports = actuator_reports("actuator_driver", "unconfigured", None, FrameTiming(), "virtual:x")
    assert [r.name for r in reports] == ["actuator_driver: driver"] and reports[0].level is Level.OK


def test_actuator_reports_levels_and_counters(config_dir: Path) -> None:
    core = _core(config_dir)
    core.on_frame(0x555, b"\x00", 0.004)
    reports = actuator_reports(
        "d", "inactive", core.snapshot(0.004), FrameTiming(1e-5, 2e-5, 0, 0), "virtual:x"
    )
    by_name = {r.name: r for r in reports}
    assert set(by_name) == {
        "d: driver",
        "d: bus",
        "d: command",
        "d: cycle",
        "d: joint1",
        "d: joint3",
        "d: joint4",
        "d: joint5",
    }
    assert all(r.level is Level.OK for r in reports)
    assert values(by_name["d: bus"])["unknown_ids"] == "1"
    assert values(by_name["d: joint3"])["temperature_c"] == "32"
    assert values(by_name["d: cycle"])["cycles"] == "3"
    core.on_send_failed(0.005, "bus-off")
    reports = actuator_reports("d", "active", core.snapshot(0.005), FrameTiming(), "virtual:x")
    by_name = {r.name: r for r in reports}
    assert by_name["d: driver"].level is Level.ERROR and "SEND_FAILED" in by_name["d: driver"].message
    assert by_name["d: bus"].level is Level.ERROR


def test_heartbeat_loss_and_closure_warnings(config_dir: Path) -> None:
    core = _core(config_dir)
    snap = core.snapshot(2.0)
    reports = actuator_reports(
        "d", "active", snap, FrameTiming(), "b", closure_residual=0.01, closure_tolerance=0.002
    )
    by_name = {r.name: r for r in reports}
    assert by_name["d: bus"].level is Level.WARN and "heartbeat lost" in by_name["d: bus"].message
    assert (
        by_name["d: driver"].level is Level.WARN
        and values(by_name["d: driver"])["closure_residual_mm"] == "10.000"
    )


def test_estop_warns(config_dir: Path) -> None:
    core = _core(config_dir)
    core.estop()
    assert actuator_reports("d", "active", core.snapshot(0.0), FrameTiming(), "b")[0].level is Level.WARN


def test_ft_reports(config_dir: Path) -> None:
    core = FtCore(FtConfig.from_params(load_params(config_dir / "hardware.yaml")))
    assert ft_reports("f", core.snapshot(0.0), "b", connected=False)[0].level is Level.ERROR
    stale = ft_reports("f", core.snapshot(0.0), "b", connected=True)[0]
    assert stale.level is Level.ERROR and "stale" in stale.message
    counts = np.round(core.config.calibration.to_counts([0.1, 0.2, 0.3, 0.0, 0.0, 0.0])).astype(int)
    for seq in range(3):
        for frame in ft_sample_frames(counts.tolist(), seq):
            core.on_frame(*encode(frame), 0.002 * seq)
    report = ft_reports("f", core.snapshot(0.004), "b", connected=True)[0]
    assert report.level is Level.OK and values(report)["samples"] == "3"
    assert math.isfinite(float(values(report)["sample_age_ms"]))


def test_a_silent_bridge_is_reported_lost_not_in_its_last_state(config_dir: Path) -> None:
    core = _core(config_dir)
    snap = core.snapshot(2.0)  # the last heartbeat came at t = 0: 2 s ago
    reports = {
        r.name: r
        for r in actuator_reports("d", "inactive", snap, FrameTiming(), "hub", heartbeat_timeout=0.5)
    }
    bus = reports["d: bus"]
    assert "READY" not in bus.message.replace("last READY", "") and "LOST (last READY" in bus.message
    assert values(bus)["bridge_state"].startswith("LOST") and bus.level is Level.WARN
    lost = {
        r.name: r
        for r in actuator_reports("d", "inactive", snap, FrameTiming(), "hub", link_lost="end of stream")
    }["d: bus"]
    assert lost.level is Level.ERROR and "connection lost (end of stream)" in lost.message
    fresh = core.snapshot(0.01)  # a heartbeat 10 ms ago, then the connection ended
    lost_now = {
        r.name: r for r in actuator_reports("d", "inactive", fresh, FrameTiming(), "hub", link_lost="eof")
    }["d: bus"]
    assert "bridge READY" not in lost_now.message and "LOST (last READY" in lost_now.message
    assert values(lost)["connection"] == "lost: end of stream"


def test_ft_reader_reports_a_lost_bus_not_only_stale(config_dir: Path) -> None:
    core = FtCore(FtConfig.from_params(load_params(config_dir / "hardware.yaml")))
    (report,) = ft_reports("ft", core.snapshot(5.0), "hub", True, link_lost="end of stream")
    assert report.level is Level.ERROR and "lost (end of stream)" in report.message
    assert values(report)["connection"] == "lost: end of stream"


def test_cycle_report_carries_the_publish_time(config_dir: Path) -> None:
    core = _core(config_dir)
    timing = FrameTiming(answer_max=0.0004, publish_max=0.0123)
    cycle = {r.name: r for r in actuator_reports("d", "active", core.snapshot(0.0), timing, "b")}["d: cycle"]
    values = dict(cycle.values)
    assert values["publish_time_max_ms"] == "12.300"
    assert values["answer_time_max_ms"] == "0.400"
