"""The joint-based law on three actuators, one out (issue 14, actuator failure).

The three springs left get their stiffnesses from eq 34 on three
(:func:`finger_control.three_actuators.synthesize_three_flat`: the unique
solution when it is inside ``[k_min, k_max]``, else the nearest realisable
one, flagged ``infeasible``); the one degree of redundancy left carries the
prestress, as on four a bound on the *total* torques (seed 001 eq 14;
:func:`finger_control.three_actuators.hold_three`): each of the three at least
``max(db_i, prestress)`` from zero on its load's side (the spring torque's
sign, hysteresis inside the band, at the first cycle the pattern of
:func:`finger_control.three_actuators.choose_signs_three`), by the smallest
torque along the prestress line, so also out of the drives' dead zone. The
actuator out gets no torque at all (no spring, no damping, no prestress), so
its joint is passive.

Same per-cycle inputs as :class:`finger_control.controller.JointBasedLaw`
(the scheduling pose's ``G8``/``H12``, the joint errors, the closure rows for
the prestress), floats only; ``prestress`` 0 adds nothing (no push at all).

Units: rad, rad/s, N*m, N*m/rad; actuator order joints 1, 3, 4, 5.
"""

from __future__ import annotations

from finger_control.controller import LawConfig, LawOutput, _Cycle
from finger_control.fivebar_scalar import G8, H12, jacobian_rows
from finger_control.stiffness_ramp import Stiffness2
from finger_control.three_actuators import (
    choose_signs_three,
    hold_three,
    remaining_actuators,
    synthesize_three_flat,
)

Quad = tuple[float, float, float, float]
_ZERO4: Quad = (0.0, 0.0, 0.0, 0.0)
_ZERO12: H12 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _clip(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


class ThreeActuatorLaw:
    """Three joint spring-dampers with eq 34 on three; actuator ``out`` passive.

    Args:
        config: the law settings (those of the joint-based law).
        out: the actuator out (0..3).
    """

    needs_trajectory = False
    needs_stiffness_pose = True

    def __init__(self, config: LawConfig, out: int) -> None:
        self.config = config
        self.out = out
        self._keep = remaining_actuators(out)
        self.needs_hessian = config.preload_correction
        self.needs_closure_rows = config.prestress > 0.0
        self._k: Quad | None = None
        self._infeasible = False
        #: the sides of the last cycle (the hysteresis), None before the first.
        self._sides: tuple[int, int, int, int] | None = None
        self._memo: tuple[G8, H12 | None, Stiffness2, Quad, Quad, bool] | None = None

    def compute(self, ctx: _Cycle) -> LawOutput:
        """Torques of the three springs at this cycle; 0 for the actuator out."""
        cfg = self.config
        lim = cfg.torque_limit
        out = self.out
        kp = self._k
        if ctx.hold_k and kp is not None:
            kq, infeasible = kp, self._infeasible
        else:
            if cfg.preload_correction and kp is not None:
                ep = ctx.errp
                tau_h = tuple(0.0 if i == out else _clip(kp[i] * ep[i], lim[i]) for i in range(4))
                tau_q: Quad = (tau_h[0], tau_h[1], tau_h[2], tau_h[3])
            else:
                tau_q = _ZERO4
            gp, hp, K = ctx.gp, ctx.hp, ctx.K
            memo = self._memo
            if memo is not None and memo[0] is gp and memo[1] is hp and memo[2] is K and memo[3] == tau_q:
                kq, infeasible = memo[4], memo[5]
            else:
                h = hp if hp is not None else _ZERO12
                kq, ok = synthesize_three_flat(gp, h, (K.xx, K.xy, K.yy), tau_q, out, cfg.k_min, cfg.k_max)
                infeasible = not ok
                self._memo = (gp, hp, K, tau_q, kq, infeasible)
            self._infeasible = infeasible
        self._k = kq
        e = ctx.err
        springs = [0.0, 0.0, 0.0, 0.0]
        for i in self._keep:
            springs[i] = _clip(kq[i] * e[i], lim[i])
        d, r = cfg.damping, ctx.rates
        tau = [0.0, 0.0, 0.0, 0.0]
        for i in self._keep:
            tau[i] = _clip(springs[i] - d[i] * r[i], lim[i])
        if self.needs_closure_rows and ctx.c is not None:
            self._hold(ctx, springs, tau)
        return LawOutput(
            (tau[0], tau[1], tau[2], tau[3]),
            (springs[0], springs[1], springs[2], springs[3]),
            kq,
            kq,
            0.0,
            infeasible,
        )

    def _hold(self, ctx: _Cycle, load: list[float], tau: list[float]) -> None:
        """Eq 14 on the totals ``tau`` (changed in place), the sides from ``load`` (the springs')."""
        assert ctx.c is not None
        cfg, out = self.config, self.out
        m, zone, lim = cfg.prestress, ctx.zone, cfg.torque_limit
        bound = (max(zone[0], m), max(zone[1], m), max(zone[2], m), max(zone[3], m))
        rows = jacobian_rows(ctx.c)
        prev = self._sides
        if prev is None:
            first = choose_signs_three(rows, out)
            pref = [1, 1, 1, 1]
            if first is not None:
                for j, v in zip(self._keep, first, strict=True):
                    pref[j] = 1 if v > 0.0 else -1
            prev = (pref[0], pref[1], pref[2], pref[3])
        sides = list(prev)
        for j in self._keep:
            if load[j] >= bound[j]:
                sides[j] = 1
            elif -load[j] >= bound[j]:
                sides[j] = -1
        short = [j for j in self._keep if sides[j] * tau[j] < bound[j]]
        used = (sides[0], sides[1], sides[2], sides[3])
        if short:
            open_ = [j for j in short if -bound[j] < load[j] < bound[j]]
            res = hold_three(rows, out, tau, used, bound, open_)
            if res is not None:
                held, used = res
                for j in self._keep:
                    tau[j] = _clip(held[j], lim[j])
        self._sides = used

    def done(self, t: float) -> bool:
        """A plain law has nothing to blend."""
        return True

    def settled(self) -> ThreeActuatorLaw:
        """Itself."""
        return self
