"""The lock-step mode: the same physics, sample for sample, however the host is scheduled.

Plain pytest, no ROS: the simulator's real-time thread in lock step and the driver core
with the compliance controller as its in-cycle law, on python-can virtual buses and on the
simulator's CAN hub (real sockets) (``lockstep_loop.run_lockstep``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lockstep_loop import run_lockstep

CYCLES = 400
RATE = {"can.cycle_rate": 500.0}


def _physics(truth: list) -> list[tuple[float, ...]]:
    return [(g.time, *g.joint_angles, *g.joint_velocities, *g.contact_wrench) for g in truth]


@pytest.mark.slow
def test_two_runs_give_the_same_physics_sample_for_sample() -> None:
    quiet = run_lockstep(CYCLES, overrides=RATE)
    # The host sleeps 3 ms every 7th cycle (a loaded machine) and the frames go through TCP.
    loaded = run_lockstep(CYCLES, overrides=RATE, pause_every=7, pause=0.003, hub=True, max_rtf=1.0)
    assert len(quiet) == len(loaded) == CYCLES
    assert _physics(quiet) == _physics(loaded)
    # ... and the finger did move: this is a run of the experiment, not a resting plant.
    moved = max(abs(a - b) for a, b in zip(quiet[0].joint_angles, quiet[-1].joint_angles, strict=True))
    assert moved > 0.01


@pytest.mark.slow
def test_the_run_depends_on_its_inputs() -> None:
    """The comparison above can fail: another seed gives other sensor noise, other physics."""
    base = run_lockstep(200, overrides=RATE)
    other = run_lockstep(200, overrides={**RATE, "seed": 7})
    assert _physics(base) != _physics(other)
