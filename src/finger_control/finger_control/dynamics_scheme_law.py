"""The controller's ``dynamics`` scheme: model-based tracking in free space (seed 001 section 8).

Per cycle, with ``q2 = (theta1, theta3)`` and its rates as the pots of joints
1 and 3 measure them, the pose ``q`` the nominal closure gives there, and the
task's joint-space trajectory ``q2_d``, ``q2'_d``, ``q2''_d`` (the controller maps
the task's exact tip velocity and acceleration through the inverse kinematics,
:meth:`finger_control.fivebar_scalar.ScalarFiveBar.inverse_motion`), the law of ``dynamics.law``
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

Per cycle the law runs on floats (:meth:`DynamicsSchemeLaw.compute`): eq 7's
terms and eq 12's distribution are the scalar closed forms of
:mod:`finger_control.chain_dynamics_scalar` (``Gb``, ``Cb``, ``Qb`` and the
``(A^T)^+_M`` / ``N`` of the 4 x 2 ``A`` expanded by hand, ``M`` diagonal),
the four laws' feedback written out for diagonal gains; no numpy array is
made and nothing is logged or parsed. :meth:`DynamicsSchemeLaw.compute_reference`
is the same law on the numpy reference (:meth:`ClosedChainDynamics.terms_at`,
:func:`finger_control.dynamics_laws.control_torques`);
``test/finger_control/test_chain_dynamics_scalar.py`` holds the two equal to
1e-9 relative for every law, with and without prestress and with unequal
weights. ``bench/bench_dynamics.py`` times ``ComplianceController.update`` at
a median 43-44 us per law against 30 us for the joint-based scheme (165-204 us
with the numpy law; 2-core Xeon, load average 2.3-2.7);
``bench/bench_controller_cycle.py`` gives the p99s. Of a cycle's ~43 us there,
the law was ~12 us, the task trajectory ~8 us (two more inverse kinematics),
the controller's common path the rest. The trajectory's joint rates and
accelerations now come with the desired tip's inverse kinematics from the
task's exact velocity and acceleration
(:meth:`finger_control.fivebar_scalar.ScalarFiveBar.inverse_motion`: each 2R
chain differentiated twice in time, no ``G``, no ``H``), and the controller
skips the stiffness-pose plan for this law (``needs_stiffness_pose`` False:
nothing here reads it). On the AMD EPYC VM (Debian's Python 3.11.2) the
median cycle is 43-45 us per law (``bench/bench_controller_cycle.py``, p99
66-87 us), against 54-55 us before the control-loop issue's last cuts, this
one among them (the old and the new checkout run alternately, best of four;
README, *The compliance controller*).

Units: SI; actuator order joints 1, 3, 4, 5.
"""

from __future__ import annotations

import math

import numpy as np

from finger_control.chain_dynamics import ClosedChainDynamics
from finger_control.chain_dynamics_scalar import ScalarChainDynamics, distribute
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
    needs_stiffness_pose = False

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
        # the per-cycle path's constants (floats)
        self._scalar = ScalarChainDynamics(dynamics)
        #: M^-1 of eq 12 (all equal weights: I, as the reference's None)
        self._iw: Quad = (1.0, 1.0, 1.0, 1.0)
        if self._weights is not None:
            self._iw = (1.0 / w[0], 1.0 / w[1], 1.0 / w[2], 1.0 / w[3])
        self._gains = (float(kp[0]), float(kp[1]), float(kd[0]), float(kd[1]))
        #: the law as two flags read per cycle: feedback through Gb (eqs 18, 30), on joints 1, 3 (29, 30)
        self._ct = self.settings.law.computed_torque
        self._amended = self.settings.law.amended

    def _prestress_c0(self, ctx: _Cycle) -> Quad | None:
        """c0 of this cycle [N*m] (the tracker's least internal preload), or None."""
        if not self.needs_closure_rows or ctx.c is None:
            return None
        tracker = self._prestress
        if tracker is None:
            signs = choose_signs(jacobian_rows(ctx.c), self.config.prestress)
            if signs is None:
                return None
            tracker = self._prestress = PrestressTracker(signs, self.config.prestress)
        return tracker.solve(ctx.c)

    def compute(self, ctx: _Cycle) -> LawOutput:
        """The torques of this cycle, on floats (see the module docstring)."""
        t1, t3, w1, w3 = ctx.q2
        q1d, q3d, w1d, w3d, a1d, a3d = ctx.traj
        # The chapter's tracking error e = q2 - q2_d [rad] and its rate [rad/s].
        e1 = math.remainder(t1 - q1d, _TWO_PI)
        e3 = math.remainder(t3 - q3d, _TWO_PI)
        kp1, kp3, kd1, kd3 = self._gains
        pd1 = kd1 * (w1 - w1d) + kp1 * e1
        pd3 = kd3 * (w3 - w3d) + kp3 * e3
        p1, p3, s1, s3, g11, g12, g22, c11, c12, c21, c22, qb1, qb3 = self._scalar.terms(
            ctx.q, w1, w3, w1d, w3d
        )
        ct, amended = self._ct, self._amended
        if not ct:  # eqs 17, 29: Gb q2''_d + Cb q2'_d + Qb (- K_D e' - K_P e)
            fb1, fb3 = -pd1, -pd3
            phi1 = g11 * a1d + g12 * a3d + c11 * w1d + c12 * w3d + qb1
            phi3 = g12 * a1d + g22 * a3d + c21 * w1d + c22 * w3d + qb3
            if not amended:
                phi1 += fb1
                phi3 += fb3
        else:  # eqs 18, 30: Gb (q2''_d [- K_D e' - K_P e]) + Cb q2' + Qb
            fb1 = -(g11 * pd1 + g12 * pd3)
            fb3 = -(g12 * pd1 + g22 * pd3)
            v1, v3 = (a1d, a3d) if amended else (a1d - pd1, a3d - pd3)
            phi1 = g11 * v1 + g12 * v3 + c11 * w1 + c12 * w3 + qb1
            phi3 = g12 * v1 + g22 * v3 + c21 * w1 + c22 * w3 + qb3
        iw = self._iw
        c = distribute(p1, p3, s1, s3, phi1, phi3, iw, self._prestress_c0(ctx))
        if amended:  # the feedback straight on joints 1, 3
            fb: Quad = (fb1, fb3, 0.0, 0.0)
            u0, u1, u2, u3 = c[0] + fb1, c[1] + fb3, c[2], c[3]
        else:
            fb = distribute(p1, p3, s1, s3, fb1, fb3, iw, None)
            u0, u1, u2, u3 = c
        l0, l1, l2, l3 = self.config.torque_limit
        tau: Quad = (
            l0 if u0 > l0 else (-l0 if u0 < -l0 else u0),
            l1 if u1 > l1 else (-l1 if u1 < -l1 else u1),
            l2 if u2 > l2 else (-l2 if u2 < -l2 else u2),
            l3 if u3 > l3 else (-l3 if u3 < -l3 else u3),
        )
        # the joint stiffness the feedback makes on joints 1, 3: K_P, or Gb K_P (computed torque)
        k_base = (g11 * kp1, 0.5 * (g12 * kp3 + g12 * kp1), g22 * kp3) if ct else (kp1, 0.0, kp3)
        k: Quad = (k_base[0], k_base[2], 0.0, 0.0)
        return LawOutput(tau, fb, k, _ZERO4, 0.0, False, k_base)

    def compute_reference(self, ctx: _Cycle) -> LawOutput:
        """The torques of this cycle on the numpy reference (eq 7 and eq 12 as arrays)."""
        cfg = self.config
        law = self.settings.law
        t1, t3, w1, w3 = ctx.q2
        q1d, q3d, w1d, w3d, a1d, a3d = ctx.traj
        w2 = np.array([w1, w3])
        w2d = np.array([w1d, w3d])
        # The chapter's tracking error e = q2 - q2_d [rad].
        e = np.array([math.remainder(t1 - q1d, _TWO_PI), math.remainder(t3 - q3d, _TWO_PI)])
        terms = self.dynamics.terms_at(ctx.q, w2, friction_rates=w2d)
        pre = self._prestress_c0(ctx)
        c0 = None if pre is None else np.array(pre)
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
