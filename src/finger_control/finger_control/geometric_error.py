"""How a plant whose geometry differs from the model's receives the controls (seed 001, eqs 19-28).

The controller computes ``c`` with the model's ``A`` (4, 2) [rad/rad] (eq 11);
the plant turns it into the generalised force ``A_p^T c`` with its own
``A_p = A + dA`` (eq 22). For the finger the rows of the independent joints
1 and 3 are the identity in both, so ``dA`` has only the rows of joints 4, 5.

* ``S = dA^T (A^T)^+_M`` (2, 2) [-] (eq 28): the model's generalised force
  ``phi`` reaches the plant as ``(I + S) phi`` (``A_p^T (A^T)^+ = I + S``); the
  standard laws' PD feedback is distorted by it, eq 27;
* ``A_p^T N_{A^T}`` (2, 4) [-] (eq 24, 27): a prestress ``N c0`` the model
  makes force-free acts on the plant's motion (zero for a perfect model);
* ``N_{A_p^T} c`` (4,) [N*m]: the part of the commanded torques the plant
  equilibrates internally (antagonistic torques with no effect on the motion).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from finger_control.redundancy import null_space_projector, weighted_right_pseudo_inverse

FloatArray = NDArray[np.float64]


def actuation_error(A_model: ArrayLike, A_plant: ArrayLike, weights: ArrayLike | None = None) -> FloatArray:
    """``S = (A_p - A)^T (A^T)^+_M`` (2, 2) [-] (eq 28).

    Raises:
        ValueError: malformed or rank-deficient ``A_model``.
    """
    a = np.asarray(A_model, dtype=float)
    dA = np.asarray(A_plant, dtype=float) - a
    return np.asarray(dA.T @ weighted_right_pseudo_inverse(a, weights), dtype=float)


def prestress_leak(A_model: ArrayLike, A_plant: ArrayLike, weights: ArrayLike | None = None) -> FloatArray:
    """``A_p^T N_{A^T}`` (2, 4) [-]: the generalised force a model-force-free prestress makes (eq 27).

    Raises:
        ValueError: malformed or rank-deficient ``A_model``.
    """
    n = null_space_projector(A_model, weights)
    return np.asarray(np.asarray(A_plant, dtype=float).T @ n, dtype=float)


def internal_torques(A_plant: ArrayLike, torques: ArrayLike) -> FloatArray:
    """``N_{A_p^T} c`` (4,) [N*m]: the commanded torques' part in the plant's null space (orthogonal).

    Raises:
        ValueError: malformed or rank-deficient ``A_plant``.
    """
    return np.asarray(null_space_projector(A_plant) @ np.asarray(torques, dtype=float), dtype=float)
