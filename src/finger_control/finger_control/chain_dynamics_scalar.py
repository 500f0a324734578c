"""Scalar closed forms of eq 7 and eq 12 for the ``dynamics`` scheme's control cycle (seed 001).

The same mathematics as :class:`finger_control.chain_dynamics.ClosedChainDynamics`
(eq 7: ``Gb``, ``Cb``, ``Qb``, ``A``) and
:func:`finger_control.redundancy.inverse_dynamics` (eq 12: the weighted right
pseudo-inverse ``(A^T)^+_M`` and the null-space projector ``N``), which stay
the reference (arrays, validation, the analyses of ``bench/bench_dynamics.py``),
written for the per-cycle path: arguments and results are Python floats and
flat tuples, no numpy array is made, nothing is validated, logged or parsed.
How:

* the closure rates ``dPhi/dtheta1, dPhi/dtheta3, dpsi/dtheta1,
  dpsi/dtheta3`` = ``(p1, p3, s1, s3)`` (eqs 13-18) [rad/rad] fix
  ``F = [(1, 0), (p1, p3), (0, 1), (s1, s3)]`` (eq 4) and
  ``A = [(1, 0), (0, 1), (s1, s3 - 1), (p1 - s1, p3 - s3)]`` (eq 11); the
  ten sines and cosines of one cycle are shared by them, by ``F'`` and by the
  tree's mass matrix;
* ``Gb = F^T M F`` (2 x 2) expanded by hand over the block-diagonal ``M``
  (the zeros of ``F`` and ``M`` skipped), ``Cb = F^T (C F + M F')`` likewise
  with ``F'``'s two non-zero rows, ``Qb`` as ``F^T dV/da`` (skipped when the
  in-plane gravity is zero, where it is exactly zero) plus the viscous
  ``sum_i b_i (r_i . q2') r_i`` over the five closure-Jacobian rows ``r_i``
  (joint and drive friction of the same row added once);
* eq 12 as ``c = c0 + M^-1 A H^-1 (phi - A^T c0)``, ``H = A^T M^-1 A``
  (2 x 2, inverted by its determinant): with ``N = I - (A^T)^+_M A^T`` that is
  ``(A^T)^+_M phi + N c0``; ``M`` diagonal (``load_distribution.weights``),
  taken as ``M^-1`` = ``iw``. ``H`` is positive definite for positive
  weights (its first two rows of ``A`` are the identity), so no rank test is
  needed.

The results equal the reference's to rounding (summation order differs):
``test/finger_control/test_chain_dynamics_scalar.py`` checks them, and the
whole per-cycle law against its numpy form, to 1e-9 relative over random
poses, rates, models, weights and prestress.

The pose must be one :meth:`finger_control.fivebar_scalar.ScalarFiveBar.forward`
(or the estimator) returned: it passed the condition check there and is not
checked again.

Units: SI; angles [rad], rates [rad/s], torques [N*m]; actuator order joints 1, 3, 4, 5.
"""

from __future__ import annotations

import math

from finger_control.chain_dynamics import ClosedChainDynamics

Q5 = tuple[float, float, float, float, float]
Quad = tuple[float, float, float, float]
#: ``(p1, p3, s1, s3, G11, G12, G22, C11, C12, C21, C22, Q1, Q3)``: the closure rates
#: [rad/rad], ``Gb`` [kg*m^2], ``Cb`` [kg*m^2/s] row by row, ``Qb`` [N*m].
Terms13 = tuple[float, float, float, float, float, float, float, float, float, float, float, float, float]

_sin = math.sin
_cos = math.cos


class ScalarChainDynamics:
    """Eq 7 of the five-bar in (theta1, theta3) on floats, with the constants of ``dynamics``.

    Args:
        dynamics: the reference model (nominal geometry, mass properties, gravity, friction).
    """

    __slots__ = ("_g", "_gravity", "_k")

    def __init__(self, dynamics: ClosedChainDynamics) -> None:
        geo = dynamics.finger.geometry
        model = dynamics.model
        d = geo.l2 - geo.l5
        L1, L2, L3, L4 = model.links
        bj = model.joint_viscous
        bd = model.drive_viscous
        k2x, k2y = dynamics._k2
        k4x, k4y = dynamics._k4
        #: l1, l3, l4, d [m]; m11, m22, m33, m44 [kg*m^2]; k2x, k2y, k4x, k4y [kg*m^2];
        #: the viscous coefficients of closure-Jacobian rows 0..4 [N*m*s/rad] (joint + drive).
        self._k: tuple[float, ...] = (
            geo.l1,
            geo.l3,
            geo.l4,
            d,
            dynamics._m11,
            dynamics._m22,
            dynamics._m33,
            dynamics._m44,
            k2x,
            k2y,
            k4x,
            k4y,
            bj[0] + bd[0],
            bj[1],
            bj[2] + bd[1],
            bj[3] + bd[2],
            bj[4] + bd[3],
        )
        gx, gy = model.gravity
        self._gravity = gx != 0.0 or gy != 0.0
        #: gx, gy [m/s^2]; per absolute angle a1..a4 the first mass moment (x, y) it carries [kg*m].
        self._g: tuple[float, ...] = (
            gx,
            gy,
            L1.mass * L1.com_x + L2.mass * geo.l1,
            L1.mass * L1.com_y,
            L2.mass * L2.com_x,
            L2.mass * L2.com_y,
            L3.mass * L3.com_x + L4.mass * geo.l3,
            L3.mass * L3.com_y,
            L4.mass * L4.com_x,
            L4.mass * L4.com_y,
        )

    def terms(self, q: Q5, w1: float, w3: float, wf1: float, wf3: float) -> Terms13:
        """Eq 7's terms at the closed pose ``q`` (theta1..theta5) [rad] (see :data:`Terms13`).

        Args:
            q: the pose [rad].
            w1: theta1' [rad/s] (Cb's rates).
            w3: theta3' [rad/s].
            wf1: theta1' the viscous part of Qb is evaluated at [rad/s]
                (:meth:`ClosedChainDynamics.terms_at` ``friction_rates``).
            wf3: theta3' likewise [rad/s].
        """
        k = self._k
        l1, l3, l4, d = k[0], k[1], k[2], k[3]
        m11, m22, m33, m44 = k[4], k[5], k[6], k[7]
        t1, t2, t3, t4, t5 = q
        a2 = t1 + t2
        a4 = t3 + t4
        st2, ct2 = _sin(t2), _cos(t2)
        st4, ct4 = _sin(t4), _cos(t4)
        s5, c5 = _sin(t5), _cos(t5)
        s41, c41 = _sin(a4 - t1), _cos(a4 - t1)
        s32, c32 = _sin(t3 - a2), _cos(t3 - a2)
        ds5 = d * s5
        l4s5 = l4 * s5
        # closure rates (eqs 13-18): F rows 2 and 4
        p1 = l1 * s41 / ds5
        p3 = -l3 * st4 / ds5
        s1 = l1 * st2 / l4s5
        s3 = l3 * s32 / l4s5
        # the tree's mass matrix (blocks [[m11, m12], [m12, m22]], [[m33, m34], [m34, m44]])
        k2x, k2y, k4x, k4y = k[8], k[9], k[10], k[11]
        m12 = k2x * ct2 - k2y * st2
        m34 = k4x * ct4 - k4y * st4
        k2p = -k2x * st2 - k2y * ct2  # dm12/db2
        k4p = -k4x * st4 - k4y * ct4
        # Gb = F^T M F
        g11 = m11 + 2.0 * m12 * p1 + m22 * p1 * p1 + m44 * s1 * s1
        g12 = m12 * p3 + m22 * p1 * p3 + m34 * s1 + m44 * s1 * s3
        g22 = m22 * p3 * p3 + m33 + 2.0 * m34 * s3 + m44 * s3 * s3
        # absolute rates a' = F q2' and F' (rows 2, 4; rows 1, 3 are zero)
        wa2 = p1 * w1 + p3 * w3
        wa4 = s1 * w1 + s3 * w3
        csr = c5 * (wa2 - wa4)
        inv_s2 = 1.0 / (s5 * s5)
        pd1 = l1 / d * (c41 * (wa4 - w1) * s5 - s41 * csr) * inv_s2
        pd3 = l3 / d * (ct4 * (w3 - wa4) * s5 + st4 * csr) * inv_s2
        sd1 = l1 / l4 * (ct2 * (wa2 - w1) * s5 - st2 * csr) * inv_s2
        sd3 = l3 / l4 * (c32 * (w3 - wa2) * s5 - s32 * csr) * inv_s2
        # Y = Ct F + M F' (4 x 2), Cb = F^T Y
        y11 = k2p * wa2 * p1 + m12 * pd1
        y21 = -k2p * w1 + m22 * pd1
        y31 = k4p * wa4 * s1 + m34 * sd1
        y41 = m44 * sd1
        y12 = k2p * wa2 * p3 + m12 * pd3
        y22 = m22 * pd3
        y32 = k4p * wa4 * s3 + m34 * sd3
        y42 = -k4p * w3 + m44 * sd3
        c11 = y11 + p1 * y21 + s1 * y41
        c12 = y12 + p1 * y22 + s1 * y42
        c21 = p3 * y21 + y31 + s3 * y41
        c22 = p3 * y22 + y32 + s3 * y42
        # Qb: viscous over the closure-Jacobian rows r0..r4, then gravity
        r1x, r1y = p1 - 1.0, p3
        r3x, r3y = s1, s3 - 1.0
        r4x, r4y = p1 - s1, p3 - s3
        v1 = k[13] * (r1x * wf1 + r1y * wf3)
        v3 = k[15] * (r3x * wf1 + r3y * wf3)
        v4 = k[16] * (r4x * wf1 + r4y * wf3)
        q1 = k[12] * wf1 + v1 * r1x + v3 * r3x + v4 * r4x
        q3 = k[14] * wf3 + v1 * r1y + v3 * r3y + v4 * r4y
        if self._gravity:
            g = self._g
            gx, gy = g[0], g[1]
            sa1, ca1 = _sin(t1), _cos(t1)
            sa2, ca2 = _sin(a2), _cos(a2)
            sa3, ca3 = _sin(t3), _cos(t3)
            sa4, ca4 = _sin(a4), _cos(a4)
            # dV/da_i = gx (s mx + c my) - gy (c mx - s my), (mx, my) the moment angle a_i carries
            v_1 = gx * (sa1 * g[2] + ca1 * g[3]) - gy * (ca1 * g[2] - sa1 * g[3])
            v_2 = gx * (sa2 * g[4] + ca2 * g[5]) - gy * (ca2 * g[4] - sa2 * g[5])
            v_3 = gx * (sa3 * g[6] + ca3 * g[7]) - gy * (ca3 * g[6] - sa3 * g[7])
            v_4 = gx * (sa4 * g[8] + ca4 * g[9]) - gy * (ca4 * g[8] - sa4 * g[9])
            q1 += v_1 + p1 * v_2 + s1 * v_4
            q3 += p3 * v_2 + v_3 + s3 * v_4
        return p1, p3, s1, s3, g11, g12, g22, c11, c12, c21, c22, q1, q3


def distribute(  # noqa: PLR0917 (closed-form scalar algebra, positional on purpose)
    p1: float,
    p3: float,
    s1: float,
    s3: float,
    phi1: float,
    phi3: float,
    iw: Quad,
    c0: Quad | None,
) -> Quad:
    """Eq 12, ``c = (A^T)^+_M phi + N c0`` [N*m], with ``A`` from the closure rates.

    Args:
        p1: dPhi/dtheta1 [rad/rad] (``Terms13[0]``).
        p3: dPhi/dtheta3 [rad/rad].
        s1: dpsi/dtheta1 [rad/rad].
        s3: dpsi/dtheta3 [rad/rad].
        phi1: the generalised force on theta1 [N*m].
        phi3: the generalised force on theta3 [N*m].
        iw: ``M^-1``, the inverse load weights of joints 1, 3, 4, 5 (positive) [1].
        c0: the prestress [N*m], or None for zero.

    Returns:
        The torques of joints 1, 3, 4, 5 [N*m].
    """
    a2x, a2y = s1, s3 - 1.0
    a3x, a3y = p1 - s1, p3 - s3
    i0, i1, i2, i3 = iw
    if c0 is not None:  # c = c0 + P (phi - A^T c0): (A^T)^+_M phi + N c0 with N = I - P A^T
        phi1 -= c0[0] + a2x * c0[2] + a3x * c0[3]
        phi3 -= c0[1] + a2y * c0[2] + a3y * c0[3]
    h11 = i0 + i2 * a2x * a2x + i3 * a3x * a3x
    h12 = i2 * a2x * a2y + i3 * a3x * a3y
    h22 = i1 + i2 * a2y * a2y + i3 * a3y * a3y
    det = h11 * h22 - h12 * h12
    x1 = (h22 * phi1 - h12 * phi3) / det
    x3 = (h11 * phi3 - h12 * phi1) / det
    u0 = i0 * x1
    u1 = i1 * x3
    u2 = i2 * (a2x * x1 + a2y * x3)
    u3 = i3 * (a3x * x1 + a3y * x3)
    if c0 is None:
        return u0, u1, u2, u3
    return c0[0] + u0, c0[1] + u1, c0[2] + u2, c0[3] + u3
