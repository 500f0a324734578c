"""Scalar closed-form kinematics of the five-bar finger for the control cycle (seed 000, eqs 5-35).

The same mathematics as :class:`finger_control.kinematics.FiveBar` (which
stays the reference, with its array interface and validation), written for
the per-cycle path of :class:`~finger_control.controller.ComplianceController`:
arguments and results are Python floats and flat tuples, no numpy array is
made, no input is converted or validated beyond what the formulas need, and
everything a cycle needs at one pose comes out of one call that shares its
sines and cosines:

* :meth:`ScalarFiveBar.forward`: the five joint angles from (theta1, theta3)
  *and* the closure rates at them (eqs 13-18), with the working-mode and
  condition checks of :meth:`FiveBar.forward`;
* :meth:`ScalarFiveBar.inverse`: the five joint angles of a tip position,
  with the checks of :meth:`FiveBar.inverse`;
* :meth:`ScalarFiveBar.jacobian` / :meth:`ScalarFiveBar.derivatives`: the
  actuated Jacobian ``G`` (4 x 2, eq 30) and Hessian ``H`` (4 x 2 x 2, eq 35)
  by implicit differentiation of the two 2R chains, as
  ``FiveBar._inverse_derivatives``;
* :meth:`ScalarFiveBar.inverse_derivatives`: the inverse kinematics with
  ``G`` and ``H`` there, sharing the sines and cosines;
* :meth:`ScalarFiveBar.inverse_motion`: the inverse kinematics with the
  rates and accelerations of theta1, theta3 for a tip velocity and
  acceleration (the ``dynamics`` scheme's trajectory), without ``G``, ``H``.

Angle wraps are skipped for angles already in ``(-pi, pi]``, where they are
the identity, the working-mode test is three sign comparisons, and the
condition check compares the squared Frobenius norm with the determinant
(the condition number only near the bound, see :meth:`ScalarFiveBar.forward`);
for the same floats every result equals :class:`FiveBar`'s to the last bit
except the closure rates (same formulas, summed in another order) and the
condition check within rounding of ``max_condition`` (there the scalar
condition number decides, equal to the reference's to 1e-12 relative).

Flat layouts (actuator order joints 1, 3, 4, 5):

* ``G8 = (a1, b1, a3, b3, a4, b4, a5, b5)``: row ``i`` of eq 30 is
  ``(G8[2i], G8[2i + 1])`` [rad/m];
* ``H12 = (xx1, xy1, yy1, xx3, ...)``: the symmetric Hessian plane of
  actuated joint ``i`` is ``[[H12[3i], H12[3i+1]], [H12[3i+1], H12[3i+2]]]``
  [rad/m^2];
* closure rates ``(dPhi/dtheta1, dPhi/dtheta3, dpsi/dtheta1,
  dpsi/dtheta3)`` with ``Phi = theta1 + theta2``, ``psi = theta3 +
  theta4`` [rad/rad]; the actuated rows of the closure Jacobian (eqs 18,
  21) are then ``(1, 0)``, ``(0, 1)``, ``(dpsi1, dpsi3 - 1)``, ``(dphi1 -
  dpsi1, dphi3 - dpsi3)``.

The derivative methods take a pose that :meth:`forward` or :meth:`inverse`
returned (so it passed the condition check there) and do not check it
again. ``test/finger_control/test_fivebar_scalar.py`` checks every result
against :class:`FiveBar` and against finite differences.

Angles in rad (results wrapped to ``(-pi, pi]``), lengths in m, base frame.
"""

from __future__ import annotations

import math

from finger_control.errors import FingerKinematicsError
from finger_control.kinematics import FiveBarGeometry

Q5 = tuple[float, float, float, float, float]
Rates4 = tuple[float, float, float, float]
G8 = tuple[float, float, float, float, float, float, float, float]
H12 = tuple[float, float, float, float, float, float, float, float, float, float, float, float]

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_sin = math.sin
_cos = math.cos
_atan2 = math.atan2
_sqrt = math.sqrt
_hypot = math.hypot
_rem = math.remainder


def _wrap(a: float) -> float:
    """``a`` wrapped to ``(-pi, pi]`` [rad] (:func:`finger_control.kinematics.wrap_angle`).

    The callers skip it for angles already in range, where it is the identity.
    """
    w = _rem(a, _TWO_PI)
    return w + _TWO_PI if w <= -_PI else w


def _condition(  # noqa: PLR0917 (private scalar helper)
    k: tuple[float, ...], s5: float, c1: float, s1: float, spt: float, s4: float, cphi: float, sphi: float
) -> float:
    """cond(d(x, y)/d(theta1, theta3)) from the pose's sines and cosines (``FiveBar._condition``).

    cond(J) = cond(s5 J), and s5 J is finite everywhere (kinematics module docstring).
    ``k`` is :attr:`ScalarFiveBar._k`.
    """
    l1, l2, l3, d = k[0], k[1], k[2], k[5]
    k1 = l2 * l1 * spt / d
    m00 = -s5 * l1 * s1 - k1 * sphi
    m10 = s5 * l1 * c1 + k1 * cphi
    k3 = -l2 * l3 * s4 / d
    m01 = -k3 * sphi
    m11 = k3 * cphi
    det = abs(m00 * m11 - m01 * m10)
    fro2 = m00 * m00 + m01 * m01 + m10 * m10 + m11 * m11
    if det <= 1e-300 or fro2 == 0.0:
        return math.inf
    disc = fro2 * fro2 - 4.0 * det * det
    return (fro2 + (_sqrt(disc) if disc > 0.0 else 0.0)) / (2.0 * det)


class ScalarFiveBar:
    """The five-bar finger's per-cycle kinematics on floats.

    Args:
        geometry: link lengths, right base and working mode (validated there).
    """

    __slots__ = ("_k", "_mode", "geometry")

    def __init__(self, geometry: FiveBarGeometry) -> None:
        self.geometry = geometry
        g = geometry
        #: constants of the formulas, unpacked once per call: l1 .. l5 [m], d = l2 - l5 [m],
        #: base3 [m], l1^2, l2^2, 2 l1 l2, l3^2, l4^2, 2 l3 l4 [m^2], max_condition, coupler sign,
        #: l1 l2 / d, l2 l3 / d [m], max_condition + 1 / max_condition less 1e-9 of it (the
        #: condition check of forward).
        self._k: tuple[float, ...] = (
            g.l1,
            g.l2,
            g.l3,
            g.l4,
            g.l5,
            g.l2 - g.l5,
            g.base3[0],
            g.base3[1],
            g.l1 * g.l1,
            g.l2 * g.l2,
            2.0 * g.l1 * g.l2,
            g.l3 * g.l3,
            g.l4 * g.l4,
            2.0 * g.l3 * g.l4,
            g.max_condition,
            float(g.coupler),
            g.l1 * g.l2 / (g.l2 - g.l5),
            g.l2 * g.l3 / (g.l2 - g.l5),
            (g.max_condition + 1.0 / g.max_condition) * (1.0 - 1e-9),
        )
        #: the working mode as (sin theta2 >= 0, sin theta4 >= 0, sin theta5 >= 0).
        self._mode = (g.left_elbow > 0, g.right_elbow > 0, g.coupler > 0)

    # ------------------------------------------------------------------ poses
    def tip(self, t1: float, t2: float) -> tuple[float, float]:
        """Fingertip (x, y) [m] from theta1, theta2 [rad] (eqs 5-6)."""
        k = self._k
        phi = t1 + t2
        return k[0] * _cos(t1) + k[1] * _cos(phi), k[0] * _sin(t1) + k[1] * _sin(phi)

    def forward(self, t1: float, t3: float) -> tuple[Q5, Rates4]:
        """All five joint angles from (theta1, theta3) [rad], and the closure rates there.

        Returns:
            ``(q, rates)``: theta1 .. theta5 [rad] in (-pi, pi], and
            ``(dPhi/dtheta1, dPhi/dtheta3, dpsi/dtheta1, dpsi/dtheta3)`` [rad/rad].

        Raises:
            FingerKinematicsError: the loop cannot close, the pose is in
                another working mode, or it is (near) singular (as
                :meth:`FiveBar.forward`).
        """
        k = self._k
        l1, l3, l4, d = k[0], k[2], k[3], k[5]
        if not -_PI < t1 <= _PI:
            t1 = _wrap(t1)
        if not -_PI < t3 <= _PI:
            t3 = _wrap(t3)
        c1, s1 = _cos(t1), _sin(t1)
        p2x, p2y = l1 * c1, l1 * s1
        p4x, p4y = k[6] + l3 * _cos(t3), k[7] + l3 * _sin(t3)
        wx, wy = p4x - p2x, p4y - p2y
        r = _hypot(wx, wy)
        if not (abs(d - l4) < r < d + l4):
            raise FingerKinematicsError(
                f"forward kinematics: joints 2 and 4 are {r * 1e3:.3f} mm apart, outside "
                f"({abs(d - l4) * 1e3:.3f}, {(d + l4) * 1e3:.3f}) mm: the loop cannot close "
                f"at theta1={t1:.6g} rad, theta3={t3:.6g} rad"
            )
        a = (d * d - l4 * l4 + r * r) / (2.0 * r)
        hh = d * d - a * a
        h = _sqrt(hh) if hh > 0.0 else 0.0
        ux, uy = wx / r, wy / r
        sigma = -k[15]  # sign of (p4 - p2) x (p5 - p2) = -sign(sin theta5)
        p5x = p2x + a * ux - sigma * h * uy
        p5y = p2y + a * uy + sigma * h * ux
        phi_a = _atan2(p5y - p2y, p5x - p2x)
        psi_a = _atan2(p5y - p4y, p5x - p4x)
        t2 = phi_a - t1
        if not -_PI < t2 <= _PI:
            t2 = _wrap(t2)
        t4 = psi_a - t3
        if not -_PI < t4 <= _PI:
            t4 = _wrap(t4)
        t5 = phi_a - psi_a
        if not -_PI < t5 <= _PI:
            t5 = _wrap(t5)
        s2, s4, s5 = _sin(t2), _sin(t4), _sin(t5)
        mode = self._mode
        if (s2 >= 0.0) is not mode[0] or (s4 >= 0.0) is not mode[1] or (s5 >= 0.0) is not mode[2]:
            self._mode_error((t1, t2, t3, t4, t5), "forward kinematics")
        spt = _sin(t3 + t4 - t1)
        # cond(d(x, y)/d(theta1, theta3)) <= max_condition, first without the condition number:
        # s5 J (the matrix of _condition) has |det| = |l1 s5 k3 s2| and |s5 J|_F^2 = (l1 s5)^2 +
        # k1^2 + k3^2 + 2 l1 s5 k1 cos theta2 (k1 = l1 l2 sin(theta3 + theta4 - theta1) / d, k3 =
        # l2 l3 sin theta4 / d); for its singular values |.|_F^2 / |det| = c + 1/c, increasing in
        # the condition number c >= 1, so c < c_max exactly when |.|_F^2 < (c_max + 1/c_max) |det|.
        # A pose clearly inside (by 1e-9 relative, far above rounding) passes on that; any other
        # takes the condition number itself (_check_condition), so the decision is _condition's
        # to the bit. No square root, no division on the usual path. _inverse does the same.
        l1s5 = l1 * s5
        k1 = k[16] * spt
        k3 = k[17] * s4
        adet = abs(l1s5 * k3 * s2)
        if not l1s5 * l1s5 + k1 * k1 + k3 * k3 + 2.0 * l1s5 * k1 * _cos(t2) < k[18] * adet:
            self._check_condition((t1, t2, t3, t4, t5), "forward kinematics")
        ds5 = d * s5
        l4s5 = l4 * s5
        rates = (
            l1 * spt / ds5,
            -l3 * s4 / ds5,
            l1 * s2 / l4s5,
            -l3 * _sin(t1 + t2 - t3) / l4s5,
        )
        return (t1, t2, t3, t4, t5), rates

    def inverse(self, x: float, y: float) -> Q5:
        """All five joint angles [rad] that put the fingertip at (x, y) [m].

        Raises:
            FingerKinematicsError: out of reach of either chain, another
                coupler mode, or (near) singular (as :meth:`FiveBar.inverse`).
        """
        return self._inverse(x, y)[0]

    def inverse_derivatives(self, x: float, y: float, hessian: bool = True) -> tuple[Q5, G8, H12 | None]:
        """:meth:`inverse`, then ``G`` and (with ``hessian``) ``H`` there, sharing the trigonometry.

        Raises:
            FingerKinematicsError: as :meth:`inverse`.
        """
        q, c1, s1, cf, sf, s2, s4 = self._inverse(x, y)
        _t1, t2, t3, t4, _ = q
        psi = t3 + t4
        g, h = _derivs(
            self._k,
            c1,
            s1,
            cf,
            sf,
            _cos(t3),
            _sin(t3),
            _cos(psi),
            _sin(psi),
            s2,
            _cos(t2),
            s4,
            _cos(t4),
            hessian,
        )
        return q, g, h

    def inverse_motion(  # noqa: PLR0917 (closed-form scalar algebra, positional on purpose)
        self, x: float, y: float, vx: float, vy: float, ax: float, ay: float
    ) -> tuple[Q5, float, float, float, float]:
        """:meth:`inverse` of the tip (x, y) [m], and the rates and accelerations of theta1, theta3
        that move the tip at (vx, vy) [m/s] with (ax, ay) [m/s^2].

        Returns:
            ``(q, theta1', theta3', theta1'', theta3'')`` [rad, rad/s, rad/s^2]: the
            first two rows of ``G u'`` and ``G u'' + u'^T H u'`` (eqs 30, 35), without
            ``G`` and ``H``: each 2R chain differentiated twice in time. Left chain
            ``u = l1 e(theta1) + l2 e(Phi)`` (``e(a) = (cos a, sin a)``, ``n(a) =
            (-sin a, cos a)``): ``l1 n(theta1) theta1' + l2 n(Phi) Phi' = u'`` and
            ``l1 n(theta1) theta1'' + l2 n(Phi) Phi'' = u'' + l1 e(theta1) theta1'^2 +
            l2 e(Phi) Phi'^2``, each solved by cross products (determinant ``l1 l2 sin
            theta2``); joint 5 then moves at ``p5' = u' - l5 n(Phi) Phi'``, ``p5'' = u''
            - l5 n(Phi) Phi'' + l5 e(Phi) Phi'^2``, and the right chain ``p5 = base3 + l3
            e(theta3) + l4 e(psi)`` is solved the same way.

        Raises:
            FingerKinematicsError: as :meth:`inverse`.
        """
        q, c1, s1, cf, sf, s2, s4 = self._inverse(x, y)
        k = self._k
        l1, l2, l3, l4, l5 = k[0], k[1], k[2], k[3], k[4]
        t3 = q[2]
        psi = t3 + q[3]
        w1, wf, a1, af = _chain_motion(l1, c1, s1, l2, cf, sf, s2, vx, vy, ax, ay)
        # joint 5: p5' and p5''
        lw = l5 * wf
        px = vx + lw * sf
        py = vy - lw * cf
        la, lww = l5 * af, l5 * wf * wf
        qx = ax + la * sf + lww * cf
        qy = ay - la * cf + lww * sf
        w3, _, a3, _ = _chain_motion(l3, _cos(t3), _sin(t3), l4, _cos(psi), _sin(psi), s4, px, py, qx, qy)
        return q, w1, w3, a1, a3

    def _inverse(self, x: float, y: float) -> tuple[Q5, float, float, float, float, float, float]:
        """The pose and cos/sin of theta1, cos/sin of Phi, sin theta2, sin theta4 (shared with G, H)."""
        k = self._k
        l1, l2, l3, l4, l5 = k[0], k[1], k[2], k[3], k[4]
        # Left chain (l1, l2) to the tip.
        r2 = x * x + y * y
        c = c2 = (r2 - k[8] - k[9]) / k[10]  # cos theta2
        if not -1.0 < c < 1.0:
            self._reach_error(x, y, r2, l1, l2, "left chain (l1, l2)")
        e = math.acos(c) if self._mode[0] else -math.acos(c)
        t1 = _atan2(y, x) - _atan2(l2 * _sin(e), l1 + l2 * _cos(e))
        if not -_PI < t1 <= _PI:
            t1 = _wrap(t1)
        t2 = e
        if not -_PI < t2 <= _PI:
            t2 = _wrap(t2)
        phi = t1 + t2
        cf, sf = _cos(phi), _sin(phi)
        # Right chain (l3, l4) to joint 5.
        px = x - l5 * cf - k[6]
        py = y - l5 * sf - k[7]
        r2 = px * px + py * py
        c = (r2 - k[11] - k[12]) / k[13]
        if not -1.0 < c < 1.0:
            self._reach_error(x, y, r2, l3, l4, "right chain (l3, l4)")
        e = math.acos(c) if self._mode[1] else -math.acos(c)
        t3 = _atan2(py, px) - _atan2(l4 * _sin(e), l3 + l4 * _cos(e))
        if not -_PI < t3 <= _PI:
            t3 = _wrap(t3)
        t4 = e
        if not -_PI < t4 <= _PI:
            t4 = _wrap(t4)
        t5 = phi - t3 - t4
        if not -_PI < t5 <= _PI:
            t5 = _wrap(t5)
        s2, s4, s5 = _sin(t2), _sin(t4), _sin(t5)
        mode = self._mode
        if (s2 >= 0.0) is not mode[0] or (s4 >= 0.0) is not mode[1] or (s5 >= 0.0) is not mode[2]:
            self._mode_error((t1, t2, t3, t4, t5), "inverse kinematics")
        l1s5 = l1 * s5
        k1 = k[16] * _sin(t3 + t4 - t1)
        k3 = k[17] * s4
        adet = abs(l1s5 * k3 * s2)
        if not l1s5 * l1s5 + k1 * k1 + k3 * k3 + 2.0 * l1s5 * k1 * c2 < k[18] * adet:
            self._check_condition((t1, t2, t3, t4, t5), "inverse kinematics")  # as in forward
        return (t1, t2, t3, t4, t5), _cos(t1), _sin(t1), cf, sf, s2, s4

    # -------------------------------------------------------------- checks
    def condition(self, q: Q5) -> float:
        """cond(d(x, y)/d(theta1, theta3)) at ``q`` (dimensionless; ``inf`` when singular)."""
        t1, t2, t3, t4, t5 = q
        phi = t1 + t2
        return _condition(
            self._k, _sin(t5), _cos(t1), _sin(t1), _sin(t3 + t4 - t1), _sin(t4), _cos(phi), _sin(phi)
        )

    def _check_condition(self, q: Q5, what: str) -> None:
        """Raise when cond(d(x, y)/d(theta1, theta3)) at ``q`` exceeds max_condition (the rare path)."""
        cond = self.condition(q)
        if not cond <= self._k[14]:
            self._singular_error(q, cond, what)

    def _singular_error(self, q: Q5, cond: float, what: str) -> None:
        bound = self._k[14]
        raise FingerKinematicsError(
            f"{what}: pose q={[round(v, 6) for v in q]} rad is (near) singular: "
            f"cond(d(x,y)/d(theta1,theta3)) = {cond:.4g} > max_condition {bound:.4g}"
        )

    def _mode_error(self, q: Q5, what: str) -> None:
        signs = tuple(int(math.copysign(1.0, _sin(q[i]))) for i in (1, 3, 4))
        g = self.geometry
        wanted = (g.left_elbow, g.right_elbow, g.coupler)
        raise FingerKinematicsError(
            f"{what}: pose q={[round(v, 6) for v in q]} rad is in mode "
            f"(sign sin theta2, theta4, theta5) = {signs}, not the configured working mode {wanted}"
        )

    @staticmethod
    def _reach_error(  # noqa: PLR0917 (private scalar helper)
        x: float, y: float, r2: float, la: float, lb: float, chain: str
    ) -> None:
        raise FingerKinematicsError(
            f"tip ({x:.6g}, {y:.6g}) m is out of reach of the {chain}: "
            f"distance {math.sqrt(r2) * 1e3:.3f} mm not in "
            f"({abs(la - lb) * 1e3:.3f}, {(la + lb) * 1e3:.3f}) mm"
        )

    # ---------------------------------------------------------- derivatives
    def closure_rates(self, q: Q5) -> Rates4:
        """``(dPhi/dtheta1, dPhi/dtheta3, dpsi/dtheta1, dpsi/dtheta3)`` at ``q`` [rad/rad] (eqs 13-18)."""
        k = self._k
        t1, t2, t3, t4, t5 = q
        phi = t1 + t2
        s5 = _sin(t5)
        ds5 = k[5] * s5
        l4s5 = k[3] * s5
        return (
            k[0] * _sin(t3 + t4 - t1) / ds5,
            -k[2] * _sin(t4) / ds5,
            k[0] * _sin(phi - t1) / l4s5,
            -k[2] * _sin(phi - t3) / l4s5,
        )

    def jacobian(self, q: Q5) -> G8:
        """The actuated Jacobian ``G`` (eq 30) at ``q``, flat (see the module docstring) [rad/m]."""
        return self._derivatives(q, False)[0]

    def derivatives(self, q: Q5) -> tuple[G8, H12]:
        """``G`` (eq 30) [rad/m] and ``H`` (eq 35) [rad/m^2] at ``q``, flat."""
        g, h = self._derivatives(q, True)
        assert h is not None
        return g, h

    def _derivatives(self, q: Q5, hessian: bool) -> tuple[G8, H12 | None]:
        t1, t2, t3, t4, _ = q
        phi = t1 + t2
        psi = t3 + t4
        return _derivs(
            self._k,
            _cos(t1),
            _sin(t1),
            _cos(phi),
            _sin(phi),
            _cos(t3),
            _sin(t3),
            _cos(psi),
            _sin(psi),
            _sin(t2),
            _cos(t2),
            _sin(t4),
            _cos(t4),
            hessian,
        )


def _chain_motion(  # noqa: PLR0917 (closed-form scalar algebra, positional on purpose)
    la: float,
    ca: float,
    sa: float,
    lb: float,
    cb: float,
    sb: float,
    sab: float,
    vx: float,
    vy: float,
    ax: float,
    ay: float,
) -> tuple[float, float, float, float]:
    """The rates and accelerations (a', b', a'', b'') [rad/s, rad/s^2] of a 2R chain
    ``p = la e(a) + lb e(b)`` [m] whose end moves at (vx, vy) [m/s] with (ax, ay) [m/s^2].

    ``(ca, sa)``, ``(cb, sb)`` are cos/sin of the absolute angles a, b and ``sab = sin(b - a)``.
    ``la n(a) a' + lb n(b) b' = p'`` and ``la n(a) a'' + lb n(b) b'' = p'' + la e(a) a'^2 +
    lb e(b) b'^2``, each solved by cross products (determinant ``la lb sab``).
    """
    ia, ib = la * sab, lb * sab
    wa = (vx * cb + vy * sb) / ia
    wb = -(ca * vx + sa * vy) / ib
    ka, kb = la * wa * wa, lb * wb * wb
    rx = ax + ka * ca + kb * cb
    ry = ay + ka * sa + kb * sb
    return wa, wb, (rx * cb + ry * sb) / ia, -(ca * rx + sa * ry) / ib


def _derivs(  # noqa: PLR0917 (closed-form scalar algebra, positional on purpose)
    k: tuple[float, ...],
    c1: float,
    s1: float,
    cf: float,
    sf: float,
    c3: float,
    s3: float,
    cp: float,
    sp: float,
    s2: float,
    c2: float,
    s4: float,
    c4: float,
    hessian: bool,
) -> tuple[G8, H12 | None]:
    """``G`` (and ``H``) from the cos/sin of theta1, Phi, theta3, psi, theta2, theta4.

    Left chain: u = l1 e(theta1) + l2 e(Phi); right chain:
    p5 = u - l5 e(Phi) = base3 + l3 e(theta3) + l4 e(psi), with e(a) = (cos a, sin a),
    n(a) = (-sin a, cos a) = de/da; implicit differentiation of both, chained through p5(u)
    (as ``FiveBar._inverse_derivatives``).
    """
    l1, l2, l3, l4, l5 = k[0], k[1], k[2], k[3], k[4]
    # dtheta1/du = e(Phi)/(l1 s2), dPhi/du = -e(theta1)/(l2 s2).
    ia = l1 * s2
    g1x, g1y = cf / ia, sf / ia
    ib = l2 * s2
    gfx, gfy = -c1 / ib, -s1 / ib
    # P = dp5/du = I - l5 n(Phi) gf^T, n(Phi) = (-sf, cf).
    p00 = 1.0 + l5 * sf * gfx
    p01 = l5 * sf * gfy
    p10 = -l5 * cf * gfx
    p11 = 1.0 - l5 * cf * gfy
    # Right chain w.r.t. p5: dtheta3/dp5 = e(psi)/(l3 s4), dpsi/dp5 = -e(theta3)/(l4 s4).
    i3 = l3 * s4
    a3x, a3y = cp / i3, sp / i3
    i4 = l4 * s4
    apx, apy = -c3 / i4, -s3 / i4
    g3x, g3y = p00 * a3x + p10 * a3y, p01 * a3x + p11 * a3y
    gpx, gpy = p00 * apx + p10 * apy, p01 * apx + p11 * apy
    g = (g1x, g1y, g3x, g3y, gpx - g3x, gpy - g3y, gfx - gpx, gfy - gpy)
    if not hessian:
        return g, None
    # Hessians as symmetric triples; sym(wa, a, b, wc, c, d) = symmetric part of wa a b^T + wc c d^T.
    g2x, g2y = gfx - g1x, gfy - g1y
    wa, wc = 1.0 / ia, -c2 / (ia * s2)
    # h1: a = n(Phi) = (-sf, cf), b = gf, c = e(Phi), d = g2.
    h1xx = wa * -sf * gfx + wc * cf * g2x
    h1xy = 0.5 * (wa * (-sf * gfy + cf * gfx) + wc * (cf * g2y + sf * g2x))
    h1yy = wa * cf * gfy + wc * sf * g2y
    wa, wc = -1.0 / ib, c2 / (ib * s2)
    # hf: a = n(theta1) = (-s1, c1), b = g1, c = e(theta1), d = g2.
    hfxx = wa * -s1 * g1x + wc * c1 * g2x
    hfxy = 0.5 * (wa * (-s1 * g1y + c1 * g1x) + wc * (c1 * g2y + s1 * g2x))
    hfyy = wa * c1 * g1y + wc * s1 * g2y
    # Right chain Hessians with respect to p5.
    a4x, a4y = apx - a3x, apy - a3y
    wa, wc = 1.0 / i3, -c4 / (i3 * s4)
    k3xx = wa * -sp * apx + wc * cp * a4x
    k3xy = 0.5 * (wa * (-sp * apy + cp * apx) + wc * (cp * a4y + sp * a4x))
    k3yy = wa * cp * apy + wc * sp * a4y
    wa, wc = -1.0 / i4, c4 / (i4 * s4)
    kpxx = wa * -s3 * a3x + wc * c3 * a4x
    kpxy = 0.5 * (wa * (-s3 * a3y + c3 * a3x) + wc * (c3 * a4y + s3 * a4x))
    kpyy = wa * c3 * a3y + wc * s3 * a4y
    # Pull back through p5(u): P^T k P + sum_m g_m d^2 p5_m/du^2, with
    # d^2 p5_m / du_i du_j = l5 e(Phi)_m gf_i gf_j - l5 n(Phi)_m hf_ij.
    gxx, gxy, gyy = gfx * gfx, gfx * gfy, gfy * gfy
    q00, q01, q11 = p00 * p00, p00 * p01, p01 * p01
    q10, q1011, q11b = p10 * p10, p10 * p11, p11 * p11
    x00, x01 = 2.0 * p00 * p10, p00 * p11 + p10 * p01
    x11 = 2.0 * p01 * p11
    ge = l5 * (a3x * cf + a3y * sf)
    gn = -l5 * (-a3x * sf + a3y * cf)
    h3xx = q00 * k3xx + x00 * k3xy + q10 * k3yy + ge * gxx + gn * hfxx
    h3xy = q01 * k3xx + x01 * k3xy + q1011 * k3yy + ge * gxy + gn * hfxy
    h3yy = q11 * k3xx + x11 * k3xy + q11b * k3yy + ge * gyy + gn * hfyy
    ge = l5 * (apx * cf + apy * sf)
    gn = -l5 * (-apx * sf + apy * cf)
    hpxx = q00 * kpxx + x00 * kpxy + q10 * kpyy + ge * gxx + gn * hfxx
    hpxy = q01 * kpxx + x01 * kpxy + q1011 * kpyy + ge * gxy + gn * hfxy
    hpyy = q11 * kpxx + x11 * kpxy + q11b * kpyy + ge * gyy + gn * hfyy
    h = (
        h1xx,
        h1xy,
        h1yy,
        h3xx,
        h3xy,
        h3yy,
        hpxx - h3xx,
        hpxy - h3xy,
        hpyy - h3yy,
        hfxx - hpxx,
        hfxy - hpxy,
        hfyy - hpyy,
    )
    return g, h


def jacobian_rows(g: G8) -> list[list[float]]:
    """``G8`` as nested rows (4 x 2) [rad/m], for the array-based reference functions."""
    return [[g[0], g[1]], [g[2], g[3]], [g[4], g[5]], [g[6], g[7]]]


def hessian_planes(h: H12) -> list[list[list[float]]]:
    """``H12`` as nested symmetric planes (4 x 2 x 2) [rad/m^2]."""
    return [[[h[3 * i], h[3 * i + 1]], [h[3 * i + 1], h[3 * i + 2]]] for i in range(4)]
