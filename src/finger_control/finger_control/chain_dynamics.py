"""The controller's model of the closed-chain dynamics of the five-bar (seed 001, eqs 3-7, 11).

Independent coordinates ``q2 = (theta1, theta3)`` [rad]. The loop is cut at
joint 5; the tree has four bodies with absolute angles ``a = (a1, a2, a3,
a4) = (theta1, theta1 + theta2, theta3, theta3 + theta4)`` [rad, base frame,
about z]: links 1, 2 (with its outer part l5), 3, 4. ``a' = F q2'`` with
``F = da/dq2`` (4, 2) [rad/rad], the orthogonal complement of the closure
constraint (eq 4), from :meth:`FiveBar.closure_jacobian`. Projected with
``F`` the tree's Lagrange equations give the Voronets equations (eq 7)::

    Gb(q) q2'' + Cb(q, q') q2' + Qb(q, q') = A^T c

* ``Gb = F^T M F`` (2, 2) [kg*m^2]: ``M`` (4, 4) the tree's mass matrix in
  ``a``: per 2R chain the constants ``I + m |s|^2`` (+ the distal link's mass
  at the proximal length) and the coupling ``m_d l_p (s_x cos b - s_y sin
  b)``, ``b`` the relative angle (the same formulas as
  :func:`finger_control.stability.reduced_inertia`);
* ``Cb = F^T (C F + M F')`` (2, 2) [kg*m^2/s]: ``C`` the tree's
  Coriolis/centrifugal matrix ``[[0, M12' w_d], [-M12' w_p, 0]]`` per chain
  (``M12' = dM12/db``), ``F'`` the time derivative of ``F`` along ``q2'``;
  with this factorisation ``Gb' - 2 Cb`` is skew-symmetric (checked in the
  tests), the property the PD laws' stability proofs use;
* ``Qb = F^T dV/da + Jc^T diag(b_joint) Jc q2' + A^T diag(b_drive) A q2'``
  [N*m]: gravity in the finger's plane (``V = -g . sum m c``, zero for the
  default horizontal finger whose gravity is along z), the joints' viscous
  friction (``Jc`` the relative-rate rows d(theta1..theta5)/dq2) and the
  drives' speed droop plus rotor viscosity on the actuated joints;
* ``A`` (4, 2) [rad/rad]: the rows of the actuated joints 1, 3, 4, 5 of the
  relative-rate closure Jacobian (eq 11); its first two rows are the
  identity (the independent joints are actuated: ``A = (I_2; A_1)``).

Mass properties, gravity and friction are read from config/sim.yaml and
config/hardware.yaml through :class:`finger_control.stability.PlantModel`;
finger_control mirrors the simulator's formulas (``finger_sim.dynamics``)
and does not import them (test_chain_dynamics compares the two). Coulomb
friction, the gears' backlash, mesh compliance and efficiency, and the drive
lag are not in the model.

Units: SI; angles [rad], rates [rad/s], torques [N*m].
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from finger_control.kinematics import ACTUATED_JOINTS, FiveBar
from finger_control.stability import LinkMass, PlantModel, StabilityError, plant_params

FloatArray = NDArray[np.float64]
Quad = tuple[float, float, float, float]
Quint = tuple[float, float, float, float, float]
_ACT = list(ACTUATED_JOINTS)


@dataclass(frozen=True)
class ChainModel:
    """The plant parameters the closed-chain model uses.

    Attributes:
        links: links 1, 2 (with its outer part l5), 3, 4.
        gravity: in-plane gravity (gx, gy) [m/s^2, base frame].
        joint_viscous: viscous friction of joints 1..5 [N*m*s/rad].
        drive_viscous: speed droop plus rotor viscosity of the drives of
            joints 1, 3, 4, 5, joint side [N*m*s/rad].

    Raises:
        StabilityError: a value is not finite, or a mass, inertia or friction is negative.
    """

    links: tuple[LinkMass, LinkMass, LinkMass, LinkMass]
    gravity: tuple[float, float] = (0.0, 0.0)
    joint_viscous: Quint = (0.0, 0.0, 0.0, 0.0, 0.0)
    drive_viscous: Quad = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        values = [v for link in self.links for v in (link.mass, link.inertia)]
        values += [*self.joint_viscous, *self.drive_viscous]
        if not all(math.isfinite(v) and v >= 0.0 for v in values):
            raise StabilityError("link masses, inertias and viscous friction must be finite and >= 0")
        if not all(math.isfinite(v) for v in self.gravity):
            raise StabilityError(f"gravity must be finite, got {self.gravity}")

    @classmethod
    def from_params(cls, params: Mapping[str, Any], *, friction: bool = True) -> ChainModel:
        """From the flat ``sim`` parameters (``links.*``, ``gravity``, ``friction.viscous``,
        ``actuator_model.*``, ``actuators.gear_ratio``).

        Args:
            params: the parameters.
            friction: include the viscous terms (False: inertia and gravity only).

        Raises:
            StabilityError: a parameter is missing or invalid.
        """
        plant = PlantModel.from_params(params)
        if "gravity" not in params:
            raise StabilityError("parameter 'gravity' is missing")
        try:
            g = [float(v) for v in params["gravity"]]
        except (TypeError, ValueError) as err:
            raise StabilityError(f"gravity must be three numbers [m/s^2], got {params['gravity']!r}") from err
        if len(g) != 3:
            raise StabilityError(f"gravity must be three numbers [m/s^2], got {params['gravity']!r}")
        drive = tuple(a + b for a, b in zip(plant.speed_droop, plant.rotor_viscous, strict=True))
        return cls(
            links=plant.links,
            gravity=(g[0], g[1]),
            joint_viscous=plant.joint_viscous if friction else (0.0,) * 5,
            drive_viscous=(drive[0], drive[1], drive[2], drive[3]) if friction else (0.0,) * 4,
        )

    @classmethod
    def from_config(cls, config_dir: str | Path | None = None, *, friction: bool = True) -> ChainModel:
        """From ``sim.yaml`` and ``hardware.yaml`` in ``config_dir`` (default: the project's config/).

        Raises:
            StabilityError: a parameter is missing or invalid.
            ParamsFileError: a file is missing or malformed.
        """
        return cls.from_params(plant_params(config_dir), friction=friction)


class ChainTerms(NamedTuple):
    """The terms of eq 7 at one state.

    Attributes:
        q: joint angles theta1..theta5 [rad].
        rates: independent rates q2' [rad/s].
        F: da/dq2, absolute link angles (4, 2) [rad/rad].
        F_dot: its time derivative along q2' (4, 2) [rad/(rad*s)].
        A: d(theta1, theta3, theta4, theta5)/dq2 (4, 2) [rad/rad] (eq 11).
        G: reduced mass matrix Gb (2, 2) [kg*m^2].
        C: Coriolis/centrifugal matrix Cb(q, q') (2, 2) [kg*m^2/s].
        Q: Qb(q, q') (2,) [N*m]: gravity and viscous friction.
    """

    q: FloatArray
    rates: FloatArray
    F: FloatArray
    F_dot: FloatArray
    A: FloatArray
    G: FloatArray
    C: FloatArray
    Q: FloatArray

    def inverse_dynamics(self, acceleration: ArrayLike, velocity: ArrayLike | None = None) -> FloatArray:
        """``phi = Gb q2''_ + Cb(q, q') v + Qb`` (2,) [N*m], the bracket of eq 12.

        Args:
            acceleration: q2'' (2,) [rad/s^2].
            velocity: the rates Cb multiplies (2,) [rad/s] (eq 17: the desired
                ones); ``None``: the state's own.
        """
        v = self.rates if velocity is None else np.asarray(velocity, dtype=float)
        return np.asarray(self.G @ np.asarray(acceleration, dtype=float) + self.C @ v + self.Q, dtype=float)


class ClosedChainDynamics:
    """Eq 7 of the five-bar in (theta1, theta3) for the controller.

    Args:
        finger: the kinematics (nominal geometry).
        model: mass properties, gravity and friction.
    """

    def __init__(self, finger: FiveBar, model: ChainModel) -> None:
        self.finger = finger
        self.model = model
        g = finger.geometry
        L1, L2, L3, L4 = model.links
        self._m11 = L1.inertia + L1.mass * (L1.com_x**2 + L1.com_y**2) + L2.mass * g.l1**2
        self._m22 = L2.inertia + L2.mass * (L2.com_x**2 + L2.com_y**2)
        self._m33 = L3.inertia + L3.mass * (L3.com_x**2 + L3.com_y**2) + L4.mass * g.l3**2
        self._m44 = L4.inertia + L4.mass * (L4.com_x**2 + L4.com_y**2)
        self._k2 = (L2.mass * g.l1 * L2.com_x, L2.mass * g.l1 * L2.com_y)
        self._k4 = (L4.mass * g.l3 * L4.com_x, L4.mass * g.l3 * L4.com_y)
        self._bj = np.diag(np.asarray(model.joint_viscous, dtype=float))
        self._bd = np.diag(np.asarray(model.drive_viscous, dtype=float))

    def mass_matrix_tree(self, q: ArrayLike) -> FloatArray:
        """The tree's mass matrix M in the absolute angles a (4, 4) [kg*m^2]."""
        qq = np.asarray(q, dtype=float)
        b2, b4 = float(qq[1]), float(qq[3])
        m12 = self._k2[0] * math.cos(b2) - self._k2[1] * math.sin(b2)
        m34 = self._k4[0] * math.cos(b4) - self._k4[1] * math.sin(b4)
        return np.array(
            [
                [self._m11, m12, 0.0, 0.0],
                [m12, self._m22, 0.0, 0.0],
                [0.0, 0.0, self._m33, m34],
                [0.0, 0.0, m34, self._m44],
            ]
        )

    def potential(self, q: ArrayLike) -> float:
        """Gravity potential ``V = -g . sum m c`` [J] (zero at the base origin; in-plane gravity)."""
        qq = np.asarray(q, dtype=float)
        a = _absolute(qq)
        g = self.finger.geometry
        L1, L2, L3, L4 = self.model.links
        gx, gy = self.model.gravity
        bx, by = g.base3
        mc = _moment(L1, a[0]) + _moment(L2, a[1]) + _moment(L3, a[2]) + _moment(L4, a[3])
        mc = mc + L2.mass * g.l1 * np.array([math.cos(a[0]), math.sin(a[0])])
        mc = mc + L4.mass * g.l3 * np.array([math.cos(a[2]), math.sin(a[2])])
        mc = mc + (L3.mass + L4.mass) * np.array([bx, by])
        return -(gx * float(mc[0]) + gy * float(mc[1]))

    def gravity_gradient(self, q: ArrayLike) -> FloatArray:
        """dV/da (4,) [N*m] on the absolute angles."""
        qq = np.asarray(q, dtype=float)
        a = _absolute(qq)
        g = self.finger.geometry
        L1, L2, L3, L4 = self.model.links
        grav = np.array(self.model.gravity)
        d1 = _moment_rate(L1, a[0]) + L2.mass * g.l1 * np.array([-math.sin(a[0]), math.cos(a[0])])
        d2 = _moment_rate(L2, a[1])
        d3 = _moment_rate(L3, a[2]) + L4.mass * g.l3 * np.array([-math.sin(a[2]), math.cos(a[2])])
        d4 = _moment_rate(L4, a[3])
        return np.array([-grav @ d1, -grav @ d2, -grav @ d3, -grav @ d4])

    def terms(
        self, q2: ArrayLike, rates: ArrayLike, *, friction_rates: ArrayLike | None = None
    ) -> ChainTerms:
        """The terms at the pose the nominal closure gives for ``q2`` (2,) [rad] (see :meth:`terms_at`).

        Raises:
            FingerKinematicsError: the loop does not close there, or the pose is (near) singular.
        """
        return self.terms_at(self.finger.forward(q2), rates, friction_rates=friction_rates)

    def terms_at(
        self, q: ArrayLike, rates: ArrayLike, *, friction_rates: ArrayLike | None = None
    ) -> ChainTerms:
        """The terms at the closed pose ``q`` (5,) [rad] with the rates ``q2'`` (2,) [rad/s].

        Args:
            q: joint angles theta1..theta5 [rad].
            rates: q2' [rad/s] (Cb's rates and ``terms.rates``).
            friction_rates: the rates the viscous part of Qb is evaluated at [rad/s];
                ``None``: ``rates``. The controller passes the desired rates, so the
                model's friction is a feed-forward and the drives' physical damping is
                left to damp the delayed loop.

        Raises:
            FingerKinematicsError: ``q`` is (near) singular.
        """
        qq = np.asarray(q, dtype=float)
        w2 = np.asarray(rates, dtype=float)
        wf = w2 if friction_rates is None else np.asarray(friction_rates, dtype=float)
        jc = self.finger.closure_jacobian(qq)
        F = np.vstack([jc[0], jc[0] + jc[1], jc[2], jc[2] + jc[3]])
        A = jc[_ACT]
        F_dot = self.complement_rate(qq, F, w2)
        M = self.mass_matrix_tree(qq)
        w = F @ w2
        b2, b4 = float(qq[1]), float(qq[3])
        k2p = -self._k2[0] * math.sin(b2) - self._k2[1] * math.cos(b2)
        k4p = -self._k4[0] * math.sin(b4) - self._k4[1] * math.cos(b4)
        Ct = np.array(
            [
                [0.0, k2p * w[1], 0.0, 0.0],
                [-k2p * w[0], 0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0, k4p * w[3]],
                [0.0, 0.0, -k4p * w[2], 0.0],
            ]
        )
        G = F.T @ M @ F
        C = F.T @ (Ct @ F + M @ F_dot)
        Q = F.T @ self.gravity_gradient(qq) + (jc.T @ self._bj @ jc + A.T @ self._bd @ A) @ wf
        return ChainTerms(qq, w2, F, F_dot, A, 0.5 * (G + G.T), C, np.asarray(Q, dtype=float))

    def complement_rate(self, q: ArrayLike, F: ArrayLike, rates: ArrayLike) -> FloatArray:
        """``F' = dF/dt`` along ``q2'`` (4, 2) [rad/(rad*s)], differentiating the closure rates.

        With ``s = sin(a2 - a4)``: ``F[1] = (l1 sin(a4 - a1), l3 sin(a3 - a4)) / (d s)`` and
        ``F[3] = (l1 sin(a2 - a1), l3 sin(a3 - a2)) / (l4 s)``, ``d = l2 - l5``.
        """
        qq = np.asarray(q, dtype=float)
        a1, a2, a3, a4 = _absolute(qq)
        w = np.asarray(F, dtype=float) @ np.asarray(rates, dtype=float)
        w1, w2, w3, w4 = float(w[0]), float(w[1]), float(w[2]), float(w[3])
        g = self.finger.geometry
        d = g.l2 - g.l5
        s = math.sin(a2 - a4)
        cs_rate = math.cos(a2 - a4) * (w2 - w4)

        def quotient(k: float, angle: float, angle_rate: float) -> float:
            # d/dt [k sin(angle) / s]
            return k * (math.cos(angle) * angle_rate * s - math.sin(angle) * cs_rate) / (s * s)

        return np.array(
            [
                (0.0, 0.0),
                (quotient(g.l1 / d, a4 - a1, w4 - w1), quotient(g.l3 / d, a3 - a4, w3 - w4)),
                (0.0, 0.0),
                (quotient(g.l1 / g.l4, a2 - a1, w2 - w1), quotient(g.l3 / g.l4, a3 - a2, w3 - w2)),
            ]
        )

    def kinetic_energy(self, q: ArrayLike, rates: ArrayLike) -> float:
        """``1/2 q2'^T Gb q2'`` [J]."""
        w2 = np.asarray(rates, dtype=float)
        jc = self.finger.closure_jacobian(q)
        F = np.vstack([jc[0], jc[0] + jc[1], jc[2], jc[2] + jc[3]])
        return float(0.5 * w2 @ (F.T @ self.mass_matrix_tree(q) @ F) @ w2)


def _absolute(q: FloatArray) -> tuple[float, float, float, float]:
    return float(q[0]), float(q[0] + q[1]), float(q[2]), float(q[2] + q[3])


def _moment(link: LinkMass, angle: float) -> FloatArray:
    """m R(angle) s [kg*m]: the link's first mass moment about its proximal joint, base frame."""
    c, s = math.cos(angle), math.sin(angle)
    return link.mass * np.array([c * link.com_x - s * link.com_y, s * link.com_x + c * link.com_y])


def _moment_rate(link: LinkMass, angle: float) -> FloatArray:
    """d/dangle of :func:`_moment` [kg*m/rad]."""
    c, s = math.cos(angle), math.sin(angle)
    return link.mass * np.array([-s * link.com_x - c * link.com_y, c * link.com_x - s * link.com_y])
