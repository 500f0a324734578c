"""The failure detector on synthetic cycles: status bits, the tip-force fit, the quasi-static gate."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from finger_control.failure_detector import (
    STATUS_ENABLED,
    STATUS_FAULT,
    STATUS_NO_RESPONSE,
    ActuatorHealth,
    DetectorSettings,
    FailureDetector,
    FailureDetectorError,
)
from finger_control.fivebar_scalar import ScalarFiveBar
from finger_control.kinematics import FiveBar, FiveBarGeometry
from finger_control.prestress import choose_signs, prestress

CONFIG = Path(__file__).resolve().parents[2] / "config" / "finger.yaml"
ON = (STATUS_ENABLED,) * 4


@pytest.fixture(scope="module")
def pose() -> tuple[tuple[float, ...], tuple[float, float], np.ndarray]:
    """G8, the tip and a prestress (tip-force free torques, |tau_i| >= 0.05 N*m) at a free pose."""
    geometry = FiveBarGeometry.from_params_file(CONFIG)
    finger = FiveBar(geometry)
    kin = ScalarFiveBar(geometry)
    tip = (-0.010, 0.080)
    q = tuple(finger.inverse(np.array(tip)).tolist())
    g = kin.jacobian(q)
    G = finger.actuated_jacobian(np.array(q))
    signs = choose_signs(G.tolist(), 0.05)
    assert signs is not None
    tau = prestress(G.tolist(), signs, 0.05)
    assert tau is not None
    return g, tip, np.array(tau)


def _applied_force(g: tuple[float, ...], tau: np.ndarray) -> tuple[float, float]:
    """The tip force G^T tau [N] of the torques the drives really apply."""
    return (
        float(sum(g[2 * i] * tau[i] for i in range(4))),
        float(sum(g[2 * i + 1] * tau[i] for i in range(4))),
    )


def _run(
    det: FailureDetector,
    pose: tuple[tuple[float, ...], tuple[float, float], np.ndarray],
    cycles: int,
    factors: tuple[float, float, float, float],
    *,
    start: int = 0,
    noise: float = 0.0,
    seed: int = 0,
    load: tuple[float, float] = (0.0, 0.0),
) -> int | None:
    """Feed ``cycles`` cycles where the drives apply ``factors`` of the command; the first verdict cycle."""
    g, tip, tau0 = pose
    rng = np.random.default_rng(seed)
    first = None
    for n in range(start, start + cycles):
        # a command: the prestress plus torques for an external load on the tip (G^T c = load)
        c = tau0 + np.linalg.lstsq(np.array(g).reshape(4, 2).T, np.array(load), rcond=None)[0]
        achieved = c * np.array(factors)
        f = np.array(_applied_force(g, achieved)) + rng.normal(0.0, noise, 2)
        rep = det.update(n, c.tolist(), g, tip, (0.0,) * 4, (float(f[0]), float(f[1])), ON)
        if rep.failed and first is None:
            first = n
    return first


def test_healthy_noisy_cycles_raise_nothing(pose) -> None:
    det = FailureDetector()
    assert _run(det, pose, 3000, (1.0, 1.0, 1.0, 1.0), noise=0.5, load=(0.3, 3.0)) is None
    rep = det.report(3000)
    assert rep.worst is ActuatorHealth.HEALTHY and rep.failed == ()
    assert rep.quasi_static == det.settings.window
    assert math.hypot(*rep.residual) < det.settings.min_residual


@pytest.mark.parametrize("index", range(4))
@pytest.mark.parametrize(("factor", "health"), [(0.3, ActuatorHealth.WEAK), (0.0, ActuatorHealth.OFF)])
def test_a_weak_or_dead_drive_is_named_within_the_window(pose, index: int, factor: float, health) -> None:
    det = FailureDetector()
    assert _run(det, pose, 400, (1.0, 1.0, 1.0, 1.0), noise=0.5) is None
    factors = [1.0, 1.0, 1.0, 1.0]
    factors[index] = factor
    weak = (factors[0], factors[1], factors[2], factors[3])
    first = _run(det, pose, 600, weak, start=400, noise=0.3, seed=1)
    assert first is not None
    assert first - 400 <= det.settings.window  # the stated detection time
    rep = det.report(1000)
    assert rep.failed == (index,)
    verdict = rep.verdicts[index]
    assert verdict.health is health and verdict.joint == (1, 3, 4, 5)[index]
    assert verdict.factor == pytest.approx(factor, abs=0.12)
    assert verdict.since == first


def test_verdicts_latch_and_reset_clears(pose) -> None:
    det = FailureDetector()
    _run(det, pose, 300, (1.0, 0.2, 1.0, 1.0))
    assert det.report(300).failed == (1,)
    _run(det, pose, 600, (1.0, 1.0, 1.0, 1.0), start=300)  # the drive "recovers": the verdict stays
    assert det.report(900).failed == (1,)
    det.reset()
    assert det.report(900).failed == ()


def test_moving_tip_is_not_quasi_static(pose) -> None:
    g, _, tau0 = pose
    det = FailureDetector()
    for n in range(2000):
        tip = (-0.010 + 0.01 * n * 0.001, 0.080)  # 10 mm/s, above max_speed
        achieved = tau0 * np.array([1.0, 0.0, 1.0, 1.0])
        rep = det.update(n, tau0.tolist(), g, tip, (0.0,) * 4, _applied_force(g, achieved), ON)
    assert rep.quasi_static < det.settings.window
    assert rep.failed == ()


def test_status_bits(pose) -> None:
    g, tip, tau0 = pose
    s = DetectorSettings(status_cycles=3)
    det = FailureDetector(s)
    force = _applied_force(g, tau0)
    # the drives not yet shown on after enabling: no alarm
    for n in range(5):
        rep = det.update(n, tau0.tolist(), g, tip, (0.0,) * 4, force, (0, 0, 0, 0), drives_on=True)
    assert rep.failed == ()
    bits = [STATUS_ENABLED] * 4
    for n in range(5, 10):
        rep = det.update(n, tau0.tolist(), g, tip, (0.0,) * 4, force, bits, drives_on=True)
    bits[2] = STATUS_ENABLED | STATUS_FAULT
    seen = []
    for n in range(10, 14):
        seen.append(det.update(n, tau0.tolist(), g, tip, (0.0,) * 4, force, bits, drives_on=True).failed)
    assert seen == [(), (), (2,), (2,)]  # after status_cycles = 3 cycles
    rep = det.report(14)
    assert rep.verdicts[2].health is ActuatorHealth.LOCKED and rep.verdicts[2].since == 12
    bits[0] = 0  # drive 1 reported off (it had been on)
    bits[3] = STATUS_NO_RESPONSE
    for n in range(14, 17):
        rep = det.update_status(n, bits, drives_on=True)
    assert rep.failed == (2, 0, 3)  # worst first, then by time and index
    assert rep.verdicts[0].health is ActuatorHealth.OFF and rep.verdicts[3].health is ActuatorHealth.OFF
    assert rep.worst is ActuatorHealth.LOCKED


def test_drive_off_bit_while_the_drives_are_off_is_no_failure() -> None:
    det = FailureDetector()
    for n in range(10):
        rep = det.update_status(n, (STATUS_ENABLED,) * 4, drives_on=True)
    for n in range(10, 20):
        rep = det.update_status(n, (0, 0, 0, 0), drives_on=False)
    assert rep.failed == ()


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("window", 5),
        ("window", 20.0),
        ("max_speed", 0.0),
        ("min_alignment", 1.5),
        ("weak_below", 1.0),
        ("off_below", 0.7),
        ("status_cycles", 0),
        ("dead_band", (0.1, 0.1, 0.1)),
        ("speed_droop", (0.1, -0.1, 0.1, 0.1)),
    ],
)
def test_settings_are_checked(field: str, value: object) -> None:
    with pytest.raises(FailureDetectorError, match=field):
        DetectorSettings(**{field: value})  # type: ignore[arg-type]
