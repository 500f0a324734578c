"""The controller's ``dynamics`` scheme: model-based tracking in free space (seed 001 section 8).

Per cycle, with ``q2 = (theta1, theta3)`` and its rates as the pots of joints
1 and 3 measure them, the pose ``q`` the nominal closure gives there, and the
task's joint-space trajectory ``q2_d``, ``q2'_d``, ``q2''_d`` (the controller
differentiates the task's desired tip through the inverse kinematics), the law of ``dynamics.law``
(:func:`finger_control.dynamics_laws.control_torques`: eq 17, 18, 29 or 30)
on eq 7 of the nominal model (:mod:`finger_control.chain_dynamics`, the
plant's masses from the config), with:

* the drives' load weighting ``load_distribution.weights`` as ``M`` of eq 12
  (all equal: ``M = I``, the chapter's choice in section 8);
* ``prestress`` > 0: the sign-constrained least internal preload of seed 001
  eqs 14-16 (:class:`finger_control.prestress.PrestressTracker`, as the
  joint-based law) as ``c0``; it lies in the null space of the model's
  ``A^T`` (a perfect plant does not feel it; a misplaced joint does, eq 27);
* the model's viscous friction evaluated at the desired rates (a
  feed-forward; the drives' physical damping damps the delayed loop);
* every torque clipped to ``torque_limit``.

The scheme designs no tip stiffness: ``damping``, ``weights``, ``k_min``,
``k_max`` and ``preload_correction`` do not enter. Reported: ``k`` the
diagonal of ``K_P`` on joints 1, 3 [N*m/rad] (computed torque: of ``Gb K_P``);
``tau_spring`` the feedback part of the torques; ``k_base`` the feedback's
joint-space stiffness on joints 1, 3 (the realised tip stiffness reported is
that mapped to the tip, eq 34 with it).

A cycle costs a median 165-204 us in CPython against 31 us for the joint-based
scheme (``bench/bench_dynamics.py``): numpy on 2x2 and 4x2 arrays, where the
other schemes' cycles are scalar code (:mod:`finger_control.controller`).
Units: SI; actuator order joints 1, 3, 4, 5.
"""

from __future__ import annotations

import math

import numpy as np

from finger_control.chain_dynamics import ClosedChainDynamics
from finger_control.controller import LawConfig, LawOutput, _Cycle
from finger_control.dynamics_laws import control_torques
from finger_control.dynamics_settings import DynamicsSettings
from finger_control.fivebar_scalar import jacobian_rows
from finger_control.prestress import PrestressTracker, choose_signs

Quad = tuple[float, float, float, float]
_ZERO4: Quad = (0.0, 0.0, 0.0, 0.0)
_TWO_PI = 2.0 * math.pi


def _clip(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


class DynamicsSchemeLaw:
    """Eqs 17, 18, 29 or 30 with the closed-chain model of the finger.

    Args:
        config: the law settings (``config.dynamics`` set).
        dynamics: the model (nominal geometry, plant masses).
    """

    needs_hessian = False
    needs_trajectory = True

    def __init__(self, config: LawConfig, dynamics: ClosedChainDynamics) -> None:
        self.config = config
        self.settings = config.dynamics if config.dynamics is not None else DynamicsSettings()
        self.dynamics = dynamics
        self.needs_closure_rows = config.prestress > 0.0
        kp, kd = self.settings.gains()
        self._kp = np.array(kp)
        self._kd = np.array(kd)
        w = config.load_weights
        self._weights = None if w[0] == w[1] == w[2] == w[3] else np.array(w)
        self._prestress: PrestressTracker | None = None

    def compute(self, ctx: _Cycle) -> LawOutput:
        """The torques of this cycle."""
        cfg = self.config
        law = self.settings.law
        t1, t3, w1, w3 = ctx.q2
        q1d, q3d, w1d, w3d, a1d, a3d = ctx.traj
        w2 = np.array([w1, w3])
        w2d = np.array([w1d, w3d])
        # The chapter's tracking error e = q2 - q2_d [rad].
        e = np.array([math.remainder(t1 - q1d, _TWO_PI), math.remainder(t3 - q3d, _TWO_PI)])
        terms = self.dynamics.terms_at(ctx.q, w2, friction_rates=w2d)
        c0 = None
        if self.needs_closure_rows and ctx.c is not None:
            tracker = self._prestress
            if tracker is None:
                signs = choose_signs(jacobian_rows(ctx.c), cfg.prestress)
                if signs is not None:
                    tracker = self._prestress = PrestressTracker(signs, cfg.prestress)
            if tracker is not None:
                pre = tracker.solve(ctx.c)
                if pre is not None:
                    c0 = np.array(pre)
        out = control_torques(
            law,
            terms,
            e,
            w2 - w2d,
            desired_rates=w2d,
            desired_accelerations=np.array([a1d, a3d]),
            kp=self._kp,
            kd=self._kd,
            weights=self._weights,
            prestress=c0,
        )
        lim = cfg.torque_limit
        c = out.torques.tolist()
        tau: Quad = (_clip(c[0], lim[0]), _clip(c[1], lim[1]), _clip(c[2], lim[2]), _clip(c[3], lim[3]))
        fb = out.feedback.tolist()
        if law.computed_torque:
            K = terms.G @ np.diag(self._kp)
            k_base = (float(K[0, 0]), float(0.5 * (K[0, 1] + K[1, 0])), float(K[1, 1]))
        else:
            k_base = (float(self._kp[0]), 0.0, float(self._kp[1]))
        k: Quad = (k_base[0], k_base[2], 0.0, 0.0)
        return LawOutput(tau, (fb[0], fb[1], fb[2], fb[3]), k, _ZERO4, 0.0, False, k_base)

    def done(self, t: float) -> bool:
        """A plain law has nothing to blend."""
        return True

    def settled(self) -> DynamicsSchemeLaw:
        """Itself."""
        return self
