"""mu' and mu'' of seed 001 section 3 for the redundantly actuated finger."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.manipulability import manipulability, manipulability_from_complement

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config" / "finger.yaml"


def test_measures_match_their_definition_over_the_workspace() -> None:
    finger = FiveBar(FiveBarGeometry.from_params_file(CONFIG))
    reach = finger.geometry.l1 + finger.geometry.l2
    checked = 0
    for x in np.linspace(-reach, reach, 25):
        for y in np.linspace(-reach, reach, 25):
            try:
                q = finger.inverse((x, y))
            except ValueError:
                continue
            A = finger.closure_jacobian(q)[list(ACTUATED_JOINTS)]
            J = finger.forward_jacobian(q)
            W = np.linalg.inv(J).T @ A.T @ A @ np.linalg.inv(J)
            measures = manipulability_from_complement(A, J)
            assert math.isclose(measures.mu_prime, np.linalg.det(W), rel_tol=1e-8)
            assert math.isclose(measures.mu_double_prime, 1.0 / np.linalg.cond(W), rel_tol=1e-8)
            # A J^-1 is the actuated Jacobian G
            direct = manipulability(finger.actuated_jacobian(q))
            assert math.isclose(direct.mu_prime, measures.mu_prime, rel_tol=1e-8)
            assert 0.0 < direct.mu_double_prime <= 1.0
            checked += 1
    assert checked > 50


def test_isotropic_and_singular_cases() -> None:
    iso = manipulability(np.vstack([np.eye(2), np.eye(2)]) * 10.0)
    assert math.isclose(iso.mu_double_prime, 1.0)
    assert math.isclose(iso.mu_prime, 200.0**2)  # G^T G = 200 I
    flat = manipulability(np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]]))
    assert flat.mu_prime == 0.0 and flat.mu_double_prime == 0.0
    assert manipulability(np.zeros((4, 2))) == (0.0, 0.0)


def test_redundant_drive_improves_manipulability() -> None:
    """Adding drives (rows) never lowers mu' (seed 001 section 3: redundancy removes singularities)."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        G = rng.normal(size=(4, 2))
        assert manipulability(G).mu_prime >= manipulability(G[:2]).mu_prime - 1e-12


@pytest.mark.parametrize("G", [np.zeros((4, 3)), np.zeros(4), np.full((4, 2), math.nan)])
def test_bad_input_raises(G: np.ndarray) -> None:
    with pytest.raises(ValueError):
        manipulability(G)


def test_singular_forward_jacobian_raises() -> None:
    with pytest.raises(ValueError, match="singular"):
        manipulability_from_complement(np.eye(4, 2), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="forward_jacobian"):
        manipulability_from_complement(np.eye(4, 2), np.zeros((3, 2)))
