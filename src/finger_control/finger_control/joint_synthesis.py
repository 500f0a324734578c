"""Scalar fast path of the joint-stiffness synthesis for the 1 kHz loop (seed 000, eqs 34-40).

:func:`finger_control.stiffness.synthesize_joint_stiffness` is the reference;
this module computes the same solution with closed-form 3x3 algebra on
Python floats (no array allocation), about an order of magnitude faster:

* ``A`` (3, 4) of eq 37 from the rows ``(a_i, b_i)`` of ``G`` (eq 30);
* right-hand side ``K_u + h(tau)`` with ``h = (tau.H_xx, tau.H_xy, tau.H_yy)``
  (eq 34 solved for the joint stiffnesses);
* eq 40: ``k40 = W^-1 A^T (A W^-1 A^T)^-1 (K_u + h)`` via the adjugate of the
  symmetric 3x3 ``M = A W^-1 A^T``;
* bounds: the solutions form the line ``k40 + t n`` along the null vector
  ``n`` of ``A`` (``n_j = (-1)^j det A_{-j}``); the admissible ``t`` of
  smallest magnitude (the W-nearest to ``k40``).

Whenever the fast path finds no admissible exact solution, or ``A`` is rank
deficient, it defers to the reference, which raises
:class:`~finger_control.errors.StiffnessInfeasibleError` with the nearest
achievable stiffness (or returns its bounded fit). Tests compare both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from finger_control.stiffness import synthesize_joint_stiffness

Quad = tuple[float, float, float, float]

#: Rank test of A, as in the reference: ||n|| > RANK_RTOL * ||A||_F^3.
RANK_RTOL = 1e-10


def _det3(c0: Sequence[float], c1: Sequence[float], c2: Sequence[float]) -> float:
    """Determinant of the 3x3 matrix with columns c0, c1, c2."""
    return (
        c0[0] * (c1[1] * c2[2] - c1[2] * c2[1])
        - c1[0] * (c0[1] * c2[2] - c0[2] * c2[1])
        + c2[0] * (c0[1] * c1[2] - c0[2] * c1[1])
    )


def fast_synthesize(
    G: Sequence[Sequence[float]],
    H: Sequence[Sequence[Sequence[float]]],
    K: tuple[float, float, float],
    tau: Sequence[float],
    *,
    weights: Sequence[float],
    k_min: float,
    k_max: float,
) -> Quad:
    """Joint stiffnesses realising ``K`` with the ``tau . H`` term, bounded.

    Args:
        G: actuated Jacobian rows (4 x 2) [rad/m] (nested sequences, e.g. ``G.tolist()``).
        H: actuated Hessian (4 x 2 x 2) [rad/m^2].
        K: desired (k_xx, k_xy, k_yy) [N/m]; the caller validated it (finite,
            positive definite).
        tau: torques the actuators apply at the pose (4) [N*m].
        weights: diagonal of W (4), > 0.
        k_min: lower bound of every joint stiffness [N*m/rad].
        k_max: upper bound [N*m/rad].

    Returns:
        k of joints 1, 3, 4, 5 [N*m/rad].

    Raises:
        StiffnessInfeasibleError: no admissible k realises K (from the reference).
    """
    cols = []
    r0, r1, r2 = K[0], K[1], K[2]
    a_norm2 = 0.0
    for i in range(4):
        a, b = G[i][0], G[i][1]
        c = (a * a, a * b, b * b)
        cols.append(c)
        a_norm2 += c[0] * c[0] + c[1] * c[1] + c[2] * c[2]
        hi = H[i]
        t = tau[i]
        r0 += t * hi[0][0]
        r1 += t * 0.5 * (hi[0][1] + hi[1][0])
        r2 += t * hi[1][1]
    c0, c1, c2, c3 = cols
    # Null vector of A: n_j = (-1)^j det(A without column j).
    n = (_det3(c1, c2, c3), -_det3(c0, c2, c3), _det3(c0, c1, c3), -_det3(c0, c1, c2))
    n_norm = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2] + n[3] * n[3])
    if not n_norm > RANK_RTOL * a_norm2**1.5:
        return _reference(G, H, K, tau, weights=weights, k_min=k_min, k_max=k_max)
    # M = A W^-1 A^T (symmetric 3x3).
    m00 = m01 = m02 = m11 = m12 = m22 = 0.0
    for i in range(4):
        c = cols[i]
        wi = 1.0 / weights[i]
        m00 += wi * c[0] * c[0]
        m01 += wi * c[0] * c[1]
        m02 += wi * c[0] * c[2]
        m11 += wi * c[1] * c[1]
        m12 += wi * c[1] * c[2]
        m22 += wi * c[2] * c[2]
    # Adjugate solve of M y = r.
    i00 = m11 * m22 - m12 * m12
    i01 = m02 * m12 - m01 * m22
    i02 = m01 * m12 - m02 * m11
    i11 = m00 * m22 - m02 * m02
    i12 = m01 * m02 - m00 * m12
    i22 = m00 * m11 - m01 * m01
    det = m00 * i00 + m01 * i01 + m02 * i02
    if det == 0.0 or not math.isfinite(det):
        return _reference(G, H, K, tau, weights=weights, k_min=k_min, k_max=k_max)
    y0 = (i00 * r0 + i01 * r1 + i02 * r2) / det
    y1 = (i01 * r0 + i11 * r1 + i12 * r2) / det
    y2 = (i02 * r0 + i12 * r1 + i22 * r2) / det
    k40 = [(c[0] * y0 + c[1] * y1 + c[2] * y2) / weights[i] for i, c in enumerate(cols)]
    # The admissible segment of the solution line k40 + t n (n normalised).
    t_lo, t_hi = -math.inf, math.inf
    for i in range(4):
        ni = n[i] / n_norm
        if abs(ni) < 1e-12:
            if not k_min <= k40[i] <= k_max:
                return _reference(G, H, K, tau, weights=weights, k_min=k_min, k_max=k_max)
            continue
        lo_t = (k_min - k40[i]) / ni
        hi_t = (k_max - k40[i]) / ni
        if lo_t > hi_t:
            lo_t, hi_t = hi_t, lo_t
        t_lo = max(t_lo, lo_t)
        t_hi = min(t_hi, hi_t)
    if not t_lo <= t_hi:
        return _reference(G, H, K, tau, weights=weights, k_min=k_min, k_max=k_max)
    tt = min(max(0.0, t_lo), t_hi)
    out = []
    for i in range(4):
        v = k40[i] + tt * n[i] / n_norm
        out.append(k_min if v < k_min else (k_max if v > k_max else v))
    return out[0], out[1], out[2], out[3]


def _reference(
    G: Sequence[Sequence[float]],
    H: Sequence[Sequence[Sequence[float]]],
    K: tuple[float, float, float],
    tau: Sequence[float],
    *,
    weights: Sequence[float],
    k_min: float,
    k_max: float,
) -> Quad:
    Km = np.array([[K[0], K[1]], [K[1], K[2]]])
    k = synthesize_joint_stiffness(
        np.asarray(G, dtype=float),
        np.asarray(H, dtype=float),
        Km,
        np.asarray(tau, dtype=float),
        np.asarray(weights, dtype=float),
        k_min,
        k_max,
    )
    return float(k[0]), float(k[1]), float(k[2]), float(k[3])
