"""Weighted distribution of the springs' tip load among the four drives (seed 001 section 7.2, eq 12).

The four joint springs of the joint-based law make the fingertip apply
``F = G^T tau_s`` (eq 28 of seed 000; ``tau_s`` the spring torques [N*m],
``G`` the actuated Jacobian [rad/m]). Four drives for two force components
leave the torques free along the two-dimensional null space of ``G^T``
(seed 001 section 7.1); the springs' own torques are one choice. Section 7.2
allocates the load by a positive diagonal weighting ``M``: the lower a
drive's capability, the higher its weight.

Here the torques sent for the tip force are eq 12 without dynamics terms,

    c = (G^T)^+_M F + N_M c0,   (G^T)^+_M = M^-1 G (G^T M^-1 G)^-1,
    N_M = I - (G^T)^+_M G^T,

with ``M = diag(w) / min(w)`` (the weights relative to the lightest drive)
and the preferred torques ``c0 = M^-1 tau_s``: ``c`` minimises
``(c - c0)^T M (c - c0)`` among all ``c`` with ``G^T c = F``. Written out,

    c = c0 + M^-1 G (G^T M^-1 G)^-1 G^T (tau_s - c0).

Properties (``test_load_distribution.py``):

* equal weights give ``M = I``, ``c0 = tau_s`` and ``c = tau_s`` exactly
  (the controller skips the computation then: the springs' torques bit for bit);
* ``G^T c = G^T tau_s``: the tip force is the springs' one;
* a drive whose weight grows towards infinity is asked for a torque towards
  0; the others take its share (least ``sum_i w_i (c_i - c0_i)^2``);
* ``c - tau_s`` lies in the null space of ``G^T`` at *every* pose, so, like
  the prestress (:mod:`finger_control.prestress`), it adds no tip force and
  no tip stiffness: eq 34 holds with the spring torques.

Only the column space of ``G`` enters, so the controller passes the actuated
rows ``C`` of the closure Jacobian at the measured pose (``G = C J^-1``,
the same rows the prestress uses).

Units: N*m (torques), rad/m or rad/rad (G or C, their scale cancels);
actuator order joints 1, 3, 4, 5.
"""

from __future__ import annotations

import math

Quad = tuple[float, float, float, float]
G8 = tuple[float, float, float, float, float, float, float, float]


def inverse_relative_weights(weights: Quad) -> Quad | None:
    """The diagonal of ``M^-1 = min(w) / w`` [1], or None when all weights are equal (``M = I``).

    Raises:
        ValueError: a weight is not finite and positive.
    """
    if not all(math.isfinite(w) and w > 0.0 for w in weights):
        raise ValueError(f"load distribution weights must be finite and > 0, got {list(weights)}")
    lo = min(weights)
    if all(w == lo for w in weights):
        return None
    w0, w1, w2, w3 = weights
    return lo / w0, lo / w1, lo / w2, lo / w3


def distribute(g: G8, tau_s: Quad, inv_w: Quad) -> Quad:
    """Eq 12 (section 7.2): the torques making the tip force ``G^T tau_s`` with weights ``M``.

    Args:
        g: the actuated Jacobian rows, flat ``(g1x, g1y, g3x, g3y, g4x, g4y, g5x, g5y)``
            (``G`` [rad/m], or any 4x2 matrix with its column space, e.g. the closure rows ``C``).
        tau_s: the spring torques, joints 1, 3, 4, 5 [N*m].
        inv_w: the diagonal of ``M^-1`` (:func:`inverse_relative_weights`) [1].

    Returns:
        ``c`` (joints 1, 3, 4, 5) [N*m]; ``tau_s`` itself when ``G^T M^-1 G`` is singular.
    """
    a0, b0, a1, b1, a2, b2, a3, b3 = g
    v0, v1, v2, v3 = inv_w
    t0, t1, t2, t3 = tau_s
    c0, c1, c2, c3 = v0 * t0, v1 * t1, v2 * t2, v3 * t3
    d0, d1, d2, d3 = t0 - c0, t1 - c1, t2 - c2, t3 - c3
    rx = a0 * d0 + a1 * d1 + a2 * d2 + a3 * d3
    ry = b0 * d0 + b1 * d1 + b2 * d2 + b3 * d3
    s00 = v0 * a0 * a0 + v1 * a1 * a1 + v2 * a2 * a2 + v3 * a3 * a3
    s01 = v0 * a0 * b0 + v1 * a1 * b1 + v2 * a2 * b2 + v3 * a3 * b3
    s11 = v0 * b0 * b0 + v1 * b1 * b1 + v2 * b2 * b2 + v3 * b3 * b3
    det = s00 * s11 - s01 * s01
    if not det > 1e-12 * s00 * s11:  # also catches NaN
        return tau_s
    lx = (s11 * rx - s01 * ry) / det
    ly = (s00 * ry - s01 * rx) / det
    return (
        c0 + v0 * (a0 * lx + b0 * ly),
        c1 + v1 * (a1 * lx + b1 * ly),
        c2 + v2 * (a2 * lx + b2 * ly),
        c3 + v3 * (a3 * lx + b3 * ly),
    )
