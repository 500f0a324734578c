"""Pose estimation from the four pots: least squares on the closure, one failing pot isolated."""

from __future__ import annotations

import numpy as np
import pytest

from finger_control.estimation import EstimationError, EstimationSettings, JointStateEstimator
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.params_file import load_params

ACT = list(ACTUATED_JOINTS)


@pytest.fixture(scope="module")
def finger(config_dir_module: object = None) -> FiveBar:
    from pathlib import Path

    params = load_params(Path(__file__).resolve().parents[2] / "config" / "finger.yaml")
    return FiveBar(FiveBarGeometry.from_params(params))


def _poses(finger: FiveBar, n: int = 40) -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    out = []
    while len(out) < n:
        try:
            out.append(finger.inverse((rng.uniform(-0.035, 0.015), rng.uniform(0.065, 0.1))))
        except ValueError:
            continue
    return out


def test_exact_pots_give_the_pose(finger: FiveBar) -> None:
    est = JointStateEstimator(finger)
    for q in _poses(finger):
        r = est.estimate(q[ACT])
        assert r.consistent and r.suspect is None
        np.testing.assert_allclose(r.q, q, atol=1e-7)  # theta2 included
        assert r.rms < 1e-7


def test_noise_is_averaged_by_least_squares(finger: FiveBar) -> None:
    """With the same noise on all four pots the fused theta1, theta3 beat the raw pots of joints 1, 3."""
    rng = np.random.default_rng(11)
    est = JointStateEstimator(finger)
    raw, fused = [], []
    for q in _poses(finger, 30):
        for _ in range(10):
            m = q[ACT] + rng.normal(0.0, 2e-3, 4)
            r = est.estimate(m)
            assert r.consistent
            raw.append(m[[0, 1]] - q[[0, 2]])
            fused.append(r.q[[0, 2]] - q[[0, 2]])
    assert np.sqrt(np.mean(np.square(fused))) < 0.9 * np.sqrt(np.mean(np.square(raw)))


def test_residual_is_least_squares_optimal(finger: FiveBar) -> None:
    """At the optimum the residual is orthogonal to the closure Jacobian's columns."""
    rng = np.random.default_rng(5)
    est = JointStateEstimator(finger)
    q = _poses(finger, 1)[0]
    m = q[ACT] + rng.normal(0.0, 5e-3, 4)
    r = est.estimate(m)
    J = finger.closure_jacobian(r.q)[ACT]
    np.testing.assert_allclose(J.T @ np.array(r.residual), 0.0, atol=2e-5)  # GN stops at 1e-6 rad steps


@pytest.mark.parametrize("bad", [0, 1, 2, 3])
def test_a_failing_pot_is_detected_and_not_trusted(finger: FiveBar, bad: int) -> None:
    est = JointStateEstimator(finger)
    for q in _poses(finger, 10):
        m = q[ACT].copy()
        m[bad] += 0.25  # drifted / broken pot
        r = est.estimate(m, initial=(q[0], q[2]))
        assert r.suspect == bad
        assert r.consistent
        np.testing.assert_allclose(
            r.q, q, atol=1e-5
        )  # the other three give the pose (GN stops at 1e-6 rad steps)
        assert abs(r.residual[bad]) == pytest.approx(0.25, abs=1e-4)


def test_pots_no_single_exclusion_explains_are_inconsistent(finger: FiveBar) -> None:
    """All four off: no three of them fit the closure, so nothing is trusted (two faults can alias
    into a consistent-looking triple by coincidence, so this uses four)."""
    est = JointStateEstimator(finger)
    for q in _poses(finger, 5):
        m = q[ACT] + np.array([0.15, -0.2, 0.25, -0.1])
        r = est.estimate(m, initial=(q[0], q[2]))
        assert not r.consistent and r.suspect is None


def test_warm_start_converges_in_few_iterations(finger: FiveBar) -> None:
    est = JointStateEstimator(finger)
    q = _poses(finger, 1)[0]
    q2 = finger.forward((q[0] + 1e-3, q[2] - 1e-3))
    r = est.estimate(q2[ACT], initial=(q[0], q[2]))
    assert r.iterations <= 3
    np.testing.assert_allclose(r.q, q2, atol=1e-5)


def test_velocities_project_on_the_closure(finger: FiveBar) -> None:
    est = JointStateEstimator(finger)
    q = _poses(finger, 1)[0]
    w = np.array([0.3, -0.2])
    qd = finger.closure_jacobian(q) @ w
    np.testing.assert_allclose(est.velocities(q, qd[ACT]), qd, atol=1e-12)
    noisy = qd[ACT].copy()
    noisy[2] += 5.0
    np.testing.assert_allclose(est.velocities(q, noisy, suspect=2), qd, atol=1e-12)


def test_bad_input_raises(finger: FiveBar) -> None:
    est = JointStateEstimator(finger)
    with pytest.raises(EstimationError):
        est.estimate([0.0, 1.0, np.nan, 0.0])
    with pytest.raises(EstimationError):
        est.estimate([0.0, 1.0, 2.0])
    with pytest.raises(ValueError):
        EstimationSettings(residual_threshold=0.0)
    with pytest.raises(EstimationError):
        est.estimate([3.0, 3.0, 3.0, 3.0])  # no closable pose near these
