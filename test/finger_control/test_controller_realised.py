"""The reported ``stiffness_realised`` against an independent computation (pure core, numpy).

Operational scheme (eqs 1-3): the base joints carry ``tau_a = K_phiphi
(theta_a,d - theta_a)`` with ``K_phiphi = J^T K J`` taken at the scheduling
pose, joints 4 and 5 carry nothing. The tip force of those torques at a tip
``u`` is ``F(u) = G_a(u)^T tau_a(u)``; the stiffness is ``-dF/du`` (eq 34),
here by central differences of F with the numpy kinematics
(:class:`finger_control.kinematics.FiveBar`), independent of the scalar
kinematics the controller runs on. Under load the measured pose is not the
scheduling pose, and ``G_a^T K_phiphi G_a`` is not K there.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from controller_harness import hold_settings, shared_params

from finger_control.controller import ComplianceController
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.stiffness import operational_stiffness

GEOMETRY = FiveBarGeometry.from_params(shared_params())
FINGER = FiveBar(GEOMETRY)
EXP = shared_params()
WALL_Y = float(EXP["experiment.wall_y"])
K_DESIRED = np.array([[float(EXP["experiment.k_xx"]), 0.0], [0.0, float(EXP["experiment.k_yy"])]])
X_MID = 0.5 * (float(EXP["experiment.x_start"]) + float(EXP["experiment.x_end"]))
STEP = 1e-6  # [m] central-difference step


def _act(q: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(q)[list(ACTUATED_JOINTS)]]


def _tip_force_of_base_springs(u: np.ndarray, kphi: np.ndarray, theta_d: np.ndarray) -> np.ndarray:
    """``G_a(u)^T K_phiphi (theta_d - theta_a(u))`` [N]: the force the two base springs make the tip apply."""
    q = FINGER.inverse(u)
    g_a = FINGER.actuated_jacobian(q)[:2]  # rows of joints 1, 3 [rad/m]
    tau_a = kphi @ (theta_d - q[[0, 2]])
    return np.asarray(g_a.T @ tau_a, dtype=float)


def _fd_stiffness(u0: np.ndarray, kphi: np.ndarray, theta_d: np.ndarray) -> np.ndarray:
    cols = []
    for axis in range(2):
        du = np.zeros(2)
        du[axis] = STEP
        fp = _tip_force_of_base_springs(u0 + du, kphi, theta_d)
        fm = _tip_force_of_base_springs(u0 - du, kphi, theta_d)
        cols.append(-(fp - fm) / (2.0 * STEP))
    return np.column_stack(cols)


def test_operational_realised_is_eq34_of_the_applied_joint_stiffness_under_load() -> None:
    """Held 6 mm inside a wall and 3 mm off along x: the report is -dF/du of what is applied."""
    target = np.array([X_MID, WALL_Y + 0.006])
    measured_tip = np.array([X_MID + 0.003, WALL_Y])
    settings = hold_settings(
        "operational (former)",
        (float(target[0]), float(target[1])),
        deadband_compensation=(0.0,) * 4,
        prestress=0.0,
    )
    settings = replace(settings, task=replace(settings.task, approach_time=1e-3))
    ctl = ComplianceController(GEOMETRY, settings)
    q = FINGER.inverse(measured_tip)
    for i in range(20):
        ctl.update(_act(q), [0.0] * 4, None, 1.0 + 0.001 * i)
    st = ctl.state
    assert st is not None
    np.testing.assert_allclose(st.tip_desired, target, atol=1e-12)  # the hold target is planned
    # What the law commands, computed independently: K_phiphi = J^T K J at the target (eq 1).
    qd = FINGER.inverse(target)
    J = FINGER.forward_jacobian(qd)  # d(x, y)/d(theta1, theta3) [m/rad]
    kphi = J.T @ K_DESIRED @ J
    theta_d = qd[[0, 2]]
    tau_a = kphi @ (theta_d - q[[0, 2]])
    np.testing.assert_allclose(st.tau_spring[:2], tau_a, rtol=1e-9, atol=1e-12)
    assert st.tau_spring[2:] == (0.0, 0.0)
    assert np.linalg.norm(st.tip_force) > 2.0  # loaded: several N
    fd = _fd_stiffness(measured_tip, kphi, theta_d)
    realised = np.array(st.stiffness_realised)
    np.testing.assert_allclose(realised, fd, rtol=1e-5, atol=1e-2)
    # The same through eq 34 of the 4x4 joint stiffness matrix (K_phiphi on joints 1, 3; 0 on 4, 5).
    G, H = FINGER.actuated_jacobian(q), FINGER.actuated_hessian(q)
    kfull = np.zeros((4, 4))
    kfull[:2, :2] = kphi
    eq34 = G.T @ kfull @ G + operational_stiffness(G, H, np.zeros(4), st.tau_spring)
    np.testing.assert_allclose(realised, eq34, rtol=1e-9, atol=1e-6)
    # The former report, K - tau . H, is measurably off at this pose (so this test can fail).
    former = K_DESIRED + operational_stiffness(G, H, np.zeros(4), st.tau_spring)
    assert np.linalg.norm(former - fd) > 100.0 * 1e-5 * np.linalg.norm(fd)


def test_operational_realised_is_k_minus_tau_h_at_the_scheduling_pose() -> None:
    """At the target itself (no load) the report is exactly K."""
    target = (X_MID, WALL_Y - 0.01)
    settings = hold_settings("operational (former)", target, deadband_compensation=(0.0,) * 4)
    ctl = ComplianceController(GEOMETRY, settings)
    q = FINGER.inverse(target)
    for i in range(5):
        ctl.update(_act(q), [0.0] * 4, None, 0.001 * i)
    st = ctl.state
    assert st is not None
    np.testing.assert_allclose(np.array(st.stiffness_realised), K_DESIRED, rtol=1e-9, atol=1e-6)
