"""Actuator failure on the simulated finger (issue 14): detection time, the switch to three, the stop.

The ROS-free loop stepped by hand (``finger_sim.closed_loop.SupervisedLoop``: simulator,
driver core, F/T core, supervisor and controller, one cycle at a time), with the
simulator's faults ``weak_actuator`` and ``locked_actuator`` injected mid-run.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from finger_control.failure_detector import ActuatorHealth, DetectorSettings, FailureDetector
from finger_control.failure_supervisor import FailureLevel
from finger_control.kinematics import FiveBar
from finger_control.three_actuators import synthesize_three
from finger_sim.closed_loop import SupervisedLoop
from finger_sim.faults import Fault

CONFIG = Path(__file__).resolve().parents[2] / "config"
HOLD = {"task.mode": "hold"}


def _detector() -> FailureDetector:
    # the drives' dead zone and torque-speed droop as config/sim.yaml's actuator_model has them
    return FailureDetector(DetectorSettings(dead_band=(0.02,) * 4, speed_droop=(0.05,) * 4))


def _run(loop: SupervisedLoop, cycles: int, fault: str = "", at: int = -1) -> list:
    rows = []
    for n in range(cycles):
        if n == at and fault:
            loop.loop.runner.inject(Fault.parse(fault))
        cycle, status = loop.step()
        rows.append((n, cycle, status))
    return rows


def _first_failure(rows: list) -> tuple[int, tuple[int, ...]] | None:
    for n, _, status in rows:
        if status.report is not None and status.report.failed:
            return n, status.report.failed
    return None


def test_healthy_wall_slide_raises_no_alarm() -> None:
    """The wall experiment (approach, press, slide, dwell, slide back) with all four healthy."""
    with SupervisedLoop(CONFIG, detector=_detector()) as loop:
        rows = _run(loop, 11000)
    assert _first_failure(rows) is None
    assert all(status.level is FailureLevel.OK for _, _, status in rows)
    assert rows[-1][1].commanding
    # the detector did watch: its window filled during the dwells
    assert max(status.report.quasi_static for _, _, status in rows if status.report) == 250


def test_weak_drive_in_hold_is_named_and_the_task_goes_on_on_three() -> None:
    at = 2500
    with SupervisedLoop(CONFIG, detector=_detector(), controller_overrides=HOLD) as loop:
        rows = _run(loop, 5000, "weak_actuator actuator=2 factor=0.3", at)
        state = loop.controller.state
    found = _first_failure(rows)
    assert found is not None
    n, failed = found
    assert failed == (2,)
    assert at < n <= at + 2 * 250  # the stated time: one window of quasi-static cycles, plus settling
    verdict = rows[-1][2].report.verdicts[2]
    # WEAK or OFF lead to the same reaction; the factor is a short average taken in the
    # transient after the failure (docs/REDUNDANCY.md)
    assert verdict.health in (ActuatorHealth.WEAK, ActuatorHealth.OFF)
    assert abs(verdict.factor - 0.3) < 0.15
    assert rows[-1][2].level is FailureLevel.WARN and rows[-1][2].out == (2,)
    # on three: no torque on joint 4 once the blend is over, the tip held at the target
    late = [c.command for _, c, _ in rows[n + 600 :] if c.command is not None]
    assert late and all(cmd[2] == 0.0 for cmd in late)
    assert state is not None and "joint 4 out" in state.message
    err = math.hypot(state.tip[0] - state.tip_desired[0], state.tip[1] - state.tip_desired[1])
    assert err < 1e-3


def test_dead_drive_during_the_wall_slide_is_named_at_the_dwell() -> None:
    at = 5000  # mid slide: the detector waits for the quasi-static dwell at the end
    with SupervisedLoop(CONFIG, detector=_detector()) as loop:
        rows = _run(loop, 7500, "weak_actuator actuator=0 factor=0", at)
    found = _first_failure(rows)
    assert found is not None
    n, failed = found
    assert failed == (0,) and n > at
    verdict = rows[-1][2].report.verdicts[0]
    assert verdict.health in (ActuatorHealth.OFF, ActuatorHealth.WEAK)
    assert verdict.factor < 0.3
    assert rows[-1][1].commanding  # still on the task, on three
    assert loop.controller.actuators_out == (0,)


def test_locked_drive_stops_the_controller() -> None:
    at = 2500
    with SupervisedLoop(CONFIG, detector=_detector(), controller_overrides=HOLD) as loop:
        rows = _run(loop, 3000, "locked_actuator actuator=3", at)
        halted = loop.controller.halted
    found = _first_failure(rows)
    assert found is not None
    n, failed = found
    assert failed == (3,)
    assert n - at <= 3  # status_cycles (2) after the bit shows in the feedback
    last = rows[-1][2]
    assert last.level is FailureLevel.ERROR and last.halted
    assert last.report.verdicts[3].health is ActuatorHealth.LOCKED
    assert halted is not None and "joint 5 locked" in halted
    # nothing is commanded any more (the driver faulted the drives; the law is halted)
    assert not any(c.commanding for _, c, _ in rows[n + 5 :])


def test_declared_out_actuator_runs_on_three_from_the_start() -> None:
    """actuators.disabled = [3] (joint 5): eq 34 on three, no torque on joint 5, the hold target reached."""
    with SupervisedLoop(CONFIG, disabled=(3,), controller_overrides=HOLD) as loop:
        rows = _run(loop, 3000)
        ctl = loop.controller
        state = ctl.state
        finger: FiveBar = ctl.finger
    commands = [c.command for _, c, _ in rows if c.command is not None and c.commanding]
    assert commands and all(cmd[3] == 0.0 for cmd in commands)
    assert state is not None and state.joint_stiffness[3] == 0.0
    assert rows[-1][2].level is FailureLevel.WARN
    err = math.hypot(state.tip[0] - state.tip_desired[0], state.tip[1] - state.tip_desired[1])
    assert err < 1e-3
    # the realised K (eq 34 at the measured pose with the commanded k and spring torques) is the
    # desired one when eq 34 on three is realisable at the target, else the nearest
    K = np.array([[state.stiffness_desired.xx, state.stiffness_desired.xy], [0.0, 0.0]])
    K[1] = (state.stiffness_desired.xy, state.stiffness_desired.yy)
    q = finger.inverse(np.array(state.tip_desired))
    syn = synthesize_three(
        finger.actuated_jacobian(q),
        finger.actuated_hessian(q),
        K,
        np.array(state.tau_spring),
        3,
        ctl.settings.k_min,
        ctl.settings.k_max,
    )
    realised = np.array(state.stiffness_realised)
    if syn.realisable:
        assert "realised" in state.message
        assert np.linalg.norm(realised - K) <= 0.03 * np.linalg.norm(K)
    else:
        assert "nearest" in state.message
        assert np.linalg.norm(realised - np.array(syn.realised)) <= 0.03 * np.linalg.norm(K)
