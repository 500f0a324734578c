"""Closed-loop stability of the compliance control with one cycle of delay (issue 10).

A stiffness is *realisable* when eq 34 of seed 000 has admissible joint
stiffnesses; it is *stable* only if the sampled loop around the plant's
inertia, its damping and the controller's delay decays. This module
linearises that loop about a pose at rest and checks the eigenvalues of its
discrete transition matrix. It runs at parameter-validation time (numpy,
scipy), not per control cycle.

Plant (continuous time, linearised about a rest pose ``q``):

* links: the Voronets equations of seed 001 eq 7 in ``q2 = (theta1,
  theta3)``, ``G q2'' = A^T m - C q2' - K_env q2`` with the reduced inertia
  ``G = F^T M F`` (eq 7; ``F`` the orthogonal complement of eq 4, ``M`` the
  mass matrix of the tree cut at joint 5), built by :func:`reduced_inertia`
  from the link masses of config/sim.yaml with the same formulas as the
  simulator's ``finger_sim.dynamics`` (mirrored, not imported: finger_control
  does not depend on finger_sim); ``A`` (4, 2) the rows of ``F`` of the
  actuated joints 1, 3, 4, 5; ``C = F^T diag(b) F`` the joints' viscous
  friction; ``K_env``, ``D_env`` an optional environment at the tip (the wall),
  ``J_E^T K_env J_E``;
* drives: a first-order lag ``d' = (c - d) / time_constant`` of the command
  ``c``; a driven ultrasonic motor with ``speed_droop > 0`` is a massless
  rotor whose torque falls with its speed (viscous ``speed_droop +
  rotor_viscous`` [N*m*s/rad, joint side]) as in the simulator; without droop
  the rotor keeps its reflected inertia ``rotor_inertia * ratio^2``;
* gears: the mesh spring-damper (``gear_stiffness``, ``gear_damping``) in
  contact (backlash, dead zone, efficiency and Coulomb friction are
  nonlinear and left out: they are small-signal dissipative or keep the
  teeth in contact through the prestress), or rigid (``gear_stiffness =
  None``).

Controller (discrete, period ``T = 1 / rate``): it samples the pose, computes
``c_k = -(K_q (q_k - q_eq) + D_q w_k)`` and the drives receive it
``delay_cycles`` periods later, held constant (zero-order hold) over a period.
``w_k`` is the joint rate the damping uses: the measured rates
(``velocity_cutoff = 0``) or, like the controller's ``velocity_cutoff > 0``,
the backward difference of the sampled pose through the first-order low-pass
``w_k = w_{k-1} + alpha ((q_k - q_{k-1}) / T - w_{k-1})``, ``alpha = 1 -
exp(-2 pi f_c T)``. The feedback of each scheme (controller.py):

* ``joint_based``: four spring-dampers on the actuated joints,
  ``K_q = diag(k) A``, ``D_q = diag(d) A`` (:func:`joint_based_feedback`);
* ``operational``: ``K_phiphi = J^T K J`` (eq 1 of seed 000's former scheme) on
  the base joints 1, 3 and damping ``d_1, d_3``; joints 4, 5 idle
  (:func:`operational_feedback`).

The augmented state ``[plant, delayed commands, q_{k-1}, w_{k-1}]`` evolves
as ``X_{k+1} = Phi X_k``; the loop is stable with margin when the spectral
radius ``rho(Phi) <= exp(-min_decay_rate * T)``, i.e. every mode decays at
least at ``min_decay_rate`` [1/s]. :func:`nearest_stable_stiffness` scales an
unstable K down along the ray to the origin by bisection.

Units: SI; angles [rad], torques [N*m], tip stiffness [N/m] in the base
frame, joint stiffness [N*m/rad], damping [N*m*s/rad], rates [Hz].
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from finger_control.errors import FingerControlError, StiffnessInfeasibleError
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar
from finger_control.params_file import default_config_dir, load_params
from finger_control.stiffness import synthesize_joint_stiffness

FloatArray = NDArray[np.float64]
Quad = tuple[float, float, float, float]
Quint = tuple[float, float, float, float, float]

#: Default margin: every mode must decay at least this fast [1/s] (time constant 1 s).
DEFAULT_MIN_DECAY_RATE = 1.0


class StabilityError(FingerControlError, ValueError):
    """A loop model is malformed, or no stable stiffness exists where one is looked for."""


class FeedbackScheme(StrEnum):
    """How the controller applies the stiffness (the values of ``scheme`` in controller.yaml)."""

    JOINT_BASED = "joint_based"
    OPERATIONAL = "operational"


@dataclass(frozen=True)
class LinkMass:
    """Mass properties of one link in its own frame (as ``finger_sim.dynamics.LinkInertia``).

    Attributes:
        mass: [kg].
        com_x: centre of mass along the link from its proximal joint [m].
        com_y: centre of mass across the link, to its left [m].
        inertia: moment of inertia about the centre of mass, about z [kg*m^2].
    """

    mass: float
    com_x: float
    com_y: float
    inertia: float


def _floats(params: Mapping[str, Any], name: str, count: int) -> tuple[float, ...]:
    if name not in params:
        raise StabilityError(f"parameter {name!r} is missing")
    try:
        values = tuple(float(v) for v in params[name])
    except (TypeError, ValueError) as err:
        raise StabilityError(f"parameter {name!r} must be {count} numbers, got {params[name]!r}") from err
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise StabilityError(f"parameter {name!r} must be {count} finite numbers, got {params[name]!r}")
    return values


def _quad(values: Sequence[float]) -> Quad:
    return float(values[0]), float(values[1]), float(values[2]), float(values[3])


def plant_params(config_dir: str | Path | None = None) -> dict[str, Any]:
    """The simulator's flat parameters from ``hardware.yaml`` and ``sim.yaml`` in ``config_dir``
    (default: the project's config/): what the controller's plant models are read from.

    Raises:
        ParamsFileError: a file is missing or malformed.
    """
    folder = Path(config_dir) if config_dir is not None else default_config_dir()
    return load_params([folder / "hardware.yaml", folder / "sim.yaml"], node_name="sim")


@dataclass(frozen=True)
class PlantModel:
    """The simulated finger's parameters that enter the linearised loop.

    Attributes:
        links: links 1, 2 (with its outer part l5), 3, 4.
        joint_viscous: viscous friction of joints 1..5 [N*m*s/rad].
        rotor_inertia: rotor inertia reflected to the joint, ``J_rotor N^2`` [kg*m^2]
            (used only for rotors without speed droop).
        rotor_viscous: rotor viscous friction, joint side [N*m*s/rad].
        speed_droop: slope of the driven motor's torque-speed line, joint side
            [N*m*s/rad]; > 0 makes the rotor massless (as in the simulator).
        time_constant: first-order lag of the drive torque [s] (0: none).
        gear_stiffness: mesh stiffness [N*m/rad]; ``None``: rigid gears.
        gear_damping: mesh damping [N*m*s/rad].

    Raises:
        StabilityError: a negative value or a non-positive gear stiffness.
    """

    links: tuple[LinkMass, LinkMass, LinkMass, LinkMass]
    joint_viscous: Quint
    rotor_inertia: Quad
    rotor_viscous: Quad
    speed_droop: Quad
    time_constant: Quad
    gear_stiffness: Quad | None
    gear_damping: Quad = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        values = [v for link in self.links for v in (link.mass, link.inertia)]
        values += [*self.joint_viscous, *self.rotor_inertia, *self.rotor_viscous]
        values += [*self.speed_droop, *self.time_constant, *self.gear_damping]
        if not all(math.isfinite(v) and v >= 0.0 for v in values):
            raise StabilityError("plant masses, inertias, friction, droop and time constants must be >= 0")
        if self.gear_stiffness is not None and not all(
            math.isfinite(v) and v > 0.0 for v in self.gear_stiffness
        ):
            raise StabilityError(f"gear_stiffness must be > 0 [N*m/rad], got {self.gear_stiffness}")
        for i in range(4):
            massless = self.speed_droop[i] > 0.0
            if not massless and self.rotor_inertia[i] == 0.0 and self.gear_stiffness is not None:
                raise StabilityError(f"actuator {i}: a rotor without droop needs rotor_inertia > 0")
            if massless and self.speed_droop[i] + self.rotor_viscous[i] + self.gear_damping[i] == 0.0:
                raise StabilityError(f"actuator {i}: degenerate massless rotor")

    @classmethod
    def from_params(cls, params: Mapping[str, Any], *, rigid_gears: bool = False) -> PlantModel:
        """From the flat parameters of config/sim.yaml (node ``sim``) merged with config/hardware.yaml.

        Reads ``links.{mass,com_x,com_y,inertia}``, ``friction.viscous``,
        ``actuator_model.{rotor_inertia,rotor_viscous,speed_droop,time_constant,
        gear_stiffness,gear_damping}`` and ``actuators.gear_ratio``.

        Raises:
            StabilityError: a parameter is missing or invalid.
        """
        mass = _floats(params, "links.mass", 4)
        com_x = _floats(params, "links.com_x", 4)
        com_y = _floats(params, "links.com_y", 4)
        inertia = _floats(params, "links.inertia", 4)
        links = tuple(LinkMass(mass[i], com_x[i], com_y[i], inertia[i]) for i in range(4))
        visc = _floats(params, "friction.viscous", 5)
        p = "actuator_model."
        ratio = _floats(params, "actuators.gear_ratio", 4)
        rotor = _floats(params, p + "rotor_inertia", 4)
        droop = _floats(params, p + "speed_droop", 4) if p + "speed_droop" in params else (0.0,) * 4
        return cls(
            links=(links[0], links[1], links[2], links[3]),
            joint_viscous=(visc[0], visc[1], visc[2], visc[3], visc[4]),
            rotor_inertia=_quad([j * n * n for j, n in zip(rotor, ratio, strict=True)]),
            rotor_viscous=_quad(_floats(params, p + "rotor_viscous", 4)),
            speed_droop=_quad(droop),
            time_constant=_quad(_floats(params, p + "time_constant", 4)),
            gear_stiffness=None if rigid_gears else _quad(_floats(params, p + "gear_stiffness", 4)),
            gear_damping=_quad(_floats(params, p + "gear_damping", 4)),
        )

    @classmethod
    def from_config(cls, config_dir: str | Path | None = None, *, rigid_gears: bool = False) -> PlantModel:
        """From ``sim.yaml`` and ``hardware.yaml`` in ``config_dir`` (default: the project's config/).

        Raises:
            StabilityError: a parameter is missing or invalid.
            ParamsFileError: a file is missing or malformed.
        """
        return cls.from_params(plant_params(config_dir), rigid_gears=rigid_gears)

    def without_droop(self) -> PlantModel:
        """The same plant with ``speed_droop = 0`` (rotors keep their inertia)."""
        return replace(self, speed_droop=(0.0, 0.0, 0.0, 0.0))


def reduced_inertia(finger: FiveBar, links: Sequence[LinkMass], q: ArrayLike) -> FloatArray:
    """Reduced mass matrix ``G = F^T M F`` in (theta1, theta3), (2, 2) [kg*m^2] (seed 001 eq 7).

    ``M`` is the mass matrix of the tree cut at joint 5 in the absolute angles
    ``a = (theta1, Phi, theta3, psi)`` (Phi = theta1 + theta2 the angle of link
    2, psi = theta3 + theta4 that of link 4), two 2R chains each with the
    constant diagonal ``I + m |s|^2`` (+ the distal link's mass at the proximal
    length) and the coupling ``m_2 l_1 (s_x cos b - s_y sin b)``, ``b`` the
    relative angle; ``F = da/dq2`` comes from the closure (seed 001 eq 4,
    :meth:`FiveBar.closure_jacobian`). Rotor inertias are not included.

    Args:
        finger: the kinematics (link lengths).
        links: links 1, 2, 3, 4.
        q: joint angles theta1..theta5 [rad].

    Raises:
        FingerKinematicsError: ``q`` is (near) singular.
    """
    L1, L2, L3, L4 = links
    g = finger.geometry
    qq = np.asarray(q, dtype=float)
    jc = finger.closure_jacobian(qq)
    F = np.vstack([jc[0], jc[0] + jc[1], jc[2], jc[2] + jc[3]])
    m11 = L1.inertia + L1.mass * (L1.com_x**2 + L1.com_y**2) + L2.mass * g.l1**2
    m22 = L2.inertia + L2.mass * (L2.com_x**2 + L2.com_y**2)
    m33 = L3.inertia + L3.mass * (L3.com_x**2 + L3.com_y**2) + L4.mass * g.l3**2
    m44 = L4.inertia + L4.mass * (L4.com_x**2 + L4.com_y**2)
    b2, b4 = float(qq[1]), float(qq[3])
    m12 = L2.mass * g.l1 * (L2.com_x * math.cos(b2) - L2.com_y * math.sin(b2))
    m34 = L4.mass * g.l3 * (L4.com_x * math.cos(b4) - L4.com_y * math.sin(b4))
    M = np.array([[m11, m12, 0.0, 0.0], [m12, m22, 0.0, 0.0], [0.0, 0.0, m33, m34], [0.0, 0.0, m34, m44]])
    G = F.T @ M @ F
    return np.asarray(0.5 * (G + G.T), dtype=float)


@dataclass(frozen=True)
class Feedback:
    """The controller's linearised state feedback on the actuated joints.

    Attributes:
        position_gain: ``K_q`` (4, 2) [N*m/rad]: commanded torques of joints
            1, 3, 4, 5 per deviation of (theta1, theta3), sign: ``c = -K_q dq``.
        rate_gain: ``D_q`` (4, 2) [N*m*s/rad]: per rate of (theta1, theta3).
    """

    position_gain: FloatArray
    rate_gain: FloatArray

    def __post_init__(self) -> None:
        for name in ("position_gain", "rate_gain"):
            arr = np.array(getattr(self, name), dtype=float)
            if arr.shape != (4, 2) or not np.all(np.isfinite(arr)):
                raise StabilityError(f"{name} must be a finite (4, 2) array, got shape {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)


def joint_based_feedback(A: ArrayLike, k: ArrayLike, damping: ArrayLike) -> Feedback:
    """Four joint spring-dampers: ``K_q = diag(k) A``, ``D_q = diag(d) A``.

    Args:
        A: d(theta1, theta3, theta4, theta5)/d(theta1, theta3), (4, 2) [rad/rad].
        k: joint stiffnesses of joints 1, 3, 4, 5 [N*m/rad].
        damping: joint damping [N*m*s/rad] (4).
    """
    a = np.asarray(A, dtype=float)
    return Feedback(np.asarray(k, dtype=float)[:, None] * a, np.asarray(damping, dtype=float)[:, None] * a)


def operational_feedback(forward_jacobian: ArrayLike, K: ArrayLike, damping: ArrayLike) -> Feedback:
    """The former scheme: ``K_phiphi = J^T K J`` and ``d_1, d_3`` on the base joints, joints 4, 5 idle.

    Args:
        forward_jacobian: J = d(x, y)/d(theta1, theta3), (2, 2) [m/rad].
        K: tip stiffness (2, 2) [N/m].
        damping: joint damping [N*m*s/rad] (4; the first two are used).
    """
    J = np.asarray(forward_jacobian, dtype=float)
    d = np.asarray(damping, dtype=float)
    Kp = np.zeros((4, 2))
    Kp[:2] = J.T @ np.asarray(K, dtype=float) @ J
    Dp = np.zeros((4, 2))
    Dp[0, 0], Dp[1, 1] = d[0], d[1]
    return Feedback(Kp, Dp)


@dataclass(frozen=True)
class StabilityResult:
    """Verdict on one closed loop.

    Attributes:
        stable: every mode decays at least at ``min_decay_rate``.
        spectral_radius: largest |eigenvalue| of the discrete transition matrix.
        decay_rate: ``-ln(spectral_radius) * rate`` [1/s]; negative: the slowest mode grows.
        frequency: frequency of that mode [Hz] (0 for a real mode).
        reason: a sentence saying why.
    """

    stable: bool
    spectral_radius: float
    decay_rate: float
    frequency: float
    reason: str


@dataclass(frozen=True)
class ContinuousPlant:
    """The linearised plant ``x' = A x + B c``; ``q2 = x[:2]``, ``q2' = x[2:4]``.

    Attributes:
        a: (n, n) state matrix.
        b: (n, 4) input matrix (commanded torques of joints 1, 3, 4, 5 [N*m]).
    """

    a: FloatArray
    b: FloatArray


def continuous_plant(
    mass_matrix: ArrayLike,
    closure_jacobian: ArrayLike,
    plant: PlantModel,
    *,
    environment_stiffness: ArrayLike | None = None,
    environment_damping: ArrayLike | None = None,
    forward_jacobian: ArrayLike | None = None,
) -> ContinuousPlant:
    """The plant's linear model about a rest pose (see the module docstring).

    Args:
        mass_matrix: reduced link inertia in (theta1, theta3) (2, 2) [kg*m^2]
            (e.g. :func:`reduced_inertia`); rotor inertias are added here.
        closure_jacobian: d(theta1..theta5)/d(theta1, theta3) (5, 2) at the pose.
        plant: the plant parameters.
        environment_stiffness: tip stiffness of the surroundings (2, 2) [N/m]
            (e.g. the wall ``[[0, 0], [0, k_wall]]``); needs ``forward_jacobian``.
        environment_damping: tip damping of the surroundings (2, 2) [N*s/m].
        forward_jacobian: J = d(x, y)/d(theta1, theta3) (2, 2) [m/rad].

    Raises:
        StabilityError: malformed input.
    """
    M = np.array(mass_matrix, dtype=float)
    Jc = np.asarray(closure_jacobian, dtype=float)
    if M.shape != (2, 2) or Jc.shape != (5, 2) or not (np.all(np.isfinite(M)) and np.all(np.isfinite(Jc))):
        raise StabilityError("mass_matrix must be (2, 2) and closure_jacobian (5, 2), finite")
    A = Jc[list(ACTUATED_JOINTS)]
    C = Jc.T @ np.diag(plant.joint_viscous) @ Jc
    Kenv = np.zeros((2, 2))
    if environment_stiffness is not None or environment_damping is not None:
        if forward_jacobian is None:
            raise StabilityError("an environment at the tip needs the forward_jacobian")
        J = np.asarray(forward_jacobian, dtype=float)
        if environment_stiffness is not None:
            Kenv = J.T @ np.asarray(environment_stiffness, dtype=float) @ J
        if environment_damping is not None:
            C = C + J.T @ np.asarray(environment_damping, dtype=float) @ J
    compliant = plant.gear_stiffness is not None
    massless = [plant.speed_droop[i] > 0.0 for i in range(4)]
    lagged = [plant.time_constant[i] > 0.0 for i in range(4)]
    if not compliant:
        for i in range(4):
            if not massless[i]:
                M = M + plant.rotor_inertia[i] * np.outer(A[i], A[i])
    # State layout: q (2), v (2), lagged drives, gaps, rotor rates.
    idx_d: dict[int, int] = {}
    idx_g: dict[int, int] = {}
    idx_w: dict[int, int] = {}
    n = 4
    for i in range(4):
        if lagged[i]:
            idx_d[i], n = n, n + 1
    if compliant:
        for i in range(4):
            idx_g[i], n = n, n + 1
        for i in range(4):
            if not massless[i]:
                idx_w[i], n = n, n + 1
    a = np.zeros((n, n))
    b = np.zeros((n, 4))

    def drive(i: int) -> tuple[FloatArray, FloatArray]:
        """The drive torque of actuator i as (row over states, row over inputs)."""
        sx, su = np.zeros(n), np.zeros(4)
        if lagged[i]:
            sx[idx_d[i]] = 1.0
        else:
            su[i] = 1.0
        return sx, su

    qd_row = [np.concatenate([[0.0, 0.0], A[i], np.zeros(n - 4)]) for i in range(4)]
    mesh_x = np.zeros((4, n))
    mesh_u = np.zeros((4, 4))
    for i in range(4):
        dx, du = drive(i)
        b_rotor = plant.speed_droop[i] + plant.rotor_viscous[i]
        if not compliant:
            # Rigid gear: the rotor moves with the joint; droop and rotor friction damp it.
            mesh_x[i] = dx - b_rotor * qd_row[i]
            mesh_u[i] = du
            continue
        kg = plant.gear_stiffness[i] if plant.gear_stiffness is not None else 0.0
        cg = plant.gear_damping[i]
        g_row = np.zeros(n)
        g_row[idx_g[i]] = 1.0
        if massless[i]:
            # Torque balance of a massless rotor: drive - b w = kg gap + cg (w - qdj).
            w_x = (dx - kg * g_row + cg * qd_row[i]) / (b_rotor + cg)
            w_u = du / (b_rotor + cg)
        else:
            w_x = np.zeros(n)
            w_x[idx_w[i]] = 1.0
            w_u = np.zeros(4)
        mesh_x[i] = kg * g_row + cg * (w_x - qd_row[i])
        mesh_u[i] = cg * w_u
        a[idx_g[i]] = w_x - qd_row[i]
        b[idx_g[i]] = w_u
        if not massless[i]:
            j = plant.rotor_inertia[i]
            a[idx_w[i]] = (dx - mesh_x[i] - plant.rotor_viscous[i] * w_x) / j
            b[idx_w[i]] = (du - mesh_u[i]) / j
    Minv = np.linalg.inv(M)
    a[0, 2] = a[1, 3] = 1.0
    force_x = A.T @ mesh_x
    force_x[:, 0:2] -= Kenv
    force_x[:, 2:4] -= C
    a[2:4] = Minv @ force_x
    b[2:4] = Minv @ (A.T @ mesh_u)
    for i in range(4):
        if lagged[i]:
            tc = plant.time_constant[i]
            a[idx_d[i], idx_d[i]] = -1.0 / tc
            b[idx_d[i], i] = 1.0 / tc
    return ContinuousPlant(a, b)


def discretize(plant: ContinuousPlant, period: float) -> tuple[FloatArray, FloatArray]:
    """Zero-order-hold discretisation ``(Ad, Bd)`` over ``period`` [s] (matrix exponential)."""
    from scipy.linalg import expm

    n, m = plant.b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n] = plant.a
    big[:n, n:] = plant.b
    e = expm(big * period)
    return np.asarray(e[:n, :n], dtype=float), np.asarray(e[:n, n:], dtype=float)


def closed_loop_matrix(
    plant: ContinuousPlant,
    feedback: Feedback,
    rate: float,
    *,
    delay_cycles: int = 1,
    velocity_cutoff: float = 0.0,
) -> FloatArray:
    """Transition matrix ``Phi`` of the sampled loop (see the module docstring).

    State ``X_k = [x_k, c_{k-1} .. c_{k-N}, q_{k-1}, w_{k-1}]`` (the last two
    only with ``velocity_cutoff > 0``), ``N = delay_cycles``.

    Args:
        plant: the continuous plant.
        feedback: the controller's gains.
        rate: control rate [Hz].
        delay_cycles: periods between sampling and applying a command (>= 0).
        velocity_cutoff: 0: damping on the sampled rates; > 0: on the low-passed
            backward difference of the sampled pose, cutoff [Hz].

    Raises:
        StabilityError: a non-positive rate, negative delay or cutoff.
    """
    if not (math.isfinite(rate) and rate > 0.0):
        raise StabilityError(f"rate must be > 0 [Hz], got {rate}")
    if delay_cycles < 0 or not (math.isfinite(velocity_cutoff) and velocity_cutoff >= 0.0):
        raise StabilityError("delay_cycles and velocity_cutoff must be >= 0")
    T = 1.0 / rate
    Ad, Bd = discretize(plant, T)
    n = Ad.shape[0]
    N = delay_cycles
    diff = velocity_cutoff > 0.0
    size = n + 4 * N + (4 if diff else 0)
    iq, iw = n + 4 * N, n + 4 * N + 2
    Kq, Dq = feedback.position_gain, feedback.rate_gain
    # c_k as a row block over X_k.
    ck = np.zeros((4, size))
    ck[:, 0:2] = -Kq
    if diff:
        alpha = 1.0 - math.exp(-2.0 * math.pi * velocity_cutoff * T)
        # w_k = (1 - alpha) w_{k-1} + alpha / T (q_k - q_{k-1})
        wk = np.zeros((2, size))
        wk[:, 0:2] = alpha / T * np.eye(2)
        wk[:, iq : iq + 2] = -alpha / T * np.eye(2)
        wk[:, iw : iw + 2] = (1.0 - alpha) * np.eye(2)
        ck += -Dq @ wk
    else:
        ck[:, 2:4] += -Dq
    phi = np.zeros((size, size))
    phi[:n, :n] = Ad
    if N == 0:
        phi[:n] += Bd @ ck
    else:
        last = n + 4 * (N - 1)
        phi[:n, last : last + 4] += Bd
        phi[n : n + 4] = ck
        for j in range(1, N):
            phi[n + 4 * j : n + 4 * j + 4, n + 4 * (j - 1) : n + 4 * j] = np.eye(4)
    if diff:
        phi[iq : iq + 2, 0:2] = np.eye(2)
        phi[iw : iw + 2] = wk
    return phi


def assess(phi: ArrayLike, rate: float, min_decay_rate: float = DEFAULT_MIN_DECAY_RATE) -> StabilityResult:
    """Stable with margin when ``rho(Phi) <= exp(-min_decay_rate / rate)``.

    Args:
        phi: the transition matrix.
        rate: control rate [Hz].
        min_decay_rate: slowest admissible decay [1/s] (>= 0).
    """
    eig = np.linalg.eigvals(np.asarray(phi, dtype=float))
    mags = np.abs(eig)
    k = int(np.argmax(mags))
    rho = float(mags[k])
    decay = -math.log(rho) * rate if rho > 0.0 else math.inf
    freq = abs(float(np.angle(eig[k]))) * rate / (2.0 * math.pi)
    bound = math.exp(-min_decay_rate / rate)
    stable = rho <= bound
    mode = f"the slowest mode ({freq:.4g} Hz)" if freq > 0.0 else "the slowest mode (real)"
    if stable:
        reason = (
            f"stable: spectral radius {rho:.6f} <= {bound:.6f}, {mode} decays at {decay:.4g} 1/s "
            f"(margin {min_decay_rate:g} 1/s) at {rate:g} Hz"
        )
    elif rho < 1.0:
        reason = (
            f"too little margin: spectral radius {rho:.6f} > {bound:.6f}, {mode} decays at only "
            f"{decay:.4g} 1/s (< {min_decay_rate:g} 1/s) at {rate:g} Hz"
        )
    else:
        reason = (
            f"unstable: spectral radius {rho:.6f} >= 1, {mode} grows at {-decay:.4g} 1/s at {rate:g} Hz"
        )
    return StabilityResult(stable, rho, decay, freq, reason)


@dataclass(frozen=True)
class LoopModel:
    """Everything but the stiffness that decides whether the loop is stable.

    Attributes:
        finger: the kinematics.
        plant: the plant parameters.
        rate: control rate [Hz] (``can.cycle_rate``).
        damping: the controller's joint damping (joints 1, 3, 4, 5) [N*m*s/rad].
        delay_cycles: periods of delay between sampling and actuation.
        velocity_cutoff: 0 or the controller's ``velocity_cutoff`` [Hz].
        min_decay_rate: margin [1/s].
        environment_stiffness: (2, 2) [N/m] at the tip, or None (free space).
        environment_damping: (2, 2) [N*s/m] at the tip, or None.
    """

    finger: FiveBar
    plant: PlantModel
    rate: float = 1000.0
    damping: Quad = (0.03, 0.03, 0.03, 0.03)
    delay_cycles: int = 1
    velocity_cutoff: float = 0.0
    min_decay_rate: float = DEFAULT_MIN_DECAY_RATE
    environment_stiffness: tuple[tuple[float, float], tuple[float, float]] | None = None
    environment_damping: tuple[tuple[float, float], tuple[float, float]] | None = None

    def plant_at(self, q: ArrayLike) -> ContinuousPlant:
        """The linear plant at the joint angles ``q`` (5) [rad].

        Raises:
            FingerKinematicsError: ``q`` is (near) singular.
        """
        M = reduced_inertia(self.finger, self.plant.links, q)
        return continuous_plant(
            M,
            self.finger.closure_jacobian(q),
            self.plant,
            environment_stiffness=self.environment_stiffness,
            environment_damping=self.environment_damping,
            forward_jacobian=self.finger.forward_jacobian(q),
        )

    def check(self, q: ArrayLike, feedback: Feedback) -> StabilityResult:
        """Stability of ``feedback`` at the pose ``q``."""
        phi = closed_loop_matrix(
            self.plant_at(q),
            feedback,
            self.rate,
            delay_cycles=self.delay_cycles,
            velocity_cutoff=self.velocity_cutoff,
        )
        return assess(phi, self.rate, self.min_decay_rate)

    def check_joint_stiffness(self, q: ArrayLike, k: ArrayLike) -> StabilityResult:
        """Joint-based scheme with the joint stiffnesses ``k`` (4) [N*m/rad] at ``q``."""
        A = self.finger.closure_jacobian(q)[list(ACTUATED_JOINTS)]
        return self.check(q, joint_based_feedback(A, k, self.damping))

    def check_operational(self, q: ArrayLike, K: ArrayLike) -> StabilityResult:
        """Operational scheme with the tip stiffness ``K`` (2, 2) [N/m] at ``q``."""
        return self.check(q, operational_feedback(self.finger.forward_jacobian(q), K, self.damping))


@dataclass(frozen=True)
class SynthesisBounds:
    """The bounded synthesis of eq 34-40 the joint-based controller runs.

    Attributes:
        weights: diagonal of W (4).
        k_min: lowest joint stiffness [N*m/rad].
        k_max: highest joint stiffness [N*m/rad].
    """

    weights: Quad = (1.0, 1.0, 1.0, 1.0)
    k_min: float = 0.1
    k_max: float = 100.0


def check_stiffness(
    model: LoopModel,
    q: ArrayLike,
    K: ArrayLike,
    scheme: FeedbackScheme | str,
    *,
    bounds: SynthesisBounds | None = None,
    tau: ArrayLike | None = None,
) -> StabilityResult:
    """Stability of the tip stiffness ``K`` (2, 2) [N/m] at ``q`` under ``scheme``.

    Joint-based: the joint stiffnesses come from the bounded synthesis
    (:func:`finger_control.stiffness.synthesize_joint_stiffness`) with the
    actuator torques ``tau`` (4) [N*m] (default: unloaded, zeros).

    Raises:
        StiffnessInfeasibleError: joint-based and K is not realisable at ``q``.
        FingerKinematicsError: ``q`` is (near) singular.
    """
    scheme = FeedbackScheme(scheme)
    if scheme is FeedbackScheme.OPERATIONAL:
        return model.check_operational(q, K)
    b = bounds if bounds is not None else SynthesisBounds()
    G = model.finger.actuated_jacobian(q)
    H = model.finger.actuated_hessian(q)
    t = np.zeros(4) if tau is None else np.asarray(tau, dtype=float)
    k = synthesize_joint_stiffness(G, H, K, t, weights=b.weights, k_min=b.k_min, k_max=b.k_max)
    return model.check_joint_stiffness(q, k)


def worst(results: Iterable[StabilityResult]) -> StabilityResult:
    """The result with the largest spectral radius.

    Raises:
        StabilityError: no results.
    """
    out = max(results, key=lambda r: r.spectral_radius, default=None)
    if out is None:
        raise StabilityError("no stability results to compare")
    return out


@dataclass(frozen=True)
class NearestStable:
    """The stable stiffness nearest to an unstable request along the ray to the origin.

    Attributes:
        stiffness: ``scale * K`` (2, 2) [N/m].
        scale: in (0, 1]; 1 when the request itself is stable.
        result: the stability of ``stiffness``.
        requested: the request's own result.
    """

    stiffness: FloatArray
    scale: float
    result: StabilityResult
    requested: StabilityResult


def nearest_stable_stiffness(
    check: Callable[[FloatArray], StabilityResult],
    K: ArrayLike,
    *,
    tolerance: float = 1e-3,
    min_scale: float = 1e-3,
) -> NearestStable:
    """Largest ``s`` in (0, 1] with ``s K`` stable, by bisection on ``s`` [-].

    The rule: the nearest stable stiffness keeps the request's shape
    (direction in the space of symmetric matrices) and scales its magnitude
    down; stiffness drives the delay instability, so the loop is stable for
    small enough gains. The search halves ``s`` from 1 until ``check`` says
    stable, then bisects between the last unstable and the first stable scale
    until they are ``tolerance`` apart (relative). A scale whose stiffness is
    not realisable (``StiffnessInfeasibleError``, e.g. below ``k_min``) ends
    the downward search.

    Args:
        check: the verdict for a stiffness (2, 2) [N/m], e.g. the worst over the
            task's poses (:func:`check_stiffness`, :func:`worst`).
        K: the request (2, 2) [N/m].
        tolerance: relative width of the final bracket.
        min_scale: smallest scale tried.

    Raises:
        StabilityError: no stable, realisable scale in ``[min_scale, 1]``.
        StiffnessInfeasibleError: the request itself is not realisable.
    """
    Km = np.asarray(K, dtype=float)
    requested = check(Km)
    if requested.stable:
        return NearestStable(Km.copy(), 1.0, requested, requested)
    hi = 1.0
    lo = 0.5
    found: StabilityResult | None = None
    while lo >= min_scale:
        try:
            r = check(lo * Km)
        except StiffnessInfeasibleError as err:
            raise StabilityError(
                f"no stable stiffness along the ray: {lo:g} K is not realisable ({err.reason}); "
                f"the request: {requested.reason}"
            ) from err
        if r.stable:
            found = r
            break
        hi, lo = lo, 0.5 * lo
    if found is None:
        raise StabilityError(f"no stable stiffness down to {min_scale:g} K; the request: {requested.reason}")
    while hi - lo > tolerance * hi:
        mid = 0.5 * (lo + hi)
        try:
            r = check(mid * Km)
        except StiffnessInfeasibleError:
            hi = mid  # not usable either: keep the bracket on the realisable, stable side
            continue
        if r.stable:
            lo, found = mid, r
        else:
            hi = mid
    return NearestStable(lo * Km, lo, found, requested)
