"""Resolution of the actuation redundancy (seed 001, section 7, eqs 11-12 and 7.2).

For the finger the independent coordinates are ``q2 = (theta1, theta3)`` and
the ``m = 4`` actuated joints are 1, 3, 4, 5, so seed 001's ``A`` (eq 11, the
actuated rows of the orthogonal complement F) is ``d(theta1, theta3, theta4,
theta5)/d(theta1, theta3)``, (4, 2) [rad/rad]: rows ``ACTUATED_JOINTS`` of
:meth:`FiveBar.closure_jacobian`. The controls ``c`` (4,) [N*m] are the
torques the actuators apply; they act on the motion only through the
generalised force ``A^T c`` (2,) [N*m], so ``c`` is fixed up to the
``rho = m - rank A = 2``-dimensional null space of ``A^T`` (prestress).

Statics: for a fingertip pushing on its surroundings with the force F (2,) [N,
base frame], ``A^T c = J_E^T F`` with ``J_E`` the forward Jacobian
d(x, y)/d(theta1, theta3) [m/rad]; equivalently ``G^T c = F`` with
``G = A J_E^-1`` the actuated Jacobian of :mod:`finger_control.kinematics`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def _finite(value: ArrayLike, name: str, ndim: int) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-dimensional, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def _weight_inverse(weights: ArrayLike | None, m: int) -> FloatArray:
    """M^-1 from a positive diagonal (m,) or a symmetric positive definite (m, m) weighting."""
    if weights is None:
        return np.eye(m)
    w = np.asarray(weights, dtype=float)
    if not np.all(np.isfinite(w)):
        raise ValueError("weights must be finite")
    if w.shape == (m,):
        if np.any(w <= 0.0):
            raise ValueError(f"weights must be positive, got {w.tolist()}")
        return np.diag(1.0 / w)
    if w.shape == (m, m):
        if not np.allclose(w, w.T, rtol=1e-12, atol=0.0):
            raise ValueError("weighting matrix M must be symmetric")
        try:
            chol = np.linalg.cholesky(w)
        except np.linalg.LinAlgError as err:
            raise ValueError("weighting matrix M must be positive definite") from err
        inv_chol = np.linalg.inv(chol)
        return inv_chol.T @ inv_chol
    raise ValueError(f"weights must have shape ({m},) or ({m}, {m}), got {w.shape}")


def weighted_right_pseudo_inverse(A: ArrayLike, weights: ArrayLike | None = None) -> FloatArray:
    """(A^T)^+_M = M^-1 A (A^T M^-1 A)^-1 (seed 001, after eq 12).

    A right inverse of ``A^T``: ``A^T (A^T)^+_M = I``; among all ``c`` with
    ``A^T c = phi`` it picks the one of least ``c^T M c``.

    Args:
        A: (m, delta) with full column rank, here (4, 2) [rad/rad] or [rad/m].
        weights: M as a positive diagonal (m,) or an SPD (m, m); ``None`` is I.

    Returns:
        (m, delta) [units of 1/A].

    Raises:
        ValueError: malformed input, or ``A`` is rank deficient.
    """
    a = _finite(A, "A", 2)
    m, delta = a.shape
    if m < delta:
        raise ValueError(f"A must have at least as many rows as columns, got shape {a.shape}")
    minv = _weight_inverse(weights, m)
    gram = a.T @ minv @ a
    if np.linalg.matrix_rank(gram) < delta:
        raise ValueError(
            "A is rank deficient: the actuation does not control every coordinate (singular pose)"
        )
    return np.asarray(minv @ a @ np.linalg.inv(gram), dtype=float)


def null_space_projector(A: ArrayLike, weights: ArrayLike | None = None) -> FloatArray:
    """N = I - (A^T)^+_M A^T (seed 001, eq 12), (m, m) dimensionless.

    A projector (``N @ N == N``) onto the null space of ``A^T``
    (``A^T N == 0``); with M = I it is the orthogonal one. Using the same M
    as the pseudo-inverse makes eq 12 the minimiser of ``(c - c0)^T M (c - c0)``.

    Raises:
        ValueError: as :func:`weighted_right_pseudo_inverse`.
    """
    a = _finite(A, "A", 2)
    pinv = weighted_right_pseudo_inverse(a, weights)
    return np.asarray(np.eye(a.shape[0]) - pinv @ a.T, dtype=float)


def null_space_basis(A: ArrayLike) -> FloatArray:
    """Orthonormal basis of the null space of ``A^T``, (m, m - rank A).

    Columns are the prestress directions: torques that produce no generalised force.

    Raises:
        ValueError: malformed input.
    """
    a = _finite(A, "A", 2)
    u, s, _ = np.linalg.svd(a, full_matrices=True)
    tol = max(a.shape) * np.finfo(float).eps * (float(s[0]) if s.size else 0.0)
    rank = int(np.sum(s > tol))
    return np.asarray(u[:, rank:], dtype=float)


def inverse_dynamics(
    A: ArrayLike,
    generalized_force: ArrayLike,
    weights: ArrayLike | None = None,
    prestress: ArrayLike | None = None,
) -> FloatArray:
    """Actuator controls of seed 001 eq 12: ``c = (A^T)^+_M phi + N c0``.

    ``phi`` is the generalised force the motion needs in the independent
    coordinates (the bracket of eq 12: inertia, Coriolis, potential and EE
    load terms, ``phi = G q2'' + C q2' + Q + J_E^T tau``) [N*m]; ``c0`` is the
    desired prestress. The result minimises ``(c - c0)^T M (c - c0)`` among
    all ``c`` with ``A^T c = phi``.

    Args:
        A: (m, delta) actuated part of the orthogonal complement (eq 11).
        generalized_force: phi, (delta,) [N*m].
        weights: M, positive diagonal (m,) or SPD (m, m); ``None`` is I.
        prestress: c0, (m,) [N*m]; ``None`` is zero.

    Returns:
        c, (m,) [N*m], the torques the actuators apply.

    Raises:
        ValueError: malformed input or a rank-deficient ``A``.
    """
    a = _finite(A, "A", 2)
    phi = _finite(generalized_force, "generalized_force", 1)
    m, delta = a.shape
    if phi.shape != (delta,):
        raise ValueError(f"generalized_force must have shape ({delta},), got {phi.shape}")
    pinv = weighted_right_pseudo_inverse(a, weights)
    c = pinv @ phi
    if prestress is not None:
        c0 = _finite(prestress, "prestress", 1)
        if c0.shape != (m,):
            raise ValueError(f"prestress must have shape ({m},), got {c0.shape}")
        c = c + (np.eye(m) - pinv @ a.T) @ c0
    return np.asarray(c, dtype=float)


def distribute_tip_force(
    A: ArrayLike,
    forward_jacobian: ArrayLike,
    force: ArrayLike,
    weights: ArrayLike | None = None,
    prestress: ArrayLike | None = None,
) -> FloatArray:
    """Static load distribution (seed 001, section 7.2) for a fingertip force.

    The actuator torques that make the fingertip push with ``force`` on its
    surroundings, ``A^T c = J_E^T F``, with the least ``c^T M c`` (plus the
    projected prestress ``N c0`` if given). A large weight spares a weak drive.

    Args:
        A: (4, 2) d(theta1, theta3, theta4, theta5)/d(theta1, theta3).
        forward_jacobian: J_E = d(x, y)/d(theta1, theta3), (2, 2) [m/rad].
        force: F, (2,) [N, base frame], the force the tip applies.
        weights: M (4,) or (4, 4); ``None`` is I.
        prestress: c0 (4,) [N*m]; ``None`` is zero.

    Returns:
        c, (4,) [N*m].

    Raises:
        ValueError: malformed input or a rank-deficient ``A``.
    """
    je = _finite(forward_jacobian, "forward_jacobian", 2)
    f = _finite(force, "force", 1)
    if je.shape != (2, 2) or f.shape != (2,):
        raise ValueError(f"forward_jacobian must be (2, 2) and force (2,), got {je.shape} and {f.shape}")
    return inverse_dynamics(A, je.T @ f, weights=weights, prestress=prestress)
