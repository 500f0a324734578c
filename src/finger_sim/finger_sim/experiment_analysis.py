"""Figures of merit of the paper's wall experiment from a run's signals (seed 000 section 5).

Pure (numpy, finger_control's kinematics and task): :mod:`finger_sim.experiment`
reads the signals from the bags (:func:`finger_sim.bags.series.read_series`) and
hands them here.

Time: the *task time* ``t`` [s] starts at the controller's first torque command
(the bag's first ``/finger/effort_command``), where the controller starts its
:class:`finger_control.hybrid_task.HybridTask` from the measured tip; the slide
windows follow from the task's timing (approach, dwell, slide, dwell, slide back).
A few cycles of uncertainty remain in that origin (the bag's receive time), i.e.
< 0.1 mm of x at 20 mm/s.

Stiffness probes (:func:`probe_stiffness`): in static equilibrium at the tip
``K d = f_ext + f_wall``, ``d`` the displacement of the true tip from its
unprobed rest [m], ``f_ext`` the probe force [N] and ``f_wall = -(contact wrench)``
the change of the wall's force on the tip [N] (base frame); ``K`` by least squares
over the probes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from finger_control.hybrid_task import HybridTask, TaskSettings

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SlideWindow:
    """One slide of the task, in task time.

    Attributes:
        direction: +1 from x_start to x_end, -1 back.
        start, end: [s] task time of the slide's middle part (``core`` of it).
    """

    direction: int
    start: float
    end: float


def slide_windows(task: TaskSettings, core: float = 0.8) -> list[SlideWindow]:
    """The forward and the backward slide of a back-and-forth wall slide, each
    trimmed to its middle ``core`` fraction of time (the ends accelerate) [s]."""
    slide = task.slide_duration()
    t_fwd = task.approach_time + task.dwell_time
    t_back = t_fwd + slide + task.dwell_time
    cut = 0.5 * (1.0 - core) * slide
    return [
        SlideWindow(+1, t_fwd + cut, t_fwd + slide - cut),
        SlideWindow(-1, t_back + cut, t_back + slide - cut),
    ]


def task_end(task: TaskSettings) -> float:
    """[s] task time at the end of the slide back (plus its last dwell)."""
    return task.approach_time + 3.0 * task.dwell_time + 2.0 * task.slide_duration()


@dataclass(frozen=True)
class ForceStats:
    """The F/T normal force along one slide against its target.

    Attributes:
        mean: mean of F - target [N].
        rms: RMS of F - target [N].
        max: largest |F - target| [N].
        samples: how many F/T samples.
    """

    mean: float
    rms: float
    max: float
    samples: int


def force_stats(t: FloatArray, fy: FloatArray, window: SlideWindow, target: float) -> ForceStats:
    """Stats of ``|fy| - target`` [N] over ``window`` (``t`` task time [s]).

    Raises:
        ValueError: no sample in the window.
    """
    sel = (t >= window.start) & (t <= window.end)
    if not np.any(sel):
        raise ValueError(f"no force sample in the slide window {window.start:.2f}-{window.end:.2f} s")
    e = np.abs(fy[sel]) - target
    rms = float(np.sqrt(np.mean(e * e)))
    return ForceStats(float(np.mean(e)), rms, float(np.max(np.abs(e))), int(e.size))


def desired_x(
    task: TaskSettings, start: tuple[float, float], t: FloatArray, t0: float = 0.0
) -> FloatArray:
    """The task's desired tip x [m] at task times ``t`` [s], started at ``t0`` [s] from ``start`` [m]."""
    plan = HybridTask(task, start, t0)
    return np.array([plan.point(float(ti), 0.0).x for ti in t])


def task_origin(task: TaskSettings, t: FloatArray, x: FloatArray, span: float = 3.0) -> float:
    """The task's start [s] on the signals' clock that best explains the tip's x [m].

    The first recorded torque command only bounds it (the recorder subscribes to the
    topics as they appear, after the controller may have started its task), so it is
    fitted: the offset in ``[-span, span]`` [s] minimising the mean square of x minus
    the desired x from the end of the first dwell to the end of the slide back (10 ms grid, then
    1 ms; the approach is left out: it starts from wherever the tip was), among the
    offsets whose whole span lies in the record. A genuine constant lag of the tip
    is absorbed too: a few ms for the 5000 N/m stiffness along x.

    Raises:
        ValueError: no offset puts the task's span inside the record.
    """
    # From the last quarter of the first dwell: in lock step the plant stays frozen until the
    # first enabled command, which may come after the task's approach time has run out.
    first = task.approach_time + 0.75 * task.dwell_time
    last = task_end(task) - task.dwell_time
    xs_all = x[::5]
    ts_all = t[::5]
    if ts_all.size < 10:
        raise ValueError("too few tip samples to place the task")

    def cost(offset: float) -> float:
        # only offsets whose whole [first, last] lies inside the data: a partial overlap
        # (e.g. a dwell alone) would fit anything
        if offset + first < ts_all[0] or offset + last > ts_all[-1]:
            return math.inf
        sel = (ts_all - offset >= first) & (ts_all - offset <= last)
        xd = desired_x(task, (task.x_start, task.wall_y), ts_all[sel], offset)
        return float(np.mean((xs_all[sel] - xd) ** 2))

    grid = np.arange(-span, span + 1e-9, 0.01)
    costs = [cost(o) for o in grid]
    if not np.isfinite(min(costs)):
        raise ValueError(
            f"the tip record ({ts_all[0]:.2f} .. {ts_all[-1]:.2f} s) does not hold the task's "
            f"{first:g} .. {last:.2f} s within {span:g} s of its assumed start"
        )
    best = float(grid[int(np.argmin(costs))])
    fine = np.arange(best - 0.01, best + 0.01 + 1e-9, 0.001)
    return float(fine[int(np.argmin([cost(o) for o in fine]))])


@dataclass(frozen=True)
class PositionStats:
    """Tip x error (measured - desired) along a slide.

    Attributes:
        mean: [m]; rms: [m]; max: largest |error| [m].
    """

    mean: float
    rms: float
    max: float


def position_stats(t: FloatArray, x: FloatArray, x_desired: FloatArray, window: SlideWindow) -> PositionStats:
    """Stats of ``x - x_desired`` [m] over ``window``.

    Raises:
        ValueError: no sample in the window.
    """
    sel = (t >= window.start) & (t <= window.end)
    if not np.any(sel):
        raise ValueError(f"no tip sample in the slide window {window.start:.2f}-{window.end:.2f} s")
    e = x[sel] - x_desired[sel]
    return PositionStats(float(np.mean(e)), float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e))))


@dataclass(frozen=True)
class Probe:
    """One probe: from ``t`` [s, task time] on, the force ``(fx, fy)`` [N, base frame] at the tip."""

    t: float
    fx: float
    fy: float


def probe_schedule(t0: float, dwell: float, fx: float, fy: float) -> list[Probe]:
    """Rest, +x, -x, +y, -y, rest: each ``dwell`` [s] long from ``t0`` [s]."""
    forces = [(0.0, 0.0), (fx, 0.0), (-fx, 0.0), (0.0, fy), (0.0, -fy), (0.0, 0.0)]
    return [Probe(t0 + i * dwell, a, b) for i, (a, b) in enumerate(forces)]


def window_mean(t: FloatArray, v: FloatArray, start: float, end: float) -> FloatArray:
    """Mean of the rows of ``v`` with ``start <= t <= end``.

    Raises:
        ValueError: none.
    """
    sel = (t >= start) & (t <= end)
    if not np.any(sel):
        raise ValueError(f"no sample in {start:.2f}-{end:.2f} s")
    return np.asarray(np.mean(v[sel], axis=0), dtype=float)


def probe_stiffness(
    probes: Sequence[Probe],
    tip_t: FloatArray,
    tip: FloatArray,
    wall_t: FloatArray,
    wall: FloatArray,
    *,
    settle: float,
) -> FloatArray:
    """The tip stiffness K (2, 2) [N/m] the probes measure (module docstring).

    Each probe's last part (after ``settle`` [s]) is averaged; the rest is the
    mean of the unprobed windows (zero force).

    Args:
        probes: the schedule (ends with a rest).
        tip_t, tip: true tip (n, 2) [m] at task times [s].
        wall_t, wall: the contact wrench's force (m, 2) [N] the tip applies to the wall.
        settle: [s] skipped at the start of each probe.

    Raises:
        ValueError: a window has no samples or the probes do not span both axes.
    """
    rows_d, rows_f = [], []
    rest_d, rest_w = [], []
    for i, p in enumerate(probes[:-1]):
        a, b = p.t + settle, probes[i + 1].t
        d = window_mean(tip_t, tip, a, b)
        w = window_mean(wall_t, wall, a, b) if wall_t.size else np.zeros(2)
        if p.fx == 0.0 and p.fy == 0.0:
            rest_d.append(d)
            rest_w.append(w)
        else:
            rows_d.append(d)
            rows_f.append((np.array([p.fx, p.fy]), w))
    if not rest_d or len(rows_d) < 2:
        raise ValueError("the probes need a rest window and probes along both axes")
    d0, w0 = np.mean(rest_d, axis=0), np.mean(rest_w, axis=0)
    D = np.array([d - d0 for d in rows_d]).T  # (2, n)
    F = np.array([f - (w - w0) for f, w in rows_f]).T  # (2, n): f_ext + f_wall change
    if np.linalg.matrix_rank(D, tol=1e-9) < 2:
        raise ValueError("the probes' displacements do not span the plane")
    K: FloatArray = F @ np.linalg.pinv(D)
    return K
