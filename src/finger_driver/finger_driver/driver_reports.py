"""Diagnostics content of the driver nodes, built from the cores' snapshots (pure).

Each node turns a :class:`Report` into one ``diagnostic_msgs/DiagnosticStatus``; what
is reported, and at which level, is decided here and tested without ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from finger_driver.actuator_core import ActuatorFault, DriverMode, DriverSnapshot, SystemFault
from finger_driver.ft_core import FtSnapshot


class Level(IntEnum):
    """Diagnostic level, numerically as ``diagnostic_msgs/DiagnosticStatus``."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True, slots=True)
class Report:
    """One diagnostic status.

    Attributes:
        name: status name (``actuator_driver: bus``).
        level: the level.
        message: one-line summary.
        values: key/value pairs (values already formatted).
    """

    name: str
    level: Level
    message: str
    values: tuple[tuple[str, str], ...]


def _flags(value: IntFlag) -> str:
    return str(value.name) if value else "none"


def _ms(seconds: float) -> str:
    return "inf" if not math.isfinite(seconds) else f"{seconds * 1e3:.3f}"


@dataclass(frozen=True, slots=True)
class FrameTiming:
    """Host-side timing of the receive path.

    Attributes:
        frame_mean: [s] mean processing time of one received frame.
        frame_max: [s] largest one since the previous report.
        handler_errors: exceptions the receive thread caught.
        recv_errors: exceptions ``recv`` raised.
        gc_pause_max: [s] longest garbage-collector pause of the process.
        answer_mean: [s] mean time from receiving the frame that closed a cycle to sending
            the command that answers it (host side: parse, law, encode, send).
        answer_max: [s] largest one since the previous report.
        publish_max: [s] longest time, since the previous report, the receive thread spent
            after a command went out publishing what others read of that cycle (in-cycle
            layout: ``/joint_states`` and the controller's topics); the next cycle waits
            for it.
    """

    frame_mean: float = 0.0
    frame_max: float = 0.0
    handler_errors: int = 0
    recv_errors: int = 0
    gc_pause_max: float = 0.0
    answer_mean: float = 0.0
    answer_max: float = 0.0
    publish_max: float = 0.0


def actuator_reports(
    prefix: str,
    lifecycle: str,
    snap: DriverSnapshot | None,
    timing: FrameTiming,
    bus: str,
    *,
    closure_residual: float = math.nan,
    closure_tolerance: float = math.inf,
    heartbeat_timeout: float = 0.5,
    link_lost: str = "",
) -> list[Report]:
    """The actuator driver's statuses.

    Args:
        prefix: status name prefix (the node name).
        lifecycle: lifecycle state label (``unconfigured``, ``inactive``, ``active``).
        snap: the core's snapshot, ``None`` before configure.
        timing: the receive path's timing.
        bus: ``interface:channel`` description.
        closure_residual: [m] loop-closure residual of the last sample (NaN: unknown).
        closure_tolerance: [m] residual above which the pots disagree with the geometry (WARN).
        heartbeat_timeout: [s] heartbeat age above which the bus status warns and the
            bridge state is reported as lost (the last state heard is history, not news).
        link_lost: why the bus connection is lost ("" while connected): bus status ERROR.

    Returns:
        Driver, bus, command, cycle and one status per actuator.
    """
    if snap is None:
        return [
            Report(f"{prefix}: driver", Level.OK, f"{lifecycle}: bus closed", (("lifecycle", lifecycle),))
        ]
    if snap.mode is DriverMode.FAULT:
        level, message = Level.ERROR, f"FAULT (torque off): {snap.fault_reason}"
    elif snap.mode is DriverMode.ESTOP:
        level, message = Level.WARN, "estop latched (torque off)"
    elif math.isfinite(closure_residual) and closure_residual > closure_tolerance:
        level, message = Level.WARN, f"{snap.mode.value}: pots disagree with the geometry"
    else:
        level, message = Level.OK, snap.mode.value
    reports = [
        Report(
            f"{prefix}: driver",
            level,
            message,
            (
                ("lifecycle", lifecycle),
                ("mode", snap.mode.value),
                ("fault_reason", snap.fault_reason),
                ("system_faults", _flags(snap.system_faults)),
                ("closure_residual_mm", f"{closure_residual * 1e3:.3f}"),
            ),
        )
    ]
    bus_bad = bool(snap.system_faults & (SystemFault.SEND_FAILED | SystemFault.BUS_ERROR)) or bool(link_lost)
    hb_late = snap.heartbeat_age > heartbeat_timeout
    bus_level = Level.ERROR if bus_bad else (Level.WARN if hb_late else Level.OK)
    last = "none" if snap.bridge_state is None else snap.bridge_state.name
    if (hb_late or link_lost) and snap.bridge_state is not None:
        # Nothing is heard from the bridge: its last state is history, not news.
        state = f"LOST (last {last}, {_ms(snap.heartbeat_age)} ms ago)"
    elif hb_late or link_lost:
        state = "LOST (no heartbeat)"
    else:
        state = last
    if link_lost:
        bus_message = f"{bus}: connection lost ({link_lost}), reconnecting; bridge {state}"
    else:
        bus_message = (
            f"{bus}: bridge {state}"
            + (" (send/bus failure)" if bus_bad else "")
            + (" (heartbeat lost)" if hb_late else "")
        )
    foreign = snap.system_faults & SystemFault.FOREIGN_COMMANDER
    if foreign:
        bus_level = Level.ERROR
        bus_message += "; another node commands the actuators"
    reports.append(
        Report(
            f"{prefix}: bus",
            bus_level,
            bus_message,
            (
                ("bus", bus),
                ("connection", f"lost: {link_lost}" if link_lost else "open"),
                ("frames_received", str(snap.frames_received)),
                ("frames_sent", str(snap.frames_sent)),
                ("send_failures", str(snap.send_failures)),
                ("crc_errors", str(snap.crc_errors)),
                ("malformed", str(snap.malformed)),
                ("counter_errors", str(snap.counter_errors)),
                ("counter_gaps", str(snap.counter_gaps)),
                ("unknown_ids", str(snap.unknown_ids)),
                ("error_frames", str(snap.error_frames)),
                ("bridge_state", state),
                ("bridge_crc_errors", str(snap.bridge_crc_errors)),
                ("bridge_counter_errors", str(snap.bridge_counter_errors)),
                ("boot_count", "none" if snap.boot_count is None else str(snap.boot_count)),
                ("heartbeat_age_ms", _ms(snap.heartbeat_age)),
                ("foreign_commands", str(snap.foreign_commands)),
                ("foreign_counter_errors", str(snap.foreign_counter_errors)),
            ),
        )
    )
    rejected = sum(snap.commands_rejected.values())
    stale = snap.command_stale and snap.mode is DriverMode.ENABLED
    if stale:
        command_message = "command stale: torque ramped to zero"
    elif snap.commands_over_limit:
        command_message = f"{snap.commands_over_limit} commands beyond the torque limit rejected-and-clamped"
    else:
        command_message = "ok"
    reports.append(
        Report(
            f"{prefix}: command",
            Level.WARN if stale else Level.OK,
            command_message,
            (
                ("accepted", str(snap.commands_accepted)),
                ("clamped", str(snap.commands_clamped)),
                ("rejected_and_clamped", str(snap.commands_over_limit)),
                ("slew_limited", str(snap.slew_limited)),
                ("rejected", str(rejected)),
                *((f"rejected_{k}", str(v)) for k, v in sorted(snap.commands_rejected.items())),
                ("timeouts", str(snap.command_timeouts)),
                ("stale", str(snap.command_stale)),
                ("applied_nm", " ".join(f"{t:.3f}" for t in snap.applied)),
            ),
        )
    )
    reports.append(
        Report(
            f"{prefix}: cycle",
            Level.WARN if timing.handler_errors or timing.recv_errors else Level.OK,
            f"{snap.cycles} cycles",
            (
                ("cycles", str(snap.cycles)),
                ("incomplete_cycles", str(snap.incomplete_cycles)),
                ("superseded_cycles", str(snap.superseded_cycles)),
                ("host_stalls", str(snap.host_stalls)),
                ("longest_host_stall_ms", _ms(snap.longest_host_stall)),
                ("period_mean_ms", _ms(snap.cycle_period_mean)),
                ("period_max_ms", _ms(snap.cycle_period_max)),
                ("frame_time_mean_ms", _ms(timing.frame_mean)),
                ("frame_time_max_ms", _ms(timing.frame_max)),
                ("gc_pause_max_ms", _ms(timing.gc_pause_max)),
                ("answer_time_mean_ms", _ms(timing.answer_mean)),
                ("answer_time_max_ms", _ms(timing.answer_max)),
                ("publish_time_max_ms", _ms(timing.publish_max)),
                ("handler_errors", str(timing.handler_errors)),
                ("recv_errors", str(timing.recv_errors)),
            ),
        )
    )
    for index, actuator in enumerate(snap.actuators):
        bad = actuator.faults != ActuatorFault.NONE
        reports.append(
            Report(
                f"{prefix}: joint{actuator.joint}",
                Level.ERROR if bad else Level.OK,
                _flags(actuator.faults) if bad else "ok",
                (
                    ("actuator", str(index)),
                    ("faults", _flags(actuator.faults)),
                    ("status", _flags(actuator.status)),
                    ("pot_counts", str(actuator.pot_counts)),
                    ("angle_rad", f"{actuator.angle:.5f}"),
                    (
                        "temperature_c",
                        "none" if actuator.temperature_c is None else str(actuator.temperature_c),
                    ),
                    ("missed_cycles", str(actuator.missed_cycles)),
                    ("clamp_count", str(actuator.clamp_count)),
                ),
            )
        )
    return reports


def ft_reports(prefix: str, snap: FtSnapshot, bus: str, connected: bool, link_lost: str = "") -> list[Report]:
    """The F/T reader's status.

    Args:
        prefix: status name prefix (the node name).
        snap: the core's snapshot.
        bus: ``interface:channel`` description.
        connected: whether the bus is open.
        link_lost: why the bus connection was lost ("" while it is up): the true cause
            of the silence, reported instead of "stale".

    Returns:
        One status: ERROR when the bus is closed or lost, the stream is stale or a fault
        is latched.
    """
    if link_lost:
        level, message = Level.ERROR, f"bus {bus} lost ({link_lost}): reconnecting, no F/T data"
    elif not connected:
        level, message = Level.ERROR, f"bus {bus} not open"
    elif snap.stale:
        level, message = (
            Level.ERROR,
            "stale: no F/T data"
            + (f" for {snap.sample_age * 1e3:.0f} ms" if math.isfinite(snap.sample_age) else ""),
        )
    elif snap.faults:
        level, message = Level.ERROR, f"fault latched: {snap.fault_reason}"
    else:
        level, message = Level.OK, "ok"
    axes = ("fx", "fy", "fz", "tx", "ty", "tz")
    return [
        Report(
            f"{prefix}: sensor",
            level,
            message,
            (
                ("bus", bus),
                ("connection", f"lost: {link_lost}" if link_lost else ("open" if connected else "not open")),
                ("faults", _flags(snap.faults)),
                ("fault_reason", snap.fault_reason),
                ("stale", str(snap.stale)),
                ("sample_age_ms", _ms(snap.sample_age)),
                ("samples", str(snap.samples)),
                ("published", str(snap.published)),
                ("frames_received", str(snap.frames_received)),
                ("crc_errors", str(snap.crc_errors)),
                ("malformed", str(snap.malformed)),
                ("counter_errors", str(snap.counter_errors)),
                ("unpaired", str(snap.unpaired)),
                ("seq_gaps", str(snap.seq_gaps)),
                ("lost_samples", str(snap.lost_samples)),
                ("unknown_ids", str(snap.unknown_ids)),
                ("stale_events", str(snap.stale_events)),
                ("saturated_samples", str(snap.saturated_samples)),
                ("tare_window_fill", str(snap.tare_window_fill)),
                *((f"tare_{a}", f"{v:.5g}") for a, v in zip(axes, snap.tare_offset, strict=True)),
            ),
        )
    ]
