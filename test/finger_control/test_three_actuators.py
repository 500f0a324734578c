"""Stiffness synthesis and prestress on three actuators, checked against finite differences."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from finger_control.errors import StiffnessInfeasibleError
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.stiffness import operational_stiffness
from finger_control.three_actuators import (
    bounded_fit_three,
    choose_signs_three,
    operational_stiffness_three,
    prestress_direction,
    prestress_three,
    reduced_hessian,
    reduced_jacobian,
    remaining_actuators,
    require_three,
    stiffness_map_three,
    synthesize_three,
)

CONFIG = Path(__file__).resolve().parents[2] / "config" / "finger.yaml"
K_WALL = np.diag([5000.0, 500.0])
WALL_TIPS = [(x, 0.090) for x in np.linspace(-0.035, -0.003, 5)]
FREE_TIPS = [(-0.010, 0.080), (-0.020, 0.085), (0.0, 0.075)]


@pytest.fixture(scope="module")
def finger() -> FiveBar:
    return FiveBar(FiveBarGeometry.from_params_file(CONFIG))


def _phi(finger: FiveBar, tip: np.ndarray) -> np.ndarray:
    return finger.inverse(tip)[list(ACTUATED_JOINTS)]


def test_remaining_actuators_and_bad_index() -> None:
    assert remaining_actuators(0) == (1, 2, 3)
    assert remaining_actuators(2) == (0, 1, 3)
    for bad in (-1, 4, True, 1.0):
        with pytest.raises(ValueError, match="index"):
            remaining_actuators(bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("out", range(4))
def test_reduced_jacobian_and_hessian_match_finite_differences(finger: FiveBar, out: int) -> None:
    """G3 = d phi_j/du and H3 = d^2 phi_j/du^2 of the three left, by central differences of the IK."""
    h = 1e-6
    idx = list(remaining_actuators(out))
    for tip in WALL_TIPS + FREE_TIPS:
        u = np.array(tip)
        q = finger.inverse(u)
        G3 = reduced_jacobian(finger.actuated_jacobian(q), out)
        H3 = reduced_hessian(finger.actuated_hessian(q), out)
        assert G3.shape == (3, 2) and H3.shape == (3, 2, 2)
        fd_g = np.zeros((3, 2))
        fd_h = np.zeros((3, 2, 2))
        for a in range(2):
            e = np.zeros(2)
            e[a] = h
            fd_g[:, a] = (_phi(finger, u + e)[idx] - _phi(finger, u - e)[idx]) / (2 * h)
            ga = reduced_jacobian(finger.actuated_jacobian(finger.inverse(u + e)), out)
            gb = reduced_jacobian(finger.actuated_jacobian(finger.inverse(u - e)), out)
            fd_h[:, :, a] = (ga - gb) / (2 * h)
        np.testing.assert_allclose(G3, fd_g, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(H3, fd_h, rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("out", range(4))
def test_eq34_on_three_is_the_hessian_of_three_preloaded_springs(finger: FiveBar, out: int) -> None:
    """K of eq 34 over three springs with tau = -dV/dphi equals d^2 V/du^2 (finite differences)."""
    rng = np.random.default_rng(out)
    idx = list(remaining_actuators(out))
    h = 4e-6
    for tip in WALL_TIPS + FREE_TIPS:
        u0 = np.array(tip)
        phi = _phi(finger, u0)[idx]
        k3 = rng.uniform(0.2, 5.0, 3)
        phi0 = phi + rng.uniform(-0.05, 0.05, 3)  # preloaded: the springs are not at rest

        def energy(u: np.ndarray, k3: np.ndarray = k3, phi0: np.ndarray = phi0) -> float:
            p = _phi(finger, u)[idx]
            return float(0.5 * np.sum(k3 * (p - phi0) ** 2))

        fd = np.zeros((2, 2))
        for a, b in itertools.product(range(2), repeat=2):
            ea, eb = np.eye(2)[a] * h, np.eye(2)[b] * h
            fd[a, b] = (
                energy(u0 + ea + eb) - energy(u0 + ea - eb) - energy(u0 - ea + eb) + energy(u0 - ea - eb)
            ) / (4 * h * h)
        q = finger.inverse(u0)
        G3 = reduced_jacobian(finger.actuated_jacobian(q), out)
        H3 = reduced_hessian(finger.actuated_hessian(q), out)
        tau3 = -k3 * (phi - phi0)
        K = operational_stiffness_three(G3, H3, k3, tau3)
        np.testing.assert_allclose(K, fd, rtol=2e-4, atol=0.05)
        # The same as eq 34 on four with the failed actuator's spring and torque zero.
        k4 = np.zeros(4)
        t4 = np.zeros(4)
        k4[idx], t4[idx] = k3, tau3
        q_g, q_h = finger.actuated_jacobian(q), finger.actuated_hessian(q)
        np.testing.assert_allclose(K, operational_stiffness(q_g, q_h, k4, t4), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("out", range(4))
def test_synthesis_on_three_realises_k_or_returns_the_nearest(finger: FiveBar, out: int) -> None:
    """Realisable: eq 34 of k (finite-difference energy Hessian) is K; else the bounded LSQ optimum."""
    h = 4e-6
    idx = list(remaining_actuators(out))
    seen = set()
    for tip in WALL_TIPS:
        u0 = np.array(tip)
        q = finger.inverse(u0)
        G, H = finger.actuated_jacobian(q), finger.actuated_hessian(q)
        tau = np.array([0.05, -0.04, 0.03, -0.02])
        syn = synthesize_three(G, H, K_WALL, tau, out, 0.1, 100.0)
        seen.add(syn.realisable)
        assert syn.k[out] == 0.0 and syn.out == out
        k3 = np.array(syn.k)[idx]
        assert np.all(k3 >= 0.1 - 1e-12) and np.all(k3 <= 100.0)
        # eq 34 of the returned k, by the finite-difference Hessian of preloaded springs with those torques
        phi = _phi(finger, u0)[idx]
        phi0 = phi + tau[idx] / k3

        def energy(u: np.ndarray, k3: np.ndarray = k3, phi0: np.ndarray = phi0) -> float:
            p = _phi(finger, u)[idx]
            return float(0.5 * np.sum(k3 * (p - phi0) ** 2))

        fd = np.zeros((2, 2))
        for a, b in itertools.product(range(2), repeat=2):
            ea, eb = np.eye(2)[a] * h, np.eye(2)[b] * h
            fd[a, b] = (
                energy(u0 + ea + eb) - energy(u0 + ea - eb) - energy(u0 - ea + eb) + energy(u0 - ea - eb)
            ) / (4 * h * h)
        np.testing.assert_allclose(np.array(syn.realised), fd, rtol=2e-4, atol=0.5)
        if syn.realisable:
            np.testing.assert_allclose(np.array(syn.realised), K_WALL, rtol=1e-9, atol=1e-6)
            assert syn.residual == 0.0
            assert syn.k_exact is not None
            np.testing.assert_allclose(syn.k, syn.k_exact, rtol=1e-12)
        else:
            assert syn.residual > 1.0
            assert syn.residual == pytest.approx(float(np.linalg.norm(np.array(syn.realised) - K_WALL)))
            # the optimum of the bounded fit, as scipy's bounded least squares finds it
            G3, H3 = reduced_jacobian(G, out), reduced_hessian(H, out)
            A3 = stiffness_map_three(G3)
            h3 = np.einsum("j,jab->ab", tau[idx], H3)
            rhs = np.array([K_WALL[0, 0] + h3[0, 0], h3[0, 1], K_WALL[1, 1] + h3[1, 1]])
            s = np.array([1.0, math.sqrt(2.0), 1.0])
            ref = lsq_linear(A3 * s[:, None], rhs * s, bounds=(0.1, 100.0), method="bvls").x
            ref_K = operational_stiffness_three(G3, H3, ref, tau[idx])
            assert syn.residual <= float(np.linalg.norm(ref_K - K_WALL)) + 1e-6
    if out == 1:
        assert seen == {False}  # joint 3 out: K_WALL nowhere realisable along the wall


def test_some_failures_keep_k_and_some_do_not(finger: FiveBar) -> None:
    """Along the wall, K_WALL survives joint 5 out everywhere and joint 3 out nowhere."""
    for tip in WALL_TIPS:
        q = finger.inverse(np.array(tip))
        G, H = finger.actuated_jacobian(q), finger.actuated_hessian(q)
        assert synthesize_three(G, H, K_WALL, np.zeros(4), 3, 0.1, 100.0).realisable
        assert not synthesize_three(G, H, K_WALL, np.zeros(4), 1, 0.1, 100.0).realisable
        with pytest.raises(StiffnessInfeasibleError, match="joint 3"):
            require_three(G, H, K_WALL, np.zeros(4), 1, 0.1, 100.0)


def test_synthesis_rejects_a_bad_request(finger: FiveBar) -> None:
    q = finger.inverse(np.array(WALL_TIPS[0]))
    G, H = finger.actuated_jacobian(q), finger.actuated_hessian(q)
    with pytest.raises(StiffnessInfeasibleError, match="positive definite"):
        synthesize_three(G, H, np.diag([500.0, -1.0]), np.zeros(4), 0)
    with pytest.raises(ValueError, match="k_min"):
        synthesize_three(G, H, K_WALL, np.zeros(4), 0, 2.0, 1.0)


def test_bounded_fit_is_the_optimum_on_random_problems() -> None:
    rng = np.random.default_rng(3)
    s = np.array([1.0, math.sqrt(2.0), 1.0])
    for _ in range(50):
        A = rng.normal(size=(3, 3)) * 100.0
        b = rng.normal(size=3) * 500.0
        k = np.array(bounded_fit_three(A, b, 0.1, 5.0))
        ref = lsq_linear(A * s[:, None], b * s, bounds=(0.1, 5.0), method="bvls").x
        assert np.all(k >= 0.1 - 1e-12) and np.all(k <= 5.0 + 1e-12)
        mine = float(np.sum(((A @ k - b) * s) ** 2))
        theirs = float(np.sum(((A @ ref - b) * s) ** 2))
        assert mine <= theirs * (1 + 1e-9) + 1e-9


@pytest.mark.parametrize("out", range(4))
def test_prestress_on_three_is_tip_force_free_signed_and_smallest(finger: FiveBar, out: int) -> None:
    idx = list(remaining_actuators(out))
    m = 0.03
    for tip in WALL_TIPS + FREE_TIPS:
        q = finger.inverse(np.array(tip))
        G = finger.actuated_jacobian(q)
        signs = choose_signs_three(G.tolist(), out)
        assert signs is not None
        tau0 = np.array(prestress_three(G.tolist(), out, signs, m))
        assert tau0[out] == 0.0
        np.testing.assert_allclose(G.T @ tau0, 0.0, atol=1e-12)  # no force at the tip
        t3 = tau0[idx]
        assert np.all(np.array(signs) * t3 >= m * (1 - 1e-12))
        assert min(abs(t3)) == pytest.approx(m)  # the smallest: one bound active
        # the closure rows (same column space) give the same prestress
        C = finger.closure_jacobian(q)[list(ACTUATED_JOINTS)]
        np.testing.assert_allclose(prestress_three(C.tolist(), out, signs, m), tau0, rtol=1e-9, atol=1e-12)
        # the opposite pattern is the negative; a mixed one does not exist on a line
        neg = (-signs[0], -signs[1], -signs[2])
        np.testing.assert_allclose(prestress_three(G.tolist(), out, neg, m), -tau0, atol=1e-15)
        mixed = (signs[0], -signs[1], signs[2])
        assert prestress_three(G.tolist(), out, mixed, m) is None


def test_prestress_direction_is_null_of_g3_transposed(finger: FiveBar) -> None:
    q = finger.inverse(np.array(FREE_TIPS[0]))
    G = finger.actuated_jacobian(q)
    for out in range(4):
        n = np.array(prestress_direction(G.tolist(), out))
        np.testing.assert_allclose(reduced_jacobian(G, out).T @ n, 0.0, atol=1e-9)
        assert np.linalg.norm(n) > 1.0


@pytest.mark.parametrize("out", range(4))
def test_flat_synthesis_equals_the_reference(finger: FiveBar, out: int) -> None:
    from finger_control.fivebar_scalar import ScalarFiveBar
    from finger_control.three_actuators import synthesize_three_flat

    kin = ScalarFiveBar(finger.geometry)
    tau = (0.05, -0.04, 0.03, -0.02)
    for tip in WALL_TIPS + FREE_TIPS:
        q = finger.inverse(np.array(tip))
        g, h = kin.derivatives(tuple(q.tolist()))
        k, ok = synthesize_three_flat(g, h, (5000.0, 0.0, 500.0), tau, out, 0.1, 100.0)
        ref = synthesize_three(
            finger.actuated_jacobian(q), finger.actuated_hessian(q), K_WALL, np.array(tau), out, 0.1, 100.0
        )
        assert ok == ref.realisable
        np.testing.assert_allclose(k, ref.k, rtol=1e-7, atol=1e-9)
