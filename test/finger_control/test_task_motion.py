"""The task's exact velocity and acceleration (``HybridTask.motion``) against differences of its path."""

from __future__ import annotations

import numpy as np
import pytest

from finger_control.hybrid_task import HybridTask, TaskMode, TaskPhase, TaskSettings
from finger_control.stiffness_ramp import smooth_step, smooth_step_rates

START = (-0.012, 0.083)  # [m] where the task starts from (not on its path)
H = 1e-5  # [s] the differences' half-step


def test_smooth_step_rates_are_the_smooth_steps_derivatives() -> None:
    h = 1e-6
    for tau in np.linspace(0.01, 0.99, 57):
        t = float(tau)
        ds, dds = smooth_step_rates(t)
        assert ds == pytest.approx((smooth_step(t + h) - smooth_step(t - h)) / (2 * h), abs=1e-8)
        h2 = 1e-4  # the second difference's own step (its rounding grows as 1 / h^2)
        second = (smooth_step(t + h2) - 2 * smooth_step(t) + smooth_step(t - h2)) / h2**2
        assert dds == pytest.approx(second, abs=1e-5)
    assert smooth_step_rates(0.0) == smooth_step_rates(1.0) == smooth_step_rates(-0.5) == (0.0, 0.0)
    assert smooth_step_rates(1.5) == (0.0, 0.0) and smooth_step_rates(0.5)[1] == 0.0


CASES = {
    "wall_slide": TaskSettings(approach_time=0.3, dwell_time=0.1, speed=0.05),
    "wall_slide back and forth": TaskSettings(
        approach_time=0.3, dwell_time=0.1, speed=0.05, back_and_forth=True
    ),
    "no dwell, back and forth": TaskSettings(
        approach_time=0.2, dwell_time=0.0, speed=0.05, back_and_forth=True
    ),
    "free_slide": TaskSettings(mode=TaskMode.FREE_SLIDE, approach_time=0.3, dwell_time=0.1, duration=0.4),
    "hold": TaskSettings(mode=TaskMode.HOLD, hold_x=-0.01, hold_y=0.085, approach_time=0.4),
}


@pytest.mark.parametrize("name", list(CASES))
def test_motion_is_the_derivative_of_the_path(name: str) -> None:
    """Velocity and acceleration equal central differences of ``point`` (penetration held) at every
    phase, and the point is ``point``'s own; a still phase stands still exactly."""
    settings = CASES[name]
    t0 = 0.25  # [s] the task's start on the caller's clock
    task = HybridTask(settings, START, t0)
    pen = 0.0006
    phases = set()
    moving = 0
    for t in np.linspace(t0, t0 + 2.7, 541):
        tt = float(t)
        m = task.motion(tt, pen)
        assert m.point == task.point(tt, pen)
        pm, p, pp = task.point(tt - H, pen), m.point, task.point(tt + H, pen)
        if pm.phase is not p.phase or pp.phase is not p.phase:
            continue  # the differences straddle a phase change (the motion is continuous there)
        phases.add(p.phase)
        vx, vy = (pp.x - pm.x) / (2 * H), (pp.y - pm.y) / (2 * H)
        ax, ay = (pp.x - 2 * p.x + pm.x) / H**2, (pp.y - 2 * p.y + pm.y) / H**2
        assert m.vx == pytest.approx(vx, abs=1e-7) and m.vy == pytest.approx(vy, abs=1e-7)
        assert m.ax == pytest.approx(ax, abs=2e-3) and m.ay == pytest.approx(ay, abs=2e-3)
        if p.phase in (TaskPhase.DWELL, TaskPhase.HOLD):
            assert (m.vx, m.vy, m.ax, m.ay) == (0.0, 0.0, 0.0, 0.0)
        else:
            moving += abs(m.vx) + abs(m.vy) > 1e-3
    assert moving > 20
    assert TaskPhase.APPROACH in phases
    if settings.mode is not TaskMode.HOLD:
        assert TaskPhase.SLIDE in phases


def test_motion_of_the_slide_back_is_the_slide_reversed() -> None:
    settings = CASES["wall_slide back and forth"]
    task = HybridTask(settings, START, 0.0)
    slide = settings.slide_duration()
    t_out = settings.approach_time + settings.dwell_time + 0.3 * slide
    t_back = t_out + slide + settings.dwell_time
    out, back = task.motion(t_out, 0.0), task.motion(t_back, 0.0)
    assert out.point.phase is back.point.phase is TaskPhase.SLIDE
    assert out.vx > 0.01 and back.vx == pytest.approx(-out.vx, rel=1e-9)
    assert back.ax == pytest.approx(-out.ax, rel=1e-6, abs=1e-12)
