"""Weighted load distribution among the drives (seed 001 section 7.2, eq 12), alone and in the controller.

The scalar :func:`finger_control.load_distribution.distribute` is checked
against the numpy eq 12 of :mod:`finger_control.redundancy`; in the running
controller, pressing the wall, a heavier weight on a drive lowers its torque
while the generalised force ``A^T tau = J_E^T F`` (the tip force) stays that
of equal weights, and equal weights of any value give the old torques bit for
bit.
"""

from __future__ import annotations

import itertools
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from controller_harness import controller_settings, hold_settings, shared_params

from finger_control.controller import ComplianceController
from finger_control.controller_settings import ControllerConfigError, ControllerSettings
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.load_distribution import distribute, inverse_relative_weights
from finger_control.redundancy import inverse_dynamics

GEOMETRY = FiveBarGeometry.from_params(shared_params())
FINGER = FiveBar(GEOMETRY)
EXP = shared_params()
WALL_Y = float(EXP["experiment.wall_y"])
X_MID = 0.5 * (float(EXP["experiment.x_start"]) + float(EXP["experiment.x_end"]))
ACT = list(ACTUATED_JOINTS)


def _pose() -> np.ndarray:
    return FINGER.inverse((X_MID, WALL_Y))


def _flat(m: np.ndarray) -> tuple[float, float, float, float, float, float, float, float]:
    a = [float(v) for v in m.reshape(-1)]
    return a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]


def test_inverse_relative_weights() -> None:
    assert inverse_relative_weights((1.0, 1.0, 1.0, 1.0)) is None
    assert inverse_relative_weights((3.0, 3.0, 3.0, 3.0)) is None
    assert inverse_relative_weights((2.0, 1.0, 4.0, 1.0)) == (0.5, 1.0, 0.25, 1.0)
    with pytest.raises(ValueError):
        inverse_relative_weights((1.0, 0.0, 1.0, 1.0))


@pytest.mark.parametrize("weights", [(1.0, 1.0, 1.0, 4.0), (5.0, 1.0, 2.0, 1.0), (1.0, 1.0, 1.0, 1.0)])
def test_distribute_is_eq12_and_keeps_the_tip_force(weights: tuple[float, float, float, float]) -> None:
    q = _pose()
    A = FINGER.closure_jacobian(q)[ACT]  # (4, 2) [rad/rad]
    G = FINGER.actuated_jacobian(q)  # (4, 2) [rad/m], same column space
    je = FINGER.forward_jacobian(q)
    tau_s = (0.12, -0.05, 0.08, -0.03)
    lo = min(weights)
    inv_w = tuple(lo / w for w in weights)
    c_a = np.array(distribute(_flat(A), tau_s, inv_w))  # type: ignore[arg-type]
    c_g = np.array(distribute(_flat(G), tau_s, inv_w))  # type: ignore[arg-type]
    # Eq 12 with M = diag(w / min w) and c0 = M^-1 tau_s (numpy reference).
    m = np.array(weights) / lo
    force = np.linalg.solve(je.T, A.T @ np.array(tau_s))  # F with J_E^T F = A^T tau_s
    ref = inverse_dynamics(A, je.T @ force, weights=m, prestress=np.array(tau_s) / m)
    np.testing.assert_allclose(c_a, ref, atol=1e-12)
    np.testing.assert_allclose(c_g, ref, atol=1e-12)  # only the column space matters
    # The tip force: A^T c = J_E^T F, i.e. G^T c = G^T tau_s.
    np.testing.assert_allclose(A.T @ c_a, A.T @ np.array(tau_s), atol=1e-12)
    np.testing.assert_allclose(G.T @ c_a, G.T @ np.array(tau_s), atol=1e-9)


def test_a_heavier_drive_carries_less() -> None:
    q = _pose()
    A = _flat(FINGER.closure_jacobian(q)[ACT])
    tau_s = (0.12, -0.05, 0.08, -0.03)
    for i in range(4):
        shares = []
        for w in (1.0, 2.0, 5.0, 50.0, 1e4):
            weights = [1.0, 1.0, 1.0, 1.0]
            weights[i] = w
            lo = min(weights)
            c = distribute(A, tau_s, (lo / weights[0], lo / weights[1], lo / weights[2], lo / weights[3]))
            shares.append(abs(c[i]))
        assert all(b < a for a, b in itertools.pairwise(shares)), (i, shares)
        assert shares[-1] < 1e-3 * abs(tau_s[i])  # a drive of very large weight is spared


def _pressing(settings: ControllerSettings) -> tuple[np.ndarray, np.ndarray]:
    """Torques of the controller holding 6 mm inside the wall at the wall pose (rates 0): all cycles."""
    ctl = ComplianceController(GEOMETRY, settings)
    q = _pose()
    out = [ctl.update(q[ACT], np.zeros(4), None, 1.0 + 0.001 * i).copy() for i in range(800)]
    return np.array(out), q


def _wall_settings(**changes: object) -> ControllerSettings:
    s = hold_settings("joint_based+correction", (X_MID, WALL_Y + 0.006), **changes)
    return replace(s, task=replace(s.task, approach_time=1e-3))


@pytest.mark.parametrize("prestress", [0.0, 0.03])
def test_equal_weights_are_the_old_law_bit_for_bit(prestress: float) -> None:
    base, _ = _pressing(_wall_settings(prestress=prestress))
    for w in ((1.0, 1.0, 1.0, 1.0), (3.0, 3.0, 3.0, 3.0)):
        taus, _ = _pressing(_wall_settings(prestress=prestress, load_weights=w))
        assert np.array_equal(taus, base)


@pytest.mark.parametrize("prestress", [0.0, 0.03])
def test_weights_in_the_controller_move_load_not_the_tip_force(prestress: float) -> None:
    """A heavier joint 4 lowers its torque; A^T tau (the tip force J_E^T F) is unchanged; with the
    prestress every total stays at least the prestress from zero."""
    free = {"prestress": prestress, "deadband_compensation": (0.0,) * 4}
    base, q = _pressing(_wall_settings(**free))
    heavy, _ = _pressing(_wall_settings(**free, load_weights=(1.0, 1.0, 5.0, 1.0)))
    A = FINGER.closure_jacobian(q)[ACT]
    je = FINGER.forward_jacobian(q)
    f_base = np.linalg.solve(je.T, A.T @ base[-1])
    f_heavy = np.linalg.solve(je.T, A.T @ heavy[-1])
    assert f_base[1] > 1.0  # pressing into the wall (+y) [N]
    np.testing.assert_allclose(f_heavy, f_base, atol=1e-9)
    assert abs(heavy[-1][2]) < abs(base[-1][2]) - 1e-3
    assert not np.allclose(heavy[-1], base[-1])
    if prestress > 0.0:
        assert np.all(np.abs(base[-1]) >= prestress * (1.0 - 1e-9))
        assert np.all(np.abs(heavy[-1]) >= prestress * (1.0 - 1e-9))


def test_a_weight_on_a_drive_held_at_the_prestress_changes_nothing() -> None:
    """Joint 5's load on the wall (12.7 mN*m) is under the prestress (30 mN*m): its total is held at the
    bound, and the weighted distribution differs from the springs' own torques by a null-space torque
    orthogonal to every null-space direction that keeps joint 5 fixed (the weighting moves joint 5 only),
    so the held torques are the same whatever joint 5's weight."""
    free = {"prestress": 0.03, "deadband_compensation": (0.0,) * 4}
    base, _ = _pressing(_wall_settings(**free))
    unloaded, _ = _pressing(_wall_settings(prestress=0.0, deadband_compensation=(0.0,) * 4))
    assert 0.0 < unloaded[-1][3] < 0.03  # the load of joint 5 alone is inside the prestress band
    assert base[-1][3] == pytest.approx(0.03, rel=1e-9)
    heavy, _ = _pressing(_wall_settings(**free, load_weights=(1.0, 1.0, 1.0, 5.0)))
    np.testing.assert_allclose(heavy[-1], base[-1], rtol=0.0, atol=1e-12)


def test_settings_and_parameters() -> None:
    s = controller_settings()
    assert s.load_weights == (1.0, 1.0, 1.0, 1.0)
    params = s.to_params()
    assert params["load_distribution.weights"] == [1.0, 1.0, 1.0, 1.0]
    changed = ControllerSettings.from_params({"load_distribution.weights": [1, 2, 3, 4]}, base=s)
    assert changed.load_weights == (1.0, 2.0, 3.0, 4.0)
    for bad in ([1.0, 1.0, 1.0], [1.0, -1.0, 1.0, 1.0], [1.0, 0.0, 1.0, 1.0], [1.0, float("nan"), 1.0, 1.0]):
        with pytest.raises(ControllerConfigError):
            ControllerSettings.from_params({"load_distribution.weights": bad}, base=s)


def test_a_live_change_of_weights_is_blended_in() -> None:
    """apply_settings (the node's post-set) blends the new distribution in over ramp_time, no step."""
    settings = _wall_settings(prestress=0.0, deadband_compensation=(0.0,) * 4)
    ctl = ComplianceController(GEOMETRY, settings)
    q = _pose()
    t = 1.0
    for _ in range(800):
        before = ctl.update(q[ACT], np.zeros(4), None, t).copy()
        t += 0.001
    ctl.apply_settings(replace(settings, load_weights=(1.0, 1.0, 1.0, 5.0)), t)
    first = ctl.update(q[ACT], np.zeros(4), None, t).copy()
    assert np.abs(first - before).max() < 1e-3  # the blend starts at the old torques
    for _ in range(round(settings.ramp_time / 0.001) + 10):
        t += 0.001
        after = ctl.update(q[ACT], np.zeros(4), None, t).copy()
    heavy, _ = _pressing(replace(settings, load_weights=(1.0, 1.0, 1.0, 5.0)))
    np.testing.assert_allclose(after, heavy[-1], atol=1e-9)
    assert abs(after[3]) < abs(before[3]) - 1e-3
