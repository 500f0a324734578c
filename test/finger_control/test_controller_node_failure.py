"""The compliance controller node's actuator-failure parameters and diagnostics (issue 14)."""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from finger_control.compliance_controller_node import FAILURE_DIAGNOSTIC  # noqa: E402

# The controller node's test rig (joint-state publisher, command listener, parameter client).
_SPEC = importlib.util.spec_from_file_location(
    "_controller_node_rig", Path(__file__).with_name("test_compliance_controller_node.py")
)
assert _SPEC is not None and _SPEC.loader is not None
_RIG = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(_RIG)
Rig = _RIG.Rig

pytestmark = pytest.mark.ros


@pytest.fixture
def rig(ros_context: Any) -> Iterator[Rig]:
    r = Rig(ros_context)
    diags: list[DiagnosticStatus] = []
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    r.node.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: diags.extend(s for s in m.status if s.name == FAILURE_DIAGNOSTIC),
        reliable,
    )
    r.diags = diags  # type: ignore[attr-defined]
    try:
        yield r
    finally:
        r.close()


def _level(status: DiagnosticStatus) -> int:
    lvl = status.level
    return lvl[0] if isinstance(lvl, (bytes, bytearray)) else int(lvl)


def test_default_is_four_actuators_and_no_detector(rig: Rig) -> None:
    rig.steady_command()
    assert rig.controller.controller.actuators_out == ()
    assert rig.get("actuators.disabled", "detector.enabled") == [[], False]
    assert rig.spin_until(lambda: len(rig.diags) > 0)  # type: ignore[attr-defined]
    last = rig.diags[-1]  # type: ignore[attr-defined]
    assert _level(last) == DiagnosticStatus.OK[0]
    assert {kv.key: kv.value for kv in last.values}["out"] == "none"


def test_disabling_an_actuator_runs_on_three_and_warns(rig: Rig) -> None:
    rig.steady_command()
    (res,) = rig.set(actuators__disabled=[3])
    assert res.successful, res.reason
    assert rig.controller.controller.actuators_out == (3,)
    rig.commands.clear()
    tau = rig.steady_command()
    assert tau[3] == 0.0 and np.abs(tau[:3]).max() > 0.0
    rig.diags.clear()  # type: ignore[attr-defined]
    assert rig.spin_until(lambda: len(rig.diags) > 0)  # type: ignore[attr-defined]
    last = rig.diags[-1]  # type: ignore[attr-defined]
    assert _level(last) == DiagnosticStatus.WARN[0]
    assert "joint 5 out" in last.message
    values = {kv.key: kv.value for kv in last.values}
    assert values["out"] == "5" and values["stiffness_realised"] in ("yes", "no")
    # back to four
    (res,) = rig.set(actuators__disabled=[])
    assert res.successful, res.reason
    assert rig.controller.controller.actuators_out == ()


def test_a_new_stiffness_is_checked_on_the_three_drives_left(rig: Rig) -> None:
    """diag(400, 500) N/m is realisable by four springs at the hold pose, not by three with joint 5's
    drive out (test_stiffness_check_three.py); [[2000, 150], [150, 300]] N/m is realisable by the three."""
    rig.steady_command()
    before = rig.controller.controller.settings.stiffness
    (res,) = rig.set(actuators__disabled=[3])
    assert res.successful, res.reason
    (res,) = rig.set(stiffness__matrix=[400.0, 0.0, 500.0])
    assert not res.successful
    assert "joint 5 out (three left)" in res.reason and "nearest achievable" in res.reason
    assert rig.controller.controller.settings.stiffness == before  # nothing changed
    (res,) = rig.set(stiffness__matrix=[2000.0, 150.0, 300.0])
    assert res.successful, res.reason
    assert rig.get("stiffness.k_xx", "stiffness.k_xy", "stiffness.k_yy") == [2000.0, 150.0, 300.0]
    # back to four: the same request is accepted
    (res,) = rig.set(actuators__disabled=[])
    assert res.successful, res.reason
    (res,) = rig.set(stiffness__matrix=[400.0, 0.0, 500.0])
    assert res.successful, res.reason


@pytest.mark.parametrize(
    ("value", "why"),
    [([1, 2], "at most one"), ([4], "0..3"), ([2, 2], "repeat"), ("x", "")],
)
def test_bad_disabled_values_are_rejected(rig: Rig, value: Any, why: str) -> None:
    (res,) = rig.set(actuators__disabled=value)
    assert not res.successful
    assert why in res.reason
    assert rig.get("actuators.disabled") == [[]]
    assert rig.controller.controller.actuators_out == ()


def test_detector_settings_are_read_only(rig: Rig) -> None:
    (res,) = rig.set(detector__enabled=True)
    assert not res.successful
    assert rig.get("detector.enabled") == [False]


def test_declared_at_start_and_detector_on(ros_context: Any) -> None:
    r = Rig(ros_context, {"actuators.disabled": [0], "detector.enabled": True})
    try:
        tau = r.steady_command()
        assert tau[0] == 0.0
        assert r.controller.controller.actuators_out == (0,)
        assert r.controller._failure.detector is not None
        # a fixed pose with steady commands: quasi-static, healthy three: nothing more is found
        assert r.spin_until(lambda: r.controller._failure.status.report is not None)
        assert r.controller._failure.status.out == (0,)
        assert r.controller.commanding
    finally:
        r.close()
