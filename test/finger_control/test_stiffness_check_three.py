"""A new stiffness is checked on the three drives left when one is out (issue 14), pure core.

At the hold pose of the node tests, K = diag(400, 500) N/m is realisable by four
springs but, with joint 5's actuator out, eq 34 on three needs a negative joint-3
stiffness; K = [[2000, 150], [150, 300]] N/m is realisable on three (with margin). The check must use the
three (``ComplianceController.check_settings`` with an actuator out,
``ControllerSettings.check_stiffness(out=...)``, ``StiffnessGuard.check(out=...)``)
and name the nearest K the three realise.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from controller_harness import controller_settings, shared_params

from finger_control.controller import ComplianceController, ControllerStatus
from finger_control.hybrid_task import TaskMode
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.stiffness_guard import StiffnessGuard
from finger_control.stiffness_ramp import Stiffness2
from finger_control.three_actuators import synthesize_three

GEOMETRY = FiveBarGeometry.from_params(shared_params())
FINGER = FiveBar(GEOMETRY)
ACT = list(ACTUATED_JOINTS)
BASE = controller_settings()
WALL_Y = BASE.task.wall_y
HOLD = (-0.010, WALL_Y - 0.008)
POSE = FINGER.inverse((-0.010, WALL_Y - 0.010))
FOUR_ONLY = Stiffness2(400.0, 0.0, 500.0)
ON_THREE = Stiffness2(2000.0, 150.0, 300.0)


def _settings(k: Stiffness2) -> object:
    task = replace(BASE.task, mode=TaskMode.HOLD, hold_x=HOLD[0], hold_y=HOLD[1], approach_time=0.05)
    return replace(BASE, task=task, stiffness=k, ramp_time=0.05)


def _running(out: tuple[int, ...]) -> ComplianceController:
    settings = _settings(ON_THREE)
    ctl = ComplianceController(GEOMETRY, settings)  # type: ignore[arg-type]
    ctl.set_actuators_out(out, 0.0)
    for i in range(300):
        ctl.update([float(v) for v in POSE[ACT]], [0.0] * 4, None, 0.001 * i)
    assert ctl.status in (ControllerStatus.RUNNING, ControllerStatus.DEGRADED)
    return ctl


def _realisable_on_three(k: Stiffness2, q: np.ndarray, out: int) -> bool:
    K = np.array(k.as_rows())
    syn = synthesize_three(FINGER.actuated_jacobian(q), FINGER.actuated_hessian(q), K, np.zeros(4), out,
                           BASE.k_min, BASE.k_max)
    return syn.realisable


def test_the_two_stiffnesses_are_what_the_test_needs() -> None:
    for q in (POSE, FINGER.inverse(HOLD)):
        assert not _realisable_on_three(FOUR_ONLY, q, 3)
        assert _realisable_on_three(ON_THREE, q, 3)


def test_four_drives_accept_what_three_refuse() -> None:
    four = _running(())
    assert four.check_settings(_settings(FOUR_ONLY)).ok  # type: ignore[arg-type]
    three = _running((3,))
    check = three.check_settings(_settings(FOUR_ONLY))  # type: ignore[arg-type]
    assert not check.ok
    assert "joint 5 out" in check.reason and "nearest achievable" in check.reason
    # the nearest K named is realisable on the three (the next request with it passes)
    near = check.nearest
    assert near != FOUR_ONLY
    assert three.check_settings(_settings(near)).ok  # type: ignore[arg-type]
    assert three.check_settings(_settings(ON_THREE)).ok  # type: ignore[arg-type]


def test_keeping_the_stiffness_in_force_is_not_refused() -> None:
    """The K in force with a drive out already runs as its nearest realisable K (status says so)."""
    settings = _settings(FOUR_ONLY)
    ctl = ComplianceController(GEOMETRY, settings)  # type: ignore[arg-type]
    ctl.set_actuators_out((3,), 0.0)
    for i in range(300):
        ctl.update([float(v) for v in POSE[ACT]], [0.0] * 4, None, 0.001 * i)
    assert ctl.status is ControllerStatus.DEGRADED and "not realisable on three" in ctl.message
    assert ctl.check_settings(replace(settings, damping=(0.04,) * 4)).ok  # type: ignore[arg-type]
    assert not ctl.check_settings(replace(settings, stiffness=Stiffness2(450.0, 0.0, 500.0))).ok  # type: ignore[arg-type]


@pytest.mark.parametrize("out", [0, 1, 2, 3])
def test_settings_check_on_three_matches_the_synthesis(out: int) -> None:
    """check_stiffness(out=...) is ok exactly when eq 34 on three is realisable at every checked pose."""
    for k in (FOUR_ONLY, ON_THREE, Stiffness2(300.0, 0.0, 300.0), Stiffness2(400.0, -100.0, 500.0)):
        s = _settings(k)
        check = s.check_stiffness(FINGER, k, q_current=POSE, out=out)  # type: ignore[attr-defined]
        expected = all(_realisable_on_three(k, q, out) for q in (POSE, FINGER.inverse(HOLD)))
        assert check.ok == expected, (out, k, check.reason)
        if not check.ok:
            assert f"joint {(1, 3, 4, 5)[out]} out" in check.reason


def test_operational_scheme_with_a_drive_out_is_checked_on_three() -> None:
    """With a drive out the three-actuator law runs whatever the scheme: so does the check."""
    s = replace(_settings(FOUR_ONLY), scheme="operational")  # type: ignore[type-var]
    assert s.check_stiffness(FINGER, FOUR_ONLY).ok
    assert not s.check_stiffness(FINGER, FOUR_ONLY, q_current=POSE, out=3).ok


def test_stability_guard_checks_the_loop_of_the_three() -> None:
    guard = StiffnessGuard.from_config(FINGER)
    s = _settings(ON_THREE)
    four = guard.check(s)  # type: ignore[arg-type]
    three = guard.check(s, out=3)  # type: ignore[arg-type]
    assert four.ok, four.reason
    assert three.ok, three.reason
    # the three-actuator loop differs from the four-actuator one (joint 5 passive, no damping there)
    K = np.array(ON_THREE.as_rows())
    poses = guard.poses(s)  # type: ignore[arg-type]
    r4 = guard.worst(s, K, poses)  # type: ignore[arg-type]
    r3 = guard.worst(s, K, poses, 3)  # type: ignore[arg-type]
    assert r3.spectral_radius != r4.spectral_radius
    with pytest.raises(ValueError, match=r"index 0\.\.3"):
        guard.check(s, out=4)  # type: ignore[arg-type]
