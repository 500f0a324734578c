"""Manipulability of the redundantly actuated finger (seed 001, section 3).

The actuator velocities follow the fingertip velocity V through
``qa' = A J_E^-1 V`` (``A`` the actuated rows of the orthogonal complement,
``J_E`` the forward Jacobian d(x, y)/d(theta1, theta3)); for the finger
``A J_E^-1`` is exactly the actuated Jacobian ``G = d(theta1, theta3, theta4,
theta5)/d(x, y)`` (4, 2) [rad/m] of eq 30 of seed 000. With
``W = J_E^-T A^T A J_E^-1 = G^T G`` (2, 2) [rad^2/m^2]:

* ``mu' = det W`` [rad^4/m^4]: large when the tip velocity is transmitted to
  the drives with a large gain in every direction;
* ``mu'' = 1 / cond W`` (dimensionless, in (0, 1]): 1 when isotropic.

Both vanish at a singularity of the redundant actuation.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike


class Manipulability(NamedTuple):
    """mu' [rad^4/m^4] and mu'' (dimensionless) of seed 001 section 3."""

    mu_prime: float
    mu_double_prime: float


def _gram(G: ArrayLike) -> tuple[float, float, float]:
    g = np.asarray(G, dtype=float)
    if g.ndim != 2 or g.shape[1] != 2:
        raise ValueError(f"G must have shape (m, 2), got {g.shape}")
    if not np.all(np.isfinite(g)):
        raise ValueError("G must be finite")
    a, b = g[:, 0], g[:, 1]
    return float(a @ a), float(a @ b), float(b @ b)


def manipulability(G: ArrayLike) -> Manipulability:
    """mu' and mu'' from the actuated Jacobian ``G = A J_E^-1``, (m, 2) [rad/m].

    Raises:
        ValueError: G is not a finite (m, 2) array.
    """
    w11, w12, w22 = _gram(G)
    det = w11 * w22 - w12 * w12
    half_trace = 0.5 * (w11 + w22)
    disc = math.sqrt(max(half_trace * half_trace - det, 0.0))
    lam_max = half_trace + disc
    lam_min = det / lam_max if lam_max > 0.0 else 0.0
    inv_cond = lam_min / lam_max if lam_max > 0.0 else 0.0
    return Manipulability(mu_prime=max(det, 0.0), mu_double_prime=max(inv_cond, 0.0))


def manipulability_from_complement(A: ArrayLike, forward_jacobian: ArrayLike) -> Manipulability:
    """mu' and mu'' from seed 001's ``A`` (m, 2) and ``J_E`` (2, 2) [m/rad].

    Raises:
        ValueError: malformed input or a singular ``J_E``.
    """
    a = np.asarray(A, dtype=float)
    je = np.asarray(forward_jacobian, dtype=float)
    if je.shape != (2, 2) or not np.all(np.isfinite(je)):
        raise ValueError(f"forward_jacobian must be a finite (2, 2) array, got shape {je.shape}")
    det = je[0, 0] * je[1, 1] - je[0, 1] * je[1, 0]
    if det == 0.0:
        raise ValueError("forward_jacobian is singular")
    inv = np.array([[je[1, 1], -je[0, 1]], [-je[1, 0], je[0, 0]]]) / det
    return manipulability(a @ inv)
