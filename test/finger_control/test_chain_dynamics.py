"""The controller's closed-chain model (finger_control.chain_dynamics): eq 7's terms against
finite differences, energy, the simulator's dynamics, and the control laws' generalised forces."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from finger_control.chain_dynamics import ChainModel, ClosedChainDynamics
from finger_control.dynamics_laws import DynamicsLaw, control_torques
from finger_control.geometric_error import actuation_error, internal_torques, prestress_leak
from finger_control.kinematics import FiveBar, FiveBarGeometry
from finger_control.params_file import load_params
from finger_control.redundancy import null_space_basis, weighted_right_pseudo_inverse
from finger_control.stability import PlantModel, StabilityError, reduced_inertia

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config"
FINGER = FiveBar(FiveBarGeometry.from_params_file(CONFIG / "finger.yaml"))
#: In-plane gravity for the tests (the default finger plane is horizontal: no gravity term).
GRAVITY_IN_PLANE = (0.0, 9.81)


def sim_params(**changes: Any) -> dict[str, Any]:
    params = load_params([CONFIG / "finger.yaml", CONFIG / "hardware.yaml", CONFIG / "sim.yaml"], "sim")
    params.update(changes)
    return params


def model(gravity: tuple[float, float] = (0.0, 0.0), friction: bool = False) -> ClosedChainDynamics:
    base = ChainModel.from_params(sim_params(), friction=friction)
    return ClosedChainDynamics(FINGER, replace(base, gravity=gravity))


def poses() -> list[np.ndarray]:
    return [FINGER.inverse((x, y)) for x in np.linspace(-0.035, 0.005, 4) for y in (0.075, 0.085, 0.095)]


def q2_of(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], q[2]])


def g_at(dyn: ClosedChainDynamics, q2: np.ndarray) -> np.ndarray:
    return dyn.terms(q2, np.zeros(2)).G


RATES = (np.array([1.3, -0.7]), np.array([-2.0, 0.4]), np.array([0.0, 3.0]))


def test_model_reads_the_config() -> None:
    m = ChainModel.from_config(CONFIG)
    plant = PlantModel.from_config(CONFIG)
    assert m.links == plant.links
    assert m.gravity == (0.0, 0.0)  # config/sim.yaml: gravity along -z, out of the plane
    assert m.joint_viscous == plant.joint_viscous
    drive = tuple(a + b for a, b in zip(plant.speed_droop, plant.rotor_viscous, strict=True))
    assert m.drive_viscous == pytest.approx(drive)
    assert ChainModel.from_config(CONFIG, friction=False).drive_viscous == (0.0,) * 4
    with pytest.raises(StabilityError, match="gravity"):
        ChainModel.from_params({k: v for k, v in sim_params().items() if k != "gravity"})


def test_mass_matrix_is_the_stability_mirror_and_positive_definite() -> None:
    dyn = model()
    for q in poses():
        G = dyn.terms_at(q, np.zeros(2)).G
        np.testing.assert_allclose(G, reduced_inertia(FINGER, dyn.model.links, q), rtol=1e-12, atol=1e-16)
        assert np.all(np.linalg.eigvalsh(G) > 0.0)


def test_complement_rate_matches_finite_differences_of_f() -> None:
    dyn = model()
    h = 1e-6
    for q in poses():
        q2 = q2_of(q)
        for w in RATES:
            terms = dyn.terms(q2, w)
            fp = dyn.terms(q2 + h * w, w).F
            fm = dyn.terms(q2 - h * w, w).F
            np.testing.assert_allclose(terms.F_dot, (fp - fm) / (2 * h), rtol=1e-6, atol=1e-7)


def test_coriolis_matches_the_lagrangian_of_the_reduced_mass_matrix() -> None:
    """Cb q2' = (dGb/dt) q2' - 1/2 d(q2'^T Gb q2')/dq2, both derivatives by central differences."""
    dyn = model()
    h = 1e-6
    for q in poses():
        q2 = q2_of(q)
        dG = [(g_at(dyn, q2 + h * e) - g_at(dyn, q2 - h * e)) / (2 * h) for e in np.eye(2)]
        for w in RATES:
            terms = dyn.terms(q2, w)
            Gdot = dG[0] * w[0] + dG[1] * w[1]
            expected = Gdot @ w - 0.5 * np.array([w @ dG[0] @ w, w @ dG[1] @ w])
            scale = np.abs(Gdot @ w).max()
            np.testing.assert_allclose(terms.C @ w, expected, rtol=1e-5, atol=1e-6 * scale)
            # The factorisation makes Gb' - 2 Cb skew-symmetric.
            skew = Gdot - 2.0 * terms.C
            np.testing.assert_allclose(skew, -skew.T, atol=1e-6 * np.abs(Gdot).max())


def test_gravity_term_is_the_gradient_of_the_potential() -> None:
    dyn = model(gravity=GRAVITY_IN_PLANE)
    h = 1e-6
    checked = 0
    for q in poses():
        q2 = q2_of(q)
        grad = np.array(
            [
                (dyn.potential(FINGER.forward(q2 + h * e)) - dyn.potential(FINGER.forward(q2 - h * e)))
                / (2 * h)
                for e in np.eye(2)
            ]
        )
        Q = dyn.terms(q2, np.zeros(2)).Q
        np.testing.assert_allclose(Q, grad, rtol=1e-6, atol=1e-9)
        assert np.abs(Q).max() > 1e-3  # gravity does act in this plane
        checked += 1
    assert checked == 12
    assert np.all(model().terms_at(poses()[0], np.zeros(2)).Q == 0.0)


def test_terms_match_the_simulator_dynamics() -> None:
    """The mirror against finger_sim.dynamics: G, and the simulator's b = -(Cb q2' + Qb) with
    in-plane gravity and viscous joint friction (no Coulomb friction, no joint stops)."""
    from finger_sim.dynamics import FiveBarDynamics, FiveBarTerms, RigidBodyParams

    g = FINGER.geometry
    params = sim_params(gravity=[GRAVITY_IN_PLANE[0], GRAVITY_IN_PLANE[1], 0.0])
    params["friction.coulomb"] = [0.0] * 5
    rb = replace(
        RigidBodyParams.from_params(params, (g.left_elbow, g.right_elbow, g.coupler)), stop_stiffness=0.0
    )
    sim = FiveBarDynamics(FINGER, rb)
    ours = ClosedChainDynamics(FINGER, replace(ChainModel.from_params(params), drive_viscous=(0.0,) * 4))
    checked = 0
    for q in poses():
        for w in RATES:
            st = sim.evaluate(float(q[0]), float(q[2]), float(w[0]), float(w[1]), FiveBarTerms())
            terms = ours.terms(q2_of(q), w)
            np.testing.assert_allclose(terms.G, [[st.g11, st.g13], [st.g13, st.g33]], rtol=1e-10, atol=1e-16)
            np.testing.assert_allclose(-(terms.C @ w + terms.Q), [st.b1, st.b3], rtol=1e-9, atol=1e-12)
            checked += 1
    assert checked == 36


def test_power_balance_of_the_model() -> None:
    """d(T + V)/dt = q2'^T (A^T c - Cb q2' - Qb + Gb' ...) reduces to q2'^T A^T c without friction:
    with c = 0 the model's accelerations conserve T + V (checked over one step by central differences)."""
    dyn = model(gravity=GRAVITY_IN_PLANE)
    h = 1e-5
    for q in poses()[:4]:
        q2, w = q2_of(q), RATES[0]
        terms = dyn.terms(q2, w)
        acc = np.linalg.solve(terms.G, -(terms.C @ w + terms.Q))

        def energy(t: float, q2: np.ndarray = q2, w: np.ndarray = w, acc: np.ndarray = acc) -> float:
            qq = FINGER.forward(q2 + w * t + 0.5 * acc * t * t)
            return dyn.kinetic_energy(qq, w + acc * t) + dyn.potential(qq)

        rate = (energy(h) - energy(-h)) / (2 * h)
        assert abs(rate) < 1e-6 * (abs(w @ terms.C @ w) + abs(w @ terms.Q) + 1e-9) + 1e-9


def _law_inputs() -> tuple[np.ndarray, ...]:
    return (
        np.array([0.01, -0.02]),  # e
        np.array([0.3, 0.1]),  # e'
        np.array([1.0, -0.5]),  # q2'_d
        np.array([4.0, 2.0]),  # q2''_d
    )


@pytest.mark.parametrize("law", list(DynamicsLaw))
def test_laws_generalized_force_on_the_nominal_model(law: DynamicsLaw) -> None:
    """On a perfect model, eqs 17 and 29 (18 and 30) make the same generalised force A^T c."""
    dyn = model(gravity=GRAVITY_IN_PLANE, friction=True)
    e, ed, wd, ad = _law_inputs()
    kp, kd = (np.array([2.0, 3.0]), np.array([0.05, 0.04])) if not law.computed_torque else (
        np.array([900.0, 800.0]),
        np.array([60.0, 50.0]),
    )
    c0 = np.array([0.1, -0.2, 0.05, 0.3])
    for q in poses()[::3]:
        terms = dyn.terms(q2_of(q), wd + ed)
        out = control_torques(
            law, terms, e, ed, desired_rates=wd, desired_accelerations=ad, kp=kp, kd=kd,
            weights=[1.0, 2.0, 1.0, 3.0], prestress=c0,
        )
        pd = np.diag(kd) @ ed + np.diag(kp) @ e
        if law.computed_torque:
            expected = terms.G @ (ad - pd) + terms.C @ terms.rates + terms.Q
        else:
            expected = terms.G @ ad + terms.C @ wd + terms.Q - pd
        np.testing.assert_allclose(terms.A.T @ out.torques, expected, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(out.torques, out.feedforward + out.feedback, atol=1e-12)
        np.testing.assert_allclose(terms.A.T @ out.feedback, out.generalized_feedback, atol=1e-12)
        if law.amended:
            assert out.feedback[2] == 0.0 and out.feedback[3] == 0.0


def test_perturbed_plant_sees_s_in_the_standard_laws_only() -> None:
    """A plant with another A: the standard feedback arrives as (I + S) fb (eq 27), the amended as fb
    (eq 31)."""
    dyn = model(friction=True)
    g = FINGER.geometry
    plant = FiveBar(replace(g, base3=(g.base3[0] + 0.065 * 0.05, g.base3[1])))
    e, ed, wd, ad = _law_inputs()
    c0 = 0.2 * null_space_basis(dyn.terms(q2_of(poses()[4]), wd).A)[:, 0]
    for q in poses()[3:9]:
        q2 = q2_of(q)
        terms = dyn.terms(q2, wd + ed)
        A_p = plant.closure_jacobian(plant.forward(q2))[[0, 2, 3, 4]]
        np.testing.assert_allclose(A_p[:2], np.eye(2), atol=1e-15)
        S = actuation_error(terms.A, A_p)
        assert np.linalg.norm(S, 2) > 1e-3
        np.testing.assert_allclose(A_p.T @ weighted_right_pseudo_inverse(terms.A), np.eye(2) + S, atol=1e-12)
        leak = prestress_leak(terms.A, A_p)
        np.testing.assert_allclose(prestress_leak(terms.A, terms.A), 0.0, atol=1e-12)
        for law in (DynamicsLaw.AUGMENTED_PD, DynamicsLaw.AMENDED_PD):
            out = control_torques(
                law, terms, e, ed, desired_rates=wd, desired_accelerations=ad, kp=[2.0, 3.0],
                kd=[0.05, 0.04], prestress=c0,
            )
            ff = terms.inverse_dynamics(ad, wd)
            fb = out.generalized_feedback
            fb_plant = (np.eye(2) + S) @ fb if law is DynamicsLaw.AUGMENTED_PD else fb
            expected = (np.eye(2) + S) @ ff + fb_plant + leak @ c0
            np.testing.assert_allclose(A_p.T @ out.torques, expected, rtol=1e-9, atol=1e-12)
            inner = internal_torques(A_p, out.torques)
            np.testing.assert_allclose(A_p.T @ inner, 0.0, atol=1e-12)
    np.testing.assert_allclose(actuation_error(terms.A, terms.A), 0.0, atol=1e-15)
