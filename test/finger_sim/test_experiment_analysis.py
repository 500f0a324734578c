"""Figures of merit of the wall experiment (finger_sim.experiment_analysis, pure)."""

from __future__ import annotations

import numpy as np
import pytest

from finger_control.hybrid_task import TaskMode, TaskSettings
from finger_sim.experiment import Signals, applied_probes
from finger_sim.experiment_analysis import (
    Probe,
    desired_x,
    force_stats,
    position_stats,
    probe_schedule,
    probe_stiffness,
    slide_windows,
    task_end,
    task_origin,
)

TASK = TaskSettings(mode=TaskMode.WALL_SLIDE, wall_y=0.09, x_start=-0.035, x_end=-0.003, speed=0.02,
                    approach_time=2.0, dwell_time=1.0, back_and_forth=True)


def test_slide_windows_cover_the_middle_of_each_slide() -> None:
    fwd, back = slide_windows(TASK, core=0.8)
    slide = 0.032 / 0.02
    assert (fwd.direction, back.direction) == (1, -1)
    assert fwd.start == pytest.approx(3.0 + 0.1 * slide) and fwd.end == pytest.approx(3.0 + 0.9 * slide)
    assert back.start == pytest.approx(3.0 + slide + 1.0 + 0.1 * slide)
    assert task_end(TASK) == pytest.approx(2.0 + 3.0 + 2 * slide)
    t = np.linspace(0.0, task_end(TASK), 2000)
    x = desired_x(TASK, (-0.01, 0.085), t)
    inside = (t >= fwd.start) & (t <= fwd.end)
    assert np.all(np.diff(x[inside]) > 0.0)  # forward: x grows
    inside = (t >= back.start) & (t <= back.end)
    assert np.all(np.diff(x[inside]) < 0.0)


def test_force_stats_of_a_known_signal() -> None:
    t = np.linspace(0.0, 10.0, 10001)
    fy = -(3.0 + 0.1 + 0.2 * np.sin(2 * np.pi * 5.0 * t))  # sign-free: |F_y| is used
    stats = force_stats(t, fy, slide_windows(TASK)[0], 3.0)
    assert stats.mean == pytest.approx(0.1, abs=2e-3)
    assert stats.rms == pytest.approx(np.sqrt(0.1**2 + 0.2**2 / 2), abs=2e-3)
    assert stats.max == pytest.approx(0.3, abs=1e-3)
    with pytest.raises(ValueError, match="no force sample"):
        force_stats(t[:10], fy[:10], slide_windows(TASK)[0], 3.0)


def test_task_origin_recovers_a_known_start_and_position_stats_vanish() -> None:
    t = np.arange(-1.0, 12.0, 0.005)
    true_origin = -0.37
    x = desired_x(TASK, (-0.010, 0.085), t, true_origin) + 1e-5 * np.sin(7.0 * t)
    origin = task_origin(TASK, t, x)
    assert origin == pytest.approx(true_origin, abs=1.5e-3)
    xd = desired_x(TASK, (-0.010, 0.085), t, origin)
    stats = position_stats(t - origin, x, xd, slide_windows(TASK)[0])
    assert stats.rms < 5e-5  # [m]: what is left is the 10 um wiggle and the 1 ms grid
    wrong = position_stats(t, x, desired_x(TASK, (-0.010, 0.085), t, 0.0), slide_windows(TASK)[0])
    assert wrong.rms > 1e-3  # the unaligned clock shows mm of error: the fit matters


def _probe_signals(K: np.ndarray, wall: float, probes: list[Probe], noise: float) -> tuple[np.ndarray, ...]:
    """Tip and contact-wrench series of a tip held by K (and a wall of stiffness ``wall`` along y)."""
    rng = np.random.default_rng(3)
    t = np.arange(probes[0].t, probes[-1].t + 0.8, 0.005)
    W = np.diag([0.0, wall])
    rest = np.array([-0.02, 0.0901])
    tip, contact = [], []
    for ti in t:
        f = np.zeros(2)
        for p in probes:
            if ti >= p.t:
                f = np.array([p.fx, p.fy])
        d = np.linalg.solve(K + W, f)
        tip.append(rest + d + noise * rng.standard_normal(2))
        contact.append(np.array([0.0, 3.0]) + W @ d)  # the force the tip applies to the wall grows
    return t, np.array(tip), t, np.array(contact)


@pytest.mark.parametrize("wall", [0.0, 20000.0])
def test_probe_stiffness_recovers_the_springs_without_the_wall(wall: float) -> None:
    K = np.array([[4900.0, 60.0], [60.0, 450.0]])
    probes = probe_schedule(2.5, 0.8, 0.5, 0.5)
    t, tip, wt, contact = _probe_signals(K, wall, probes, noise=1e-8)
    measured = probe_stiffness(probes, t, tip, wt, contact, settle=0.4)
    np.testing.assert_allclose(measured, K, rtol=2e-3, atol=2.0)


def test_probe_stiffness_needs_both_axes() -> None:
    probes = [Probe(0.0, 0.0, 0.0), Probe(1.0, 0.5, 0.0), Probe(2.0, -0.5, 0.0), Probe(3.0, 0.0, 0.0)]
    t, tip, wt, contact = _probe_signals(np.diag([5000.0, 500.0]), 0.0, probes, noise=0.0)
    with pytest.raises(ValueError, match="span"):
        probe_stiffness(probes, t, tip, wt, contact, settle=0.4)


def test_applied_probes_come_from_the_record_with_the_rest_before_the_first() -> None:
    """The monitor publishes zero from the start and each probe late: the recorded changes count."""
    planned = probe_schedule(2.5, 0.8, 0.5, 0.5)
    times = np.array([-0.6, -0.4, 3.1, 3.3, 3.9, 4.7, 5.5, 6.3, 6.5])
    forces = np.array(
        [[0, 0], [0, 0], [0.5, 0], [0.5, 0], [-0.5, 0], [0, 0.5], [0, -0.5], [0, 0], [0, 0]], dtype=float
    )
    empty = (np.zeros(0), np.zeros((0, 2)))
    sig = Signals(empty, empty, empty, empty, empty, (times, forces))
    applied = applied_probes(sig, planned)
    assert [(p.fx, p.fy) for p in applied[:6]] == [(0, 0), (0.5, 0), (-0.5, 0), (0, 0.5), (0, -0.5), (0, 0)]
    assert applied[0].t == pytest.approx(3.1 - 0.8)  # the rest: the dwell before the first probe
    assert applied[1].t == pytest.approx(3.1) and applied[5].t == pytest.approx(6.3)
    assert applied[-1].t == pytest.approx(6.3 + 0.8)
    with pytest.raises(ValueError, match="planned"):  # not recorded: the run is repeated
        applied_probes(Signals(empty, empty, empty, empty, empty, empty), planned)


def test_task_origin_refuses_a_record_without_the_slides() -> None:
    """A record shorter than the task's slides (a late recorder, an early stop) cannot place the
    task: refused, not fitted to the part that is there (a dwell alone matches any offset).
    (A longer but late record can fit a wrong offset: experiment.aligned refuses its misfit.)"""
    t = np.arange(4.0, 7.5, 0.005)
    x = desired_x(TASK, (-0.010, 0.085), t, 0.0)
    with pytest.raises(ValueError, match="does not hold"):
        task_origin(TASK, t, x)
