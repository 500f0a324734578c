"""What the sim node reports on ``/diagnostics``, as plain data (pure: no rclpy).

:func:`diagnostic_reports` turns the runner's, bridge's and hub's counters into
three statuses: ``simulation`` (real-time factor, overruns, jam), ``bridge``
(state, error counters, faults in force) and ``transport`` (where clients
connect, traffic).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from finger_driver.protocol import BridgeState
from finger_sim.bridge import BridgeStats
from finger_sim.can_hub import HubStats
from finger_sim.faults import Fault
from finger_sim.sim_runner import RunnerStats

OK, WARN, ERROR, STALE = 0, 1, 2, 3
"""diagnostic_msgs/DiagnosticStatus levels."""

RTF_WARN = 0.95
"""Window real-time factor below which the simulation reports WARN."""


@dataclass(frozen=True, slots=True)
class Report:
    """One diagnostic status.

    Attributes:
        name: short name (the node prefixes its own).
        level: :data:`OK`, :data:`WARN`, :data:`ERROR` or :data:`STALE`.
        message: one line for humans.
        values: key/value pairs, values as text.
    """

    name: str
    level: int
    message: str
    values: tuple[tuple[str, str], ...]


def _fmt(value: float, digits: int = 3) -> str:
    return "nan" if math.isnan(value) else f"{value:.{digits}f}"


def diagnostic_reports(
    stats: RunnerStats,
    bridge: BridgeStats,
    *,
    state: BridgeState,
    boot_count: int,
    faults: Sequence[Fault],
    transport: str,
    hub_stats: HubStats | None = None,
    hub_port: int | None = None,
    loop_error: BaseException | None = None,
    plant_error: BaseException | None = None,
    external_force: tuple[float, float] = (0.0, 0.0),
    rtf_warn: float = RTF_WARN,
    gc_pause_max: float = 0.0,
    answers: tuple[float, float, float, int, int] = (math.nan, math.nan, math.nan, 0, 0),
) -> list[Report]:
    """The sim node's statuses.

    Args:
        stats: loop timing (``window_rtf`` over the runner's stats window).
        bridge: the bridge's counters.
        state: the bridge state now.
        boot_count: the bridge's boot count.
        faults: faults in force.
        transport: where clients connect.
        hub_stats: the CAN hub's counters, if the sim runs one.
        hub_port: its bound TCP port.
        loop_error: what stopped the simulation thread, if anything.
        plant_error: the jam (singular pose), if any.
        external_force: (fx, fy) [N] applied at the tip, base frame.
        rtf_warn: window real-time factor below which the loop reports WARN.
        gc_pause_max: [s] longest garbage-collector pause of the process.
        answers: the host's answer latency p50, p99, max [s] (recent window), the answers
            counted and the cycles stepped before their answer (``SimBridgeRunner.answer_latency``).

    Returns:
        ``simulation``, ``bridge`` and ``transport`` reports.
    """
    if loop_error is not None:
        level, message = ERROR, f"simulation stopped: {loop_error}"
    elif plant_error is not None:
        level, message = ERROR, f"plant jammed (call ~/reset_plant): {plant_error}"
    elif not math.isnan(stats.window_rtf) and stats.window_rtf < rtf_warn:
        level, message = WARN, f"running behind real time (factor {stats.window_rtf:.2f})"
    else:
        level, message = OK, "running in real time"
    simulation = Report(
        "simulation",
        level,
        message,
        (
            ("sim_time [s]", _fmt(stats.sim_time)),
            ("real_time_factor", _fmt(stats.real_time_factor)),
            ("real_time_factor_window", _fmt(stats.window_rtf)),
            ("cycles", str(stats.cycles)),
            ("overruns", str(stats.overruns)),
            ("slips", str(stats.slips)),
            ("max_lateness [ms]", _fmt(stats.max_lateness * 1e3)),
            ("mean_cycle_cost [ms]", _fmt(stats.mean_cycle_cost * 1e3)),
            ("external_force [N]", f"{external_force[0]:.3f}, {external_force[1]:.3f}"),
            ("lockstep", "armed" if stats.lockstep_armed else ("waiting" if stats.lockstep else "off")),
            ("lockstep_timeouts", str(stats.lockstep_timeouts)),
            ("lockstep_settles", str(stats.lockstep_settles)),
            ("overslept_receives", str(stats.overslept_receives)),
            ("max_oversleep [ms]", _fmt(stats.max_oversleep * 1e3)),
            ("woken_waits", str(stats.woken_waits)),
            ("gc_pause_max [ms]", _fmt(gc_pause_max * 1e3)),
            ("answer_latency_p50 [ms]", _fmt(answers[0] * 1e3)),
            ("answer_latency_p99 [ms]", _fmt(answers[1] * 1e3)),
            ("answer_latency_max [ms]", _fmt(answers[2] * 1e3)),
            ("answers", str(answers[3])),
            ("late_answers", str(answers[4])),
        ),
    )
    fault_text = "; ".join(f.spec for f in faults)
    bridge_level = WARN if faults or state in (BridgeState.WATCHDOG, BridgeState.FAULT) else OK
    bridge_report = Report(
        "bridge",
        ERROR if state is BridgeState.FAULT else bridge_level,
        f"{state.name}" + (f", faults: {fault_text}" if faults else ""),
        (
            ("state", state.name),
            ("boot_count", str(boot_count)),
            ("faults", fault_text or "none"),
            ("commands_accepted", str(bridge.commands_accepted)),
            ("crc_errors", str(bridge.crc_errors)),
            ("counter_errors", str(bridge.counter_errors)),
            ("unknown_ids", str(bridge.unknown_ids)),
            ("ignored_commands", str(bridge.ignored_commands)),
            ("watchdog_trips", str(bridge.watchdog_trips)),
            ("frames_sent", str(bridge.frames_sent)),
            ("frames_dropped", str(bridge.frames_dropped)),
            ("frames_corrupted", str(bridge.frames_corrupted)),
            ("error_frames", str(bridge.error_frames)),
            ("boots", str(bridge.boots)),
        ),
    )
    values: list[tuple[str, str]] = [
        ("transport", transport),
        ("rx_frames", str(stats.rx_frames)),
        ("tx_frames", str(stats.tx_frames)),
        ("send_errors", str(stats.send_errors)),
    ]
    transport_level = WARN if stats.send_errors else OK
    if hub_stats is not None:
        values += [
            ("hub_port", str(hub_port)),
            ("hub_clients", str(hub_stats.clients)),
            ("hub_frames_in", str(hub_stats.frames_in)),
            ("hub_deliveries", str(hub_stats.deliveries)),
            ("hub_malformed", str(hub_stats.malformed)),
            ("hub_dropped_clients", str(hub_stats.dropped_clients)),
        ]
        if hub_stats.dropped_clients:
            transport_level = WARN
    transport_report = Report("transport", transport_level, transport, tuple(values))
    return [simulation, bridge_report, transport_report]
