"""Five-bar rigid-body dynamics: closure terms, energy conservation, statics."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from finger_control.kinematics import FiveBar, FiveBarGeometry
from finger_control.params_file import load_params
from finger_sim.dynamics import FiveBarDynamics, FiveBarTerms, LinkInertia, RigidBodyParams, Rk4
from finger_sim.plant import FingerPlant

LINKS = (
    LinkInertia(0.020, 0.025, 0.0, 4.5e-6),
    LinkInertia(0.025, 0.030, 0.002, 1.1e-5),
    LinkInertia(0.028, 0.030, 0.0, 6.0e-6),
    LinkInertia(0.022, 0.022, -0.001, 3.5e-6),
)


KS = 200.0  # [N/m] conservative spring at the tip for the energy test


def _pose(config_dir: Path, along: float, below: float) -> tuple[float, float]:
    """A tip position on the wall experiment's slide (config/finger.yaml):
    ``along`` in [0, 1] from x_start to x_end, ``below`` [m] short of the wall."""
    p = load_params(config_dir / "finger.yaml")
    x0, x1 = p["experiment.x_start"], p["experiment.x_end"]
    return x0 + along * (x1 - x0), p["experiment.wall_y"] - below


def _kin(config_dir: Path) -> FiveBar:
    g = FiveBarGeometry.from_params_file(config_dir / "finger.yaml")
    return FiveBar(replace(g, max_condition=1e4))


def _dyn(kin: FiveBar, gravity: tuple[float, float] = (0.0, -9.81)) -> FiveBarDynamics:
    return FiveBarDynamics(kin, RigidBodyParams(LINKS, gravity, (0.0,) * 5, (0.0,) * 5, 0.05))


@pytest.mark.parametrize(("along", "below"), [(0.0, 0.0), (0.5, 0.005), (1.0, 0.015)])
def test_complement_and_tip_jacobian_match_kinematics_and_finite_differences(
    config_dir: Path, along: float, below: float
) -> None:
    tip = _pose(config_dir, along, below)
    kin = _kin(config_dir)
    dyn = _dyn(kin)
    q = kin.inverse(tip)
    terms = dyn.evaluate(q[0], q[2], 0.3, -0.2, FiveBarTerms())
    closure = kin.closure_jacobian(q)
    A = np.array(terms.actuated_rows())
    np.testing.assert_allclose(A, closure[[0, 2, 3, 4]], atol=1e-12)
    np.testing.assert_allclose([terms.f21 - 1.0, terms.f23], closure[1], atol=1e-12)
    JE = np.array([[terms.jx1, terms.jx3], [terms.jy1, terms.jy3]])
    np.testing.assert_allclose(JE, kin.forward_jacobian(q), atol=1e-12)
    eps = 1e-6
    for k in range(2):
        d = np.zeros(2)
        d[k] = eps
        qp = kin.forward((q[0] + d[0], q[2] + d[1]))
        qm = kin.forward((q[0] - d[0], q[2] - d[1]))
        np.testing.assert_allclose((qp - qm) / (2 * eps), closure[:, k], atol=1e-6)
        np.testing.assert_allclose((kin.tip(qp) - kin.tip(qm)) / (2 * eps), JE[:, k], atol=1e-8)
    # Joint rates are F q2'.
    np.testing.assert_allclose(terms.qd, closure @ np.array([0.3, -0.2]), atol=1e-12)


def test_velocity_product_terms_match_finite_differences(config_dir: Path) -> None:
    """d/dt (F q2') with q2'' = 0 equals the analytic F' q2' (checked on joint 2's rate)."""
    kin = _kin(config_dir)
    dyn = _dyn(kin, gravity=(0.0, 0.0))
    q = kin.inverse(_pose(config_dir, 0.5, 0.005))
    v = np.array([0.7, -0.4])
    # With no forces, q2'' = G^-1 (-C q2'); joint accelerations follow from F and F' q2'.
    terms = dyn.evaluate(q[0], q[2], v[0], v[1], FiveBarTerms())
    a1, a3 = dyn.accelerations(terms, 0.0, 0.0)
    h = 1e-6

    def rates(s: float) -> np.ndarray:
        t = dyn.evaluate(q[0] + v[0] * s + 0.5 * a1 * s * s, q[2] + v[1] * s + 0.5 * a3 * s * s,
                         v[0] + a1 * s, v[1] + a3 * s, FiveBarTerms())
        return np.array(t.qd)

    numeric = (rates(h) - rates(-h)) / (2 * h)
    # Energy is conserved along this free motion: dT/dt = 0 to first order.
    kin_e = [dyn.energy(q[0] + v[0] * s + 0.5 * a1 * s * s, q[2] + v[1] * s + 0.5 * a3 * s * s,
                        v[0] + a1 * s, v[1] + a3 * s)[0] for s in (-h, h)]
    assert abs(kin_e[1] - kin_e[0]) / (2 * h) < 1e-6 * dyn.energy(q[0], q[2], v[0], v[1])[0] / h
    assert numeric[0] == pytest.approx(a1, rel=1e-5)
    assert numeric[2] == pytest.approx(a3, rel=1e-5)


def test_energy_drift_frictionless_unactuated_with_gravity(config_dir: Path) -> None:
    """10 s of free motion at 2 kHz RK4, gravity on. A conservative tip spring
    (KS) keeps the unactuated loop away from its singularities, where gravity
    alone would pull it."""
    kin = _kin(config_dir)
    dyn = _dyn(kin, gravity=(0.0, -9.81))
    rest = _pose(config_dir, 0.5, 0.010)
    ks = KS
    q = kin.inverse((rest[0] - 0.004, rest[1] + 0.003))
    x = [float(q[0]), float(q[2]), 0.0, 0.0]
    terms = FiveBarTerms()

    def f(s: list[float], ds: list[float]) -> None:
        t = dyn.evaluate(s[0], s[1], s[2], s[3], terms)
        fx, fy = -ks * (t.tip_x - rest[0]), -ks * (t.tip_y - rest[1])
        u1, u3 = dyn.generalized_force(t, (0.0, 0.0, 0.0, 0.0), fx, fy)
        a1, a3 = dyn.accelerations(t, u1, u3)
        ds[0], ds[1], ds[2], ds[3] = s[2], s[3], a1, a3

    def energy(s: list[float]) -> tuple[float, float]:
        kinetic, potential = dyn.energy(*s)
        tip = kin.tip(kin.forward((s[0], s[1])))
        return kinetic, potential + 0.5 * ks * float(np.sum((tip - np.array(rest)) ** 2))

    rk4 = Rk4(4, f)
    e0 = sum(energy(x))
    h = 1.0 / 2000.0
    kin_max = 0.0
    worst = 0.0
    closure_worst = 0.0
    for i in range(20000):
        rk4.step(x, h)
        if i % 100 == 0:
            k, p = energy(x)
            kin_max = max(kin_max, k)
            worst = max(worst, abs(k + p - e0))
            closure_worst = max(closure_worst, kin.closure_residual(kin.forward((x[0], x[1]))))
    # Relative to the energy that sloshes between kinetic and potential.
    drift = worst / kin_max
    print(f"energy drift over 10 s: {worst:.3e} J, {drift:.3e} of the peak kinetic energy {kin_max:.3e} J")
    assert kin_max > 1e-4  # it did move
    assert drift < 1e-3  # the issue asks for < 0.1 %
    assert closure_worst < 1e-14


def _load_hessian(
    kin: FiveBar, q2: np.ndarray, c: np.ndarray, f: np.ndarray, eps: float = 1e-4
) -> np.ndarray:
    """Hessian [N*m/rad] of the load potential V(q2) = -c . theta_a(q2) - f . tip(q2)
    (constant actuator torques c, constant tip force f), by central differences."""

    def potential(v: np.ndarray) -> float:
        q = kin.forward(v)
        return float(-c @ q[[0, 2, 3, 4]] - f @ kin.tip(q))

    hess = np.zeros((2, 2))
    for i in range(2):
        for j in range(2):
            di, dj = np.eye(2)[i] * eps, np.eye(2)[j] * eps
            hess[i, j] = (potential(q2 + di + dj) - potential(q2 + di - dj) - potential(q2 - di + dj)
                          + potential(q2 - di - dj)) / (4 * eps * eps)
    return hess


def test_statics_settle_where_actuator_and_tip_forces_balance(config_dir: Path) -> None:
    """Constant torques and a constant tip force: the plant comes to rest where
    A^T c + J_E^T f = 0 (c the torques the gears apply, here the minimum-norm
    ones).

    Gravity off, wall out of reach; lossless gears and viscous-only joint
    friction, so that it settles within a second (the smoothed Coulomb and
    gear losses act as a large damping at low speed and make it creep for
    seconds). Constant loads make a stable equilibrium only where the Hessian
    of their potential is positive definite: checked for this load (a tip
    pulled in +y), else it would creep away instead."""
    files = [config_dir / n for n in ("finger.yaml", "hardware.yaml", "sim.yaml")]
    params = load_params(files, node_name="sim")
    params.update({
        "gravity": [0.0, 0.0, -9.81],
        "experiment.wall_y": 1.0,
        "actuator_model.efficiency": [1.0] * 4,
        "friction.coulomb": [0.0] * 5,
        "friction.viscous": [1e-3] * 5,
        "actuator_model.speed_droop": [0.0] * 4,  # a damping: same equilibrium, slower to reach
    })
    plant = FingerPlant(params)
    kin = plant.kinematics
    q = plant.joint_angles()
    f = np.array([0.0, 3.0])
    A = kin.closure_jacobian(q)[[0, 2, 3, 4]]
    JE = kin.forward_jacobian(q)
    c = -np.linalg.pinv(A.T) @ JE.T @ f
    assert np.linalg.eigvalsh(_load_hessian(kin, q[[0, 2]], c, f))[0] > 0.0
    db = np.array(plant.actuators.params.dead_band)
    plant.set_external_force(f)
    plant.set_motor_commands((c + np.sign(c) * db).tolist(), [True] * 4)
    for _ in range(1200):
        plant.step(0.001)
    q_end = plant.joint_angles()
    assert np.max(np.abs(plant.joint_velocities())) < 1e-3
    applied = plant.applied_torques()
    A_end = kin.closure_jacobian(q_end)[[0, 2, 3, 4]]
    residual = A_end.T @ applied + kin.forward_jacobian(q_end).T @ f
    assert np.max(np.abs(residual)) < 2e-5  # [N*m], against terms of ~0.1 N*m
    assert np.max(np.abs(kin.forward_jacobian(q_end).T @ f)) > 0.05
    np.testing.assert_allclose(applied, c, atol=2e-3)
    assert math.isfinite(plant.energy())
