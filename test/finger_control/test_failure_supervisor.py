"""The reaction to failed actuators (FailureSupervisor) and the node's failure parameters, without ROS."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from controller_harness import controller_settings, shared_params

from finger_control.controller import ComplianceController, ControllerStatus
from finger_control.errors import ParameterConfigError
from finger_control.failure_detector import (
    STATUS_ENABLED,
    STATUS_FAULT,
    ActuatorHealth,
    FailureDetector,
)
from finger_control.failure_params import FailureConfig, check_disabled, check_value
from finger_control.failure_supervisor import FailureLevel, FailureSupervisor
from finger_control.kinematics import FiveBarGeometry

ON = (STATUS_ENABLED,) * 4


@pytest.fixture
def controller() -> ComplianceController:
    return ComplianceController(FiveBarGeometry.from_params(shared_params()), controller_settings())


def _pots(ctl: ComplianceController) -> tuple[float, float, float, float]:
    q = ctl.finger.inverse(np.array([-0.010, 0.080]))
    return float(q[0]), float(q[2]), float(q[3]), float(q[4])


def test_declared_out_runs_on_three_and_clearing_returns_to_four(controller: ComplianceController) -> None:
    sup = FailureSupervisor(controller, None, (2,))
    sup.set_disabled((2,), 0.0)
    assert controller.actuators_out == (2,)
    assert sup.status.level is FailureLevel.WARN and "joint 4" in sup.status.message
    tau = controller.update(_pots(controller), None, None, 0.0)
    tau = controller.update(_pots(controller), None, None, 0.6)
    assert tau[2] == 0.0 and controller.status is ControllerStatus.DEGRADED
    sup.set_disabled((), 1.0)
    assert controller.actuators_out == () and sup.status.level is FailureLevel.OK


def test_a_locked_verdict_halts_and_set_disabled_resumes(controller: ComplianceController) -> None:
    det = FailureDetector()
    sup = FailureSupervisor(controller, det)
    bits = list(ON)
    for n in range(3):
        sup.on_status(n, bits, 0.0)
    bits[1] |= STATUS_FAULT
    for n in range(3, 6):
        st = sup.on_status(n, bits, 0.0)
    assert st.level is FailureLevel.ERROR and st.halted
    assert st.report is not None and st.report.verdicts[1].health is ActuatorHealth.LOCKED
    assert controller.halted is not None and "joint 3 locked" in controller.halted
    tau = controller.update(_pots(controller), None, None, 0.0)
    assert np.all(tau == 0.0) and controller.status is ControllerStatus.FAULT
    sup.set_disabled((), 1.0)  # the operator's word clears it
    assert controller.halted is None and sup.status.level is FailureLevel.OK


def test_two_out_is_no_redundancy(controller: ComplianceController) -> None:
    det = FailureDetector()
    det.declare(0, ActuatorHealth.OFF, 0, "test")
    sup = FailureSupervisor(controller, det, (3,))
    sup.on_status(1, ON, 0.0)
    assert sup.status.level is FailureLevel.ERROR and "no redundancy" in sup.status.message
    assert controller.halted is not None


def test_set_actuators_out_refuses_two_and_bad_indices(controller: ComplianceController) -> None:
    for bad in ([0, 1], [4], [1, 1], [True]):
        with pytest.raises(ValueError, match="actuator"):
            controller.set_actuators_out(bad, 0.0)  # type: ignore[arg-type]
    assert controller.actuators_out == ()


def test_failure_parameters() -> None:
    assert check_disabled([]) == () and check_disabled([3]) == (3,)
    for bad, why in (([1, 2], "at most one"), ([5], "0..3"), ([0, 0], "repeat"), (3, "list")):
        with pytest.raises(ParameterConfigError, match=why):
            check_disabled(bad)
    assert check_value("detector.window", 5) is not None
    assert check_value("detector.window", 300) is None
    assert check_value("detector.speed_droop", [0.1, 0.1]) is not None
    assert check_value("detector.enabled", 1) is not None
    assert check_value("unrelated", "x") is None
    off = FailureConfig.from_params({}, (0.02,) * 4)
    assert off.detector is None and off.disabled == ()
    on = FailureConfig.from_params({"detector.enabled": True, "detector.window": 100}, (0.02,) * 4)
    assert on.detector is not None and on.detector.window == 100 and on.detector.dead_band == (0.02,) * 4
    with pytest.raises(ParameterConfigError, match="max_speed"):
        FailureConfig.from_params({"detector.max_speed": -1.0}, (0.0,) * 4)
