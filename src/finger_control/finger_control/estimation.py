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

Angles in rad, rates in rad/s, actuator order joints 1, 3, 4, 5.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from finger_control.errors import FingerControlError, FingerKinematicsError
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, wrap_angle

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


_ALL = (1.0, 1.0, 1.0, 1.0)


class JointStateEstimator:
    """Least-squares pose from four pots, with one-pot fault isolation.

    Args:
        finger: the kinematics.
        settings: tolerances.
    """

    def __init__(self, finger: FiveBar, settings: EstimationSettings | None = None) -> None:
        self.finger = finger
        self.settings = settings or EstimationSettings()
        self._cache: tuple[tuple[float, float], FloatArray] | None = None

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
        mm = (float(m[0]), float(m[1]), float(m[2]), float(m[3]))
        starts: list[tuple[float, float]] = []
        if initial is not None:
            ini = np.asarray(initial, dtype=float)
            if ini.shape != (2,) or not np.all(np.isfinite(ini)):
                raise EstimationError(f"initial must be (theta1, theta3) [rad], got {ini.tolist()}")
            starts.append((float(ini[0]), float(ini[1])))
        starts.append((mm[0], mm[1]))
        thr = self.settings.residual_threshold

        full = None
        for start in starts:
            full = self._fit(mm, _ALL, start)
            if full is not None:
                break
        if full is not None:
            q, res, iters = full
            if max(abs(r) for r in res) <= thr:
                return JointEstimate(q, res, _rms(res, _ALL), None, True, iters)

        # Leave one out: which pot, if any, explains the residual?
        best: tuple[float, int, FloatArray, tuple[float, float, float, float], int] | None = None
        for j in range(4):
            mask = tuple(0.0 if i == j else 1.0 for i in range(4))
            fit = None
            for start in self._loo_starts(mm, j, starts, full):
                fit = self._fit(mm, mask, start)
                if fit is not None:
                    break
            if fit is None:
                continue
            qj, resj, itj = fit
            used = max(abs(resj[i]) for i in range(4) if i != j)
            if used <= thr < abs(resj[j]) and (best is None or used < best[0]):
                best = (used, j, qj, resj, itj)
        if best is not None:
            _, j, qj, resj, itj = best
            mask = tuple(0.0 if i == j else 1.0 for i in range(4))
            return JointEstimate(qj, resj, _rms(resj, mask), j, True, itj)
        if full is None:
            raise EstimationError(
                f"pots {[round(v, 6) for v in mm]} rad fit no closable pose of the working mode"
            )
        q, res, iters = full
        return JointEstimate(q, res, _rms(res, _ALL), None, False, iters)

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

    # --------------------------------------------------------------- helpers
    @staticmethod
    def _loo_starts(
        mm: tuple[float, float, float, float],
        j: int,
        starts: list[tuple[float, float]],
        full: tuple[FloatArray, tuple[float, float, float, float], int] | None,
    ) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        if full is not None:
            out.append((float(full[0][0]), float(full[0][2])))
        out.extend(starts)
        return out

    def _fit(
        self,
        mm: tuple[float, float, float, float],
        mask: tuple[float, ...],
        start: tuple[float, float],
    ) -> tuple[FloatArray, tuple[float, float, float, float], int] | None:
        """Weighted Gauss-Newton from ``start``; None when no closable pose is reached."""
        finger = self.finger
        cfg = self.settings
        p1, p3 = start
        cached = self._cache
        if cached is not None and cached[0] == (p1, p3):
            q = cached[1]
        else:
            try:
                q = finger.forward((p1, p3))
            except FingerKinematicsError:
                return None
        cost = _cost(mm, q, mask)
        iters = 0
        for iters in range(1, int(cfg.max_iterations) + 1):  # noqa: B007 - the count is reported
            jc = finger.closure_jacobian(q)
            s00 = s01 = s11 = g0 = g1 = 0.0
            for i, row in enumerate(ACTUATED_JOINTS):
                w = mask[i]
                if w == 0.0:
                    continue
                a, b = float(jc[row, 0]), float(jc[row, 1])
                r = wrap_angle(mm[i] - float(q[row]))
                s00 += w * a * a
                s01 += w * a * b
                s11 += w * b * b
                g0 += w * a * r
                g1 += w * b * r
            det = s00 * s11 - s01 * s01
            if not det > 0.0:
                return None
            d1 = (s11 * g0 - s01 * g1) / det
            d3 = (s00 * g1 - s01 * g0) / det
            if math.hypot(d1, d3) <= cfg.tolerance:
                break
            step = 1.0
            accepted = False
            for _ in range(int(cfg.max_halvings) + 1):
                try:
                    q_new = finger.forward((p1 + step * d1, p3 + step * d3))
                except FingerKinematicsError:
                    step *= 0.5
                    continue
                cost_new = _cost(mm, q_new, mask)
                if cost_new <= cost or step * math.hypot(d1, d3) <= cfg.tolerance:
                    accepted = True
                    break
                step *= 0.5
            if not accepted:
                break
            p1, p3 = p1 + step * d1, p3 + step * d3
            q, cost = q_new, cost_new
            if step * math.hypot(d1, d3) <= cfg.tolerance:
                break
        self._cache = ((float(q[0]), float(q[2])), q)
        res = tuple(wrap_angle(mm[i] - float(q[row])) for i, row in enumerate(ACTUATED_JOINTS))
        return q, (res[0], res[1], res[2], res[3]), iters


def _cost(mm: tuple[float, float, float, float], q: FloatArray, mask: tuple[float, ...]) -> float:
    total = 0.0
    for i, row in enumerate(ACTUATED_JOINTS):
        r = wrap_angle(mm[i] - float(q[row]))
        total += mask[i] * r * r
    return total


def _rms(res: tuple[float, float, float, float], mask: tuple[float, ...]) -> float:
    n = sum(1 for w in mask if w > 0.0)
    return math.sqrt(sum(res[i] * res[i] for i in range(4) if mask[i] > 0.0) / max(n, 1))
