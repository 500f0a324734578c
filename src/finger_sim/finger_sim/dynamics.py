"""Rigid-body dynamics of the closed five-bar finger (seed 001, eqs 3-7).

The loop is cut at joint 5 (between link 4 and link 2). The tree has four
bodies with absolute angles ``a = (a1, a2, a3, a4)`` [rad, about z, base
frame]: link 1 (``a1 = theta1``), link 2 including its outer part ``l5``
(``a2 = theta1 + theta2 = Phi``, seed 000 eq 7), link 3 (``a3 = theta3``)
and link 4 (``a4 = theta3 + theta4``). The independent coordinates are
``q2 = (theta1, theta3)``; the dependent angles come from the closed-form
closure :meth:`finger_control.kinematics.FiveBar.forward` at every
evaluation, so the loop closes to round-off whatever the integrator does.

Velocities follow from the orthogonal complement ``F`` of the closure
constraint (seed 001 eq 4): ``a' = F q2'``, ``a'' = F q2'' + F' q2'``. The
velocity-product term ``F' q2'`` comes analytically from differentiating the
joint-5 closure ``l1 e(a1) + (l2-l5) e(a2) = base3 + l3 e(a3) + l4 e(a4)``
twice. Projecting the tree's Lagrange equations with ``F`` gives the
Voronets equations (seed 001 eq 7)::

    G(q) q2'' + C(q, q') q2' + Q = A^T c + J_E^T f_ext

with ``G = F^T M F``, ``C q2' = F^T (h + M F' q2')`` (``h`` the tree's
Coriolis/centrifugal forces), ``Q = -F^T (gravity + joint friction)``, ``A``
the rows of ``F`` (relative joint rates) of the actuated joints 1, 3, 4, 5,
``c`` their torques [N*m] and ``J_E = d(tip)/d(q2)`` [m/rad].

Joint friction (each of the five joints, on its relative rate ``w_j``
[rad/s]): viscous ``b_j w_j`` plus Coulomb ``f_j tanh(w_j / w_s)``, smoothed
over ``w_s`` [rad/s] so that it stays a smooth force the fixed-step
integrator can handle (stiction is not modelled at the joints; the
actuators' brakes have stick-slip, see :mod:`finger_sim.actuators`).

Joint stops: beyond ``lower_j`` / ``upper_j`` [rad] a stiff spring-damper
torque ``-k (theta_j - limit) - c w_j`` (never pulling back into the stop)
acts on joint j, as the mechanical end stops of the finger do. They keep the
passive joints 2, 4, 5 inside the working mode and away from the
singularities ``sin theta2 = 0``, ``sin theta4 = 0``, ``sin theta5 = 0``
(see finger_control.kinematics), which an unstabilised finger would
otherwise reach. :meth:`RigidBodyParams.from_params` places them
``joint_limits.margin`` [rad] inside the working mode of the geometry
(joint 2 in ``left_elbow * [m, pi - m]``, joint 4 in ``right_elbow * [m, pi
- m]``, joint 5 in ``coupler * [m, pi - m]``); joints 1 and 3 have none. A
limit with ``|limit| >= pi`` means no stop on that side.

Integrator: classic fourth-order Runge-Kutta (:func:`rk4_step`) on
``(q2, q2', extra states)`` at a fixed step. RK4 is explicit (one closure
per stage, no Newton iteration, bounded cost per step), its energy error on
the slow link motion is ``O(h^4)`` (negligible at >= 2 kHz; measured in
test_dynamics), and its stability interval (``|omega h| < 2.8`` on the
imaginary axis) covers the stiff wall and gear-mesh modes at the default
rates (see config/sim.yaml).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

from finger_control.errors import FingerKinematicsError
from finger_control.fivebar_scalar import ScalarFiveBar
from finger_control.kinematics import FiveBar
from finger_sim.errors import PlantSingularityError, SimConfigError


class LinkInertia(NamedTuple):
    """Mass properties of one link, in the link's own frame.

    The link frame has its origin at the link's proximal joint and its x axis
    along the link (towards the distal joint), z out of the finger plane.

    Attributes:
        mass: [kg].
        com_x: centre of mass along the link [m].
        com_y: centre of mass across the link (to the link's left) [m].
        inertia: moment of inertia about the centre of mass, about z [kg*m^2].
    """

    mass: float
    com_x: float
    com_y: float
    inertia: float


def read_floats(params: Mapping[str, Any], name: str, count: int) -> tuple[float, ...]:
    """``params[name]`` as ``count`` finite floats.

    Raises:
        SimConfigError: missing, not a list of numbers, or the wrong length.
    """
    if name not in params:
        raise SimConfigError(f"sim parameter {name!r} is missing")
    value = params[name]
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError) as err:
        raise SimConfigError(
            f"sim parameter {name!r} must be a list of {count} numbers, got {value!r}"
        ) from err
    if len(out) != count or not all(math.isfinite(v) for v in out):
        raise SimConfigError(f"sim parameter {name!r} must hold {count} finite numbers, got {value!r}")
    return out


def read_float(params: Mapping[str, Any], name: str) -> float:
    """``params[name]`` as a finite float.

    Raises:
        SimConfigError: missing or not a finite number.
    """
    if name not in params:
        raise SimConfigError(f"sim parameter {name!r} is missing")
    value = params[name]
    if isinstance(value, bool):
        raise SimConfigError(f"sim parameter {name!r} must be a number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError) as err:
        raise SimConfigError(f"sim parameter {name!r} must be a number, got {value!r}") from err
    if not math.isfinite(out):
        raise SimConfigError(f"sim parameter {name!r} must be finite, got {value!r}")
    return out


@dataclass(frozen=True)
class RigidBodyParams:
    """Mass properties, gravity and joint friction of the five-bar.

    Attributes:
        links: links 1, 2 (with its outer part l5), 3, 4.
        gravity: in-plane gravity (gx, gy) [m/s^2, base frame]; the z part
            of gravity is carried by the bearings and does not enter.
        joint_viscous: viscous friction of joints 1..5 [N*m*s/rad].
        joint_coulomb: Coulomb friction of joints 1..5 [N*m].
        coulomb_speed: smoothing speed ``w_s`` of the Coulomb term [rad/s].
        lower_limits, upper_limits: joint stops of joints 1..5 [rad];
            ``|limit| >= pi`` means none.
        stop_stiffness: [N*m/rad]; stop_damping: [N*m*s/rad].

    Raises:
        SimConfigError: negative mass, inertia, friction or stop
            coefficients, a non-positive smoothing speed, or lower > upper.
    """

    links: tuple[LinkInertia, LinkInertia, LinkInertia, LinkInertia]
    gravity: tuple[float, float]
    joint_viscous: tuple[float, float, float, float, float]
    joint_coulomb: tuple[float, float, float, float, float]
    coulomb_speed: float
    lower_limits: tuple[float, float, float, float, float] = (-4.0,) * 5
    upper_limits: tuple[float, float, float, float, float] = (4.0,) * 5
    stop_stiffness: float = 0.0
    stop_damping: float = 0.0

    def __post_init__(self) -> None:
        for i, link in enumerate(self.links):
            if link.mass < 0.0 or link.inertia < 0.0:
                raise SimConfigError(f"link {i + 1}: mass and inertia must be >= 0, got {link}")
        if min(self.joint_viscous) < 0.0 or min(self.joint_coulomb) < 0.0:
            raise SimConfigError("joint friction coefficients must be >= 0")
        if not self.coulomb_speed > 0.0:
            raise SimConfigError(f"friction.coulomb_speed must be > 0 [rad/s], got {self.coulomb_speed}")
        if any(lo > hi for lo, hi in zip(self.lower_limits, self.upper_limits, strict=True)):
            raise SimConfigError(f"joint_limits: lower {self.lower_limits} above upper {self.upper_limits}")
        if self.stop_stiffness < 0.0 or self.stop_damping < 0.0:
            raise SimConfigError("joint_limits.stiffness and damping must be >= 0")

    @classmethod
    def from_params(cls, params: Mapping[str, Any], modes: tuple[int, int, int]) -> RigidBodyParams:
        """From the flat ``sim`` parameters (``links.*``, ``gravity``, ``friction.*``,
        ``joint_limits.*``).

        Args:
            params: the parameters.
            modes: the working mode (left_elbow, right_elbow, coupler) of the
                geometry: the signs of sin(theta2), sin(theta4), sin(theta5).

        Raises:
            SimConfigError: a parameter is missing or invalid.
        """
        mass = read_floats(params, "links.mass", 4)
        com_x = read_floats(params, "links.com_x", 4)
        com_y = read_floats(params, "links.com_y", 4)
        inertia = read_floats(params, "links.inertia", 4)
        links = tuple(LinkInertia(mass[i], com_x[i], com_y[i], inertia[i]) for i in range(4))
        gravity = read_floats(params, "gravity", 3)
        viscous = read_floats(params, "friction.viscous", 5)
        coulomb = read_floats(params, "friction.coulomb", 5)
        margin = read_float(params, "joint_limits.margin")
        if not 0.0 < margin < 0.5 * math.pi:
            raise SimConfigError(f"joint_limits.margin must be in (0, pi/2) [rad], got {margin}")
        lower = [-4.0] * 5
        upper = [4.0] * 5
        for j, sign in zip((1, 3, 4), modes, strict=True):
            lower[j], upper[j] = (margin, math.pi - margin) if sign > 0 else (margin - math.pi, -margin)
        return cls(
            links=(links[0], links[1], links[2], links[3]),
            gravity=(gravity[0], gravity[1]),
            joint_viscous=(viscous[0], viscous[1], viscous[2], viscous[3], viscous[4]),
            joint_coulomb=(coulomb[0], coulomb[1], coulomb[2], coulomb[3], coulomb[4]),
            coulomb_speed=read_float(params, "friction.coulomb_speed"),
            lower_limits=(lower[0], lower[1], lower[2], lower[3], lower[4]),
            upper_limits=(upper[0], upper[1], upper[2], upper[3], upper[4]),
            stop_stiffness=read_float(params, "joint_limits.stiffness"),
            stop_damping=read_float(params, "joint_limits.damping"),
        )


class FiveBarTerms:
    """Scratch record of everything evaluated at one state (reused, no allocation).

    Attributes (floats unless said otherwise):
        q: joint angles theta1..theta5 [rad] (list of 5).
        qd: joint rates [rad/s] (list of 5, relative rates).
        a2, a4: absolute angles of links 2 and 4 [rad].
        f21, f23, f41, f43: d(a2, a4)/d(theta1, theta3) [rad/rad].
        g11, g13, g33: reduced mass matrix G [kg*m^2].
        b1, b3: generalized forces on theta1, theta3 except actuators and
            tip forces: gravity, friction, minus the velocity-product terms
            [N*m].
        jx1, jx3, jy1, jy3: tip Jacobian d(x, y)/d(theta1, theta3) [m/rad].
        tip_x, tip_y: tip position [m]; tip_vx, tip_vy: its velocity [m/s].
    """

    __slots__ = (
        "a2", "a4", "b1", "b3", "f21", "f23", "f41", "f43", "g11", "g13", "g33",
        "jx1", "jx3", "jy1", "jy3", "q", "qd", "tip_vx", "tip_vy", "tip_x", "tip_y",
    )

    def __init__(self) -> None:
        self.q = [0.0] * 5
        self.qd = [0.0] * 5
        self.a2 = self.a4 = 0.0
        self.f21 = self.f23 = self.f41 = self.f43 = 0.0
        self.g11 = self.g13 = self.g33 = 0.0
        self.b1 = self.b3 = 0.0
        self.jx1 = self.jx3 = self.jy1 = self.jy3 = 0.0
        self.tip_x = self.tip_y = self.tip_vx = self.tip_vy = 0.0

    def actuated_rows(self) -> tuple[tuple[float, float], ...]:
        """A = d(theta1, theta3, theta4, theta5)/d(theta1, theta3), rows [rad/rad]."""
        return (
            (1.0, 0.0),
            (0.0, 1.0),
            (self.f41, self.f43 - 1.0),
            (self.f21 - self.f41, self.f23 - self.f43),
        )


class FiveBarDynamics:
    """Voronets equations of the five-bar in (theta1, theta3) (seed 001 eq 7).

    Args:
        kinematics: the finger's kinematics (closure, working mode).
        params: mass properties, gravity and joint friction.
    """

    def __init__(self, kinematics: FiveBar, params: RigidBodyParams) -> None:
        self.kinematics = kinematics
        # The closure runs four times per RK4 substep: the float version of
        # FiveBar.forward (its checks, the same angles to the last bit, no arrays).
        self._scalar = ScalarFiveBar(kinematics.geometry)
        self.params = params
        g = kinematics.geometry
        self._l1, self._l2, self._l3, self._l4 = g.l1, g.l2, g.l3, g.l4
        self._d = g.l2 - g.l5
        self._bx, self._by = g.base3
        L1, L2, L3, L4 = params.links
        # Constant parts of the tree mass matrix in absolute angles.
        self._m11 = L1.inertia + L1.mass * (L1.com_x**2 + L1.com_y**2) + L2.mass * g.l1**2
        self._m22 = L2.inertia + L2.mass * (L2.com_x**2 + L2.com_y**2)
        self._m33 = L3.inertia + L3.mass * (L3.com_x**2 + L3.com_y**2) + L4.mass * g.l3**2
        self._m44 = L4.inertia + L4.mass * (L4.com_x**2 + L4.com_y**2)
        self._k2x, self._k2y = L2.mass * g.l1 * L2.com_x, L2.mass * g.l1 * L2.com_y
        self._k4x, self._k4y = L4.mass * g.l3 * L4.com_x, L4.mass * g.l3 * L4.com_y
        # First mass moments m*s [kg*m] in each link frame, and lumped masses at the joints.
        self._ms = [(L.mass * L.com_x, L.mass * L.com_y) for L in params.links]
        self._m2l1 = L2.mass * g.l1
        self._m4l3 = L4.mass * g.l3
        self._mass_total = sum(L.mass for L in params.links)
        self._gx, self._gy = params.gravity
        self._visc = params.joint_viscous
        self._coul = params.joint_coulomb
        self._ws = params.coulomb_speed
        self._friction = any(v > 0.0 for v in params.joint_viscous + params.joint_coulomb)
        # Joint stops in force: (joint index, lower or -inf, upper or +inf).
        self._stops = [
            (j, lo if lo > -math.pi else -math.inf, hi if hi < math.pi else math.inf)
            for j, (lo, hi) in enumerate(zip(params.lower_limits, params.upper_limits, strict=True))
            if params.stop_stiffness > 0.0 and (lo > -math.pi or hi < math.pi)
        ]
        self._k_stop = params.stop_stiffness
        self._c_stop = params.stop_damping
        self._tj = [0.0] * 5

    def near_stop(self, terms: FiveBarTerms, horizon: float) -> bool:
        """Is a joint stop engaged in ``terms``, or reached within ``horizon`` [s] at the
        present joint rates? The plant refines its step then (an end-stop impact is a
        stiff, short event the fixed step would otherwise smear, losing its energy)."""
        q, qd = terms.q, terms.qd
        for j, lo, hi in self._stops:
            ahead = q[j] + qd[j] * horizon
            if not (lo < q[j] < hi and lo < ahead < hi):
                return True
        return False

    def closure(self, theta1: float, theta3: float) -> tuple[float, float, float, float, float]:
        """All five joint angles [rad] from the closed-form closure (ScalarFiveBar.forward:
        the reach, working-mode and condition checks of FiveBar.forward, the same angles; the
        closure rates it also returns are not used).

        Raises:
            PlantSingularityError: an angle is not finite, the loop cannot close there, or
                the pose is singular or outside the working mode.
        """
        if not (math.isfinite(theta1) and math.isfinite(theta3)):
            raise PlantSingularityError(
                f"plant left the working region: theta1={theta1!r}, theta3={theta3!r} rad"
            )
        try:
            q, _ = self._scalar.forward(theta1, theta3)
        except FingerKinematicsError as err:
            raise PlantSingularityError(f"plant left the working region: {err}") from err
        return q

    def evaluate(self, theta1: float, theta3: float, w1: float, w3: float, out: FiveBarTerms) -> FiveBarTerms:
        """Fill ``out`` with the terms of eq 7 at (q2, q2').

        Args:
            theta1, theta3: independent joint angles [rad].
            w1, w3: their rates [rad/s].
            out: the scratch record to fill (returned).

        Raises:
            PlantSingularityError: see :meth:`closure`.
        """
        q = self.closure(theta1, theta3)
        l1, l2, l3, l4, d = self._l1, self._l2, self._l3, self._l4, self._d
        a1 = theta1
        a3 = theta3
        a2 = a1 + q[1]
        a4 = a3 + q[3]
        s1, c1 = math.sin(a1), math.cos(a1)
        s2, c2 = math.sin(a2), math.cos(a2)
        s3, c3 = math.sin(a3), math.cos(a3)
        s4, c4 = math.sin(a4), math.cos(a4)
        den = math.sin(a2 - a4)
        dd = d * den
        ld = l4 * den
        # Orthogonal complement rows (seed 001 eq 4), absolute angles of links 2 and 4.
        f21 = l1 * math.sin(a4 - a1) / dd
        f23 = l3 * math.sin(a3 - a4) / dd
        f41 = l1 * math.sin(a2 - a1) / ld
        f43 = l3 * math.sin(a3 - a2) / ld
        w2 = f21 * w1 + f23 * w3
        w4 = f41 * w1 + f43 * w3
        # Velocity-product terms F' q2' from the second derivative of the joint-5 closure.
        w1s, w2s, w3s, w4s = w1 * w1, w2 * w2, w3 * w3, w4 * w4
        rv0 = l1 * c1 * w1s + d * c2 * w2s - l3 * c3 * w3s - l4 * c4 * w4s
        rv1 = l1 * s1 * w1s + d * s2 * w2s - l3 * s3 * w3s - l4 * s4 * w4s
        big_d = d * ld
        gam2 = (-l4 * c4 * rv0 - l4 * s4 * rv1) / big_d
        gam4 = (-d * c2 * rv0 - d * s2 * rv1) / big_d
        # Tree mass matrix couplings and their derivatives.
        be2 = a2 - a1
        be4 = a4 - a3
        cb2, sb2 = math.cos(be2), math.sin(be2)
        cb4, sb4 = math.cos(be4), math.sin(be4)
        m12 = self._k2x * cb2 - self._k2y * sb2
        m34 = self._k4x * cb4 - self._k4y * sb4
        k2p = -self._k2x * sb2 - self._k2y * cb2
        k4p = -self._k4x * sb4 - self._k4y * cb4
        m11, m22, m33, m44 = self._m11, self._m22, self._m33, self._m44
        # Gravity generalized forces on the absolute angles: sum m g . dc/da.
        gx, gy = self._gx, self._gy
        (p1x, p1y), (p2x, p2y), (p3x, p3y), (p4x, p4y) = self._ms
        # R(a) J (m s) = (-msy cos a - msx sin a, -msy sin a + msx cos a)
        qg1 = gx * (-p1y * c1 - p1x * s1) + gy * (-p1y * s1 + p1x * c1) + self._m2l1 * (-gx * s1 + gy * c1)
        qg2 = gx * (-p2y * c2 - p2x * s2) + gy * (-p2y * s2 + p2x * c2)
        qg3 = gx * (-p3y * c3 - p3x * s3) + gy * (-p3y * s3 + p3x * c3) + self._m4l3 * (-gx * s3 + gy * c3)
        qg4 = gx * (-p4y * c4 - p4x * s4) + gy * (-p4y * s4 + p4x * c4)
        # P = gravity - Coriolis/centrifugal (h) - M gamma, on the absolute angles.
        P1 = qg1 - k2p * w2s - m12 * gam2
        P2 = qg2 + k2p * w1s - m22 * gam2
        P3 = qg3 - k4p * w4s - m34 * gam4
        P4 = qg4 + k4p * w3s - m44 * gam4
        b1 = P1 + f21 * P2 + f41 * P4
        b3 = P3 + f23 * P2 + f43 * P4
        qd = out.qd
        qd[0] = w1
        qd[1] = w2 - w1
        qd[2] = w3
        qd[3] = w4 - w3
        qd[4] = w2 - w4
        if self._friction or self._stops:
            tj = self._tj
            if self._friction:
                visc, coul, ws, tanh = self._visc, self._coul, self._ws, math.tanh
                for j in range(5):
                    tj[j] = -(visc[j] * qd[j] + coul[j] * tanh(qd[j] / ws))
            else:
                tj[0] = tj[1] = tj[2] = tj[3] = tj[4] = 0.0
            for j, lo, hi in self._stops:
                angle = q[j]
                if angle > hi:
                    stop = -self._k_stop * (angle - hi) - self._c_stop * qd[j]
                    tj[j] += stop if stop < 0.0 else 0.0
                elif angle < lo:
                    stop = -self._k_stop * (angle - lo) - self._c_stop * qd[j]
                    tj[j] += stop if stop > 0.0 else 0.0
            b1 += tj[0] + (f21 - 1.0) * tj[1] + f41 * tj[3] + (f21 - f41) * tj[4]
            b3 += f23 * tj[1] + tj[2] + (f43 - 1.0) * tj[3] + (f23 - f43) * tj[4]
        out.g11 = m11 + 2.0 * m12 * f21 + m22 * f21 * f21 + m44 * f41 * f41
        out.g13 = m12 * f23 + m22 * f21 * f23 + f41 * (m34 + m44 * f43)
        out.g33 = m33 + 2.0 * m34 * f43 + m44 * f43 * f43 + m22 * f23 * f23
        out.b1, out.b3 = b1, b3
        out.f21, out.f23, out.f41, out.f43 = f21, f23, f41, f43
        out.a2, out.a4 = a2, a4
        jq = out.q
        jq[0], jq[1], jq[2], jq[3], jq[4] = q
        out.jx1 = -l1 * s1 - l2 * s2 * f21
        out.jy1 = l1 * c1 + l2 * c2 * f21
        out.jx3 = -l2 * s2 * f23
        out.jy3 = l2 * c2 * f23
        out.tip_x = l1 * c1 + l2 * c2
        out.tip_y = l1 * s1 + l2 * s2
        out.tip_vx = out.jx1 * w1 + out.jx3 * w3
        out.tip_vy = out.jy1 * w1 + out.jy3 * w3
        return out

    @staticmethod
    def accelerations(terms: FiveBarTerms, u1: float, u3: float) -> tuple[float, float]:
        """Solve eq 7 for (theta1'', theta3'') [rad/s^2].

        Args:
            terms: from :meth:`evaluate`.
            u1, u3: generalized forces ``A^T c + J_E^T f`` on theta1, theta3 [N*m].
        """
        r1 = terms.b1 + u1
        r3 = terms.b3 + u3
        det = terms.g11 * terms.g33 - terms.g13 * terms.g13
        return (terms.g33 * r1 - terms.g13 * r3) / det, (terms.g11 * r3 - terms.g13 * r1) / det

    @staticmethod
    def generalized_force(
        terms: FiveBarTerms, torques: Sequence[float], fx: float, fy: float
    ) -> tuple[float, float]:
        """``A^T c + J_E^T f`` [N*m] on (theta1, theta3).

        Args:
            terms: from :meth:`evaluate`.
            torques: actuator torques c at joints 1, 3, 4, 5 [N*m].
            fx, fy: force on the fingertip [N, base frame].
        """
        c0, c1, c2, c3 = torques[0], torques[1], torques[2], torques[3]
        u1 = c0 + terms.f41 * c2 + (terms.f21 - terms.f41) * c3 + terms.jx1 * fx + terms.jy1 * fy
        u3 = c1 + (terms.f43 - 1.0) * c2 + (terms.f23 - terms.f43) * c3 + terms.jx3 * fx + terms.jy3 * fy
        return u1, u3

    def energy(self, theta1: float, theta3: float, w1: float, w3: float) -> tuple[float, float]:
        """Kinetic and potential energy of the links [J]: gravity (zero at the
        base origin) and the elastic energy of the joint stops.

        Raises:
            PlantSingularityError: see :meth:`closure`.
        """
        q = self.closure(theta1, theta3)
        scratch = FiveBarTerms()
        self.evaluate(theta1, theta3, w1, w3, scratch)
        kinetic = 0.5 * (scratch.g11 * w1 * w1 + 2.0 * scratch.g13 * w1 * w3 + scratch.g33 * w3 * w3)
        a1, a3 = theta1, theta3
        a2, a4 = a1 + q[1], a3 + q[3]
        (p1x, p1y), (p2x, p2y), (p3x, p3y), (p4x, p4y) = self._ms
        L = self.params.links

        def rot(px: float, py: float, a: float) -> tuple[float, float]:
            return px * math.cos(a) - py * math.sin(a), px * math.sin(a) + py * math.cos(a)

        # Sum of m * c over the links [kg*m].
        r1 = rot(p1x, p1y, a1)
        r2 = rot(p2x, p2y, a2)
        r3 = rot(p3x, p3y, a3)
        r4 = rot(p4x, p4y, a4)
        mcx = r1[0] + r2[0] + self._m2l1 * math.cos(a1) + r3[0] + r4[0] + (L[2].mass + L[3].mass) * self._bx
        mcx += self._m4l3 * math.cos(a3)
        mcy = r1[1] + r2[1] + self._m2l1 * math.sin(a1) + r3[1] + r4[1] + (L[2].mass + L[3].mass) * self._by
        mcy += self._m4l3 * math.sin(a3)
        potential = -(self._gx * mcx + self._gy * mcy)
        for j, lo, hi in self._stops:
            excess = q[j] - hi if q[j] > hi else (q[j] - lo if q[j] < lo else 0.0)
            potential += 0.5 * self._k_stop * excess * excess
        return kinetic, potential


Derivative = Callable[[list[float], list[float]], None]


class Rk4:
    """Classic fourth-order Runge-Kutta with preallocated stage buffers.

    Args:
        size: number of states.
        derivative: ``derivative(x, dx)`` writes dx/dt of ``x`` into ``dx``.
    """

    def __init__(self, size: int, derivative: Derivative) -> None:
        self._f = derivative
        self._n = size
        self._k1 = [0.0] * size
        self._k2 = [0.0] * size
        self._k3 = [0.0] * size
        self._k4 = [0.0] * size
        self._tmp = [0.0] * size

    def step(self, x: list[float], h: float) -> None:
        """Advance ``x`` in place by ``h`` [s]."""
        f, tmp, k1, k2, k3, k4 = self._f, self._tmp, self._k1, self._k2, self._k3, self._k4
        rng = range(self._n)
        f(x, k1)
        hh = 0.5 * h
        for i in rng:
            tmp[i] = x[i] + hh * k1[i]
        f(tmp, k2)
        for i in rng:
            tmp[i] = x[i] + hh * k2[i]
        f(tmp, k3)
        for i in rng:
            tmp[i] = x[i] + h * k3[i]
        f(tmp, k4)
        h6 = h / 6.0
        for i in rng:
            x[i] += h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
