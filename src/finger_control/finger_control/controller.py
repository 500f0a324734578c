"""The compliance controller core: joint-based stiffness with four actuators (seed 000).

Pure (no rclpy): :class:`ComplianceController` turns the four pot angles and
rates (and optionally the F/T wrench) into the four actuator torques, once
per control cycle, and keeps its state readable after every update.

Per cycle:

1. *Estimation* (:mod:`finger_control.estimation`): least squares on the
   closure from the four pots, a pot that does not fit is left out; no
   consistent estimate stops commanding (zero torques, ``status`` FAULT).
2. *Task* (:mod:`finger_control.hybrid_task`): the desired tip ``u_d`` along
   x, and ``dy = F_target / K_yy`` inside the wall along y (eq 41), plus the
   optional integral force correction from the measured wrench.
3. *Joint targets*: ``phi_d = inverse(u_d)`` for joints 1, 3, 4, 5; they move
   with ``u_d``, which never jumps (the task starts from the measured tip,
   and every change restarts it from the present desired point).
4. *Torques*, by the active scheme:

   - ``joint_based`` (the paper's proposal): every actuator is a spring-damper
     about its joint target, ``tau_i = k_i (phi_d,i - phi_i) - d_i phi_i'``
     plus an optional tip-force-free prestress (:mod:`finger_control.prestress`),
     with the joint stiffnesses from eqs 34-40 (the scalar fast path
     :func:`finger_control.joint_synthesis.fast_synthesize`, equal to
     ``synthesize_joint_stiffness``), bounded to ``[k_min, k_max]``, at the
     current pose of the task: ``stiffness_pose`` ``planned`` (default) takes
     the equilibrium the task plans (the desired tip, on the wall surface while
     pressing), ``measured`` the estimated pose (whose pose dependence adds
     ``G^T diag(e) dk/du`` to the stiffness under load: 3.7 % at 3 N on the
     simulator against 0.1 % planned). With ``preload_correction`` the
     ``tau`` fed to eq 34 is the spring torque the actuators apply there
     (clipped to the torque limits; a fixed point over the cycles), so the
     ``T_phi . H`` term is compensated (Fig 7); without it ``tau = 0`` (Fig 6).
   - ``operational`` (the former scheme, eqs 1-3): the joint-space stiffness
     ``K_phiphi = J^T K J`` of the two base joints, ``J = d(x, y)/d(theta1,
     theta3)`` at the same pose, ``tau_a = K_phiphi (theta_a,d - theta_a)
     - d theta_a'``; joints 4 and 5 idle (zero torque, drive enabled).

   Damping uses the joint rates given to :meth:`ComplianceController.update`,
   or with ``velocity_cutoff > 0`` the differentiated fused pose.

5. *Limits and blends*: each scheme clips to its torque limits; stiffness and
   force-target changes follow ramps along a positive definite path
   (:mod:`finger_control.stiffness_ramp`); a change of scheme, preload
   switch, weights, bounds, damping or limits blends the torques of the old
   and the new law over ``ramp_time``; after (re)start the torque scale rises
   from 0 to 1 over ``ramp_time``; then the drives' dead zone is
   pre-compensated (``deadband_compensation``).

Reported ``realised`` stiffness: eq 34 with the joint stiffnesses and the
spring torques actually commanded (physics always has the ``T_phi . H``
term, whatever the scheme leaves out). ``tip_force``: the force the spring
torques make the fingertip apply, ``G^T tau`` (eq 28) [N].

Units: rad, rad/s, m, N, N*m, s; actuator order joints 1, 3, 4, 5.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from finger_control.controller_settings import ControllerSettings, Scheme, StiffnessCheck
from finger_control.errors import FingerKinematicsError, StiffnessInfeasibleError
from finger_control.estimation import EstimationError, JointEstimate, JointStateEstimator
from finger_control.hybrid_task import HybridTask, TaskPhase, TaskPoint
from finger_control.joint_synthesis import fast_synthesize
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.prestress import Signs, choose_signs, prestress
from finger_control.stiffness import synthesize_joint_stiffness
from finger_control.stiffness_ramp import ScalarRamp, Stiffness2, StiffnessRamp

FloatArray = NDArray[np.float64]
Quad = tuple[float, float, float, float]
_ZERO4: Quad = (0.0, 0.0, 0.0, 0.0)
_TWO_PI = 2.0 * math.pi
#: Largest time step the force integrator accepts between two updates [s].
MAX_DT = 0.05
#: Linear zone of the dead-zone pre-compensation, as a fraction of the dead zone (see _compensate).
DEADBAND_LINEAR_FRACTION = 0.05


class ControllerStatus(StrEnum):
    """What the controller did in the last update."""

    IDLE = "idle"  # no update yet
    RUNNING = "running"  # commanding
    DEGRADED = "degraded"  # commanding, but a pot is left out or the stiffness is the previous one
    FAULT = "fault"  # not commanding (zero torques): no consistent pose


class ControllerState(NamedTuple):
    """The controller after one update (all in the base frame, actuator order).

    Attributes:
        t: time of the update [s].
        status: what it did.
        message: why, when not simply running.
        q: estimated joint angles theta1 .. theta5 [rad].
        tip: estimated fingertip (x, y) [m].
        tip_desired: desired fingertip (x, y) [m].
        phase: task phase.
        stiffness_desired: the (ramped) desired K [N/m].
        stiffness_realised: eq 34 with the commanded joint stiffnesses and
            spring torques, ((xx, xy), (yx, yy)) [N/m].
        joint_stiffness: k of joints 1, 3, 4, 5 [N*m/rad] (operational: the
            diagonal of K_phiphi for joints 1, 3; 0 for 4, 5).
        scheme: the active scheme (the new one during a blend).
        preload_correction: the active preload switch.
        blending: a change of law is being blended.
        tau: torques commanded [N*m].
        tau_spring: their stiffness part [N*m].
        tip_force: force the stiffness makes the tip apply, ``G^T tau_spring`` [N].
        penetration: commanded ``dy`` inside the wall [m] (eq 41 plus correction).
        force_correction: the closed-loop part of it [m].
        force_target: the (ramped) force target [N].
        estimate: the pot fusion result, or None when it failed.
    """

    t: float
    status: ControllerStatus
    message: str
    q: tuple[float, ...]
    tip: tuple[float, float]
    tip_desired: tuple[float, float]
    phase: TaskPhase
    stiffness_desired: Stiffness2
    stiffness_realised: tuple[tuple[float, float], tuple[float, float]]
    joint_stiffness: Quad
    scheme: Scheme
    preload_correction: bool
    blending: bool
    tau: Quad
    tau_spring: Quad
    tip_force: tuple[float, float]
    penetration: float
    force_correction: float
    force_target: float
    estimate: JointEstimate | None


@dataclass(frozen=True)
class LawConfig:
    """The settings a torque law depends on (a change of any is blended)."""

    scheme: Scheme
    preload_correction: bool
    weights: Quad
    k_min: float
    k_max: float
    damping: Quad
    torque_limit: Quad
    prestress: float

    @classmethod
    def from_settings(cls, s: ControllerSettings) -> LawConfig:
        """The law part of the controller settings."""
        return cls(
            s.scheme,
            s.preload_correction,
            s.weights,
            s.k_min,
            s.k_max,
            s.damping,
            s.torque_limit,
            s.prestress,
        )


class _Context(NamedTuple):
    q: FloatArray
    rates: Quad  # actuated joint rates [rad/s]
    err: Quad  # phi_d - phi, actuated [rad]
    G: list[list[float]]  # (4, 2) [rad/m], at the measured pose
    H: list[list[list[float]]]  # (4, 2, 2) [rad/m^2], at the measured pose
    K: Stiffness2
    Gp: list[list[float]]  # G at the pose the stiffness is scheduled on
    Hp: list[list[list[float]]]  # H there
    errp: Quad  # phi_d - phi there [rad]


class LawOutput(NamedTuple):
    """One law's result for one cycle (see :class:`ControllerState`)."""

    tau: Quad
    tau_spring: Quad
    k: Quad
    realised: tuple[float, float, float]  # xx, xy, yy [N/m]
    tip_force: tuple[float, float]
    infeasible: bool


class _Law(Protocol):
    config: LawConfig

    def compute(self, ctx: _Context) -> LawOutput: ...

    def done(self, t: float) -> bool: ...

    def settled(self) -> _Law: ...


def _clip(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


def _realised(
    G: list[list[float]], H: list[list[list[float]]], k: Quad, tau: Quad
) -> tuple[float, float, float]:
    """Eq 34 in scalar form: G^T diag(k) G - tau . H -> (xx, xy, yy) [N/m]."""
    kxx = kxy = kyy = 0.0
    for i in range(4):
        a, b = G[i]
        h = H[i]
        ki, ti = k[i], tau[i]
        kxx += ki * a * a - ti * h[0][0]
        kxy += ki * a * b - ti * 0.5 * (h[0][1] + h[1][0])
        kyy += ki * b * b - ti * h[1][1]
    return kxx, kxy, kyy


def _tip_force(G: list[list[float]], tau: Quad) -> tuple[float, float]:
    """``G^T tau`` (eq 28): force the tip applies [N]."""
    fx = fy = 0.0
    for i in range(4):
        fx += G[i][0] * tau[i]
        fy += G[i][1] * tau[i]
    return fx, fy


class JointBasedLaw:
    """Four independent joint spring-dampers with stiffnesses from eq 34/40.

    Args:
        config: the law settings.
        settings: the controller settings (for the synthesis helper).
    """

    def __init__(self, config: LawConfig, settings: ControllerSettings) -> None:
        self.config = config
        self._settings = settings
        self._k: Quad | None = None
        self._signs: Signs | None = None

    def compute(self, ctx: _Context) -> LawOutput:
        """Torques of the four springs at this cycle."""
        cfg = self.config
        lim = cfg.torque_limit
        e = ctx.err
        ep = ctx.errp
        kp = self._k
        if cfg.preload_correction and kp is not None:
            # The torques the springs apply at the scheduling pose (eq 34's T_phi), as commanded
            # (a fixed point over the cycles).
            tau_h: Quad = (
                _clip(kp[0] * ep[0], lim[0]),
                _clip(kp[1] * ep[1], lim[1]),
                _clip(kp[2] * ep[2], lim[2]),
                _clip(kp[3] * ep[3], lim[3]),
            )
        else:
            tau_h = _ZERO4
        infeasible = False
        Kt = (ctx.K.xx, ctx.K.xy, ctx.K.yy)
        try:
            kq = fast_synthesize(
                ctx.Gp, ctx.Hp, Kt, tau_h, weights=cfg.weights, k_min=cfg.k_min, k_max=cfg.k_max
            )
        except StiffnessInfeasibleError:
            infeasible = True
            kq = self._fallback(ctx, Kt)
        self._k = kq
        rates, d = ctx.rates, cfg.damping
        spring = (
            _clip(kq[0] * e[0], lim[0]),
            _clip(kq[1] * e[1], lim[1]),
            _clip(kq[2] * e[2], lim[2]),
            _clip(kq[3] * e[3], lim[3]),
        )
        pre = _ZERO4
        if cfg.prestress > 0.0:
            if self._signs is None:
                self._signs = choose_signs(ctx.G, cfg.prestress)
            if self._signs is not None:
                pre = prestress(ctx.G, self._signs, cfg.prestress) or _ZERO4
        tau = (
            _clip(spring[0] + pre[0] - d[0] * rates[0], lim[0]),
            _clip(spring[1] + pre[1] - d[1] * rates[1], lim[1]),
            _clip(spring[2] + pre[2] - d[2] * rates[2], lim[2]),
            _clip(spring[3] + pre[3] - d[3] * rates[3], lim[3]),
        )
        return LawOutput(
            tau, spring, kq, _realised(ctx.G, ctx.H, kq, spring), _tip_force(ctx.G, spring), infeasible
        )

    def _fallback(self, ctx: _Context, Kt: tuple[float, float, float]) -> Quad:
        """Joint stiffness when eq 34 has no admissible solution: the previous one, else the unloaded one,
        else the unbounded eq 40 solution clipped to the bounds."""
        cfg = self.config
        if self._k is not None:
            return self._k
        try:
            return fast_synthesize(
                ctx.Gp, ctx.Hp, Kt, _ZERO4, weights=cfg.weights, k_min=cfg.k_min, k_max=cfg.k_max
            )
        except StiffnessInfeasibleError:
            kmat = np.array([[Kt[0], Kt[1]], [Kt[1], Kt[2]]])
            k40 = synthesize_joint_stiffness(
                np.array(ctx.Gp), np.array(ctx.Hp), kmat, np.zeros(4), cfg.weights
            )
            kc = np.clip(k40, cfg.k_min, cfg.k_max)
            return float(kc[0]), float(kc[1]), float(kc[2]), float(kc[3])

    def done(self, t: float) -> bool:
        """A plain law has nothing to blend."""
        return True

    def settled(self) -> _Law:
        """Itself."""
        return self


class OperationalLaw:
    """The former scheme: K mapped through the Jacobian to the base joints (eqs 1-3).

    Args:
        config: the law settings.
    """

    def __init__(self, config: LawConfig) -> None:
        self.config = config

    def compute(self, ctx: _Context) -> LawOutput:
        """Torques of the two base joints; joints 4 and 5 idle."""
        cfg = self.config
        lim = cfg.torque_limit
        G, K = ctx.G, ctx.K
        # J = d(x, y)/d(theta1, theta3) = inverse of the rows of joints 1, 3 of G (at the scheduling pose).
        (a0, b0), (a1, b1) = ctx.Gp[0], ctx.Gp[1]
        det = a0 * b1 - b0 * a1
        j00, j01, j10, j11 = b1 / det, -b0 / det, -a1 / det, a0 / det
        # K_phiphi = J^T K J (eq 1).
        m00 = K.xx * j00 + K.xy * j10
        m01 = K.xx * j01 + K.xy * j11
        m10 = K.xy * j00 + K.yy * j10
        m11 = K.xy * j01 + K.yy * j11
        p00 = j00 * m00 + j10 * m10
        p01 = j00 * m01 + j10 * m11
        p11 = j01 * m01 + j11 * m11
        e0, e1 = ctx.err[0], ctx.err[1]
        s0 = _clip(p00 * e0 + p01 * e1, lim[0])
        s1 = _clip(p01 * e0 + p11 * e1, lim[1])
        spring = (s0, s1, 0.0, 0.0)
        d, r = cfg.damping, ctx.rates
        tau = (_clip(s0 - d[0] * r[0], lim[0]), _clip(s1 - d[1] * r[1], lim[1]), 0.0, 0.0)
        H = ctx.H
        # Realised: G_a^T K_phiphi G_a - tau_a . H_a = K - tau_a . H_a.
        h0, h1 = H[0], H[1]
        realised = (
            K.xx - s0 * h0[0][0] - s1 * h1[0][0],
            K.xy - s0 * 0.5 * (h0[0][1] + h0[1][0]) - s1 * 0.5 * (h1[0][1] + h1[1][0]),
            K.yy - s0 * h0[1][1] - s1 * h1[1][1],
        )
        return LawOutput(tau, spring, (p00, p11, 0.0, 0.0), realised, _tip_force(G, spring), False)

    def done(self, t: float) -> bool:
        """A plain law has nothing to blend."""
        return True

    def settled(self) -> _Law:
        """Itself."""
        return self


class BlendedLaw:
    """Blends the outputs of an old and a new law over a smooth step.

    Args:
        old: the law being left (itself possibly a blend).
        new: the law being entered.
        t0: the start of the blend [s].
        duration: its length [s].
    """

    def __init__(self, old: _Law, new: _Law, t0: float, duration: float) -> None:
        self.old = old
        self.new = new
        self.config = new.config
        self._ramp = ScalarRamp(0.0, duration)
        self._ramp.retarget(1.0, t0)
        self._s = 0.0

    def at(self, t: float) -> BlendedLaw:
        """Set the blend time for the next :meth:`compute`."""
        self._s = self._ramp.value(t)
        if isinstance(self.old, BlendedLaw):
            self.old.at(t)
        return self

    def compute(self, ctx: _Context) -> LawOutput:
        """``(1 - s) old + s new`` of every output."""
        a = self.old.compute(ctx)
        b = self.new.compute(ctx)
        s = self._s

        def mix(x: tuple[float, ...], y: tuple[float, ...]) -> tuple[float, ...]:
            return tuple(xi + s * (yi - xi) for xi, yi in zip(x, y, strict=True))

        tau, spring, k = mix(a.tau, b.tau), mix(a.tau_spring, b.tau_spring), mix(a.k, b.k)
        rea, force = mix(a.realised, b.realised), mix(a.tip_force, b.tip_force)
        return LawOutput(
            (tau[0], tau[1], tau[2], tau[3]),
            (spring[0], spring[1], spring[2], spring[3]),
            (k[0], k[1], k[2], k[3]),
            (rea[0], rea[1], rea[2]),
            (force[0], force[1]),
            a.infeasible or b.infeasible,
        )

    def done(self, t: float) -> bool:
        """True once the new law has taken over completely."""
        return self._ramp.done(t)

    def settled(self) -> _Law:
        """The new law once done, else itself."""
        return self.new.settled()


class ComplianceController:
    """Joint-based (or operational) compliance control of the five-bar finger.

    Args:
        geometry: the finger's geometry.
        settings: the controller settings (validated as a whole).

    Example::

        ctl = ComplianceController(FiveBarGeometry.from_params_file("config/finger.yaml"), settings)
        tau = ctl.update(pots, pot_rates, wrench=(fx, fy), t=0.001)
        ctl.state.stiffness_realised
    """

    def __init__(self, geometry: FiveBarGeometry, settings: ControllerSettings) -> None:
        self.finger = FiveBar(geometry)
        self._settings = settings
        self._estimator = JointStateEstimator(self.finger, settings.estimation)
        self._law: _Law = self._make_law(settings)
        self._kramp = StiffnessRamp(settings.stiffness, settings.ramp_time)
        self._force = ScalarRamp(settings.force.target, settings.ramp_time)
        self._scale = ScalarRamp(0.0, settings.ramp_time)
        self._task: HybridTask | None = None
        self._running = False
        self._corr = 0.0
        self._t_prev: float | None = None
        self._qa_prev: tuple[float, float] | None = None
        self._phi_d: Quad | None = None
        self._desired: tuple[float, float] | None = None
        self._state: ControllerState | None = None
        self._pending_task = False
        #: width of the linear zone of the dead-zone compensation, as a fraction of the dead zone.
        self._db_eps = DEADBAND_LINEAR_FRACTION
        self._qa_rate: tuple[float, float] = (0.0, 0.0)
        self._plan_cache: (
            tuple[tuple[float, float], Quad, list[list[float]], list[list[list[float]]], Quad] | None
        ) = None
        self._qa_rate_prev: tuple[float, float, float] | None = None

    # ---------------------------------------------------------- properties
    @property
    def settings(self) -> ControllerSettings:
        """The settings in force."""
        return self._settings

    @property
    def state(self) -> ControllerState | None:
        """The state after the last update (None before the first)."""
        return self._state

    def _make_law(self, settings: ControllerSettings) -> _Law:
        cfg = LawConfig.from_settings(settings)
        if cfg.scheme is Scheme.OPERATIONAL:
            return OperationalLaw(cfg)
        return JointBasedLaw(cfg, settings)

    # ------------------------------------------------------------- settings
    def check_settings(self, candidate: ControllerSettings) -> StiffnessCheck:
        """Is ``candidate``'s stiffness realisable now and along its task? (no side effect)

        Checks at the last estimated pose with the torques the springs apply
        there, and at the task's poses.
        """
        st = self._state
        q = None
        tau = None
        if st is not None and st.status is not ControllerStatus.FAULT and len(st.q) == 5:
            q = np.array(st.q)
            if candidate.preload_correction:
                tau = np.array(st.tau_spring)
        return candidate.check_stiffness(
            self.finger, candidate.stiffness, q_current=q, tau_current=tau, anchor=self._settings.stiffness
        )

    def apply_settings(self, settings: ControllerSettings, t: float) -> None:
        """Put new settings in force at ``t`` [s] without a step.

        K and the force target ramp to their new values; a changed law
        (scheme, preload switch, weights, bounds, damping, limits) is blended
        in; a changed task restarts from the present desired tip. The caller
        checked realisability (:meth:`check_settings`).
        """
        old = self._settings
        self._settings = settings
        if settings.estimation != old.estimation:
            self._estimator = JointStateEstimator(self.finger, settings.estimation)
        if settings.stiffness != old.stiffness or settings.ramp_time != old.ramp_time:
            self._kramp.retarget(settings.stiffness, t, settings.ramp_time)
        if settings.force.target != old.force.target or settings.ramp_time != old.ramp_time:
            self._force.retarget(settings.force.target, t, settings.ramp_time)
        if LawConfig.from_settings(settings) != LawConfig.from_settings(old):
            self._law = BlendedLaw(self._law, self._make_law(settings), t, settings.ramp_time)
        if settings.task != old.task:
            if self._task is not None and self._desired is not None:
                self._task = HybridTask(settings.task, self._desired, t)
            else:
                self._pending_task = True

    def reset(self) -> None:
        """Start afresh at the next update: task from the measured tip, torques ramped in from 0."""
        self._running = False
        self._task = None

    # --------------------------------------------------------------- update
    def update(
        self,
        joint_positions: ArrayLike,
        joint_velocities: ArrayLike | None,
        wrench: ArrayLike | None,
        t: float,
    ) -> FloatArray:
        """One control cycle.

        Args:
            joint_positions: pot angles of joints 1, 3, 4, 5 [rad].
            joint_velocities: their rates [rad/s]; ``None`` means zero.
            wrench: measured force the tip applies to the wall (fx, fy[, ...])
                [N], base-frame axes (the F/T convention: pressing is fy > 0);
                ``None`` when there is none (the force correction holds).
            t: time [s], non-decreasing.

        Returns:
            Torques of joints 1, 3, 4, 5 [N*m]; zeros when not commanding.

        Raises:
            ValueError: an input has the wrong shape.
        """
        pos = np.asarray(joint_positions, dtype=float)
        if pos.shape != (4,):
            raise ValueError(f"joint_positions must hold joints 1, 3, 4, 5 [rad], got shape {pos.shape}")
        if joint_velocities is None:
            vel = np.zeros(4)
        else:
            vel = np.asarray(joint_velocities, dtype=float)
            if vel.shape != (4,):
                raise ValueError(
                    f"joint_velocities must hold joints 1, 3, 4, 5 [rad/s], got shape {vel.shape}"
                )
        fy_meas: float | None = None
        if wrench is not None:
            w = np.asarray(wrench, dtype=float).ravel()
            if w.shape[0] < 2:
                raise ValueError(f"wrench must start with (fx, fy) [N], got {w.tolist()}")
            fy_meas = float(w[1]) if math.isfinite(float(w[1])) else None
        dt = 0.0 if self._t_prev is None else min(max(t - self._t_prev, 0.0), MAX_DT)
        self._t_prev = t
        settings = self._settings

        # 1. estimation
        try:
            if not np.all(np.isfinite(vel)):
                raise EstimationError(f"joint velocities not finite: {vel.tolist()}")
            est = self._estimator.estimate(pos, self._qa_prev)
        except EstimationError as err:
            return self._fault(t, f"no pose from the pots: {err}", None)
        if not est.consistent:
            return self._fault(
                t,
                f"pots inconsistent with the closure (residual {[round(r, 4) for r in est.residual]} rad)",
                est,
            )
        q = est.q
        try:
            if settings.velocity_cutoff > 0.0:
                qdot = self._differentiate(q, t)
            else:
                qdot = self._estimator.velocities(q, vel, est.suspect)
            G = self.finger.actuated_jacobian(q)
            H = self.finger.actuated_hessian(q)
        except FingerKinematicsError as err:
            return self._fault(t, f"pose is singular: {err}", est)
        self._qa_prev = (float(q[0]), float(q[2]))
        tip = self.finger.tip(q)
        tipt = (float(tip[0]), float(tip[1]))

        # 2. (re)start
        if not self._running or self._task is None:
            self._running = True
            self._task = HybridTask(settings.task, tipt, t)
            self._pending_task = False
            self._scale = ScalarRamp(0.0, settings.ramp_time)
            self._scale.retarget(1.0, t)
            self._corr = 0.0
            self._phi_d = None
            self._qa_rate = (0.0, 0.0)
            self._qa_rate_prev = None
            if settings.velocity_cutoff > 0.0:
                qdot = self._differentiate(q, t)
            self._law = self._make_law(settings)
        elif self._pending_task:
            self._task = HybridTask(settings.task, self._desired or tipt, t)
            self._pending_task = False

        # 3. task
        K = self._kramp.value(t)
        f_target = self._force.value(t)
        penetration = f_target / K.yy + self._corr
        point = self._task.point(t, penetration)
        self._update_correction(point, f_target, fy_meas, dt)  # acts from the next cycle on
        self._desired = (point.x, point.y)
        message = ""
        try:
            qd = self.finger.inverse((point.x, point.y))
            self._phi_d = (float(qd[0]), float(qd[2]), float(qd[3]), float(qd[4]))
        except FingerKinematicsError as err:
            message = f"desired tip unreachable, holding the last joint targets: {err}"
            if self._phi_d is None:
                self._phi_d = (float(q[0]), float(q[2]), float(q[3]), float(q[4]))
        phi_d = self._phi_d
        err_q = tuple(math.remainder(phi_d[i] - float(q[j]), _TWO_PI) for i, j in enumerate(ACTUATED_JOINTS))
        rates = tuple(float(qdot[j]) for j in ACTUATED_JOINTS)
        err4: Quad = (err_q[0], err_q[1], err_q[2], err_q[3])
        Gl, Hl = G.tolist(), H.tolist()
        Gp, Hp, errp = self._schedule_pose(point, phi_d, Gl, Hl, err4)
        ctx = _Context(q, (rates[0], rates[1], rates[2], rates[3]), err4, Gl, Hl, K, Gp, Hp, errp)

        # 4. torques
        law = self._law
        if isinstance(law, BlendedLaw):
            law.at(t)
        out = law.compute(ctx)
        blending = isinstance(law, BlendedLaw)
        if blending and law.done(t):
            self._law = law.settled()
        scale = self._scale.value(t)
        tau = self._compensate(out.tau, scale)
        if out.infeasible:
            message = (
                message
                or "desired stiffness not realisable at this pose: keeping the previous joint stiffness"
            )
        status = (
            ControllerStatus.DEGRADED
            if (est.suspect is not None or out.infeasible or message)
            else ControllerStatus.RUNNING
        )
        if est.suspect is not None and not message:
            message = f"pot of joint {(1, 3, 4, 5)[est.suspect]} does not fit the closure: left out"
        rea = out.realised
        self._state = ControllerState(
            t=t,
            status=status,
            message=message,
            q=tuple(float(v) for v in q),
            tip=tipt,
            tip_desired=(point.x, point.y),
            phase=point.phase,
            stiffness_desired=K,
            stiffness_realised=((rea[0], rea[1]), (rea[1], rea[2])),
            joint_stiffness=out.k,
            scheme=self._law.config.scheme,
            preload_correction=self._law.config.preload_correction,
            blending=blending,
            tau=tau,
            tau_spring=out.tau_spring,
            tip_force=out.tip_force,
            penetration=penetration,
            force_correction=self._corr,
            force_target=f_target,
            estimate=est,
        )
        return np.array(tau)

    def _schedule_pose(
        self, point: TaskPoint, phi_d: Quad, G: list[list[float]], H: list[list[list[float]]], err: Quad
    ) -> tuple[list[list[float]], list[list[list[float]]], Quad]:
        """G, H and joint errors at the pose the joint stiffness is synthesised for.

        ``measured``: the estimated pose. ``planned``: the equilibrium the task
        plans, the desired tip with y limited to the wall surface while
        pressing (``wall_slide``), else the desired tip itself. Scheduling on
        the plan keeps k independent of the measured pose, so the stiffness
        the springs show under a perturbation is exactly eq 34 (scheduling on
        the measured pose adds ``G^T diag(e) dk/du`` under load).
        """
        s = self._settings
        if s.stiffness_pose == "measured":
            return G, H, err
        task = s.task
        uc = (point.x, min(point.y, task.wall_y)) if task.presses() else (point.x, point.y)
        cached = self._plan_cache
        if cached is not None and cached[0] == uc and cached[1] == phi_d:
            return cached[2], cached[3], cached[4]
        try:
            qc = self.finger.inverse(uc)
            Gp = self.finger.actuated_jacobian(qc).tolist()
            Hp = self.finger.actuated_hessian(qc).tolist()
        except FingerKinematicsError:
            return G, H, err
        ep = tuple(math.remainder(phi_d[i] - float(qc[j]), _TWO_PI) for i, j in enumerate(ACTUATED_JOINTS))
        errp: Quad = (ep[0], ep[1], ep[2], ep[3])
        self._plan_cache = (uc, phi_d, Gp, Hp, errp)
        return Gp, Hp, errp

    def _differentiate(self, q: FloatArray, t: float) -> FloatArray:
        """Joint rates from successive fused poses, low-passed at ``velocity_cutoff`` [rad/s]."""
        prev = self._qa_rate_prev
        qa = (float(q[0]), float(q[2]))
        w = self._qa_rate
        if prev is not None and t > prev[0]:
            dt = t - prev[0]
            alpha = 1.0 - math.exp(-2.0 * math.pi * self._settings.velocity_cutoff * dt)
            w = (
                w[0] + alpha * (math.remainder(qa[0] - prev[1], _TWO_PI) / dt - w[0]),
                w[1] + alpha * (math.remainder(qa[1] - prev[2], _TWO_PI) / dt - w[1]),
            )
        self._qa_rate = w
        self._qa_rate_prev = (t, qa[0], qa[1])
        jc = self.finger.closure_jacobian(q)
        return np.asarray(jc @ np.array(w), dtype=float)

    def _compensate(self, tau: Quad, scale: float) -> Quad:
        """Scale (soft start), then pre-compensate the drives' dead zone, then clip to the limits.

        A command ``c`` becomes ``c + db * sat(c / (db / 4))``: ``c + db sign(c)``
        (the exact inverse of the dead zone) for ``|c| >= db / 4``, linear
        through zero below, so there is no switching at zero torque.
        """
        s = self._settings
        out = []
        for i in range(4):
            c = tau[i] * scale
            db = s.deadband_compensation[i]
            if db > 0.0:
                r = c / (self._db_eps * db)
                c += db * (1.0 if r > 1.0 else (-1.0 if r < -1.0 else r))
            out.append(_clip(c, s.torque_limit[i]))
        return out[0], out[1], out[2], out[3]

    def _update_correction(self, point: TaskPoint, f_target: float, fy: float | None, dt: float) -> None:
        fs = self._settings.force
        if fs.feedback_gain > 0.0:
            if point.pressing and fy is not None:
                self._corr += fs.feedback_gain * (f_target - fy) * dt
        elif self._corr != 0.0:
            # Gain switched off: the correction fades out over the ramp time.
            self._corr *= math.exp(-dt / self._settings.ramp_time)
        lim = fs.correction_limit
        self._corr = lim if self._corr > lim else (-lim if self._corr < -lim else self._corr)

    def _fault(self, t: float, message: str, est: JointEstimate | None) -> FloatArray:
        self._running = False
        self._task = None
        prev = self._state
        K = self._kramp.value(t)
        zero2 = (0.0, 0.0)
        self._state = ControllerState(
            t=t,
            status=ControllerStatus.FAULT,
            message=message,
            q=tuple(float(v) for v in est.q) if est is not None else (prev.q if prev else ()),
            tip=prev.tip if prev else zero2,
            tip_desired=prev.tip_desired if prev else zero2,
            phase=prev.phase if prev else TaskPhase.APPROACH,
            stiffness_desired=K,
            stiffness_realised=((0.0, 0.0), (0.0, 0.0)),
            joint_stiffness=_ZERO4,
            scheme=self._settings.scheme,
            preload_correction=self._settings.preload_correction,
            blending=False,
            tau=_ZERO4,
            tau_spring=_ZERO4,
            tip_force=zero2,
            penetration=0.0,
            force_correction=self._corr,
            force_target=self._force.value(t),
            estimate=est,
        )
        return np.zeros(4)
