"""Ramps that keep every change of the controller continuous in time.

A stiffness change is never a step (seed 000 section 5 changes the tip
stiffness of a finger in contact; a step would be a torque step). The
operational stiffness moves from the value it has *now* to the requested one
along the straight segment between the two matrices, timed by a quintic
smooth step ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` (zero first and second
derivative at both ends).

Why a straight segment: a convex combination ``(1 - s) K0 + s K1`` of two
symmetric positive definite matrices is symmetric positive definite, and the
set of tip stiffnesses that bounded joint springs realise at one pose
(``{A k - T.H : k_min <= k <= k_max}``, eqs 34-37) is the affine image of a
box, hence convex too: when both ends are realisable there, so is every point
between them.

Everything here is scalar arithmetic on tuples (no per-call allocation of
arrays), cheap enough for a 1 kHz loop; once a ramp is over, ``value`` is
one comparison.
"""

from __future__ import annotations

import math
from typing import NamedTuple


def smooth_step(tau: float) -> float:
    """Quintic smooth step: 0 for ``tau <= 0``, 1 for ``tau >= 1`` (dimensionless).

    ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5``; ``s'`` and ``s''`` vanish at
    both ends, so a ramp built on it starts and ends without a jerk.

    >>> smooth_step(0.5)
    0.5
    """
    if tau <= 0.0:
        return 0.0
    if tau >= 1.0:
        return 1.0
    return tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))


def smooth_step_rates(tau: float) -> tuple[float, float]:
    """``s'(tau)`` and ``s''(tau)`` of :func:`smooth_step` (dimensionless; 0 outside (0, 1)).

    ``s' = 30 tau^2 (1 - tau)^2``, ``s'' = 60 tau (1 - tau) (1 - 2 tau)``: both
    vanish at the ends, so the task's velocity and acceleration are continuous.
    """
    if tau <= 0.0 or tau >= 1.0:
        return 0.0, 0.0
    r = 1.0 - tau
    return 30.0 * tau * tau * r * r, 60.0 * tau * r * (1.0 - 2.0 * tau)


class Stiffness2(NamedTuple):
    """A symmetric 2x2 tip stiffness by its three independent entries [N/m], base frame.

    ``K = [[xx, xy], [xy, yy]]`` (eq 32 with ``k_yx = k_xy``; eq 38 ordering).
    """

    xx: float
    xy: float
    yy: float

    def is_finite(self) -> bool:
        """All three entries finite."""
        return math.isfinite(self.xx) and math.isfinite(self.xy) and math.isfinite(self.yy)

    def is_positive_definite(self) -> bool:
        """Sylvester's criterion: ``xx > 0`` and ``det > 0``."""
        return self.is_finite() and self.xx > 0.0 and self.xx * self.yy - self.xy * self.xy > 0.0

    def min_eigenvalue(self) -> float:
        """Smallest eigenvalue [N/m] (closed form for a symmetric 2x2)."""
        mean = 0.5 * (self.xx + self.yy)
        half = math.hypot(0.5 * (self.xx - self.yy), self.xy)
        return mean - half

    def as_rows(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The full matrix as nested tuples [N/m]."""
        return ((self.xx, self.xy), (self.xy, self.yy))

    def lerp(self, other: Stiffness2, s: float) -> Stiffness2:
        """``(1 - s) self + s other``: positive definite when both ends are, for ``0 <= s <= 1``."""
        return Stiffness2(
            self.xx + s * (other.xx - self.xx),
            self.xy + s * (other.xy - self.xy),
            self.yy + s * (other.yy - self.yy),
        )


class ScalarRamp:
    """A scalar that moves to a new target along a quintic smooth step.

    Args:
        value: the initial value (units of the quantity ramped).
        duration: the ramp time [s], ``>= 0`` (0 makes every change a step,
            which callers only use for quantities that may step).

    Raises:
        ValueError: ``duration`` is negative or not finite.
    """

    def __init__(self, value: float, duration: float) -> None:
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f"ramp duration must be finite and >= 0 s, got {duration!r}")
        self._start = float(value)
        self._end = float(value)
        self._t0 = -math.inf
        self._duration = float(duration)
        #: from this time on the ramp is over and :meth:`value` is ``_final`` (the same number
        #: the formula gives there: progress is non-decreasing in t).
        self._t_final = math.inf
        self._final = self._end

    @property
    def target(self) -> float:
        """The value the ramp ends at."""
        return self._end

    def retarget(self, value: float, t: float, duration: float | None = None) -> None:
        """Start moving from the value at ``t`` [s] to ``value``.

        Args:
            value: the new end value.
            t: the time of the change [s] (the caller's clock).
            duration: a new ramp time [s]; ``None`` keeps the current one.
        """
        current = self.value(t)
        if duration is not None:
            if not (math.isfinite(duration) and duration >= 0.0):
                raise ValueError(f"ramp duration must be finite and >= 0 s, got {duration!r}")
            self._duration = float(duration)
        self._start = current
        self._end = float(value)
        self._t0 = t
        self._t_final = math.inf

    def progress(self, t: float) -> float:
        """Smooth-step progress in [0, 1] at ``t`` [s]."""
        if self._duration <= 0.0:
            return 1.0
        return smooth_step((t - self._t0) / self._duration)

    def value(self, t: float) -> float:
        """The ramped value at ``t`` [s]."""
        if t >= self._t_final:
            return self._final
        s = self.progress(t)
        v = self._start + s * (self._end - self._start)
        if s >= 1.0:
            self._t_final, self._final = t, v
        return v

    def done(self, t: float) -> bool:
        """True once the ramp reached its target at ``t`` [s]."""
        return self.progress(t) >= 1.0


class StiffnessRamp:
    """Tip stiffness that moves to a new request along a positive definite path.

    Args:
        initial: the starting stiffness [N/m]; must be positive definite.
        duration: the ramp time [s], ``>= 0``.

    Raises:
        ValueError: ``initial`` is not finite and positive definite, or
            ``duration`` is negative or not finite.
    """

    def __init__(self, initial: Stiffness2, duration: float) -> None:
        if not initial.is_positive_definite():
            raise ValueError(f"initial stiffness {tuple(initial)} N/m is not positive definite")
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f"ramp duration must be finite and >= 0 s, got {duration!r}")
        self._start = initial
        self._end = initial
        self._t0 = -math.inf
        self._duration = float(duration)
        #: from this time on the ramp is over (progress is non-decreasing in t).
        self._t_final = math.inf

    @property
    def target(self) -> Stiffness2:
        """The stiffness the ramp ends at [N/m]."""
        return self._end

    @property
    def duration(self) -> float:
        """The ramp time [s]."""
        return self._duration

    def retarget(self, target: Stiffness2, t: float, duration: float | None = None) -> None:
        """Move from the stiffness at ``t`` [s] to ``target`` [N/m].

        A change in the middle of a ramp starts from where the ramp is, so the
        stiffness stays continuous.

        Raises:
            ValueError: ``target`` is not finite and positive definite, or
                ``duration`` is invalid.
        """
        if not target.is_positive_definite():
            raise ValueError(f"stiffness {tuple(target)} N/m is not positive definite")
        current = self.value(t)
        if duration is not None:
            if not (math.isfinite(duration) and duration >= 0.0):
                raise ValueError(f"ramp duration must be finite and >= 0 s, got {duration!r}")
            self._duration = float(duration)
        self._start = current
        self._end = target
        self._t0 = t
        self._t_final = math.inf

    def progress(self, t: float) -> float:
        """Smooth-step progress in [0, 1] at ``t`` [s]."""
        if self._duration <= 0.0:
            return 1.0
        return smooth_step((t - self._t0) / self._duration)

    def value(self, t: float) -> Stiffness2:
        """The stiffness at ``t`` [s] [N/m], on the segment from the start to the target."""
        if t >= self._t_final:
            return self._end
        s = self.progress(t)
        if s >= 1.0:
            self._t_final = t
            return self._end
        return self._start.lerp(self._end, s)

    def done(self, t: float) -> bool:
        """True once the ramp reached its target at ``t`` [s]."""
        return self.progress(t) >= 1.0
