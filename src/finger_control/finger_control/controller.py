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
     held by the optional tip-force-free prestress (below),
     the springs' tip load spread among the drives by ``load_weights``
     (seed 001 eq 12, section 7.2, :mod:`finger_control.load_distribution`;
     equal weights: the springs' own torques),
     with the joint stiffnesses from eqs 34-40 (the scalar fast path
     :func:`finger_control.joint_synthesis.fast_synthesize`, equal to
     ``synthesize_joint_stiffness``), bounded to ``[k_min, k_max]``, at the
     current pose of the task: ``stiffness_pose`` ``planned`` (default) takes
     the equilibrium the task plans (the desired tip, on the wall surface
     while pressing; a cycle or two late while it moves, see below),
     ``measured`` the estimated pose (whose pose dependence adds
     ``G^T diag(e) dk/du`` to the stiffness under load: 3.7 % at 3 N on the
     simulator against 0.1 % planned). With ``preload_correction`` the
     ``tau`` fed to eq 34 is the spring torque the actuators apply there
     (clipped to the torque limits; a fixed point over the cycles), so the
     ``T_phi . H`` term is compensated (Fig 7); without it ``tau = 0`` (Fig 6).
     With the prestress ``m`` on (``prestress`` > 0), seed 001's eq 14 bounds
     the *total* torques (springs - damping): each is at least ``max(db_i,
     m)`` from zero (``db`` the drives' dead zone, ``deadband_compensation``)
     on the side of its load (the spring torque's sign, hysteresis inside the
     band), by the smallest torque along the null space of ``G^T``, so the
     tip force and stiffness are unchanged
     (:meth:`finger_control.dead_zone.DeadZoneGuard.hold`; it replaces the
     former prestress of a sign pattern fixed at the start pose, which opposed
     the wall load on three joints, and keeps the drives out of their dead
     zone: issue 10 saw 0.9 mN*m on joint 3 lose 13 mN at the tip).
     ``prestress`` 0: no term at all (the torques of before, bit for bit).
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

Reported ``realised`` stiffness: eq 34 at the measured pose with the joint
stiffness matrix and the spring torques actually commanded (physics always
has the ``T_phi . H`` term, whatever the scheme leaves out): joint-based
``G^T diag(k) G - tau . H``; operational ``G_a^T K_phiphi G_a - tau_a . H_a``
with the ``K_phiphi`` of the scheduling pose, which is K only where ``G_a =
J^-1`` (under load on the plant up to 3.8 % off, Frobenius norm, on the 20 mm/s wall
slide). ``tip_force``: the force the spring
torques make the fingertip apply, ``G^T tau`` (eq 28) [N].

How the cycle is made fast (tens of microseconds in CPython, measured by
``bench/bench_controller_cycle.py``):

* *Floats and tuples only.* The per-cycle path never builds a numpy array
  (except the returned torques, kept an array for the callers), a list, a
  dict or a string: every 2x2 / 3x3 / 4x2 product is written out. Plain
  tuples or lists of floats go straight in; other array-likes take one
  ``np.asarray`` first.
* *Closed-form kinematics* (:mod:`finger_control.fivebar_scalar`): inverse
  and forward kinematics, ``G`` (eq 30) and ``H`` (eq 35) on floats, each
  forward solution with the closure rates at it, and no repeated condition
  check (a pose that came out of ``forward`` / ``inverse`` passed it there);
  the check itself compares ``|s5 J|_F^2`` with ``(c_max + 1 / c_max) |det|``
  (no condition number, no square root, except within 1e-9 of the bound).
* *Estimation* warm-starts from the previous estimate whose forward solution
  and closure Jacobian are kept, so a cycle costs one forward kinematics
  and two 2x2 solves; its closure rates also give the joint rates. The
  leave-one-out isolation runs only when the residual exceeds its threshold.
* *The dynamics scheme's trajectory* (seed 001 eqs 17, 18, 29, 30 take
  ``q2'_d`` and ``q2''_d``): the task's exact velocity and acceleration
  (:meth:`finger_control.hybrid_task.HybridTask.motion`) through
  :meth:`finger_control.fivebar_scalar.ScalarFiveBar.inverse_motion`, which
  differentiates each 2R chain twice in time with the inverse kinematics of
  the desired tip (no ``G``, no ``H``, no further inverse kinematics).
* *Only what the law needs*: no ``G`` at the measured pose at all (the
  prestress needs only the null space of ``G^T``, which is that of the
  closure rows the estimate already has: ``G = C J^-1``); ``G`` and ``H`` at
  the measured pose only for the ``measured`` schedule; ``H`` only where
  eq 34 has a ``tau . H`` term (the preload correction); the planned pose's
  inverse, ``G`` and ``H`` kept while the planned point and joint targets
  stay the same (hold, dwell), like the desired tip's inverse and, at the
  fixed point, the synthesis itself; the desired tip's inverse reused when
  the planned point is the desired one (hold mode, the approach in front of
  the wall).
* *A moving plan is pipelined* (``planned``; computed in slices over two
  cycles): while
  the planned point moves (approach, slide), a *plan cycle* computes the
  inverse kinematics, ``G`` and ``H`` at the new planned pose (with the
  joint errors there for that cycle's targets) and keeps the previous joint
  stiffness, and the next cycle, a *synthesis cycle*, solves eq 34/40 on
  that plan; so a cycle carries one of the two, never both, and ``k`` is
  eq 40 at the plan of this cycle or of one of the two before (at the
  slide's peak speed, 37 mm/s, within 0.2 % of this cycle's;
  ``test_fivebar_scalar.py`` checks both). Everything else (estimation,
  joint targets, springs, the prestress bound, limits) is computed every cycle, and a
  still plan (hold, dwell) or the ``measured`` schedule is exactly the
  array code's.
* *Stiffness synthesis* by :func:`finger_control.joint_synthesis.synthesize_flat`
  (eq 40 with the bounds, written out, ``k40`` returned at once when inside
  them); the *prestress* push only in the cycles with a total torque short
  of its bound (the sides from the loads every cycle, four comparisons), by
  the first candidate that is optimal, the last two active sets first
  (:meth:`finger_control.dead_zone.DeadZoneGuard.hold`, 13-15 us when it pushes).
* *Reporting is lazy*: :attr:`ComplianceController.state` is built the first
  time it is read after an update, from values the cycle kept (the realised
  K of eq 34 and the tip force need ``G`` and ``H`` at the measured pose,
  computed then); :attr:`ComplianceController.status` and ``message`` are
  free to read every cycle.

Slower cycles, all bounded and rare: the first cycle after a (re)start
(about 0.1 ms: the estimate starts from the pots, the task starts, the
first sides of the prestress are chosen among the eight patterns by enumeration), a blend of
two laws (both are computed while it lasts, about 10 us more), a stiffness
ramp (the synthesis memo misses), a pot that does not fit (leave-one-out),
an infeasible stiffness (the numpy reference decides). Reading ``state``
costs about 15 us (eq 34 at the measured pose): read it every few cycles,
or read ``status`` / ``message``.

Units: rad, rad/s, m, N, N*m, s; actuator order joints 1, 3, 4, 5.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from finger_control.controller_settings import ControllerSettings, Scheme, StiffnessCheck
from finger_control.dead_zone import DeadZoneGuard
from finger_control.dynamics_settings import DynamicsSettings
from finger_control.errors import FingerKinematicsError, StiffnessInfeasibleError
from finger_control.estimation import EstimationError, FusedPose, JointEstimate, JointStateEstimator
from finger_control.fivebar_scalar import G8, H12, Q5, ScalarFiveBar, hessian_planes, jacobian_rows
from finger_control.hybrid_task import HybridTask, TaskMotion, TaskPhase, TaskPoint
from finger_control.joint_synthesis import synthesize_flat
from finger_control.kinematics import FiveBar, FiveBarGeometry
from finger_control.load_distribution import distribute, inverse_relative_weights
from finger_control.prestress import choose_signs
from finger_control.stiffness import synthesize_joint_stiffness
from finger_control.stiffness_ramp import ScalarRamp, Stiffness2, StiffnessRamp

if TYPE_CHECKING:
    from finger_control.chain_dynamics import ChainModel

FloatArray = NDArray[np.float64]
Quad = tuple[float, float, float, float]
Triple = tuple[float, float, float]
_ZERO4: Quad = (0.0, 0.0, 0.0, 0.0)
_ZERO12: H12 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
_PI = math.pi
_TWO_PI = 2.0 * math.pi
_rem = math.remainder
#: Largest time step the force integrator accepts between two updates [s].
MAX_DT = 0.05
#: Linear zone of the dead-zone pre-compensation, as a fraction of the dead zone (see _compensate).
DEADBAND_LINEAR_FRACTION = 0.05
_MSG_INFEASIBLE = "desired stiffness not realisable at this pose: keeping the previous joint stiffness"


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
        stiffness_realised: eq 34 at the measured pose with the commanded
            joint stiffness matrix and spring torques, ((xx, xy), (yx, yy)) [N/m].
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
    load_weights: Quad = (1.0, 1.0, 1.0, 1.0)
    #: the dynamics scheme's law and gains (None for the other schemes, whose laws ignore them).
    dynamics: DynamicsSettings | None = None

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
            s.load_weights,
            s.dynamics if s.scheme is Scheme.DYNAMICS else None,
        )


class _Cycle:
    """What the laws read in one cycle (one instance per controller, overwritten every cycle).

    Attributes:
        err: ``phi_d - phi`` of the actuated joints at the measured pose [rad].
        rates: actuated joint rates [rad/s].
        K: the desired tip stiffness [N/m].
        gp: ``G8`` at the pose the stiffness is scheduled on [rad/m].
        hp: ``H12`` there [rad/m^2], or None when no active law needs it.
        errp: ``phi_d - phi`` there [rad].
        c: the actuated rows of the closure Jacobian at the measured pose
            (eqs 18, 21), flat like ``G8`` [rad/rad], or None when no active
            law needs them. ``G = C J^-1`` (J = d(x, y)/d(theta1, theta3)),
            so C spans the columns of G: the null space of ``G^T`` that the
            prestress lives in is the null space of ``C^T``.
        hold_k: keep the previous joint stiffness this cycle (a plan cycle of a
            moving planned pose, see ``ComplianceController.update``).
        zone: the drives' dead zone, joints 1, 3, 4, 5 [N*m]
            (``deadband_compensation``): the prestress keeps every total torque
            out of it (:mod:`finger_control.dead_zone`).
        q: the pose of the independent joints' own pots theta1..theta5 [rad]:
            the nominal closure of (theta1, theta3) as pots 1 and 3 read them
            (the fused pose if that does not close); set for laws that need
            the trajectory.
        q2: those pots' (theta1, theta3) [rad] and rates [rad/s] (the given
            velocities, or with ``velocity_cutoff > 0`` the pots differentiated
            through the same low-pass), set with ``q``.
        traj: the task's joint-space trajectory at this cycle, ``(theta1_d,
            theta3_d, theta1_d', theta3_d', theta1_d'', theta3_d'')`` [rad,
            rad/s, rad/s^2]: the targets and the joint motion of the task's
            exact tip motion (``ScalarFiveBar.inverse_motion``), zero rates where
            the task stands still or its tip is unreachable (set for laws with
            ``needs_trajectory``).
    """

    __slots__ = ("K", "c", "err", "errp", "gp", "hold_k", "hp", "q", "q2", "rates", "traj", "zone")

    def __init__(self) -> None:
        self.err: Quad = _ZERO4
        self.rates: Quad = _ZERO4
        self.K = Stiffness2(1.0, 0.0, 1.0)
        self.gp: G8 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.hp: H12 | None = None
        self.errp: Quad = _ZERO4
        self.c: G8 | None = None
        self.hold_k = False
        self.zone: Quad = _ZERO4
        self.q: Q5 = (0.0, 0.0, 0.0, 0.0, 0.0)
        self.q2: Quad = _ZERO4
        self.traj: tuple[float, float, float, float, float, float] = (0.0,) * 6


#: The planned pose's (x, y_c, phi_d) key, its pose, G8, H12 (or None) and joint errors [rad].
_PlanT = tuple[float, float, Quad, Q5, G8, H12 | None, Quad]


def _joint_errors(phi_d: Quad, p0: float, p1: float, p2: float, p3: float) -> Quad:
    """``phi_d - phi`` of the actuated joints, each by ``math.remainder`` to [-pi, pi] [rad].

    ``remainder`` is the identity inside (-pi, pi), the usual case, so it is called only outside.
    """
    e0, e1, e2, e3 = phi_d[0] - p0, phi_d[1] - p1, phi_d[2] - p2, phi_d[3] - p3
    if -_PI < e0 < _PI and -_PI < e1 < _PI and -_PI < e2 < _PI and -_PI < e3 < _PI:
        return e0, e1, e2, e3
    return _rem(e0, _TWO_PI), _rem(e1, _TWO_PI), _rem(e2, _TWO_PI), _rem(e3, _TWO_PI)


class LawOutput(NamedTuple):
    """One law's result for one cycle (see :class:`ControllerState`).

    The realised stiffness is reported lazily (it needs ``G`` and ``H`` at the
    measured pose): eq 34 of the joint stiffness matrix actually commanded,
    ``G^T K_phiphi G - sum_i tau_spring_i H_i`` with ``K_phiphi =
    diag(k_springs)`` plus ``k_base`` on joints 1, 3 (plus ``k_direct K``),
    linear in all of them, so a blend of two laws blends them.

    Attributes:
        tau: torques [N*m].
        tau_spring: their stiffness part [N*m].
        k: joint stiffnesses as reported [N*m/rad].
        k_springs: the diagonal joint stiffnesses of joints 1, 3, 4, 5
            [N*m/rad] (joint-based: ``k``; operational: 0).
        k_direct: a weight of the desired K added to the tip stiffness as it
            is (no law uses it now: 0).
        infeasible: eq 34 had no admissible solution (the previous k is kept).
        k_base: the full stiffness matrix of joints 1, 3 ``(k11, k13, k33)``
            [N*m/rad] on top of ``k_springs`` (operational: ``K_phiphi = J^T
            K J`` of eq 1 at the scheduling pose; joint-based: 0).
    """

    tau: Quad
    tau_spring: Quad
    k: Quad
    k_springs: Quad
    k_direct: float
    infeasible: bool
    k_base: Triple = (0.0, 0.0, 0.0)


class _Law(Protocol):
    config: LawConfig
    #: the law solves eq 34 (needs H at the scheduling pose).
    needs_hessian: bool
    #: the law needs the closure rows at the measured pose (the prestress).
    needs_closure_rows: bool
    #: the law needs the measured pose and the task's joint-space trajectory (``_Cycle.q``, ``traj``).
    needs_trajectory: bool
    #: the law schedules on ``stiffness_pose`` (``_Cycle.gp``, ``hp``, ``errp``); the dynamics laws do not.
    needs_stiffness_pose: bool

    def compute(self, ctx: _Cycle) -> LawOutput: ...

    def done(self, t: float) -> bool: ...

    def settled(self) -> _Law: ...


def _clip(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


class JointBasedLaw:
    """Four independent joint spring-dampers with stiffnesses from eq 34/40.

    Args:
        config: the law settings.
        settings: the controller settings (for the synthesis helper).
    """

    needs_trajectory = False
    needs_stiffness_pose = True

    def __init__(self, config: LawConfig, settings: ControllerSettings) -> None:
        self.config = config
        self._settings = settings
        self._k: Quad | None = None
        #: H enters eq 34 only through tau . H: without the preload correction tau = 0.
        self.needs_hessian = config.preload_correction
        self._prestressed = config.prestress > 0.0
        #: M^-1 of the load distribution (section 7.2), None: the springs' own torques.
        self._inv_w = inverse_relative_weights(config.load_weights)
        self.needs_closure_rows = self._prestressed or self._inv_w is not None
        #: the last synthesis' inputs (G8, H12, K, tau) and result: the same inputs give the same k.
        self._memo: tuple[G8, H12 | None, Stiffness2, Quad, Quad] | None = None
        self._infeasible = False
        self._guard = DeadZoneGuard()
        #: the sides at the first cycle (the smallest pure prestress' pattern), chosen then.
        self._preferred: tuple[int, int, int, int] | None = None
        self._preferred_chosen = False
        #: the dead zone it was computed for and max(db_i, prestress) [N*m].
        self._bound_of: tuple[Quad | None, Quad] = (None, _ZERO4)

    def compute(self, ctx: _Cycle) -> LawOutput:
        """Torques of the four springs at this cycle."""
        cfg = self.config
        l0, l1, l2, l3 = cfg.torque_limit
        e0, e1, e2, e3 = ctx.err
        kp = self._k
        if ctx.hold_k and kp is not None:
            kq, infeasible = kp, self._infeasible  # a plan cycle: the synthesis is the next cycle's
        else:
            if cfg.preload_correction and kp is not None:
                # The torques the springs apply at the scheduling pose (eq 34's T_phi), as commanded
                # (a fixed point over the cycles).
                p0, p1, p2, p3 = ctx.errp
                v0, v1, v2, v3 = kp[0] * p0, kp[1] * p1, kp[2] * p2, kp[3] * p3
                tau_h: Quad = (
                    l0 if v0 > l0 else (-l0 if v0 < -l0 else v0),
                    l1 if v1 > l1 else (-l1 if v1 < -l1 else v1),
                    l2 if v2 > l2 else (-l2 if v2 < -l2 else v2),
                    l3 if v3 > l3 else (-l3 if v3 < -l3 else v3),
                )
            else:
                tau_h = _ZERO4
            infeasible = False
            gp, hp, K = ctx.gp, ctx.hp, ctx.K
            memo = self._memo
            if memo is not None and memo[0] is gp and memo[1] is hp and memo[2] is K and memo[3] == tau_h:
                kq = memo[4]  # a held plan at the fixed point (hold, dwell): nothing changed
            else:
                h = hp if hp is not None else _ZERO12  # tau_h = 0 without the preload correction
                try:
                    kq = synthesize_flat(gp, h, K, tau_h, cfg.weights, cfg.k_min, cfg.k_max)
                    self._memo = (gp, hp, K, tau_h, kq)
                except StiffnessInfeasibleError:
                    infeasible = True
                    kq = self._fallback(gp, h, K)
                    self._memo = None
            self._infeasible = infeasible
        self._k = kq
        k0, k1, k2, k3 = kq
        v0, v1, v2, v3 = k0 * e0, k1 * e1, k2 * e2, k3 * e3
        s0 = l0 if v0 > l0 else (-l0 if v0 < -l0 else v0)
        s1 = l1 if v1 > l1 else (-l1 if v1 < -l1 else v1)
        s2 = l2 if v2 > l2 else (-l2 if v2 < -l2 else v2)
        s3 = l3 if v3 > l3 else (-l3 if v3 < -l3 else v3)
        inv_w = self._inv_w
        if inv_w is not None:
            # The springs' tip force G^T s spread by the weights (seed 001 eq 12, section 7.2).
            assert ctx.c is not None
            u0, u1, u2, u3 = distribute(ctx.c, (s0, s1, s2, s3), inv_w)
        else:
            u0, u1, u2, u3 = s0, s1, s2, s3
        d0, d1, d2, d3 = cfg.damping
        r0, r1, r2, r3 = ctx.rates
        v0 = u0 - d0 * r0
        v1 = u1 - d1 * r1
        v2 = u2 - d2 * r2
        v3 = u3 - d3 * r3
        tau = (
            l0 if v0 > l0 else (-l0 if v0 < -l0 else v0),
            l1 if v1 > l1 else (-l1 if v1 < -l1 else v1),
            l2 if v2 > l2 else (-l2 if v2 < -l2 else v2),
            l3 if v3 > l3 else (-l3 if v3 < -l3 else v3),
        )
        if self._prestressed:
            # Eq 14 on the total torques (load, damping and all): each at least max(db_i, prestress)
            # from zero on its load's side, pushed along the null space of C^T (= of G^T: no tip
            # force, see _Cycle).
            c = ctx.c
            assert c is not None
            zone = ctx.zone
            key, bound = self._bound_of
            if key is not zone:
                m = cfg.prestress
                bound = (max(zone[0], m), max(zone[1], m), max(zone[2], m), max(zone[3], m))
                self._bound_of = (zone, bound)
            if not self._preferred_chosen:
                self._preferred = choose_signs(jacobian_rows(c), cfg.prestress)
                self._preferred_chosen = True
            held = self._guard.hold(c, tau, (u0, u1, u2, u3), bound, self._preferred)
            if held is not tau:
                v0, v1, v2, v3 = held
                tau = (
                    l0 if v0 > l0 else (-l0 if v0 < -l0 else v0),
                    l1 if v1 > l1 else (-l1 if v1 < -l1 else v1),
                    l2 if v2 > l2 else (-l2 if v2 < -l2 else v2),
                    l3 if v3 > l3 else (-l3 if v3 < -l3 else v3),
                )
        return LawOutput(tau, (s0, s1, s2, s3), kq, kq, 0.0, infeasible)

    def _fallback(self, gp: G8, hp: H12, K: Stiffness2) -> Quad:
        """Joint stiffness when eq 34 has no admissible solution: the previous one, else the unloaded one,
        else the unbounded eq 40 solution clipped to the bounds."""
        cfg = self.config
        if self._k is not None:
            return self._k
        try:
            return synthesize_flat(gp, hp, K, _ZERO4, cfg.weights, cfg.k_min, cfg.k_max)
        except StiffnessInfeasibleError:
            kmat = np.array([[K.xx, K.xy], [K.xy, K.yy]])
            k40 = synthesize_joint_stiffness(
                np.array(jacobian_rows(gp)), np.array(hessian_planes(hp)), kmat, np.zeros(4), cfg.weights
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

    needs_hessian = False
    needs_closure_rows = False
    needs_trajectory = False
    needs_stiffness_pose = True

    def __init__(self, config: LawConfig) -> None:
        self.config = config

    def compute(self, ctx: _Cycle) -> LawOutput:
        """Torques of the two base joints; joints 4 and 5 idle."""
        cfg = self.config
        lim = cfg.torque_limit
        K = ctx.K
        # J = d(x, y)/d(theta1, theta3) = inverse of the rows of joints 1, 3 of G (at the scheduling pose).
        gp = ctx.gp
        a0, b0, a1, b1 = gp[0], gp[1], gp[2], gp[3]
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
        d, r = cfg.damping, ctx.rates
        tau = (_clip(s0 - d[0] * r[0], lim[0]), _clip(s1 - d[1] * r[1], lim[1]), 0.0, 0.0)
        # Realised (reported, at the measured pose): G_a^T K_phiphi G_a - tau_a . H_a; equal to
        # K - tau_a . H_a only at the scheduling pose, where G_a = J^-1.
        return LawOutput(tau, (s0, s1, 0.0, 0.0), (p00, p11, 0.0, 0.0), _ZERO4, 0.0, False, (p00, p01, p11))

    def done(self, t: float) -> bool:
        """A plain law has nothing to blend."""
        return True

    def settled(self) -> _Law:
        """Itself."""
        return self


def _mix4(x: Quad, y: Quad, s: float) -> Quad:
    return (
        x[0] + s * (y[0] - x[0]),
        x[1] + s * (y[1] - x[1]),
        x[2] + s * (y[2] - x[2]),
        x[3] + s * (y[3] - x[3]),
    )


def _mix3(x: Triple, y: Triple, s: float) -> Triple:
    return x[0] + s * (y[0] - x[0]), x[1] + s * (y[1] - x[1]), x[2] + s * (y[2] - x[2])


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
        self.needs_hessian = old.needs_hessian or new.needs_hessian
        self.needs_closure_rows = old.needs_closure_rows or new.needs_closure_rows
        self.needs_trajectory = old.needs_trajectory or new.needs_trajectory
        self.needs_stiffness_pose = old.needs_stiffness_pose or new.needs_stiffness_pose
        self._ramp = ScalarRamp(0.0, duration)
        self._ramp.retarget(1.0, t0)
        self._s = 0.0

    def at(self, t: float) -> BlendedLaw:
        """Set the blend time for the next :meth:`compute`."""
        self._s = self._ramp.value(t)
        if isinstance(self.old, BlendedLaw):
            self.old.at(t)
        return self

    def compute(self, ctx: _Cycle) -> LawOutput:
        """``(1 - s) old + s new`` of every output."""
        a = self.old.compute(ctx)
        b = self.new.compute(ctx)
        s = self._s
        return LawOutput(
            _mix4(a.tau, b.tau, s),
            _mix4(a.tau_spring, b.tau_spring, s),
            _mix4(a.k, b.k, s),
            _mix4(a.k_springs, b.k_springs, s),
            a.k_direct + s * (b.k_direct - a.k_direct),
            a.infeasible or b.infeasible,
            _mix3(a.k_base, b.k_base, s),
        )

    def done(self, t: float) -> bool:
        """True once the new law has taken over completely."""
        return self._ramp.done(t)

    def settled(self) -> _Law:
        """The new law once done, else itself."""
        return self.new.settled()


def _quad_of(value: object, name: str, unit: str) -> Quad:
    """Four floats from a tuple/list (fast path) or any array-like of shape (4,)."""
    if isinstance(value, (tuple, list)) and len(value) == 4:
        v0, v1, v2, v3 = value
        return float(v0), float(v1), float(v2), float(v3)
    arr = np.asarray(value, dtype=float)
    if arr.shape != (4,):
        raise ValueError(f"{name} must hold joints 1, 3, 4, 5 [{unit}], got shape {arr.shape}")
    a0, a1, a2, a3 = arr.tolist()
    return a0, a1, a2, a3


def _finite4(v: Quad) -> bool:
    s = v[0] + v[1] + v[2] + v[3]
    if s - s == 0.0:
        return True
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2]) and math.isfinite(v[3])


#: What a cycle keeps for its lazy state: t, status, message, estimate, task point, K, law output,
#: law config, blending, tau, penetration, force correction, force target.
_LastT = tuple[
    float,
    ControllerStatus,
    str,
    FusedPose,
    TaskPoint,
    Stiffness2,
    LawOutput,
    LawConfig,
    bool,
    Quad,
    float,
    float,
    float,
]


class ComplianceController:
    """Joint-based (or operational) compliance control of the five-bar finger.

    Args:
        geometry: the finger's geometry.
        settings: the controller settings (validated as a whole).
        dynamics_model: the plant model of the ``dynamics`` scheme (eq 7), or
            the folder with the sim.yaml and hardware.yaml it is read from
            (``None``: the project's config/), read when the scheme is first used.

    Example::

        ctl = ComplianceController(FiveBarGeometry.from_params_file("config/finger.yaml"), settings)
        tau = ctl.update(pots, pot_rates, wrench=(fx, fy), t=0.001)
        ctl.state.stiffness_realised
    """

    def __init__(
        self,
        geometry: FiveBarGeometry,
        settings: ControllerSettings,
        *,
        dynamics_model: ChainModel | str | Path | None = None,
    ) -> None:
        self.finger = FiveBar(geometry)
        self._dyn_source = dynamics_model
        self._dyn_model: ChainModel | None = None
        self._kin = ScalarFiveBar(geometry)
        self._settings = settings
        self._estimator = JointStateEstimator(self.finger, settings.estimation)
        #: the actuator out (issue 14, actuator failure), its status message, and a latched halt.
        self._out: int | None = None
        self._out_message = ("", "")
        self._halted: str | None = None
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
        #: the last cycle's values the lazy state is built from (None after a fault: ``_state``).
        self._last: _LastT | None = None
        #: the state built from a ``_last`` tuple, with that tuple.
        self._built: tuple[_LastT, ControllerState] | None = None
        self._pending_task = False
        #: width of the linear zone of the dead-zone compensation, as a fraction of the dead zone.
        self._db_eps = DEADBAND_LINEAR_FRACTION
        self._qa_rate: tuple[float, float] = (0.0, 0.0)
        self._qa_rate_prev: tuple[float, float, float] | None = None
        #: the dynamics scheme's differentiated pots 1, 3 (rates, and the last (t, theta1, theta3)).
        self._q2_rate: tuple[float, float] = (0.0, 0.0)
        self._q2_prev: tuple[float, float, float] | None = None
        self._plan: _PlanT | None = None
        #: the plan was made in the previous cycle and not synthesised on yet.
        self._plan_fresh = False
        #: the last reachable desired tip (x, y) [m], its inverse and joint targets.
        self._target_memo: tuple[float, float, Q5, Quad] | None = None
        self._ctx = _Cycle()

    # ---------------------------------------------------------- properties
    @property
    def settings(self) -> ControllerSettings:
        """The settings in force."""
        return self._settings

    @property
    def state(self) -> ControllerState | None:
        """The state after the last update (None before the first); built when first read.

        Safe to read from another thread: the cycle publishes its values as one
        tuple, and a state is kept together with the tuple it was built from.
        """
        last = self._last
        if last is None:
            return self._state
        built = self._built
        if built is not None and built[0] is last:
            return built[1]
        st = self._build_state(last)
        self._built = (last, st)
        return st

    @property
    def status(self) -> ControllerStatus:
        """``state.status`` without building the state (IDLE before the first update)."""
        last = self._last
        if last is not None:
            return last[1]
        return self._state.status if self._state is not None else ControllerStatus.IDLE

    @property
    def message(self) -> str:
        """``state.message`` without building the state."""
        last = self._last
        if last is not None:
            return last[2]
        return self._state.message if self._state is not None else ""

    def _make_law(self, settings: ControllerSettings) -> _Law:
        cfg = LawConfig.from_settings(settings)
        if self._out is not None:
            from finger_control.three_actuator_law import ThreeActuatorLaw

            return ThreeActuatorLaw(cfg, self._out)
        if cfg.scheme is Scheme.OPERATIONAL:
            return OperationalLaw(cfg)
        if cfg.scheme is Scheme.DYNAMICS:
            from finger_control.chain_dynamics import ClosedChainDynamics
            from finger_control.dynamics_scheme_law import DynamicsSchemeLaw

            return DynamicsSchemeLaw(cfg, ClosedChainDynamics(self.finger, self.dynamics_model()))
        return JointBasedLaw(cfg, settings)

    def dynamics_model(self) -> ChainModel:
        """The ``dynamics`` scheme's plant model (read from its config folder on first use).

        Raises:
            StabilityError: a model parameter is missing or invalid.
            ParamsFileError: a file is missing or malformed.
        """
        if self._dyn_model is None:
            from finger_control.chain_dynamics import ChainModel

            src = self._dyn_source
            self._dyn_model = src if isinstance(src, ChainModel) else ChainModel.from_config(src)
        return self._dyn_model

    # ---------------------------------------------------- actuator failure
    @property
    def actuators_out(self) -> tuple[int, ...]:
        """The actuators left out (indices 0..3, actuator order): () with all four in use."""
        return () if self._out is None else (self._out,)

    @property
    def halted(self) -> str | None:
        """Why the controller is halted (see :meth:`halt`), or None."""
        return self._halted

    def set_actuators_out(self, out: tuple[int, ...] | list[int], t: float) -> None:
        """Leave out a failed actuator (or none, ``()``) from ``t`` [s] on.

        With one out, the law is the joint-based law on the three left
        (:mod:`finger_control.three_actuator_law`: eq 34 on three, the nearest
        realisable stiffness when K is not, the prestress on the one redundancy
        left), blended in over ``ramp_time``; the status is DEGRADED with a
        message saying which joint is out and whether K is realised.

        Raises:
            ValueError: an index is not 0..3, repeated, or more than one is out
                (two actuators for two degrees of freedom leave no redundancy).
        """
        idx = sorted(set(out))
        if len(idx) != len(out) or any(
            isinstance(i, bool) or not isinstance(i, int) or not 0 <= i <= 3 for i in idx
        ):
            raise ValueError(f"actuators out must be distinct indices 0..3, got {list(out)}")
        if len(idx) > 1:
            raise ValueError(f"at most one actuator can be left out (two leave no redundancy), got {idx}")
        new = idx[0] if idx else None
        if new == self._out:
            return
        self._out = new
        if new is not None:
            joint = (1, 3, 4, 5)[new]
            self._out_message = (
                f"actuator of joint {joint} out: running on three, desired stiffness realised",
                f"actuator of joint {joint} out: desired stiffness not realisable on three, "
                "commanding the nearest realisable one",
            )
        settings = self._settings
        if self._running:
            self._law = BlendedLaw(self._law, self._make_law(settings), t, settings.ramp_time)
        else:
            self._law = self._make_law(settings)
        self._plan = None

    def halt(self, reason: str) -> None:
        """Stop commanding until :meth:`resume` (a locked actuator: the finger lost mobility).

        Every update returns zero torques with status FAULT and ``reason`` as its message.
        """
        self._halted = reason

    def resume(self) -> None:
        """Lift a :meth:`halt`; the next update restarts (torques ramped in from 0)."""
        self._halted = None

    # ------------------------------------------------------------- settings
    def check_settings(self, candidate: ControllerSettings) -> StiffnessCheck:
        """Is ``candidate``'s stiffness realisable now and along its task? (no side effect)

        Checks at the last estimated pose with the torques the springs apply
        there, and at the task's poses. With an actuator out
        (:meth:`set_actuators_out`) on the three left: realised exactly with
        every joint stiffness in bounds, else not ok with the nearest K the
        three realise (``ControllerSettings.check_stiffness`` with ``out``). A
        candidate that keeps the stiffness in force is not refused for that:
        the three-actuator law already commands its nearest realisable K (as
        the failure supervisor does for the K in force when a drive goes out,
        status DEGRADED saying so).
        """
        st = self.state
        q = None
        tau = None
        if st is not None and st.status is not ControllerStatus.FAULT and len(st.q) == 5:
            q = np.array(st.q)
            if candidate.preload_correction:
                tau = np.array(st.tau_spring)
        out = self._out
        if out is not None and candidate.stiffness == self._settings.stiffness:
            return StiffnessCheck(True, candidate.stiffness, "")
        return candidate.check_stiffness(
            self.finger,
            candidate.stiffness,
            q_current=q,
            tau_current=tau,
            anchor=self._settings.stiffness,
            out=out,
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
        self._plan = None

    def reset(self) -> None:
        """Stop, and start afresh at the next update: task from the measured tip, torques ramped in from 0.

        For a stop of the drives (estop, fault, disabled) as for any other:
        everything that integrates or ramps is reset now, so nothing carries
        over the stop: the force correction, the torque scale (back to 0), a
        law blend (the law of the settings in force, fresh: no joint
        stiffness or prestress memory), the stiffness and force-target ramps
        (at their targets: the torques ramp in from 0 anyway), the velocity
        filter, the plan and the estimator's warm start (the next estimate
        starts from the pots). ``state`` keeps the last update's values.
        """
        settings = self._settings
        self._running = False
        self._task = None
        self._pending_task = False
        self._corr = 0.0
        self._scale = ScalarRamp(0.0, settings.ramp_time)
        self._law = self._make_law(settings)
        self._kramp = StiffnessRamp(self._kramp.target, settings.ramp_time)
        self._force = ScalarRamp(self._force.target, settings.ramp_time)
        self._t_prev = None
        self._qa_prev = None
        self._phi_d = None
        self._qa_rate = (0.0, 0.0)
        self._qa_rate_prev = None
        self._q2_rate = (0.0, 0.0)
        self._q2_prev = None
        self._plan = None
        self._plan_fresh = False
        self._target_memo = None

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
            joint_positions: pot angles of joints 1, 3, 4, 5 [rad] (a tuple
                or list of four floats is the fast path).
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
        mm = _quad_of(joint_positions, "joint_positions", "rad")
        vel = _ZERO4 if joint_velocities is None else _quad_of(joint_velocities, "joint_velocities", "rad/s")
        fy_meas: float | None = None
        if wrench is not None:
            if isinstance(wrench, (tuple, list)) and len(wrench) >= 2:
                fy = float(wrench[1])
            else:
                w = np.asarray(wrench, dtype=float).ravel()
                if w.shape[0] < 2:
                    raise ValueError(f"wrench must start with (fx, fy) [N], got {w.tolist()}")
                fy = float(w[1])
            fy_meas = fy if fy - fy == 0.0 else None
        t_prev = self._t_prev
        dt = 0.0 if t_prev is None else min(max(t - t_prev, 0.0), MAX_DT)
        self._t_prev = t
        if self._halted is not None:
            return self._fault(t, self._halted, None)
        settings = self._settings
        kin = self._kin

        # 1. estimation (non-finite input: the sum is not finite either)
        if vel is not _ZERO4 and not _finite4(vel):
            return self._fault(t, f"no pose from the pots: joint velocities not finite: {list(vel)}", None)
        if not _finite4(mm):
            return self._fault(
                t,
                f"no pose from the pots: measured must be four finite pot angles [rad], got {list(mm)}",
                None,
            )
        try:
            fused = self._estimator.fuse(mm, self._qa_prev)
        except EstimationError as err:
            return self._fault(t, f"no pose from the pots: {err}", None)
        if not fused.consistent:
            return self._fault(
                t,
                f"pots inconsistent with the closure (residual {[round(r, 4) for r in fused.residual]} rad)",
                fused.to_estimate(),
            )
        q = fused.q
        self._qa_prev = (q[0], q[2])

        # 2. (re)start
        if not self._running or self._task is None:
            self._restart(kin.tip(q[0], q[1]), t)
        elif self._pending_task:
            self._task = HybridTask(settings.task, self._desired or kin.tip(q[0], q[1]), t)
            self._pending_task = False
        if settings.velocity_cutoff > 0.0:
            rates = self._differentiate(q[0], q[2], fused.rates, t)
        else:
            rates = self._estimator.actuated_rates(fused.rates, vel, fused.suspect)

        # 3. task and joint targets
        K = self._kramp.value(t)
        f_target = self._force.value(t)
        penetration = f_target / K.yy + self._corr
        task = self._task
        assert task is not None
        law = self._law
        motion: TaskMotion | None = None
        moving = False
        if law.needs_trajectory:
            motion = task.motion(t, penetration)
            point = motion.point
            moving = motion.vx != 0.0 or motion.vy != 0.0 or motion.ax != 0.0 or motion.ay != 0.0
        else:
            point = task.point(t, penetration)
        if self._corr != 0.0 or settings.force.feedback_gain > 0.0:
            self._update_correction(point, f_target, fy_meas, dt)  # acts from the next cycle on
        px, py = point.x, point.y
        self._desired = (px, py)
        message = ""
        qd: Q5 | None = None
        traj: tuple[float, float, float, float] | None = None  # theta1', theta3', theta1'', theta3''
        memo = self._target_memo
        if not moving and memo is not None and memo[0] == px and memo[1] == py and self._phi_d is memo[3]:
            qd, phi_d = memo[2], memo[3]  # the same desired tip (hold, dwell): the same targets
        else:
            try:
                if moving:  # the trajectory's joint motion with the targets (dynamics scheme)
                    assert motion is not None
                    qd, w1d, w3d, a1d, a3d = kin.inverse_motion(
                        px, py, motion.vx, motion.vy, motion.ax, motion.ay
                    )
                    traj = (w1d, w3d, a1d, a3d)
                else:
                    qd = kin.inverse(px, py)
                phi_d = (qd[0], qd[2], qd[3], qd[4])
                self._target_memo = (px, py, qd, phi_d)
            except FingerKinematicsError as err:
                message = f"desired tip unreachable, holding the last joint targets: {err}"
                phi_d = self._phi_d if self._phi_d is not None else (q[0], q[2], q[3], q[4])
                self._target_memo = None
        self._phi_d = phi_d
        err4 = _joint_errors(phi_d, q[0], q[2], q[3], q[4])

        # 4. the pose the stiffness is scheduled on
        need_h = law.needs_hessian
        ctx = self._ctx
        if motion is not None:
            ctx.q, ctx.q2 = self._independent(mm, vel, q, t, suspect=fused.suspect, rates=rates)
            # The task's joint-space trajectory: still (or held, unreachable) without a joint motion.
            if traj is None:
                ctx.traj = (phi_d[0], phi_d[1], 0.0, 0.0, 0.0, 0.0)
            else:
                ctx.traj = (phi_d[0], phi_d[1], traj[0], traj[1], traj[2], traj[3])
        ctx.err, ctx.rates, ctx.K, ctx.zone = err4, rates, K, settings.deadband_compensation
        plan = None
        hold_k = False
        pose_law = law.needs_stiffness_pose
        if not pose_law:
            self._plan = None  # nothing scheduled (dynamics laws); a later law plans afresh
            self._plan_fresh = False
        elif settings.stiffness_pose != "measured":
            tset = settings.task
            ucy = (py if py < tset.wall_y else tset.wall_y) if tset.presses() else py
            plan = self._plan
            if plan is None or (need_h and plan[5] is None):
                plan = self._make_plan(px, ucy, qd if ucy == py else None, phi_d, need_h)
                self._plan_fresh = False  # the first plan: synthesised at once
            elif plan[0] != px or plan[1] != ucy or plan[2] != phi_d:
                # A moving plan: plan cycles and synthesis cycles alternate (module docstring).
                if self._plan_fresh:
                    self._plan_fresh = False  # synthesise on the plan the previous cycle made
                else:
                    plan = self._make_plan(px, ucy, qd if ucy == py else None, phi_d, need_h)
                    hold_k = self._plan_fresh = plan is not None
            else:
                self._plan_fresh = False
        ctx.hold_k = hold_k
        if plan is not None:
            ctx.gp, ctx.hp, ctx.errp = plan[4], plan[5], plan[6]
        elif pose_law:  # measured (or the plan is unreachable)
            if need_h:
                ctx.gp, ctx.hp = kin.derivatives(q)
            else:
                ctx.gp, ctx.hp = kin.jacobian(q), None
            ctx.errp = err4
        if law.needs_closure_rows:
            dphi1, dphi3, dpsi1, dpsi3 = fused.rates
            ctx.c = (1.0, 0.0, 0.0, 1.0, dpsi1, dpsi3 - 1.0, dphi1 - dpsi1, dphi3 - dpsi3)

        # 5. torques
        if isinstance(law, BlendedLaw):
            law.at(t)
            out = law.compute(ctx)
            blending = True
            if law.done(t):
                self._law = law.settled()
        else:
            out = law.compute(ctx)
            blending = False
        tau = self._compensate(out.tau, self._scale.value(t))
        suspect = fused.suspect
        if out.infeasible and not message:
            message = _MSG_INFEASIBLE if self._out is None else self._out_message[1]
        elif self._out is not None and not message:
            message = self._out_message[0]
        if suspect is not None or message:
            status = ControllerStatus.DEGRADED
            if suspect is not None and not message:
                message = f"pot of joint {(1, 3, 4, 5)[suspect]} does not fit the closure: left out"
        else:
            status = ControllerStatus.RUNNING
        self._last = (
            t,
            status,
            message,
            fused,
            point,
            K,
            out,
            self._law.config,
            blending,
            tau,
            penetration,
            self._corr,
            f_target,
        )
        return np.array(tau)

    def _independent(
        self,
        mm: Quad,
        vel: Quad,
        fused: Q5,
        t: float,
        *,
        suspect: int | None = None,
        rates: Quad | None = None,
    ) -> tuple[Q5, Quad]:
        """The independent coordinates as their own pots (joints 1, 3) read them, and the pose
        the nominal closure gives there (see ``_Cycle.q``, ``_Cycle.q2``).

        Seed 001 section 8 controls q2 as measured; the fused estimate would mix in the
        other pots, whose fit a geometric error biases (section 8.2). When the estimator
        left pot 1 or 3 out (``suspect`` 0 or 1: it does not fit the closure), that pot
        feeds nothing back: the fused pose [rad] and the estimator's actuated ``rates``
        [rad/s] stand in for both coordinates until it fits again.
        """
        if suspect in (0, 1) and rates is not None:
            self._q2_prev = (t, fused[0], fused[2])
            self._q2_rate = (rates[0], rates[1])
            return fused, (fused[0], fused[2], rates[0], rates[1])
        t1, t3 = mm[0], mm[1]
        try:
            qi, _ = self._kin.forward(t1, t3)
        except FingerKinematicsError:
            qi, t1, t3 = fused, fused[0], fused[2]
        cutoff = self._settings.velocity_cutoff
        if cutoff <= 0.0:
            return qi, (t1, t3, vel[0], vel[1])
        prev = self._q2_prev
        w1, w3 = self._q2_rate
        if prev is not None and t > prev[0]:
            dt = t - prev[0]
            alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff * dt)
            w1 = w1 + alpha * (_rem(t1 - prev[1], _TWO_PI) / dt - w1)
            w3 = w3 + alpha * (_rem(t3 - prev[2], _TWO_PI) / dt - w3)
            self._q2_rate = (w1, w3)
        self._q2_prev = (t, t1, t3)
        return qi, (t1, t3, w1, w3)

    def _restart(self, tip: tuple[float, float], t: float) -> None:
        """(Re)start: the task from the measured tip, the torque scale from 0, a fresh law."""
        settings = self._settings
        self._running = True
        self._task = HybridTask(settings.task, tip, t)
        self._pending_task = False
        self._scale = ScalarRamp(0.0, settings.ramp_time)
        self._scale.retarget(1.0, t)
        self._corr = 0.0
        self._phi_d = None
        self._qa_rate = (0.0, 0.0)
        self._qa_rate_prev = None
        self._q2_rate = (0.0, 0.0)
        self._q2_prev = None
        self._plan = None
        self._plan_fresh = False
        self._law = self._make_law(settings)

    def _make_plan(self, px: float, ucy: float, qd: Q5 | None, phi_d: Quad, need_h: bool) -> _PlanT | None:
        """G, H and joint errors at the equilibrium the task plans; None when it is unreachable.

        ``planned``: the desired tip with y limited to the wall surface while
        pressing (``wall_slide``), else the desired tip itself (then ``qd``,
        its inverse, is reused). Scheduling on the plan keeps k independent
        of the measured pose, so the stiffness the springs show under a
        perturbation is exactly eq 34 (scheduling on the measured pose adds
        ``G^T diag(e) dk/du`` under load). When it is unreachable the cycle
        schedules on the measured pose.
        """
        kin = self._kin
        try:
            if qd is None:
                qc, g, h = kin.inverse_derivatives(px, ucy, need_h)
            else:
                qc = qd
                if need_h:
                    g, h = kin.derivatives(qc)
                else:
                    g, h = kin.jacobian(qc), None
        except FingerKinematicsError:
            self._plan = None
            return None
        plan = self._plan = (px, ucy, phi_d, qc, g, h, _joint_errors(phi_d, qc[0], qc[2], qc[3], qc[4]))
        return plan

    def _differentiate(
        self, qa0: float, qa1: float, closure: tuple[float, float, float, float], t: float
    ) -> Quad:
        """Actuated joint rates from successive fused poses, low-passed at ``velocity_cutoff`` [rad/s]."""
        prev = self._qa_rate_prev
        w0, w1 = self._qa_rate
        if prev is not None and t > prev[0]:
            dt = t - prev[0]
            alpha = 1.0 - math.exp(-2.0 * math.pi * self._settings.velocity_cutoff * dt)
            w0 = w0 + alpha * (_rem(qa0 - prev[1], _TWO_PI) / dt - w0)
            w1 = w1 + alpha * (_rem(qa1 - prev[2], _TWO_PI) / dt - w1)
            self._qa_rate = (w0, w1)
        self._qa_rate_prev = (t, qa0, qa1)
        dphi1, dphi3, dpsi1, dpsi3 = closure
        # Actuated rows of the closure Jacobian (eqs 18, 21) times (theta1', theta3').
        return w0, w1, dpsi1 * w0 + (dpsi3 - 1.0) * w1, (dphi1 - dpsi1) * w0 + (dphi3 - dpsi3) * w1

    def _compensate(self, tau: Quad, scale: float) -> Quad:
        """Scale (soft start), then pre-compensate the drives' dead zone, then clip to the limits.

        A command ``c`` becomes ``c + db * sat(c / (f db))`` with ``f`` =
        ``DEADBAND_LINEAR_FRACTION``: ``c + db sign(c)`` (the exact inverse of
        the dead zone) for ``|c| >= f db``, linear through zero below, so there
        is no switching at zero torque [N*m].
        """
        s = self._settings
        dbs = s.deadband_compensation
        lims = s.torque_limit
        eps = self._db_eps
        if scale == 1.0:  # the soft start is over (the usual case)
            c0, c1, c2, c3 = tau
        else:
            c0, c1, c2, c3 = tau[0] * scale, tau[1] * scale, tau[2] * scale, tau[3] * scale
        db = dbs[0]
        if db > 0.0:
            r = c0 / (eps * db)
            c0 += db * (1.0 if r > 1.0 else (-1.0 if r < -1.0 else r))
        db = dbs[1]
        if db > 0.0:
            r = c1 / (eps * db)
            c1 += db * (1.0 if r > 1.0 else (-1.0 if r < -1.0 else r))
        db = dbs[2]
        if db > 0.0:
            r = c2 / (eps * db)
            c2 += db * (1.0 if r > 1.0 else (-1.0 if r < -1.0 else r))
        db = dbs[3]
        if db > 0.0:
            r = c3 / (eps * db)
            c3 += db * (1.0 if r > 1.0 else (-1.0 if r < -1.0 else r))
        l0, l1, l2, l3 = lims
        return (
            l0 if c0 > l0 else (-l0 if c0 < -l0 else c0),
            l1 if c1 > l1 else (-l1 if c1 < -l1 else c1),
            l2 if c2 > l2 else (-l2 if c2 < -l2 else c2),
            l3 if c3 > l3 else (-l3 if c3 < -l3 else c3),
        )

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

    def _build_state(self, last: _LastT) -> ControllerState:
        """The :class:`ControllerState` of an update, from the values it kept."""
        t, status, message, fused, point, K, out, cfg, blending, tau, penetration, corr, f_target = last
        q = fused.q
        g, h = self._kin.derivatives(q)
        sp, ks = out.tau_spring, out.k_springs
        kxx = kxy = kyy = 0.0
        fx = fy = 0.0
        for i in range(4):
            a, b = g[2 * i], g[2 * i + 1]
            ki, ti = ks[i], sp[i]
            kxx += ki * a * a - ti * h[3 * i]
            kxy += ki * a * b - ti * h[3 * i + 1]
            kyy += ki * b * b - ti * h[3 * i + 2]
            fx += a * ti
            fy += b * ti
        k11, k13, k33 = out.k_base
        if k11 != 0.0 or k13 != 0.0 or k33 != 0.0:
            # The base joints' full K_phiphi (operational), mapped with G_a at the measured pose.
            a0, b0, a1, b1 = g[0], g[1], g[2], g[3]
            kxx += k11 * a0 * a0 + 2.0 * k13 * a0 * a1 + k33 * a1 * a1
            kxy += k11 * a0 * b0 + k13 * (a0 * b1 + a1 * b0) + k33 * a1 * b1
            kyy += k11 * b0 * b0 + 2.0 * k13 * b0 * b1 + k33 * b1 * b1
        kd = out.k_direct
        if kd != 0.0:
            kxx += kd * K.xx
            kxy += kd * K.xy
            kyy += kd * K.yy
        return ControllerState(
            t,
            status,
            message,
            q,
            self._kin.tip(q[0], q[1]),
            (point.x, point.y),
            point.phase,
            K,
            ((kxx, kxy), (kxy, kyy)),
            out.k,
            cfg.scheme,
            cfg.preload_correction,
            blending,
            tau,
            sp,
            (fx, fy),
            penetration,
            corr,
            f_target,
            fused.to_estimate(),
        )

    def _fault(self, t: float, message: str, est: JointEstimate | None) -> FloatArray:
        prev = self.state
        self._running = False
        self._task = None
        K = self._kramp.value(t)
        zero2 = (0.0, 0.0)
        state = ControllerState(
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
        self._state = state
        self._last = None
        return np.zeros(4)
