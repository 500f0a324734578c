"""The hybrid position/force task of seed 000 section 5 (Figs 4, 5, 9).

Position is controlled along x, force along y against a smooth wall parallel
to x at ``y = wall_y`` (the wall occupies ``y >= wall_y``; the finger presses
in +y). The force is produced open-loop through the tip stiffness (eq 41):

    F_y = K_yy * dy,

so the desired tip sits ``dy = F_target / K_yy`` *inside* the wall, and the
finger, stopped by the wall at ``y = wall_y``, pushes on it with about
``F_target``. An optional closed-loop correction from the F/T sensor (the
paper's future work) adds an integral term to ``dy``; it is off by default.

Timeline of ``wall_slide`` (times from the task start ``t0`` [s]):

1. ``approach``: from the tip position at the start to
   ``(x_start, wall_y + dy)`` along a quintic smooth step, ``approach_time``;
2. ``dwell``: hold there ``dwell_time`` (the contact force settles);
3. ``slide``: x from ``x_start`` to ``x_end`` along a quintic smooth step in
   ``duration`` (or ``|x_end - x_start| / speed``: ``speed`` is the mean
   speed), y stays ``wall_y + dy``;
4. ``hold``: stay at ``x_end``; with ``back_and_forth`` dwell and slide back,
   and so on.

``hold`` mode moves to ``(hold_x, hold_y)`` the same way and stays there (no
force target): the set-up for stiffness measurements.

``free_slide`` runs the timeline of ``wall_slide`` in free space: approach to
``(x_start, hold_y)``, dwell, slide in x to ``x_end`` at ``y = hold_y``, with
``back_and_forth`` back again; no force target, never pressing (the free-space
path of the ``dynamics`` scheme, seed 001 section 8).

All positions in the base frame [m] (docs/ARCHITECTURE.md), times in s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

from finger_control.errors import FingerControlError
from finger_control.stiffness_ramp import smooth_step, smooth_step_rates


class TaskConfigError(FingerControlError, ValueError):
    """A task or force setting is out of its range."""


class TaskMode(StrEnum):
    """What the fingertip does."""

    HOLD = "hold"
    WALL_SLIDE = "wall_slide"
    FREE_SLIDE = "free_slide"


class TaskPhase(StrEnum):
    """Where in its timeline the task is."""

    APPROACH = "approach"
    DWELL = "dwell"
    SLIDE = "slide"
    HOLD = "hold"


def _finite(value: float, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise TaskConfigError(f"{name} must be a finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class TaskSettings:
    """The fingertip trajectory.

    Attributes:
        mode: ``hold``, ``wall_slide`` or ``free_slide`` (the slide at
            ``y = hold_y`` in free space).
        wall_y: the wall surface, ``y = wall_y`` [m, base frame]; the wall
            occupies ``y >= wall_y``.
        x_start: slide start [m].
        x_end: slide end [m].
        speed: mean slide speed [m/s], > 0 (used when ``duration`` is 0).
        duration: slide time [s]; 0 derives it from ``speed``.
        approach_time: time to reach the start point [s], > 0.
        dwell_time: time at the start point (and at each end when going back
            and forth) before sliding [s], >= 0.
        back_and_forth: slide back and forth between the ends for ever.
        hold_x: ``hold`` mode target x [m].
        hold_y: ``hold`` mode target y [m]; the y of the ``free_slide``.

    Raises:
        TaskConfigError: a value is not finite or out of range.
    """

    mode: TaskMode = TaskMode.WALL_SLIDE
    wall_y: float = 0.090
    x_start: float = -0.025
    x_end: float = 0.005
    speed: float = 0.01
    duration: float = 0.0
    approach_time: float = 2.0
    dwell_time: float = 1.0
    back_and_forth: bool = False
    hold_x: float = -0.010
    hold_y: float = 0.080

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "mode", TaskMode(self.mode))
        except ValueError as err:
            raise TaskConfigError(
                f"task.mode must be one of {[m.value for m in TaskMode]}, got {self.mode!r}"
            ) from err
        for name in (
            "wall_y",
            "x_start",
            "x_end",
            "speed",
            "duration",
            "approach_time",
            "dwell_time",
            "hold_x",
            "hold_y",
        ):
            object.__setattr__(self, name, _finite(getattr(self, name), f"task.{name}"))
        if not isinstance(self.back_and_forth, bool):
            raise TaskConfigError(f"task.back_and_forth must be a bool, got {self.back_and_forth!r}")
        if self.speed <= 0.0:
            raise TaskConfigError(f"task.speed must be > 0 m/s, got {self.speed}")
        if self.duration < 0.0:
            raise TaskConfigError(f"task.duration must be >= 0 s (0: from speed), got {self.duration}")
        if self.approach_time <= 0.0:
            raise TaskConfigError(
                f"task.approach_time must be > 0 s (no jump to the start), got {self.approach_time}"
            )
        if self.dwell_time < 0.0:
            raise TaskConfigError(f"task.dwell_time must be >= 0 s, got {self.dwell_time}")

    def slide_duration(self) -> float:
        """Time of one slide [s]: ``duration``, or the distance over the mean ``speed``."""
        if self.duration > 0.0:
            return self.duration
        return abs(self.x_end - self.x_start) / self.speed

    def presses(self) -> bool:
        """True when the task pushes on the wall (``wall_slide``)."""
        return self.mode is TaskMode.WALL_SLIDE

    def contact_points(self, samples: int) -> list[tuple[float, float]]:
        """Where the tip is expected to rest along the task [m, base frame].

        ``wall_slide``: ``samples`` points on the wall surface from ``x_start``
        to ``x_end``; ``free_slide``: the same x at ``y = hold_y``; ``hold``: the
        hold point.

        Args:
            samples: number of points along the slide, >= 2.
        """
        if self.mode is TaskMode.HOLD:
            return [(self.hold_x, self.hold_y)]
        n = max(int(samples), 2)
        y = self.hold_y if self.mode is TaskMode.FREE_SLIDE else self.wall_y
        return [(self.x_start + (self.x_end - self.x_start) * i / (n - 1), y) for i in range(n)]


@dataclass(frozen=True)
class ForceSettings:
    """The force along y (eq 41) and its optional closed-loop correction.

    Attributes:
        target: force the tip applies to the wall [N], >= 0 (pressing is +y).
        feedback_gain: integral gain of the correction of the penetration from
            the measured force [m/(N*s)], >= 0; 0 (default) is the paper's
            open-loop force.
        correction_limit: bound on the magnitude of that correction [m], >= 0.

    Raises:
        TaskConfigError: a value is not finite or negative.
    """

    target: float = 3.0
    feedback_gain: float = 0.0
    correction_limit: float = 0.005

    def __post_init__(self) -> None:
        for name in ("target", "feedback_gain", "correction_limit"):
            value = _finite(getattr(self, name), f"force.{name}")
            if value < 0.0:
                raise TaskConfigError(f"force.{name} must be >= 0, got {value}")
            object.__setattr__(self, name, value)


class TaskPoint(NamedTuple):
    """The desired fingertip at one instant.

    Attributes:
        x: desired x [m, base frame].
        y: desired y [m, base frame] (inside the wall while pressing).
        phase: where in the timeline.
        pressing: True once the approach is over in ``wall_slide`` (the force
            correction may act).
    """

    x: float
    y: float
    phase: TaskPhase
    pressing: bool


class TaskMotion(NamedTuple):
    """The desired fingertip at one instant with its velocity and acceleration.

    Attributes:
        point: the desired point (:meth:`HybridTask.point`).
        vx: desired x' [m/s, base frame].
        vy: desired y' [m/s, base frame].
        ax: desired x'' [m/s^2, base frame].
        ay: desired y'' [m/s^2, base frame].
    """

    point: TaskPoint
    vx: float
    vy: float
    ax: float
    ay: float


class HybridTask:
    """The task's desired tip position as a function of time.

    Args:
        settings: the trajectory.
        start: the desired tip position the task starts from (x, y) [m]: the
            measured tip at start-up, or the previous desired point when the
            task changes, so the target never jumps.
        t0: the task's start time [s] on the caller's clock.
    """

    def __init__(self, settings: TaskSettings, start: tuple[float, float], t0: float) -> None:
        self.settings = settings
        self.start = (float(start[0]), float(start[1]))
        self.t0 = float(t0)
        self._slide = settings.slide_duration()

    def _goal(self, penetration: float) -> tuple[float, float]:
        """Where the approach ends [m, base frame]: the hold point, the free slide's start, or the
        wall slide's start ``penetration`` [m] inside the wall."""
        cfg = self.settings
        if cfg.mode is TaskMode.HOLD:
            return cfg.hold_x, cfg.hold_y
        if cfg.mode is TaskMode.FREE_SLIDE:
            return cfg.x_start, cfg.hold_y
        return cfg.x_start, cfg.wall_y + penetration

    def point(self, t: float, penetration: float) -> TaskPoint:
        """The desired tip at ``t`` [s].

        Args:
            t: time [s] on the caller's clock.
            penetration: ``dy`` [m], how far inside the wall the desired tip
                lies while pressing (eq 41: ``F_target / K_yy`` plus any
                force correction); ignored in ``hold`` and ``free_slide`` mode.

        Returns:
            The desired point, its phase and whether the task presses.
        """
        cfg = self.settings
        tau = t - self.t0
        gx, gy = self._goal(penetration)
        if tau < cfg.approach_time:
            s = smooth_step(tau / cfg.approach_time)
            sx, sy = self.start
            return TaskPoint(sx + s * (gx - sx), sy + s * (gy - sy), TaskPhase.APPROACH, False)
        if cfg.mode is TaskMode.HOLD:
            return TaskPoint(gx, gy, TaskPhase.HOLD, False)
        tau -= cfg.approach_time
        press = cfg.mode is TaskMode.WALL_SLIDE
        if tau < cfg.dwell_time:
            return TaskPoint(gx, gy, TaskPhase.DWELL, press)
        tau -= cfg.dwell_time
        x0, x1 = cfg.x_start, cfg.x_end
        if not cfg.back_and_forth:
            if self._slide > 0.0 and tau < self._slide:
                s = smooth_step(tau / self._slide)
                return TaskPoint(x0 + s * (x1 - x0), gy, TaskPhase.SLIDE, press)
            return TaskPoint(x1, gy, TaskPhase.HOLD, press)
        period = self._slide + cfg.dwell_time
        if period <= 0.0:
            return TaskPoint(x1, gy, TaskPhase.HOLD, press)
        n = math.floor(tau / period)
        r = tau - n * period
        a, b = (x0, x1) if n % 2 == 0 else (x1, x0)
        if r < self._slide:
            s = smooth_step(r / self._slide)
            return TaskPoint(a + s * (b - a), gy, TaskPhase.SLIDE, press)
        return TaskPoint(b, gy, TaskPhase.DWELL, press)

    def motion(self, t: float, penetration: float) -> TaskMotion:
        """:meth:`point` with the desired tip's velocity [m/s] and acceleration [m/s^2] at ``t``.

        The exact derivatives of the timeline in time, ``penetration`` held
        constant: a smooth step ``p = p0 + s(tau / T) (p1 - p0)`` moves at
        ``s'(tau / T) (p1 - p0) / T`` and accelerates at ``s''(tau / T) (p1 - p0) / T^2``
        (:func:`smooth_step_rates`); dwell and hold stand still. Used by the
        ``dynamics`` scheme's feed-forward (seed 001 eqs 17, 18, 29, 30 take
        ``q2'_d`` and ``q2''_d``).
        """
        pt = self.point(t, penetration)
        cfg = self.settings
        tau = t - self.t0
        if tau < cfg.approach_time:
            gx, gy = self._goal(penetration)
            T = cfg.approach_time
            ds, dds = smooth_step_rates(tau / T)
            sx, sy = self.start
            v, a = ds / T, dds / (T * T)
            return TaskMotion(pt, v * (gx - sx), v * (gy - sy), a * (gx - sx), a * (gy - sy))
        if pt.phase is not TaskPhase.SLIDE:
            return TaskMotion(pt, 0.0, 0.0, 0.0, 0.0)
        tau -= cfg.approach_time
        tau -= cfg.dwell_time
        x0, x1 = cfg.x_start, cfg.x_end
        T = self._slide
        if cfg.back_and_forth:
            period = T + cfg.dwell_time
            n = math.floor(tau / period)
            tau -= n * period
            if n % 2 != 0:
                x0, x1 = x1, x0
        ds, dds = smooth_step_rates(tau / T)
        return TaskMotion(pt, ds / T * (x1 - x0), 0.0, dds / (T * T) * (x1 - x0), 0.0)
