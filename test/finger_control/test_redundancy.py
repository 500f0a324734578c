"""Weighted pseudo-inverse, null-space projector and the inverse dynamics of seed 001 eq 12."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.redundancy import (
    distribute_tip_force,
    inverse_dynamics,
    null_space_basis,
    null_space_projector,
    weighted_right_pseudo_inverse,
)

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config" / "finger.yaml"


@pytest.fixture(scope="module")
def finger() -> FiveBar:
    return FiveBar(FiveBarGeometry.from_params_file(CONFIG))


@pytest.fixture(scope="module")
def pose(finger: FiveBar) -> np.ndarray:
    wall_y = 0.5 * (finger.geometry.l1 + finger.geometry.l2)
    for x in np.linspace(-0.05, 0.05, 41):
        for y in np.linspace(wall_y - 0.03, wall_y + 0.03, 13):
            try:
                q = finger.inverse((x, y))
            except ValueError:
                continue
            if finger.condition_number(q) < 5:
                return q
    raise AssertionError("no well-conditioned pose found")


def complement(finger: FiveBar, q: np.ndarray) -> np.ndarray:
    """Seed 001's A for the finger: actuated rows of the closure Jacobian, (4, 2)."""
    return finger.closure_jacobian(q)[list(ACTUATED_JOINTS)]


def random_weights(rng: np.random.Generator) -> np.ndarray:
    root = rng.normal(size=(4, 4))
    return root @ root.T + 4 * np.eye(4)


def test_pseudo_inverse_is_a_right_inverse_and_weighted_minimum(finger: FiveBar, pose: np.ndarray) -> None:
    A = complement(finger, pose)
    rng = np.random.default_rng(0)
    for weights in (None, rng.uniform(0.5, 3.0, 4), random_weights(rng)):
        P = weighted_right_pseudo_inverse(A, weights)
        assert P.shape == (4, 2)
        assert np.allclose(A.T @ P, np.eye(2), atol=1e-12)
        M = np.eye(4) if weights is None else (np.diag(weights) if np.ndim(weights) == 1 else weights)
        phi = rng.normal(size=2)
        c = P @ phi
        # any other solution of A^T c = phi costs more in the M-norm
        for z in null_space_basis(A).T:
            for s in (-0.3, 0.1, 0.7):
                other = c + s * z
                assert np.allclose(A.T @ other, phi)
                assert other @ M @ other >= c @ M @ c - 1e-12
    assert np.allclose(weighted_right_pseudo_inverse(A), np.linalg.pinv(A.T), atol=1e-10)


def test_null_space_projector_properties(finger: FiveBar, pose: np.ndarray) -> None:
    A = complement(finger, pose)
    rng = np.random.default_rng(1)
    for weights in (None, rng.uniform(0.5, 3.0, 4), random_weights(rng)):
        N = null_space_projector(A, weights)
        assert np.allclose(N @ N, N, atol=1e-12)
        assert np.allclose(A.T @ N, 0.0, atol=1e-12)
        assert np.linalg.matrix_rank(N) == 2  # rho = m - delta = 4 - 2
    N0 = null_space_projector(A)
    assert np.allclose(N0, N0.T, atol=1e-12)  # M = I: orthogonal projector
    B = null_space_basis(A)
    assert B.shape == (4, 2)
    assert np.allclose(B.T @ B, np.eye(2), atol=1e-12)
    assert np.allclose(A.T @ B, 0.0, atol=1e-12)


def test_inverse_dynamics_eq12_minimises_distance_to_prestress(finger: FiveBar, pose: np.ndarray) -> None:
    A = complement(finger, pose)
    rng = np.random.default_rng(2)
    weights = rng.uniform(0.5, 3.0, 4)
    M = np.diag(weights)
    phi = np.array([0.2, -0.1])  # [N*m]
    c0 = np.array([0.3, -0.2, 0.1, 0.4])  # [N*m]
    c = inverse_dynamics(A, phi, weights=weights, prestress=c0)
    assert np.allclose(A.T @ c, phi, atol=1e-12)
    # a direct constrained minimisation agrees
    result = minimize(
        lambda v: float((v - c0) @ M @ (v - c0)),
        np.zeros(4),
        constraints=[{"type": "eq", "fun": lambda v: A.T @ v - phi}],
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 500},
    )
    assert result.success
    assert np.allclose(c, result.x, atol=1e-6)
    # prestress alone produces no generalised force
    assert np.allclose(A.T @ inverse_dynamics(A, np.zeros(2), prestress=c0), 0.0, atol=1e-12)


def test_load_distribution_pushes_with_the_requested_force(finger: FiveBar, pose: np.ndarray) -> None:
    A = complement(finger, pose)
    J = finger.forward_jacobian(pose)
    G = finger.actuated_jacobian(pose)
    force = np.array([0.0, 3.0])  # [N] into the wall
    c = distribute_tip_force(A, J, force)
    assert np.allclose(G.T @ c, force, atol=1e-9)  # F = G^T c, the stiffness module's convention
    # a heavy weight spares a drive (seed 001, 7.2)
    spared = distribute_tip_force(A, J, force, weights=np.array([1.0, 1.0, 1.0, 100.0]))
    assert abs(spared[3]) < abs(c[3])
    assert np.allclose(G.T @ spared, force, atol=1e-9)
    # virtual work: c . dqa = F . du for any motion
    dqa = np.array([1e-3, -2e-3])
    assert math.isclose(float(c @ (A @ dqa)), float(force @ (J @ dqa)), rel_tol=1e-9)


@pytest.mark.parametrize(
    ("A", "weights", "match"),
    [
        (np.ones((4, 2)), None, "rank deficient"),
        (np.ones((1, 2)), None, "at least as many rows"),
        (np.ones(4), None, "2-dimensional"),
        (np.eye(4, 2), np.array([1.0, -1.0, 1.0, 1.0]), "positive"),
        (np.eye(4, 2), np.ones(3), "shape"),
        (
            np.eye(4, 2),
            np.array([[1.0, 2.0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]),
            "symmetric",
        ),
        (np.eye(4, 2), -np.eye(4), "positive definite"),
        (np.eye(4, 2) * math.nan, None, "finite"),
    ],
)
def test_bad_inputs_raise(A: np.ndarray, weights: np.ndarray | None, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        weighted_right_pseudo_inverse(A, weights)


def test_bad_dynamics_inputs_raise() -> None:
    A = np.eye(4, 2)
    with pytest.raises(ValueError, match="generalized_force"):
        inverse_dynamics(A, np.zeros(3))
    with pytest.raises(ValueError, match="prestress"):
        inverse_dynamics(A, np.zeros(2), prestress=np.zeros(3))
    with pytest.raises(ValueError, match="forward_jacobian"):
        distribute_tip_force(A, np.eye(3), np.zeros(2))
