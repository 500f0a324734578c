"""Stability validation of a stiffness (finger_control.stiffness_guard, issue 10)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from finger_control.controller_settings import ControllerSettings
from finger_control.kinematics import FiveBar, FiveBarGeometry
from finger_control.params_file import load_params
from finger_control.stiffness_guard import StiffnessGuard
from finger_control.stiffness_ramp import Stiffness2

CONFIG = Path(__file__).resolve().parents[2] / "config"
ISSUE_K = Stiffness2(1500.0, -200.0, 2500.0)  # [N/m]


@pytest.fixture(scope="module")
def finger() -> FiveBar:
    return FiveBar(FiveBarGeometry.from_params_file(CONFIG / "finger.yaml"))


def _settings(scheme: str) -> ControllerSettings:
    params = load_params([CONFIG / "finger.yaml", CONFIG / "controller.yaml"], "compliance_controller")
    return ControllerSettings.from_params({**params, "scheme": scheme})


def test_issue_stiffness_unstable_without_droop_with_the_nearest_stable(finger: FiveBar) -> None:
    guard = StiffnessGuard.from_config(finger, CONFIG, without_droop=True)
    settings = _settings("operational")
    check = guard.check(settings, ISSUE_K)
    assert not check.ok
    assert "unstable" in check.reason and "nearest stable" in check.reason
    near = check.nearest
    # the nearest stable keeps the request's shape (scaled down) and passes the same check
    scale = near.xx / ISSUE_K.xx
    assert 0.0 < scale < 1.0
    np.testing.assert_allclose([near.xy, near.yy], [scale * ISSUE_K.xy, scale * ISSUE_K.yy], rtol=1e-9)
    assert guard.check(settings, near).ok
    # ... and a little more is unstable again (it is the nearest, within the bisection's 0.1 %)
    more = Stiffness2(near.xx * 1.01, near.xy * 1.01, near.yy * 1.01)
    assert not guard.check(settings, more).ok


def test_issue_stiffness_stable_on_the_configured_plant(finger: FiveBar) -> None:
    """The configured motors' speed droop damps the delayed loop: the same K passes."""
    guard = StiffnessGuard.from_config(finger, CONFIG)
    assert guard.plant.speed_droop[0] > 0.0
    assert guard.check(_settings("operational"), ISSUE_K).ok


@pytest.mark.parametrize("scheme", ["joint_based", "operational"])
def test_paper_stiffness_stable_with_droop_and_unstable_without(finger: FiveBar, scheme: str) -> None:
    """diag(5000, 500) N/m (the default): stable on the configured plant in both schemes; without
    droop one cycle of delay at 1 kHz destabilises it (config/sim.yaml's comment on speed_droop)."""
    settings = _settings(scheme)
    assert StiffnessGuard.from_config(finger, CONFIG).check(settings).ok
    check = StiffnessGuard.from_config(finger, CONFIG, without_droop=True).check(settings)
    assert not check.ok and "unstable" in check.reason


def test_operational_too_stiff_for_the_delay_is_rejected_on_the_configured_plant(finger: FiveBar) -> None:
    settings = _settings("operational")
    check = StiffnessGuard.from_config(finger, CONFIG).check(settings, Stiffness2(5000.0, 100.0, 60000.0))
    assert not check.ok and "nearest stable" in check.reason
    assert check.nearest.yy < 60000.0


def test_slower_rate_is_less_stable(finger: FiveBar) -> None:
    """The same K at a lower control rate (more delay) fails: the rate enters the model."""
    settings = _settings("operational")
    K = Stiffness2(5000.0, 100.0, 12000.0)
    guard = StiffnessGuard.from_config(finger, CONFIG)
    assert guard.check(settings, K).ok
    assert not guard.with_rate(250.0).check(settings, K).ok
