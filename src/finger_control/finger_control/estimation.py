"""Joint-state estimation from the four potentiometers (redundant sensing).

The finger has two degrees of freedom and four measured joints (1, 3, 4, 5;
seed 000 section 5). The independent coordinates ``p = (theta1, theta3)``
(eqs 12-18) are estimated from all four pots by least squares on the loop
closure: with ``f(p)`` the actuated angles the closure implies
(:meth:`FiveBar.forward`), Gauss-Newton minimises

    sum_j w_j wrap(m_j - f_j(p))^2

using the closure Jacobian ``df/dp`` (rows ``ACTUATED_JOINTS`` of
:meth:`FiveBar.closure_jacobian`, eqs 18, 21) in closed form (2x2 normal
equations, no matrix library on the hot path). The passive theta2 comes from
the closure of the estimate.

Redundancy buys fault detection: two redundant pots leave a two-dimensional
residual, so one pot that does not fit is identifiable. When the all-pot
residual exceeds ``residual_threshold``, each pot is left out in turn
(leave-one-out: three pots, two unknowns, one redundant equation); the pot
whose exclusion makes the other three consistent is flagged and *not
trusted*: the estimate comes from the other three. If no single exclusion
explains the residual the estimate is marked inconsistent and the controller
stops commanding.

Per cycle (:meth:`JointStateEstimator.fuse`, the controller's path): floats
in, a :class:`FusedPose` of tuples out, the kinematics of
:class:`~finger_control.fivebar_scalar.ScalarFiveBar` (each forward solution
comes with the closure rates at it, so a Gauss-Newton iteration costs one
forward kinematics and one 2x2 solve). Warm-started from the previous
estimate, whose forward solution and closure Jacobian are kept, a cycle
takes one accepted step and one step that is below the tolerance; the
leave-one-out isolation runs only when the residual exceeds its threshold.
:meth:`JointStateEstimator.estimate` is the same computation with array-like
input and a :class:`JointEstimate` result.

Angles in rad, rates in rad/s, actuator order joints 1, 3, 4, 5.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from finger_control.errors import FingerControlError, FingerKinematicsError
from finger_control.fivebar_scalar import Q5, Rates4, ScalarFiveBar
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar

FloatArray = NDArray[np.float64]


class EstimationError(FingerControlError, ValueError):
    """The pots give no pose on the working mode (non-finite input, or the
    Gauss-Newton iteration cannot reach a closable pose)."""


@dataclass(frozen=True)
class EstimationSettings:
    """Tolerances of the estimator.

    Attributes:
        residual_threshold: largest |measured - fitted| a trusted pot may show
            [rad], > 0 (default 0.02 rad, 13 counts of a 12-bit pot over one
            turn: well above pot noise, well below a drifting or broken pot).
        tolerance: Gauss-Newton stops when its next step would be below this
            [rad], > 0 (default 1e-6 rad, three orders below a pot count).
        max_iterations: Gauss-Newton iterations before it gives up, >= 1
            (warm-started from the previous estimate it needs 1-3).
        max_halvings: step halvings when a step leaves the closable region, >= 0.

    Raises:
        ValueError: a value is out of range.
    """

    residual_threshold: float = 0.02
    tolerance: float = 1e-6
    max_iterations: int = 20
    max_halvings: int = 8

    def __post_init__(self) -> None:
        if not (math.isfinite(self.residual_threshold) and self.residual_threshold > 0.0):
            raise ValueError(
                f"estimation.residual_threshold must be > 0 rad, got {self.residual_threshold!r}"
            )
        if not (math.isfinite(self.tolerance) and self.tolerance > 0.0):
            raise ValueError(f"estimation.tolerance must be > 0 rad, got {self.tolerance!r}")
        if int(self.max_iterations) < 1:
            raise ValueError(f"estimation.max_iterations must be >= 1, got {self.max_iterations!r}")
        if int(self.max_halvings) < 0:
            raise ValueError(f"estimation.max_halvings must be >= 0, got {self.max_halvings!r}")


class JointEstimate(NamedTuple):
    """The estimated pose.

    Attributes:
        q: all five joint angles (theta1 .. theta5) [rad], closed loop.
        residual: measured minus fitted angle per pot, actuator order [rad]
            (the flagged pot's entry is its deviation from the other three).
        rms: root mean square of the residual of the trusted pots [rad].
        suspect: actuator index (0..3 for joints 1, 3, 4, 5) of the pot left
            out, or ``None``.
        consistent: True when every trusted pot is within the threshold.
        iterations: Gauss-Newton iterations of the fit used.
    """

    q: FloatArray
    residual: tuple[float, float, float, float]
    rms: float
    suspect: int | None
    consistent: bool
    iterations: int


Quad = tuple[float, float, float, float]
_ALL: Quad = (1.0, 1.0, 1.0, 1.0)
_MASKS: tuple[Quad, Quad, Quad, Quad] = (
    (0.0, 1.0, 1.0, 1.0),
    (1.0, 0.0, 1.0, 1.0),
    (1.0, 1.0, 0.0, 1.0),
    (1.0, 1.0, 1.0, 0.0),
)
_PI = math.pi
_TWO_PI = 2.0 * math.pi
_rem = math.remainder
_sqrt = math.sqrt


class FusedPose(NamedTuple):
    """The per-cycle estimate (what :class:`JointEstimate` holds, as tuples).

    Attributes:
        q: theta1 .. theta5 [rad], closed loop.
        residual: measured minus fitted angle per pot, actuator order [rad].
        suspect: actuator index of the pot left out, or ``None``.
        consistent: every trusted pot within the threshold.
        iterations: Gauss-Newton iterations of the fit used.
        rates: closure rates at ``q`` (``ScalarFiveBar.forward``) [rad/rad].
    """

    q: Q5
    residual: Quad
    suspect: int | None
    consistent: bool
    iterations: int
    rates: Rates4

    def to_estimate(self) -> JointEstimate:
        """As a :class:`JointEstimate` (``q`` as an array, ``rms`` of the trusted pots)."""
        mask = _ALL if self.suspect is None else _MASKS[self.suspect]
        return JointEstimate(
            np.array(self.q),
            self.residual,
            _rms(self.residual, mask),
            self.suspect,
            self.consistent,
            self.iterations,
        )


_Fit = tuple[Q5, Quad, int, Rates4]


class JointStateEstimator:
    """Least-squares pose from four pots, with one-pot fault isolation.

    Args:
        finger: the kinematics.
        settings: tolerances.
    """

    def __init__(self, finger: FiveBar, settings: EstimationSettings | None = None) -> None:
        self.finger = finger
        self._settings = settings or EstimationSettings()
        self._kin = ScalarFiveBar(finger.geometry)
        #: the settings the cycle reads, unpacked once: tolerance [rad] (and squared), threshold [rad],
        #: iterations, halvings + 1.
        cfg = self._settings
        self._tol = cfg.tolerance
        self._tol2 = cfg.tolerance * cfg.tolerance
        self._thr = cfg.residual_threshold
        self._iterations = range(1, int(cfg.max_iterations) + 1)
        self._tries = range(int(cfg.max_halvings) + 1)
        #: the last fit's (theta1, theta3) and its forward solution with the closure rates there.
        self._cache: tuple[float, float, Q5, Rates4] | None = None

    @property
    def settings(self) -> EstimationSettings:
        """The tolerances (fixed for the estimator's life: a change makes a new estimator)."""
        return self._settings

    # ------------------------------------------------------------ public API
    def estimate(self, measured: ArrayLike, initial: ArrayLike | None = None) -> JointEstimate:
        """Estimate the pose from the four pot angles.

        Args:
            measured: pot angles of joints 1, 3, 4, 5 [rad].
            initial: a start for (theta1, theta3) [rad], e.g. the previous
                estimate; ``None`` starts from the pots of joints 1 and 3.

        Returns:
            The estimate; ``suspect`` names a pot that was left out.

        Raises:
            EstimationError: ``measured`` is not four finite angles, or no fit
                (with all pots or leaving one out) reaches a closable pose.
        """
        m = np.asarray(measured, dtype=float)
        if m.shape != (4,) or not np.all(np.isfinite(m)):
            raise EstimationError(f"measured must be four finite pot angles [rad], got {m.tolist()}")
        start: tuple[float, float] | None = None
        if initial is not None:
            ini = np.asarray(initial, dtype=float)
            if ini.shape != (2,) or not np.all(np.isfinite(ini)):
                raise EstimationError(f"initial must be (theta1, theta3) [rad], got {ini.tolist()}")
            start = (float(ini[0]), float(ini[1]))
        return self.fuse((float(m[0]), float(m[1]), float(m[2]), float(m[3])), start).to_estimate()

    def fuse(self, mm: Quad, initial: tuple[float, float] | None = None) -> FusedPose:
        """:meth:`estimate` for four finite float pot angles [rad] and a float start (the cycle's path).

        Raises:
            EstimationError: no fit reaches a closable pose.
        """
        thr = self._thr
        full = None
        if initial is not None:
            full = self._fit(mm, _ALL, initial[0], initial[1])
        if full is None:
            full = self._fit(mm, _ALL, mm[0], mm[1])
        if full is not None:
            q, res, iters, rates = full
            if abs(res[0]) <= thr and abs(res[1]) <= thr and abs(res[2]) <= thr and abs(res[3]) <= thr:
                return FusedPose(q, res, None, True, iters, rates)
        return self._isolate(mm, initial, full)

    def _isolate(self, mm: Quad, initial: tuple[float, float] | None, full: _Fit | None) -> FusedPose:
        """Leave one out: which pot, if any, explains the residual? (the rare path)"""
        thr = self._thr
        starts: list[tuple[float, float]] = []
        if full is not None:
            starts.append((full[0][0], full[0][2]))
        if initial is not None:
            starts.append(initial)
        starts.append((mm[0], mm[1]))
        best: tuple[float, int, _Fit] | None = None
        for j in range(4):
            mask = _MASKS[j]
            fit = None
            for start in starts:
                fit = self._fit(mm, mask, start[0], start[1])
                if fit is not None:
                    break
            if fit is None:
                continue
            resj = fit[1]
            used = max(abs(resj[i]) for i in range(4) if i != j)
            if used <= thr < abs(resj[j]) and (best is None or used < best[0]):
                best = (used, j, fit)
        if best is not None:
            _, j, (qj, resj, itj, ratesj) = best
            return FusedPose(qj, resj, j, True, itj, ratesj)
        if full is None:
            raise EstimationError(
                f"pots {[round(v, 6) for v in mm]} rad fit no closable pose of the working mode"
            )
        q, res, iters, rates = full
        return FusedPose(q, res, None, False, iters, rates)

    def velocities(self, q: ArrayLike, measured_rates: ArrayLike, suspect: int | None = None) -> FloatArray:
        """All five joint rates from the four pot rates, least squares on the closure.

        Args:
            q: the estimated pose (5,) [rad].
            measured_rates: rates of joints 1, 3, 4, 5 [rad/s].
            suspect: a pot to leave out (its rate is not trusted either).

        Returns:
            (theta1' .. theta5') [rad/s], consistent with the closure.

        Raises:
            EstimationError: the rates are not four finite numbers.
            FingerKinematicsError: ``q`` is (near) singular.
        """
        v = np.asarray(measured_rates, dtype=float)
        if v.shape != (4,) or not np.all(np.isfinite(v)):
            raise EstimationError(f"measured_rates must be four finite rates [rad/s], got {v.tolist()}")
        jc = self.finger.closure_jacobian(q)
        s00 = s01 = s11 = b0 = b1 = 0.0
        for i, row in enumerate(ACTUATED_JOINTS):
            if suspect is not None and i == suspect:
                continue
            a, b = float(jc[row, 0]), float(jc[row, 1])
            vi = float(v[i])
            s00 += a * a
            s01 += a * b
            s11 += b * b
            b0 += a * vi
            b1 += b * vi
        det = s00 * s11 - s01 * s01
        w1 = (s11 * b0 - s01 * b1) / det
        w3 = (s00 * b1 - s01 * b0) / det
        return np.asarray(jc @ np.array([w1, w3]), dtype=float)

    @staticmethod
    def actuated_rates(rates: Rates4, v: Quad, suspect: int | None = None) -> Quad:
        """:meth:`velocities` of the actuated joints on floats (the cycle's path).

        Args:
            rates: closure rates at the pose (``FusedPose.rates``) [rad/rad].
            v: pot rates of joints 1, 3, 4, 5 [rad/s], finite.
            suspect: a pot to leave out.

        Returns:
            Rates of joints 1, 3, 4, 5 [rad/s] consistent with the closure.
        """
        dphi1, dphi3, dpsi1, dpsi3 = rates
        # Actuated rows of the closure Jacobian:
        # (1, 0), (0, 1), (dpsi1, dpsi3 - 1), (dphi1 - dpsi1, dphi3 - dpsi3).
        r4a, r4b = dpsi1, dpsi3 - 1.0
        r5a, r5b = dphi1 - dpsi1, dphi3 - dpsi3
        w = (0.0 if suspect == 0 else 1.0, 0.0 if suspect == 1 else 1.0, 0.0 if suspect == 2 else 1.0)
        w5 = 0.0 if suspect == 3 else 1.0
        s00 = w[0] + w[2] * r4a * r4a + w5 * r5a * r5a
        s01 = w[2] * r4a * r4b + w5 * r5a * r5b
        s11 = w[1] + w[2] * r4b * r4b + w5 * r5b * r5b
        b0 = w[0] * v[0] + w[2] * r4a * v[2] + w5 * r5a * v[3]
        b1 = w[1] * v[1] + w[2] * r4b * v[2] + w5 * r5b * v[3]
        det = s00 * s11 - s01 * s01
        w1 = (s11 * b0 - s01 * b1) / det
        w3 = (s00 * b1 - s01 * b0) / det
        return w1, w3, r4a * w1 + r4b * w3, r5a * w1 + r5b * w3

    # --------------------------------------------------------------- helpers
    def _fit(self, mm: Quad, mask: Quad, p1: float, p3: float) -> _Fit | None:
        """Weighted Gauss-Newton from (p1, p3); None when no closable pose is reached."""
        kin = self._kin
        tol, tol2 = self._tol, self._tol2
        cached = self._cache
        if cached is not None and cached[0] == p1 and cached[1] == p3:
            q, rates = cached[2], cached[3]
        else:
            try:
                q, rates = kin.forward(p1, p3)
            except FingerKinematicsError:
                return None
        m0, m1, m2, m3 = mm
        w0, w1, w2, w3 = mask
        every = mask is _ALL  # all weights 1: the cost is the plain sum of squares
        r0, r1, r2, r3, cost = _residual(m0, m1, m2, m3, q)
        if not every:
            cost = w0 * r0 * r0 + w1 * r1 * r1 + w2 * r2 * r2 + w3 * r3 * r3
        iters = 0
        for iters in self._iterations:  # noqa: B007 - the count is reported
            dphi1, dphi3, dpsi1, dpsi3 = rates
            # Weighted normal equations with the actuated rows of the closure Jacobian
            # (1, 0), (0, 1), (dpsi1, dpsi3 - 1), (dphi1 - dpsi1, dphi3 - dpsi3).
            a2, b2 = dpsi1, dpsi3 - 1.0
            a3, b3 = dphi1 - dpsi1, dphi3 - dpsi3
            wa2, wa3 = w2 * a2, w3 * a3
            s00 = w0 + wa2 * a2 + wa3 * a3
            s01 = wa2 * b2 + wa3 * b3
            s11 = w1 + w2 * b2 * b2 + w3 * b3 * b3
            g0 = w0 * r0 + wa2 * r2 + wa3 * r3
            g1 = w1 * r1 + w2 * b2 * r2 + w3 * b3 * r3
            det = s00 * s11 - s01 * s01
            if not det > 0.0:
                return None
            d1 = (s11 * g0 - s01 * g1) / det
            d3 = (s00 * g1 - s01 * g0) / det
            size2 = d1 * d1 + d3 * d3
            if size2 <= tol2:
                break
            size = _sqrt(size2)
            step = 1.0
            accepted = False
            for _ in self._tries:
                try:
                    q_new, rates_new = kin.forward(p1 + step * d1, p3 + step * d3)
                except FingerKinematicsError:
                    step *= 0.5
                    continue
                n0, n1, n2, n3, cost_new = _residual(m0, m1, m2, m3, q_new)
                if not every:
                    cost_new = w0 * n0 * n0 + w1 * n1 * n1 + w2 * n2 * n2 + w3 * n3 * n3
                if cost_new <= cost or step * size <= tol:
                    accepted = True
                    break
                step *= 0.5
            if not accepted:
                break
            p1, p3 = p1 + step * d1, p3 + step * d3
            q, rates, cost = q_new, rates_new, cost_new
            r0, r1, r2, r3 = n0, n1, n2, n3
            if step * size <= tol:
                break
        self._cache = (q[0], q[2], q, rates)
        return q, (r0, r1, r2, r3), iters, rates


def _wrap(a: float) -> float:
    w = _rem(a, _TWO_PI)
    return w + _TWO_PI if w <= -_PI else w


def _residual(m0: float, m1: float, m2: float, m3: float, q: Q5) -> tuple[float, float, float, float, float]:
    """Measured minus fitted angle of joints 1, 3, 4, 5, wrapped to (-pi, pi] [rad], and their
    plain sum of squares [rad^2]. The wrap is the identity when that sum is below 9 rad^2 (every
    residual then within 3 rad), the usual case: one comparison instead of eight."""
    r0, r1, r2, r3 = m0 - q[0], m1 - q[2], m2 - q[3], m3 - q[4]
    ss = r0 * r0 + r1 * r1 + r2 * r2 + r3 * r3
    if ss < 9.0:
        return r0, r1, r2, r3, ss
    r0, r1, r2, r3 = _wrap(r0), _wrap(r1), _wrap(r2), _wrap(r3)
    return r0, r1, r2, r3, r0 * r0 + r1 * r1 + r2 * r2 + r3 * r3


def _rms(res: Quad, mask: Quad) -> float:
    n = sum(1 for w in mask if w > 0.0)
    return math.sqrt(sum(res[i] * res[i] for i in range(4) if mask[i] > 0.0) / max(n, 1))
