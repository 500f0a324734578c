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
  smallest magnitude (the W-nearest to ``k40``); ``t = 0`` when ``k40`` is
  inside the bounds (the usual case, checked first).

:func:`synthesize_flat` is the per-cycle entry (flat ``G8`` / ``H12`` tuples
of :mod:`finger_control.fivebar_scalar`, every 3x3 product written out);
:func:`fast_synthesize` takes nested rows and calls it.

Whenever the fast path finds no admissible exact solution, or ``A`` is rank
deficient, it defers to the reference, which raises
:class:`~finger_control.errors.StiffnessInfeasibleError` with the nearest
achievable stiffness (or returns its bounded fit). Tests compare both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from finger_control.fivebar_scalar import G8, H12, hessian_planes, jacobian_rows
from finger_control.stiffness import synthesize_joint_stiffness

Quad = tuple[float, float, float, float]

#: Rank test of A, as in the reference: ||n|| > RANK_RTOL * ||A||_F^3.
RANK_RTOL = 1e-10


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
    g = (G[0][0], G[0][1], G[1][0], G[1][1], G[2][0], G[2][1], G[3][0], G[3][1])
    h0, h1, h2, h3 = H[0], H[1], H[2], H[3]
    h = (
        h0[0][0],
        0.5 * (h0[0][1] + h0[1][0]),
        h0[1][1],
        h1[0][0],
        0.5 * (h1[0][1] + h1[1][0]),
        h1[1][1],
        h2[0][0],
        0.5 * (h2[0][1] + h2[1][0]),
        h2[1][1],
        h3[0][0],
        0.5 * (h3[0][1] + h3[1][0]),
        h3[1][1],
    )
    w = (float(weights[0]), float(weights[1]), float(weights[2]), float(weights[3]))
    t = (float(tau[0]), float(tau[1]), float(tau[2]), float(tau[3]))
    return synthesize_flat(g, h, K, t, w, k_min, k_max)


def synthesize_flat(  # noqa: PLR0917 (closed-form scalar algebra, positional on purpose)
    g: G8,
    h: H12,
    K: tuple[float, float, float],
    tau: Quad,
    weights: Quad,
    k_min: float,
    k_max: float,
) -> Quad:
    """:func:`fast_synthesize` on the flat layouts of :mod:`finger_control.fivebar_scalar`.

    The per-cycle form: ``g`` is ``G8`` (eq 30 rows flattened) [rad/m], ``h``
    ``H12`` (eq 35 symmetric planes as (xx, xy, yy)) [rad/m^2], ``K`` (k_xx,
    k_xy, k_yy) [N/m], ``tau`` [N*m], ``weights`` the diagonal of W. Every
    3x3 quantity is written out (adjugate, generalised cross product), so a
    call is a few hundred float operations and no container but the result.

    Raises:
        StiffnessInfeasibleError: no admissible k realises K (from the reference).
    """
    a0, b0, a1, b1, a2, b2, a3, b3 = g
    t0, t1, t2, t3 = tau
    # Columns of A (eq 37): (a^2, a b, b^2) per joint.
    c00, c01, c02 = a0 * a0, a0 * b0, b0 * b0
    c10, c11, c12 = a1 * a1, a1 * b1, b1 * b1
    c20, c21, c22 = a2 * a2, a2 * b2, b2 * b2
    c30, c31, c32 = a3 * a3, a3 * b3, b3 * b3
    a_norm2 = (c00 * c00 + c01 * c01 + c02 * c02 + c10 * c10 + c11 * c11 + c12 * c12) + (
        c20 * c20 + c21 * c21 + c22 * c22 + c30 * c30 + c31 * c31 + c32 * c32
    )
    # Right-hand side K_u + h(tau) (eq 34 solved for k).
    r0 = K[0] + t0 * h[0] + t1 * h[3] + t2 * h[6] + t3 * h[9]
    r1 = K[1] + t0 * h[1] + t1 * h[4] + t2 * h[7] + t3 * h[10]
    r2 = K[2] + t0 * h[2] + t1 * h[5] + t2 * h[8] + t3 * h[11]
    # Null vector of A: n_j = (-1)^j det(A without column j); 2x2 minors of rows 1, 2 shared.
    m12_01 = c01 * c12 - c02 * c11
    m12_02 = c01 * c22 - c02 * c21
    m12_03 = c01 * c32 - c02 * c31
    m12_12 = c11 * c22 - c12 * c21
    m12_13 = c11 * c32 - c12 * c31
    m12_23 = c21 * c32 - c22 * c31
    n0 = c10 * m12_23 - c20 * m12_13 + c30 * m12_12
    n1 = -(c00 * m12_23 - c20 * m12_03 + c30 * m12_02)
    n2 = c00 * m12_13 - c10 * m12_03 + c30 * m12_01
    n3 = -(c00 * m12_12 - c10 * m12_02 + c20 * m12_01)
    n_norm = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    if not n_norm > RANK_RTOL * a_norm2**1.5:
        return _reference_flat(g, h, K, tau, weights, k_min, k_max)
    # M = A W^-1 A^T (symmetric 3x3). Equal weights W = w I (the usual case): k40 = A^T (A A^T)^-1 r
    # whatever w, so M = A A^T and no division (the same floats as w = 1 gives).
    equal = weights[0] == weights[1] == weights[2] == weights[3]
    if equal:
        m00 = c00 * c00 + c10 * c10 + c20 * c20 + c30 * c30
        m01 = c00 * c01 + c10 * c11 + c20 * c21 + c30 * c31
        m02 = c00 * c02 + c10 * c12 + c20 * c22 + c30 * c32
        m11 = c01 * c01 + c11 * c11 + c21 * c21 + c31 * c31
        m12 = c01 * c02 + c11 * c12 + c21 * c22 + c31 * c32
        m22 = c02 * c02 + c12 * c12 + c22 * c22 + c32 * c32
    else:
        w0, w1, w2, w3 = 1.0 / weights[0], 1.0 / weights[1], 1.0 / weights[2], 1.0 / weights[3]
        m00 = w0 * c00 * c00 + w1 * c10 * c10 + w2 * c20 * c20 + w3 * c30 * c30
        m01 = w0 * c00 * c01 + w1 * c10 * c11 + w2 * c20 * c21 + w3 * c30 * c31
        m02 = w0 * c00 * c02 + w1 * c10 * c12 + w2 * c20 * c22 + w3 * c30 * c32
        m11 = w0 * c01 * c01 + w1 * c11 * c11 + w2 * c21 * c21 + w3 * c31 * c31
        m12 = w0 * c01 * c02 + w1 * c11 * c12 + w2 * c21 * c22 + w3 * c31 * c32
        m22 = w0 * c02 * c02 + w1 * c12 * c12 + w2 * c22 * c22 + w3 * c32 * c32
    # Adjugate solve of M y = r.
    i00 = m11 * m22 - m12 * m12
    i01 = m02 * m12 - m01 * m22
    i02 = m01 * m12 - m02 * m11
    i11 = m00 * m22 - m02 * m02
    i12 = m01 * m02 - m00 * m12
    i22 = m00 * m11 - m01 * m01
    det = m00 * i00 + m01 * i01 + m02 * i02
    if det == 0.0 or not math.isfinite(det):
        return _reference_flat(g, h, K, tau, weights, k_min, k_max)
    y0 = (i00 * r0 + i01 * r1 + i02 * r2) / det
    y1 = (i01 * r0 + i11 * r1 + i12 * r2) / det
    y2 = (i02 * r0 + i12 * r1 + i22 * r2) / det
    # eq 40: k40 = W^-1 A^T y.
    k0 = c00 * y0 + c01 * y1 + c02 * y2
    k1 = c10 * y0 + c11 * y1 + c12 * y2
    k2 = c20 * y0 + c21 * y1 + c22 * y2
    k3 = c30 * y0 + c31 * y1 + c32 * y2
    if not equal:
        k0, k1, k2, k3 = k0 / weights[0], k1 / weights[1], k2 / weights[2], k3 / weights[3]
    # Fast exit: k40 itself admissible (t = 0 is the admissible t of smallest magnitude).
    if k_min <= k0 <= k_max and k_min <= k1 <= k_max and k_min <= k2 <= k_max and k_min <= k3 <= k_max:
        return k0, k1, k2, k3
    u0, u1, u2, u3 = n0 / n_norm, n1 / n_norm, n2 / n_norm, n3 / n_norm
    # The admissible segment of the solution line k40 + t n (n normalised).
    t_lo, t_hi = -math.inf, math.inf
    if not abs(u0) < 1e-12:
        lo_t, hi_t = (k_min - k0) / u0, (k_max - k0) / u0
        if lo_t > hi_t:
            lo_t, hi_t = hi_t, lo_t
        t_lo = lo_t if lo_t > t_lo else t_lo
        t_hi = hi_t if hi_t < t_hi else t_hi
    elif not k_min <= k0 <= k_max:
        return _reference_flat(g, h, K, tau, weights, k_min, k_max)
    if not abs(u1) < 1e-12:
        lo_t, hi_t = (k_min - k1) / u1, (k_max - k1) / u1
        if lo_t > hi_t:
            lo_t, hi_t = hi_t, lo_t
        t_lo = lo_t if lo_t > t_lo else t_lo
        t_hi = hi_t if hi_t < t_hi else t_hi
    elif not k_min <= k1 <= k_max:
        return _reference_flat(g, h, K, tau, weights, k_min, k_max)
    if not abs(u2) < 1e-12:
        lo_t, hi_t = (k_min - k2) / u2, (k_max - k2) / u2
        if lo_t > hi_t:
            lo_t, hi_t = hi_t, lo_t
        t_lo = lo_t if lo_t > t_lo else t_lo
        t_hi = hi_t if hi_t < t_hi else t_hi
    elif not k_min <= k2 <= k_max:
        return _reference_flat(g, h, K, tau, weights, k_min, k_max)
    if not abs(u3) < 1e-12:
        lo_t, hi_t = (k_min - k3) / u3, (k_max - k3) / u3
        if lo_t > hi_t:
            lo_t, hi_t = hi_t, lo_t
        t_lo = lo_t if lo_t > t_lo else t_lo
        t_hi = hi_t if hi_t < t_hi else t_hi
    elif not k_min <= k3 <= k_max:
        return _reference_flat(g, h, K, tau, weights, k_min, k_max)
    if not t_lo <= t_hi:
        return _reference_flat(g, h, K, tau, weights, k_min, k_max)
    tt = t_lo if t_lo > 0.0 else 0.0
    tt = t_hi if tt > t_hi else tt
    v0 = k0 + tt * n0 / n_norm
    v1 = k1 + tt * n1 / n_norm
    v2 = k2 + tt * n2 / n_norm
    v3 = k3 + tt * n3 / n_norm
    return (
        k_min if v0 < k_min else (k_max if v0 > k_max else v0),
        k_min if v1 < k_min else (k_max if v1 > k_max else v1),
        k_min if v2 < k_min else (k_max if v2 > k_max else v2),
        k_min if v3 < k_min else (k_max if v3 > k_max else v3),
    )


def _reference_flat(  # noqa: PLR0917 (private helper)
    g: G8, h: H12, K: tuple[float, float, float], tau: Quad, weights: Quad, k_min: float, k_max: float
) -> Quad:
    return _reference(jacobian_rows(g), hessian_planes(h), K, tau, weights=weights, k_min=k_min, k_max=k_max)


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
