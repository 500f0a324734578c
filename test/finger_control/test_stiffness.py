"""Eq 34 against the energy Hessian of preloaded joint springs, and the synthesis of eq 40."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from finger_control.errors import FingerKinematicsError, StiffnessInfeasibleError
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.stiffness import (
    null_vector,
    operational_stiffness,
    preload_term,
    stiffness_map,
    synthesize_joint_stiffness,
)

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config" / "finger.yaml"
K_WALL = np.diag([5000.0, 500.0])


@pytest.fixture(scope="module")
def finger() -> FiveBar:
    return FiveBar(FiveBarGeometry.from_params_file(CONFIG))


def sample_tips(finger: FiveBar, count: int, seed: int = 1) -> list[np.ndarray]:
    """Reachable tips of the working mode with a comfortable condition number."""
    rng = np.random.default_rng(seed)
    reach = finger.geometry.l1 + finger.geometry.l2
    tips: list[np.ndarray] = []
    while len(tips) < count:
        tip = rng.uniform(-reach, reach, 2)
        try:
            q = finger.inverse(tip)
        except FingerKinematicsError:
            continue
        if finger.condition_number(q) < 0.5 * finger.geometry.max_condition:
            tips.append(tip)
    return tips


def actuated(finger: FiveBar, tip: np.ndarray) -> np.ndarray:
    return finger.inverse(tip)[list(ACTUATED_JOINTS)]


# --------------------------------------------------------- eq 34, the sign


def test_eq34_is_the_hessian_of_the_spring_energy(finger: FiveBar) -> None:
    """Preloaded springs: K of eq 34 with tau = -dV/dphi equals d^2 V/du^2 by finite differences."""
    rng = np.random.default_rng(7)
    h = 4e-6
    for tip in sample_tips(finger, 25):
        k = rng.uniform(0.5, 20.0, 4)  # [N*m/rad]
        phi0 = actuated(finger, tip) + rng.uniform(-0.3, 0.3, 4)  # rest angles away from the pose

        def energy(u: np.ndarray, k: np.ndarray = k, phi0: np.ndarray = phi0) -> float:
            return float(0.5 * np.sum(k * (actuated(finger, u) - phi0) ** 2))

        q = finger.inverse(tip)
        tau = -k * (q[list(ACTUATED_JOINTS)] - phi0)  # the torque the springs (actuators) apply
        K = operational_stiffness(finger.actuated_jacobian(q), finger.actuated_hessian(q), k, tau)
        hess = np.zeros((2, 2))
        for i in range(2):
            for j in range(2):
                ei = np.eye(2)[i] * h
                ej = np.eye(2)[j] * h
                hess[i, j] = (
                    energy(tip + ei + ej)
                    - energy(tip + ei - ej)
                    - energy(tip - ei + ej)
                    + energy(tip - ei - ej)
                ) / (4 * h * h)
        assert np.allclose(K, hess, rtol=1e-4, atol=1e-4 * np.abs(hess).max()), (tip, K, hess)
        # and the preload term matters: dropping it (or flipping its sign) breaks the identity
        assert not np.allclose(K + 2 * preload_term(finger.actuated_hessian(q), tau), hess, rtol=1e-3)
        # the tip force the springs produce is G^T tau = -dV/du
        grad = np.array([(energy(tip + e) - energy(tip - e)) / (2 * h) for e in np.eye(2) * h])
        assert np.allclose(
            finger.actuated_jacobian(q).T @ tau, -grad, rtol=1e-4, atol=1e-5 * np.abs(grad).max()
        )


def test_operational_stiffness_without_preload_is_congruence() -> None:
    G = np.array([[10.0, -3.0], [2.0, 7.0], [-5.0, 1.0], [4.0, 4.0]])
    k = np.array([1.0, 2.0, 3.0, 4.0])
    H = np.ones((4, 2, 2))
    assert np.allclose(operational_stiffness(G, H, k, np.zeros(4)), G.T @ np.diag(k) @ G)
    # eq 36-37: the vector form is A k
    K = operational_stiffness(G, H, k, np.zeros(4))
    assert np.allclose(stiffness_map(G) @ k, [K[0, 0], K[0, 1], K[1, 1]])


@pytest.mark.parametrize(
    ("G", "H", "k", "tau"),
    [
        (np.zeros((3, 2)), np.zeros((4, 2, 2)), np.ones(4), np.zeros(4)),
        (np.zeros((4, 2)), np.zeros((4, 2)), np.ones(4), np.zeros(4)),
        (np.zeros((4, 2)), np.zeros((4, 2, 2)), np.ones(3), np.zeros(4)),
        (np.zeros((4, 2)), np.zeros((4, 2, 2)), np.ones(4), np.array([0.0, 0.0, math.nan, 0.0])),
    ],
)
def test_operational_stiffness_rejects_bad_shapes(
    G: np.ndarray, H: np.ndarray, k: np.ndarray, tau: np.ndarray
) -> None:
    with pytest.raises(ValueError):
        operational_stiffness(G, H, k, tau)


# --------------------------------------------------------------- synthesis


def test_null_vector_spans_the_kernel() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        A = rng.normal(size=(3, 4))
        n = null_vector(A)
        assert np.linalg.norm(n) > 0
        assert np.allclose(A @ n, 0.0, atol=1e-12 * np.linalg.norm(n) * np.abs(A).max())
    assert np.allclose(null_vector(np.ones((3, 4))), 0.0)


def test_synthesis_identity_with_and_without_bounds(finger: FiveBar) -> None:
    rng = np.random.default_rng(11)
    for tip in sample_tips(finger, 30, seed=4):
        q = finger.inverse(tip)
        G, H = finger.actuated_jacobian(q), finger.actuated_hessian(q)
        tau = rng.uniform(-0.1, 0.1, 4)
        root = rng.normal(size=(2, 2))
        K_desired = root @ root.T * 800 + np.eye(2) * 200
        k40 = synthesize_joint_stiffness(G, H, K_desired, tau)
        assert np.allclose(operational_stiffness(G, H, k40, tau), K_desired, rtol=1e-8, atol=1e-6)
        # eq 40 closed form with unit weights
        A = stiffness_map(G)
        rhs = np.array([K_desired[0, 0], K_desired[0, 1], K_desired[1, 1]]) + np.array(
            [preload_term(H, tau)[0, 0], preload_term(H, tau)[0, 1], preload_term(H, tau)[1, 1]]
        )
        assert np.allclose(k40, A.T @ np.linalg.solve(A @ A.T, rhs), rtol=1e-9, atol=1e-9)
        weights = rng.uniform(0.5, 5.0, 4)
        kw = synthesize_joint_stiffness(G, H, K_desired, tau, weights=weights)
        W_inv = np.diag(1 / weights)
        assert np.allclose(kw, W_inv @ A.T @ np.linalg.solve(A @ W_inv @ A.T, rhs), rtol=1e-9, atol=1e-9)
        assert np.allclose(operational_stiffness(G, H, kw, tau), K_desired, rtol=1e-8, atol=1e-6)
        try:
            kb = synthesize_joint_stiffness(G, H, K_desired, tau, k_min=0.1, k_max=500.0)
        except StiffnessInfeasibleError as err:
            # then the whole solution line misses the box: check that claim
            n = null_vector(A)
            ts = np.linspace(-1e6, 1e6, 200001) / max(np.linalg.norm(n), 1e-300)
            line = k40[None, :] + ts[:, None] * n[None, :]
            assert not np.any(np.all((line >= 0.1) & (line <= 500.0), axis=1))
            assert err.residual > 0
            continue
        assert np.all(kb >= 0.1 - 1e-12) and np.all(kb <= 500.0 + 1e-12)
        assert np.allclose(operational_stiffness(G, H, kb, tau), K_desired, rtol=1e-8, atol=1e-6)
        if np.all(k40 >= 0.1) and np.all(k40 <= 500.0):
            assert np.allclose(kb, k40)


def line_max_min(k40: np.ndarray, n: np.ndarray) -> tuple[float, float]:
    """max over t of min_i (k40 + t n)_i, and the t that attains it (breakpoints of a concave function)."""
    best, best_t = -math.inf, 0.0
    for i in range(4):
        for j in range(i + 1, 4):
            if n[i] != n[j]:
                t = (k40[j] - k40[i]) / (n[i] - n[j])
                value = float(np.min(k40 + t * n))
                if value > best:
                    best, best_t = value, t
    return best, best_t


def test_bounded_solution_is_closest_to_eq40_on_the_line(finger: FiveBar) -> None:
    """With an active lower bound the solution is the admissible point of the line nearest eq 40."""
    tested = 0
    for tip in sample_tips(finger, 40, seed=9):
        q = finger.inverse(tip)
        G, H = finger.actuated_jacobian(q), finger.actuated_hessian(q)
        tau = np.zeros(4)
        k40 = synthesize_joint_stiffness(G, H, K_WALL, tau)
        n = null_vector(stiffness_map(G))
        n /= np.linalg.norm(n)
        best, _ = line_max_min(k40, n)
        if best <= float(np.min(k40)) + 1e-6:
            continue
        lo = 0.5 * (float(np.min(k40)) + best)  # above eq 40's smallest entry, below what the line reaches
        kb = synthesize_joint_stiffness(G, H, K_WALL, tau, k_min=lo)
        assert np.all(kb >= lo - 1e-9)
        t_b = float(n @ (kb - k40))
        assert np.allclose(kb, k40 + t_b * n, rtol=1e-9, atol=1e-9)
        assert abs(t_b) > 0
        for t in np.linspace(-abs(t_b), abs(t_b), 41)[1:-1]:
            assert np.min(k40 + t * n) < lo  # no admissible point nearer eq 40
        # just beyond the line's reach, the bound is infeasible
        with pytest.raises(StiffnessInfeasibleError, match="no joint stiffness"):
            synthesize_joint_stiffness(G, H, K_WALL, tau, k_min=best + 1e-3 * abs(best) + 1e-6)
        tested += 1
    assert tested >= 3


@settings(max_examples=60, deadline=None)
@given(
    st.floats(100.0, 8000.0),
    st.floats(-0.9, 0.9),
    st.floats(100.0, 8000.0),
    st.lists(st.floats(-0.2, 0.2), min_size=4, max_size=4),
)
def test_synthesis_identity_property(kxx: float, rho: float, kyy: float, tau_list: list[float]) -> None:
    finger = FiveBar(FiveBarGeometry.from_params_file(CONFIG))
    q = finger.inverse(sample_tips(finger, 1, seed=2)[0])
    G, H = finger.actuated_jacobian(q), finger.actuated_hessian(q)
    kxy = rho * math.sqrt(kxx * kyy)
    K_desired = np.array([[kxx, kxy], [kxy, kyy]])
    tau = np.array(tau_list)
    k = synthesize_joint_stiffness(G, H, K_desired, tau)
    assert np.allclose(operational_stiffness(G, H, k, tau), K_desired, rtol=1e-8, atol=1e-6)


# ------------------------------------------------------------ error paths


@pytest.fixture
def pose(finger: FiveBar) -> tuple[np.ndarray, np.ndarray]:
    q = finger.inverse(sample_tips(finger, 1, seed=5)[0])
    return finger.actuated_jacobian(q), finger.actuated_hessian(q)


@pytest.mark.parametrize(
    ("K_desired", "match"),
    [
        (np.array([[5000.0, 10.0], [0.0, 500.0]]), "not symmetric"),
        (np.array([[5000.0, 0.0], [0.0, -500.0]]), "not positive definite"),
        (np.array([[100.0, 200.0], [200.0, 100.0]]), "not positive definite"),
        (np.zeros((2, 2)), "not positive definite"),
        (np.array([[math.nan, 0.0], [0.0, 500.0]]), "not finite"),
        (np.array([[math.inf, 0.0], [0.0, 500.0]]), "not finite"),
    ],
)
def test_malformed_requests_raise(
    pose: tuple[np.ndarray, np.ndarray], K_desired: np.ndarray, match: str
) -> None:
    G, H = pose
    with pytest.raises(StiffnessInfeasibleError, match=match) as info:
        synthesize_joint_stiffness(G, H, K_desired, np.zeros(4))
    err = info.value
    assert isinstance(err, ValueError)
    assert np.asarray(err.nearest).shape == (2, 2)
    assert np.all(np.isfinite(np.asarray(err.nearest)))
    assert err.residual >= 0
    assert "nearest achievable K" in str(err) and "residual" in str(err)
    if match == "not symmetric":
        assert np.allclose(err.nearest, 0.5 * (K_desired + K_desired.T))
        assert math.isclose(err.residual, float(np.linalg.norm(K_desired - err.nearest)))
    if match == "not positive definite":
        assert np.all(np.linalg.eigvalsh(err.nearest) > 0)


def test_infeasible_bounds_report_nearest_and_residual(pose: tuple[np.ndarray, np.ndarray]) -> None:
    G, H = pose
    tau = np.zeros(4)
    k_max = 1e-3  # far too soft to give 5000 N/m
    with pytest.raises(StiffnessInfeasibleError, match="no joint stiffness") as info:
        synthesize_joint_stiffness(G, H, K_WALL, tau, k_min=0.0, k_max=k_max)
    err = info.value
    nearest = np.asarray(err.nearest)
    assert math.isclose(err.residual, float(np.linalg.norm(nearest - K_WALL)), rel_tol=1e-9)
    assert err.residual > 1000.0
    # "nearest" is realised by an admissible k: no admissible corner does better
    best_corner = min(
        float(np.linalg.norm(operational_stiffness(G, H, np.array(c, dtype=float) * k_max, tau) - K_WALL))
        for c in np.ndindex(2, 2, 2, 2)
    )
    assert err.residual <= best_corner + 1e-9


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"weights": np.array([1.0, -1.0, 1.0, 1.0])}, "weights must be positive"),
        ({"weights": np.ones(3)}, "weights"),
        ({"k_min": 5.0, "k_max": 1.0}, "k_min must not exceed k_max"),
        ({"k_min": np.ones(3)}, "k_min"),
    ],
)
def test_bad_synthesis_arguments(
    pose: tuple[np.ndarray, np.ndarray], kwargs: dict[str, object], match: str
) -> None:
    G, H = pose
    with pytest.raises(ValueError, match=match):
        synthesize_joint_stiffness(G, H, K_WALL, np.zeros(4), **kwargs)  # type: ignore[arg-type]


def test_rank_deficient_map_is_handled() -> None:
    """Two joints with parallel rows: A has rank 2, eq 40 has no inverse; realisable requests still solve."""
    G = np.array([[1.0, 0.0], [2.0, 0.0], [0.0, 1.0], [0.0, 3.0]]) * 20.0
    H = np.zeros((4, 2, 2))
    K_diag = np.diag([4000.0, 900.0])
    k = synthesize_joint_stiffness(G, H, K_diag, np.zeros(4), k_min=0.0)
    assert np.all(k >= 0)
    assert np.allclose(operational_stiffness(G, H, k, np.zeros(4)), K_diag, rtol=1e-8)
    with pytest.raises(StiffnessInfeasibleError, match="no joint stiffness"):
        synthesize_joint_stiffness(G, H, np.array([[4000.0, 100.0], [100.0, 900.0]]), np.zeros(4))
