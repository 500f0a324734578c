"""Kinematics of the redundantly actuated five-bar finger (seed 000, eqs 5-35).

Frames and numbering (docs/ARCHITECTURE.md): base frame with its origin at
joint 1, x along the wall, y towards (and into) it, angles counter-clockwise
about z. Joints are numbered as in the paper:

* left chain: joint 1 (base, at the origin) - link 1 (``l1``) - joint 2 -
  link 2 (``l2``) - fingertip; absolute angle of link 2 is
  ``Phi = theta1 + theta2`` (eq 7);
* right chain: joint 3 (base, at ``base3``) - link 3 (``l3``) - joint 4 -
  link 4 (``l4``) - joint 5 - link 5 (``l5``) - fingertip, with
  ``theta3 + theta4 + theta5 = Phi`` (eq 7);
* link 5 is the *outer* part of link 2, so joint 5 sits on link 2 at the
  distance ``l2 - l5`` from joint 2 (eqs 5-6 with the common end point).

The closed loop is therefore joint 1 - joint 2 - joint 5 - joint 4 - joint 3.
The independent joints are theta1 and theta3; the actuated ones are joints
1, 3, 4, 5 (:data:`ACTUATED_JOINTS`).

Working mode. Three signs pick one of the eight branches of the mechanism:
``left_elbow = sign(sin theta2)``, ``right_elbow = sign(sin theta4)`` (the
inverse-kinematics branches of the two chains) and ``coupler =
sign(sin theta5)`` (the forward-kinematics, i.e. assembly, branch: on which
side of the line joint 2 - joint 4 joint 5 lies). The "folded-in" right chain
of the paper is one choice of ``right_elbow``. :meth:`FiveBar.inverse` and
:meth:`FiveBar.forward` both refuse poses outside the configured mode, so
``forward((q[0], q[2]))`` returns exactly the ``q`` that ``inverse`` gave.

Singularities. With ``s_i = sin(theta_i)`` the forward Jacobian
``J = d(x, y)/d(theta1, theta3)`` has ``det J = -l1 l2 l3 s2 s4 / ((l2 - l5) s5)``:
it loses rank when a chain is stretched or folded (``s2 = 0`` or ``s4 = 0``)
and blows up when the closure circles are tangent (``s5 = 0``, joints 2, 5, 4
collinear). Both show as a large condition number ``cond(J) = sigma_max /
sigma_min`` (dimensionless: all entries of J are in m/rad). Every pose whose
``cond(J)`` exceeds ``FiveBarGeometry.max_condition`` is treated as singular
and raises :class:`~finger_control.errors.FingerKinematicsError`; no method
returns NaN.

Angles. All angles returned are wrapped to ``(-pi, pi]`` [rad].

The Jacobians and the Hessian are closed form (implicit differentiation of
the two 2R chains and of the loop closure), written with scalar math so they
are cheap enough for a 1 kHz loop.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from finger_control.errors import FingerKinematicsError
from finger_control.params_file import load_params

FloatArray = NDArray[np.float64]

#: Indices into the joint vector ``q`` (joints 1..5) of the actuated joints 1, 3, 4, 5.
ACTUATED_JOINTS: tuple[int, int, int, int] = (0, 2, 3, 4)

#: Default bound on cond(d(x, y)/d(theta1, theta3)) beyond which a pose counts as singular.
DEFAULT_MAX_CONDITION = 50.0

_TWO_PI = 2.0 * math.pi


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped to ``(-pi, pi]`` [rad]."""
    wrapped = math.remainder(angle, _TWO_PI)
    if wrapped <= -math.pi:
        wrapped += _TWO_PI
    return wrapped


def _sign_of(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value not in (1, -1):
        raise FingerKinematicsError(f"{name} must be +1 or -1, got {value!r}")
    return int(value)


def _length(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FingerKinematicsError(f"{name} must be a number [m], got {value!r}")
    length = float(value)
    if not math.isfinite(length) or length <= 0.0:
        raise FingerKinematicsError(f"{name} must be a positive finite length [m], got {value!r}")
    return length


@dataclass(frozen=True)
class FiveBarGeometry:
    """Link lengths, right base and working mode of the five-bar finger.

    Attributes:
        l1: link 1, joint 1 to joint 2 [m].
        l2: link 2, joint 2 to the fingertip [m].
        l3: link 3, joint 3 to joint 4 [m].
        l4: link 4, joint 4 to joint 5 [m].
        l5: outer part of link 2, joint 5 to the fingertip [m]; ``l5 < l2``.
        base3: position of joint 3 in the base frame (x, y) [m].
        left_elbow: sign of sin(theta2) in the working mode, +1 or -1.
        right_elbow: sign of sin(theta4) in the working mode, +1 or -1.
        max_condition: bound on the condition number of the forward Jacobian
            d(x, y)/d(theta1, theta3) (dimensionless, > 1); poses above it
            are treated as singular.
        coupler: sign of sin(theta5) in the working mode (the assembly branch
            of the forward kinematics), +1 or -1.

    Raises:
        FingerKinematicsError: a length is not positive and finite,
            ``l2 <= l5``, a mode is not +1/-1, ``base3`` is not two finite
            numbers, or ``max_condition`` is not finite and > 1.
    """

    l1: float
    l2: float
    l3: float
    l4: float
    l5: float
    base3: tuple[float, float]
    left_elbow: int
    right_elbow: int
    max_condition: float = DEFAULT_MAX_CONDITION
    coupler: int = -1

    def __post_init__(self) -> None:
        for name in ("l1", "l2", "l3", "l4", "l5"):
            object.__setattr__(self, name, _length(getattr(self, name), f"geometry.{name}"))
        if self.l2 <= self.l5:
            raise FingerKinematicsError(
                f"link 5 is the outer part of link 2, so l2 must exceed l5 (l2={self.l2} m, l5={self.l5} m)"
            )
        try:
            bx, by = (float(v) for v in self.base3)
        except (TypeError, ValueError) as err:
            raise FingerKinematicsError(f"base3 must be (x, y) [m], got {self.base3!r}") from err
        if not (math.isfinite(bx) and math.isfinite(by)):
            raise FingerKinematicsError(f"base3 must be finite, got {self.base3!r}")
        object.__setattr__(self, "base3", (bx, by))
        for name in ("left_elbow", "right_elbow", "coupler"):
            object.__setattr__(self, name, _sign_of(getattr(self, name), f"geometry.{name}"))
        bound = self.max_condition
        if (
            isinstance(bound, bool)
            or not isinstance(bound, (int, float))
            or not math.isfinite(bound)
            or bound <= 1.0
        ):
            raise FingerKinematicsError(f"max_condition must be a finite number > 1, got {bound!r}")
        object.__setattr__(self, "max_condition", float(bound))

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> FiveBarGeometry:
        """Geometry from flat dotted parameter names, as in ``config/finger.yaml``.

        Reads ``geometry.l1`` .. ``geometry.l5``, ``geometry.base3_x``,
        ``geometry.base3_y`` [m], ``geometry.left_elbow``,
        ``geometry.right_elbow`` and, when present, ``geometry.coupler`` and
        ``geometry.max_condition`` (else the dataclass defaults).

        Raises:
            FingerKinematicsError: a required name is missing or a value is invalid.
        """

        def get(name: str) -> Any:
            key = f"geometry.{name}"
            if key not in params:
                raise FingerKinematicsError(f"geometry parameter {key!r} is missing")
            return params[key]

        return cls(
            l1=get("l1"),
            l2=get("l2"),
            l3=get("l3"),
            l4=get("l4"),
            l5=get("l5"),
            base3=(get("base3_x"), get("base3_y")),
            left_elbow=get("left_elbow"),
            right_elbow=get("right_elbow"),
            max_condition=params.get("geometry.max_condition", DEFAULT_MAX_CONDITION),
            coupler=params.get("geometry.coupler", -1),
        )

    @classmethod
    def from_params_file(cls, path: str | Path) -> FiveBarGeometry:
        """Geometry from the ``/**`` section of a ROS 2 params file.

        Raises:
            FingerKinematicsError: the file lacks a geometry key or a value is invalid.
            ParamsFileError: the file is missing or not a params file.
        """
        params = load_params(path)
        try:
            return cls.from_params(params)
        except FingerKinematicsError as err:
            raise FingerKinematicsError(f"{path}: {err}") from err


def _as_joints(q: ArrayLike) -> tuple[float, float, float, float, float]:
    arr = np.asarray(q, dtype=float)
    if arr.shape != (5,):
        raise FingerKinematicsError(f"q must hold the five joint angles [rad], got shape {arr.shape}")
    t1, t2, t3, t4, t5 = arr.tolist()
    if not all(map(math.isfinite, (t1, t2, t3, t4, t5))):
        raise FingerKinematicsError(f"q must be finite, got {arr.tolist()}")
    return t1, t2, t3, t4, t5


def _as_pair(value: ArrayLike, what: str) -> tuple[float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,):
        raise FingerKinematicsError(f"{what} must have two elements, got shape {arr.shape}")
    a, b = arr.tolist()
    if not (math.isfinite(a) and math.isfinite(b)):
        raise FingerKinematicsError(f"{what} must be finite, got {arr.tolist()}")
    return a, b


Sym2 = tuple[float, float, float]


def _sym_comb(  # noqa: PLR0917 (private scalar helper)
    wa: float,
    a: tuple[float, float],
    b: tuple[float, float],
    wc: float,
    c: tuple[float, float],
    d: tuple[float, float],
) -> Sym2:
    """Symmetric part of ``wa a b^T + wc c d^T`` as (xx, xy, yy)."""
    return (
        wa * a[0] * b[0] + wc * c[0] * d[0],
        0.5 * (wa * (a[0] * b[1] + a[1] * b[0]) + wc * (c[0] * d[1] + c[1] * d[0])),
        wa * a[1] * b[1] + wc * c[1] * d[1],
    )


def _quad(m: Sym2, u: tuple[float, float], v: tuple[float, float]) -> float:
    """``u^T M v`` for the symmetric M = (xx, xy, yy)."""
    return u[0] * v[0] * m[0] + (u[0] * v[1] + u[1] * v[0]) * m[1] + u[1] * v[1] * m[2]


class FiveBar:
    """Forward/inverse kinematics, Jacobians and Hessian of the five-bar finger.

    Args:
        geometry: link lengths, right base and working mode.
    """

    def __init__(self, geometry: FiveBarGeometry) -> None:
        self.geometry = geometry
        self._d = geometry.l2 - geometry.l5  # joint 2 to joint 5 along link 2 [m]

    # ------------------------------------------------------------------ poses
    def tip(self, q: ArrayLike) -> FloatArray:
        """Fingertip position (x, y) [m, base frame] from the left chain (eqs 5-6)."""
        t1, t2, _, _, _ = _as_joints(q)
        g = self.geometry
        phi = t1 + t2
        return np.array(
            [g.l1 * math.cos(t1) + g.l2 * math.cos(phi), g.l1 * math.sin(t1) + g.l2 * math.sin(phi)]
        )

    def joint_points(self, q: ArrayLike) -> FloatArray:
        """Joint and tip positions, (6, 2) [m, base frame].

        Rows: joint 1 (origin), joint 2, joint 5, fingertip (from the left
        chain), joint 4, joint 3 (``base3``) from the right chain, so the rows
        trace the mechanism as one polyline.
        """
        t1, t2, t3, _, _ = _as_joints(q)
        g = self.geometry
        phi = t1 + t2
        p2 = (g.l1 * math.cos(t1), g.l1 * math.sin(t1))
        p5 = (p2[0] + self._d * math.cos(phi), p2[1] + self._d * math.sin(phi))
        tip = (p2[0] + g.l2 * math.cos(phi), p2[1] + g.l2 * math.sin(phi))
        bx, by = g.base3
        p4 = (bx + g.l3 * math.cos(t3), by + g.l3 * math.sin(t3))
        return np.array([(0.0, 0.0), p2, p5, tip, p4, (bx, by)])

    def closure_residual(self, q: ArrayLike) -> float:
        """How far ``q`` is from closing the loop [m].

        The larger of the distances between joint 5 as reached by the left
        and by the right chain, and between the fingertip as reached by the
        two chains (the latter also measures the angle closure of eq 7).
        """
        t1, t2, t3, t4, t5 = _as_joints(q)
        g = self.geometry
        phi = t1 + t2
        psi = t3 + t4
        phi_r = psi + t5
        p2x, p2y = g.l1 * math.cos(t1), g.l1 * math.sin(t1)
        p5lx, p5ly = p2x + self._d * math.cos(phi), p2y + self._d * math.sin(phi)
        bx, by = g.base3
        p5rx = bx + g.l3 * math.cos(t3) + g.l4 * math.cos(psi)
        p5ry = by + g.l3 * math.sin(t3) + g.l4 * math.sin(psi)
        tlx, tly = p2x + g.l2 * math.cos(phi), p2y + g.l2 * math.sin(phi)
        trx, try_ = p5rx + g.l5 * math.cos(phi_r), p5ry + g.l5 * math.sin(phi_r)
        return max(math.hypot(p5lx - p5rx, p5ly - p5ry), math.hypot(tlx - trx, tly - try_))

    # ------------------------------------------------------------ kinematics
    def forward(self, qa: ArrayLike) -> FloatArray:
        """All five joint angles from the independent ones (theta1, theta3).

        Joint 5 is where the circle of radius ``l2 - l5`` about joint 2 meets
        the circle of radius ``l4`` about joint 4, on the side the configured
        ``coupler`` sign selects.

        Args:
            qa: (theta1, theta3) [rad].

        Returns:
            (theta1 .. theta5) [rad], each in (-pi, pi].

        Raises:
            FingerKinematicsError: the circles do not meet (unreachable), the
                pose is in another elbow mode, or it is (near) singular.
        """
        t1, t3 = _as_pair(qa, "qa (theta1, theta3)")
        t1, t3 = wrap_angle(t1), wrap_angle(t3)
        g = self.geometry
        d, l4 = self._d, g.l4
        p2x, p2y = g.l1 * math.cos(t1), g.l1 * math.sin(t1)
        bx, by = g.base3
        p4x, p4y = bx + g.l3 * math.cos(t3), by + g.l3 * math.sin(t3)
        wx, wy = p4x - p2x, p4y - p2y
        r = math.hypot(wx, wy)
        if not (abs(d - l4) < r < d + l4):
            raise FingerKinematicsError(
                f"forward kinematics: joints 2 and 4 are {r * 1e3:.3f} mm apart, outside "
                f"({abs(d - l4) * 1e3:.3f}, {(d + l4) * 1e3:.3f}) mm: the loop cannot close "
                f"at theta1={t1:.6g} rad, theta3={t3:.6g} rad"
            )
        a = (d * d - l4 * l4 + r * r) / (2.0 * r)
        h = math.sqrt(max(d * d - a * a, 0.0))
        ux, uy = wx / r, wy / r
        sigma = -g.coupler  # sign of (p4 - p2) x (p5 - p2) = -sign(sin theta5)
        p5x = p2x + a * ux - sigma * h * uy
        p5y = p2y + a * uy + sigma * h * ux
        phi = math.atan2(p5y - p2y, p5x - p2x)
        psi = math.atan2(p5y - p4y, p5x - p4x)
        q = (t1, wrap_angle(phi - t1), t3, wrap_angle(psi - t3), wrap_angle(phi - psi))
        self._check_mode(q, "forward kinematics")
        self._check_condition(q, "forward kinematics")
        return np.array(q)

    def inverse(self, tip_xy: ArrayLike) -> FloatArray:
        """All five joint angles that put the fingertip at ``tip_xy``.

        Args:
            tip_xy: fingertip (x, y) [m, base frame].

        Returns:
            (theta1 .. theta5) [rad], each in (-pi, pi].

        Raises:
            FingerKinematicsError: the target is out of reach of either chain,
                its pose is in another coupler (assembly) mode, or it is (near)
                singular.
        """
        x, y = _as_pair(tip_xy, "tip_xy (x, y)")
        g = self.geometry
        t1, t2 = self._two_link(x, y, g.l1, g.l2, g.left_elbow, "left chain (l1, l2)", (x, y))
        phi = t1 + t2
        p5x = x - g.l5 * math.cos(phi)
        p5y = y - g.l5 * math.sin(phi)
        bx, by = g.base3
        t3, t4 = self._two_link(p5x - bx, p5y - by, g.l3, g.l4, g.right_elbow, "right chain (l3, l4)", (x, y))
        q = (t1, t2, t3, t4, wrap_angle(phi - t3 - t4))
        self._check_mode(q, "inverse kinematics")
        self._check_condition(q, "inverse kinematics")
        return np.array(q)

    @staticmethod
    def _two_link(  # noqa: PLR0917 (private helper, all scalars)
        x: float, y: float, la: float, lb: float, elbow: int, chain: str, target: tuple[float, float]
    ) -> tuple[float, float]:
        r2 = x * x + y * y
        c = (r2 - la * la - lb * lb) / (2.0 * la * lb)
        if not -1.0 < c < 1.0:
            raise FingerKinematicsError(
                f"tip ({target[0]:.6g}, {target[1]:.6g}) m is out of reach of the {chain}: "
                f"distance {math.sqrt(r2) * 1e3:.3f} mm not in "
                f"({abs(la - lb) * 1e3:.3f}, {(la + lb) * 1e3:.3f}) mm"
            )
        elbow_angle = elbow * math.acos(c)
        base = math.atan2(y, x) - math.atan2(lb * math.sin(elbow_angle), la + lb * math.cos(elbow_angle))
        return wrap_angle(base), wrap_angle(elbow_angle)

    def _check_mode(self, q: tuple[float, float, float, float, float], what: str) -> None:
        g = self.geometry
        signs = (
            math.copysign(1.0, math.sin(q[1])),
            math.copysign(1.0, math.sin(q[3])),
            math.copysign(1.0, math.sin(q[4])),
        )
        wanted = (g.left_elbow, g.right_elbow, g.coupler)
        if signs != wanted:
            raise FingerKinematicsError(
                f"{what}: pose q={[round(v, 6) for v in q]} rad is in mode "
                "(sign sin theta2, theta4, theta5) = "
                f"{tuple(int(s) for s in signs)}, not the configured working mode {wanted}"
            )

    # -------------------------------------------------------------- Jacobians
    def condition_number(self, q: ArrayLike) -> float:
        """cond(d(x, y)/d(theta1, theta3)) at ``q`` (dimensionless; ``inf`` at a singularity)."""
        return self._condition(_as_joints(q))

    def _condition(self, q: tuple[float, float, float, float, float]) -> float:
        # cond(J) = cond(s5 J); s5 J is finite everywhere (see the module docstring).
        t1, t2, t3, t4, t5 = q
        g = self.geometry
        d = self._d
        phi = t1 + t2
        psi = t3 + t4
        s5 = math.sin(t5)
        cphi, sphi = math.cos(phi), math.sin(phi)
        k1 = g.l2 * g.l1 * math.sin(psi - t1) / d
        m00 = -s5 * g.l1 * math.sin(t1) - k1 * sphi
        m10 = s5 * g.l1 * math.cos(t1) + k1 * cphi
        k3 = -g.l2 * g.l3 * math.sin(t4) / d
        m01 = -k3 * sphi
        m11 = k3 * cphi
        det = abs(m00 * m11 - m01 * m10)
        fro2 = m00 * m00 + m01 * m01 + m10 * m10 + m11 * m11
        if det <= 1e-300 or fro2 == 0.0:
            return math.inf
        disc = math.sqrt(max(fro2 * fro2 - 4.0 * det * det, 0.0))
        return (fro2 + disc) / (2.0 * det)

    def _check_condition(self, q: tuple[float, float, float, float, float], what: str) -> None:
        cond = self._condition(q)
        if not cond <= self.geometry.max_condition:
            raise FingerKinematicsError(
                f"{what}: pose q={[round(v, 6) for v in q]} rad is (near) singular: "
                f"cond(d(x,y)/d(theta1,theta3)) = {cond:.4g} > "
                f"max_condition {self.geometry.max_condition:.4g}"
            )

    def _closure_rates(
        self, q: tuple[float, float, float, float, float]
    ) -> tuple[float, float, float, float]:
        """dPhi/dtheta1, dPhi/dtheta3, dpsi/dtheta1, dpsi/dtheta3 (eqs 13-18), psi = theta3 + theta4."""
        t1, t2, t3, t4, t5 = q
        g = self.geometry
        d = self._d
        phi = t1 + t2
        psi = t3 + t4
        s5 = math.sin(t5)
        dphi1 = g.l1 * math.sin(psi - t1) / (d * s5)
        dphi3 = -g.l3 * math.sin(t4) / (d * s5)
        dpsi1 = g.l1 * math.sin(phi - t1) / (g.l4 * s5)
        dpsi3 = -g.l3 * math.sin(phi - t3) / (g.l4 * s5)
        return dphi1, dphi3, dpsi1, dpsi3

    def closure_jacobian(self, q: ArrayLike) -> FloatArray:
        """d(theta1 .. theta5)/d(theta1, theta3), (5, 2) [rad/rad] (eqs 18, 21).

        Raises:
            FingerKinematicsError: ``q`` is (near) singular.
        """
        qt = _as_joints(q)
        self._check_condition(qt, "closure Jacobian")
        dphi1, dphi3, dpsi1, dpsi3 = self._closure_rates(qt)
        return np.array(
            [
                (1.0, 0.0),
                (dphi1 - 1.0, dphi3),
                (0.0, 1.0),
                (dpsi1, dpsi3 - 1.0),
                (dphi1 - dpsi1, dphi3 - dpsi3),
            ]
        )

    def forward_jacobian(self, q: ArrayLike) -> FloatArray:
        """d(x, y)/d(theta1, theta3), (2, 2) [m/rad] (eq 25, the paper's [G_a^u]).

        Raises:
            FingerKinematicsError: ``q`` is (near) singular.
        """
        qt = _as_joints(q)
        self._check_condition(qt, "forward Jacobian")
        t1, t2 = qt[0], qt[1]
        g = self.geometry
        phi = t1 + t2
        dphi1, dphi3, _, _ = self._closure_rates(qt)
        nx, ny = -g.l2 * math.sin(phi), g.l2 * math.cos(phi)
        return np.array(
            [
                (-g.l1 * math.sin(t1) + nx * dphi1, nx * dphi3),
                (g.l1 * math.cos(t1) + ny * dphi1, ny * dphi3),
            ]
        )

    def actuated_jacobian(self, q: ArrayLike) -> FloatArray:
        """d(theta1, theta3, theta4, theta5)/d(x, y), (4, 2) [rad/m] (eqs 29-30, [G_u^p]).

        Row i holds (a_i, b_i) of eq 30 for actuated joint ``ACTUATED_JOINTS[i]``.

        Raises:
            FingerKinematicsError: ``q`` is (near) singular.
        """
        qt = _as_joints(q)
        self._check_condition(qt, "actuated Jacobian")
        grads, _ = self._inverse_derivatives(qt, hessian=False)
        return np.array(grads)

    def actuated_hessian(self, q: ArrayLike) -> FloatArray:
        """d^2(theta1, theta3, theta4, theta5)/d(x, y)^2, (4, 2, 2) [rad/m^2] (eq 35).

        Element ``[k, i, j]`` is d/du_j (d phi_k / d u_i) with u = (x, y) and
        phi_k the actuated joint ``ACTUATED_JOINTS[k]``; each plane is symmetric.

        Raises:
            FingerKinematicsError: ``q`` is (near) singular.
        """
        qt = _as_joints(q)
        self._check_condition(qt, "actuated Hessian")
        _, hessians = self._inverse_derivatives(qt, hessian=True)
        return np.array(hessians)

    def _inverse_derivatives(
        self, q: tuple[float, float, float, float, float], hessian: bool
    ) -> tuple[list[tuple[float, float]], list[tuple[tuple[float, float], tuple[float, float]]]]:
        """Gradients (and Hessians) of theta1, theta3, theta4, theta5 with respect to the tip.

        Left chain: u = l1 e(theta1) + l2 e(Phi); right chain:
        p5 = u - l5 e(Phi) = base3 + l3 e(theta3) + l4 e(psi), with
        e(a) = (cos a, sin a), n(a) = (-sin a, cos a) = de/da.
        """
        t1, t2, t3, t4, _ = q
        g = self.geometry
        l1, l2, l3, l4, l5 = g.l1, g.l2, g.l3, g.l4, g.l5
        phi = t1 + t2
        psi = t3 + t4
        c1, s1 = math.cos(t1), math.sin(t1)
        cf, sf = math.cos(phi), math.sin(phi)
        c3, s3 = math.cos(t3), math.sin(t3)
        cp, sp = math.cos(psi), math.sin(psi)
        s2, c2 = math.sin(t2), math.cos(t2)
        s4, c4 = math.sin(t4), math.cos(t4)

        # Left chain: dtheta1/du = e(Phi)/(l1 s2), dPhi/du = -e(theta1)/(l2 s2).
        g1 = (cf / (l1 * s2), sf / (l1 * s2))
        gf = (-c1 / (l2 * s2), -s1 / (l2 * s2))
        # Joint 5 moves with the tip: P = dp5/du = I - l5 n(Phi) gf^T.
        nfx, nfy = -sf, cf
        p00 = 1.0 - l5 * nfx * gf[0]
        p01 = -l5 * nfx * gf[1]
        p10 = -l5 * nfy * gf[0]
        p11 = 1.0 - l5 * nfy * gf[1]
        # Right chain w.r.t. p5: dtheta3/dp5 = e(psi)/(l3 s4), dpsi/dp5 = -e(theta3)/(l4 s4).
        g3p = (cp / (l3 * s4), sp / (l3 * s4))
        gpp = (-c3 / (l4 * s4), -s3 / (l4 * s4))
        # Chain rule: gradient w.r.t. u = P^T gradient w.r.t. p5.
        g3 = (p00 * g3p[0] + p10 * g3p[1], p01 * g3p[0] + p11 * g3p[1])
        gp = (p00 * gpp[0] + p10 * gpp[1], p01 * gpp[0] + p11 * gpp[1])
        g4 = (gp[0] - g3[0], gp[1] - g3[1])
        g5 = (gf[0] - gp[0], gf[1] - gp[1])
        grads = [g1, g3, g4, g5]
        if not hessian:
            return grads, []
        # Hessians as symmetric triples (d2/dx2, d2/dxdy, d2/dy2); each term is symmetrised,
        # which is exact because the Hessians are symmetric and the operations linear.
        g2 = (gf[0] - g1[0], gf[1] - g1[1])
        nf = (nfx, nfy)
        inv_a, inv_b = 1.0 / (l1 * s2), c2 / (l1 * s2 * s2)
        h1 = _sym_comb(inv_a, nf, gf, -inv_b, (cf, sf), g2)
        inv_a, inv_b = 1.0 / (l2 * s2), c2 / (l2 * s2 * s2)
        hf = _sym_comb(-inv_a, (-s1, c1), g1, inv_b, (c1, s1), g2)
        # Right chain Hessians with respect to p5.
        g4p = (gpp[0] - g3p[0], gpp[1] - g3p[1])
        inv_a, inv_b = 1.0 / (l3 * s4), c4 / (l3 * s4 * s4)
        h3p = _sym_comb(inv_a, (-sp, cp), gpp, -inv_b, (cp, sp), g4p)
        inv_a, inv_b = 1.0 / (l4 * s4), c4 / (l4 * s4 * s4)
        hpp = _sym_comb(-inv_a, (-s3, c3), g3p, inv_b, (c3, s3), g4p)
        # Pull back through p5(u): P^T h P + sum_m g_m d^2 p5_m/du^2, with
        # d^2 p5_m / du_i du_j = l5 e(Phi)_m gf_i gf_j - l5 n(Phi)_m hf_ij.
        col0 = (p00, p10)
        col1 = (p01, p11)
        gfgf = (gf[0] * gf[0], gf[0] * gf[1], gf[1] * gf[1])

        def pulled(hp: Sym2, gpv: tuple[float, float]) -> Sym2:
            ge = l5 * (gpv[0] * cf + gpv[1] * sf)
            gn = -l5 * (gpv[0] * nfx + gpv[1] * nfy)
            return (
                _quad(hp, col0, col0) + ge * gfgf[0] + gn * hf[0],
                _quad(hp, col0, col1) + ge * gfgf[1] + gn * hf[1],
                _quad(hp, col1, col1) + ge * gfgf[2] + gn * hf[2],
            )

        h3 = pulled(h3p, g3p)
        hp = pulled(hpp, gpp)
        h4 = (hp[0] - h3[0], hp[1] - h3[1], hp[2] - h3[2])
        h5 = (hf[0] - hp[0], hf[1] - hp[1], hf[2] - hp[2])
        return grads, [((m[0], m[1]), (m[1], m[2])) for m in (h1, h3, h4, h5)]
