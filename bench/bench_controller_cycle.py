"""Cost of one ``ComplianceController.update()`` per scheme: p50 / p99 / max over 20000 cycles (no ROS).

Run: ``nice -n 19 .venv/bin/python bench/bench_controller_cycle.py [--cycles 20000] [--repeats 3]``
from the checkout.

The replay: the wall task of config/controller.yaml made the worst case for
the cycle, sliding back and forth without dwell (``back_and_forth``,
``dwell_time`` 0), so the desired tip and the planned pose move every cycle
once the approach is over. The measured tip follows the desired one, stopped
by the wall (``y <= wall_y``); the pots are read as the driver reads them:
``counts = round(offset + gain * theta + N(0, noise))`` with the calibration
of config/hardware.yaml and the ADC noise of config/sim.yaml, converted back
to angles; the rates are their first differences (the driver's), the wrench
the F/T's 3 N with 0.02 N noise while pressing. Inputs are tuples of floats,
as the node passes them. Each cycle is timed alone (``time.perf_counter``
around ``update``), the garbage collector left on; the first 10 cycles of a
run are left out (imports, first-cycle set-up), the start-up cycle is shown
separately. ``state`` (built lazily) is read every 10th cycle, as the node
does, and timed on its own.

Schemes: joint-based with and without the preload correction, operational,
joint-based with the F/T force correction, each with ``stiffness_pose``
planned and measured; the ``dynamics`` scheme with each of its four laws
(seed 001 eqs 17, 18, 29, 30, the configured prestress and gains) on the task
it is for, free space: ``task.mode free_slide`` (the same timeline at ``y =
hold_y``, back and forth without dwell; its own replay, the pots made the same
way, no contact; the configured ``stiffness_pose``), once more with unequal
``load_distribution.weights``; then the transient paths, which are slower
while they last: a stiffness ramp (K retargeted every 1.5 s, ``ramp_time`` 0.5 s) and a
law blend (the preload switch toggled every 1.5 s), timed over the cycles
inside a ramp or blend only.

``--repeats`` rounds run every scheme in turn, round after round; each row
prints the statistics of its median round (by p50; the lower of the two
middle ones for an even count), and in brackets the range of its rounds'
p50s. On a shared VM the host slows a process for a second or so now and
then (one row of a single round came out 30-50 % slower than its other
rounds here), and a round robin keeps such a spell to one round of one row.
In slower hours every round is slow: the host reference printed before and
after (a fixed float loop, best of five, independent of the project's code)
took 75-84 ns per iteration at this VM's quicker moments and up to 138 ns in
its slower ones. It is a hint, not a correction: once it read 75-77 ns while
the rows ran 10-30 % slower than at the quick moments (a tiny loop does not
feel what slows a cycle's larger code, e.g. a neighbour's use of the caches).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
for sub in ("src/finger_control", "test/finger_control", "bench"):
    sys.path.insert(0, str(REPO / sub))

from controller_harness import CASES, controller_settings, shared_params  # type: ignore[import-not-found]  # noqa: E402

from finger_control.controller import ComplianceController  # noqa: E402
from finger_control.controller_settings import ControllerSettings, Scheme  # noqa: E402
from finger_control.dynamics_laws import DynamicsLaw  # noqa: E402
from finger_control.hybrid_task import HybridTask, TaskMode  # noqa: E402
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry  # noqa: E402
from finger_control.params_file import load_params  # noqa: E402
from finger_control.stiffness_ramp import Stiffness2  # noqa: E402
from machine import describe_machine  # noqa: E402

DT = 0.001  # [s] the 1 kHz cycle
WARMUP = 10  # cycles left out of the statistics
STATE_EVERY = 10  # the node reads ``state`` every 10th cycle

Inputs = list[
    tuple[tuple[float, float, float, float], tuple[float, float, float, float], tuple[float, float]]
]


def slide_settings(**changes: Any) -> ControllerSettings:
    """config/controller.yaml with the task sliding back and forth without dwell."""
    base: ControllerSettings = controller_settings(**changes)
    return replace(base, task=replace(base.task, back_and_forth=True, dwell_time=0.0))


def free_slide_settings(**changes: Any) -> ControllerSettings:
    """The ``dynamics`` scheme on the free-space slide (``task.mode free_slide``), back and forth."""
    base = slide_settings(**changes)
    return replace(base, scheme=Scheme.DYNAMICS, task=replace(base.task, mode=TaskMode.FREE_SLIDE))


def make_inputs(settings: ControllerSettings, cycles: int, seed: int = 1) -> Inputs:
    """Pot angles, pot rates and wrench of every cycle [rad, rad/s, N] (see the module docstring)."""
    shared = shared_params()
    finger = FiveBar(FiveBarGeometry.from_params(shared))
    hw = load_params(REPO / "config" / "hardware.yaml")
    sim = load_params([REPO / "config" / "sim.yaml"], "sim")
    offset = np.asarray(hw["pots.offset"], dtype=float)
    gain = np.asarray(hw["pots.gain"], dtype=float)
    noise = float(sim["pot_model.noise"])
    rng = np.random.default_rng(seed)
    wall_y = settings.task.wall_y
    free = settings.task.mode is TaskMode.FREE_SLIDE
    start = (settings.task.x_start, (settings.task.hold_y if free else wall_y) - 0.010)
    task = HybridTask(settings.task, start, 0.0)
    dy = settings.force.target / settings.stiffness.yy
    out: Inputs = []
    prev: np.ndarray | None = None
    for i in range(cycles):
        p = task.point(i * DT, dy)
        q = finger.inverse((p.x, min(p.y, wall_y)))[list(ACTUATED_JOINTS)]
        counts = np.round(offset + gain * q + rng.normal(0.0, noise, 4))
        pots = (counts - offset) / gain
        rates = np.zeros(4) if prev is None else (pots - prev) / DT
        prev = pots
        fy = settings.force.target + rng.normal(0.0, 0.02) if p.pressing else rng.normal(0.0, 0.02)
        out.append(
            (
                (float(pots[0]), float(pots[1]), float(pots[2]), float(pots[3])),
                (float(rates[0]), float(rates[1]), float(rates[2]), float(rates[3])),
                (float(rng.normal(0.0, 0.02)), float(fy)),
            )
        )
    return out


def host_reference() -> float:
    """The host's speed now: a fixed pure-Python float loop, ns per iteration (best of 5).

    Independent of the project's code, so it stays comparable across versions; printed before
    and after the bench, because on a shared VM the same interpreter runs this loop 1.5-1.8x
    slower in some hours than in others (and every figure of the bench with it).
    """
    best = float("inf")
    sin = math.sin
    for _ in range(5):
        t0 = time.perf_counter()
        x, acc = 0.1, 0.0
        for _ in range(100_000):
            acc += sin(x) * 1.0001 - x * 0.5
            x += 1e-6
        best = min(best, time.perf_counter() - t0)
    return best / 100_000 * 1e9


def _stats(us: list[float]) -> str:
    if not us:
        return "no cycles (--cycles too short for a transient)"
    a = np.asarray(us)
    return (
        f"p50 {np.percentile(a, 50):6.1f}  p99 {np.percentile(a, 99):6.1f}  max {a.max():7.1f}  "
        f"mean {statistics.fmean(us):6.1f} us  (n={len(us)})"
    )


def run(
    settings: ControllerSettings, inputs: Inputs, events: list[tuple[int, ControllerSettings]] | None = None
) -> tuple[list[float], list[float], list[float], float, str]:
    """Replay ``inputs``.

    Returns:
        update() times [us] (all; inside transients), state read times [us], the first cycle [us], status.
    """
    geometry = FiveBarGeometry.from_params(shared_params())
    ctl = ComplianceController(geometry, settings)
    pending = dict(events or [])
    transient_until = -1
    times: list[float] = []
    trans: list[float] = []
    reads: list[float] = []
    first = 0.0
    pc = time.perf_counter
    update = ctl.update
    for i, (pots, rates, wrench) in enumerate(inputs):
        t = i * DT
        if i in pending:
            ctl.apply_settings(pending[i], t)
            transient_until = i + round(pending[i].ramp_time / DT)
        t0 = pc()
        update(pots, rates, wrench, t)
        dt = pc() - t0
        if i == 0:
            first = 1e6 * dt
        elif i >= WARMUP:
            times.append(1e6 * dt)
            if i <= transient_until:
                trans.append(1e6 * dt)
        if i % STATE_EVERY == 0:
            t0 = pc()
            st = ctl.state
            reads.append(1e6 * (pc() - t0))
            assert st is not None
    status = ctl.status.value
    return times, trans, reads, first, status


def scheme_rows(n: int) -> list[tuple[str, ControllerSettings, Inputs]]:
    """The bench's schemes: label, settings and a replay of ``n`` cycles each (module docstring)."""
    inputs = make_inputs(slide_settings(), n)
    ft = {"force": replace(controller_settings().force, feedback_gain=0.002)}
    schemes: list[tuple[str, dict[str, Any]]] = [
        ("joint_based + preload correction", CASES["joint_based+correction"]),
        ("joint_based, no preload correction", CASES["joint_based, no correction"]),
        ("operational (former)", CASES["operational (former)"]),
        ("joint_based + correction + F/T force", {**CASES["joint_based+correction"], **ft}),
    ]
    rows: list[tuple[str, ControllerSettings, Inputs]] = [
        (label, slide_settings(**changes, stiffness_pose=pose), inputs)
        for label, changes in schemes
        for pose in ("planned", "measured")
    ]
    free_inputs = make_inputs(free_slide_settings(), n)
    unequal = {"load_weights": (1.0, 1.0, 2.0, 2.0)}
    dyn_cases: list[tuple[str, DynamicsLaw, dict[str, Any]]] = [
        (f"dynamics {law.value} (eq {law.equation})", law, {}) for law in DynamicsLaw
    ]
    dyn_cases.append(("dynamics amended_pd, weights 1,1,2,2", DynamicsLaw.AMENDED_PD, unequal))
    for label, law, changes in dyn_cases:
        dyn = replace(controller_settings().dynamics, law=law)
        rows.append((label, free_slide_settings(dynamics=dyn, **changes), free_inputs))
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=20000, help="cycles per scheme (default 20000)")
    parser.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="rounds over all the schemes, interleaved; a row gives the median of its rounds (default 3)",
    )
    args = parser.parse_args()
    print(f"machine: {describe_machine(f'numpy {np.__version__}')}")
    print(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}")
    print(f"nice {os.nice(0)}, load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print(f"host reference before: {host_reference():.1f} ns per iteration of a fixed float loop")
    n = args.cycles
    print(
        f"\n== ComplianceController.update(), {n} cycles per scheme, wall task back and forth without dwell, "
        "pots with ADC noise"
    )
    rows = scheme_rows(n)
    inputs = rows[0][2]  # the wall slide's replay, the transients' too
    worst = (0.0, 0.0)
    # Round-robin over the rows, so that a slow spell of the host (seconds long on a shared VM)
    # falls on one round of a row, not on all of it; each row then reports its median round.
    rounds: list[list[tuple[list[float], list[float], float, str]]] = [[] for _ in rows]
    for _ in range(max(1, args.repeats)):
        for row, (_, settings, replay) in enumerate(rows):
            times, _, reads, first, status = run(settings, replay)
            rounds[row].append((times, reads, first, status))
    for (label, settings, _), got in zip(rows, rounds, strict=True):
        p50s = [float(np.percentile(times, 50)) for times, _, _, _ in got]
        mid = sorted(range(len(got)), key=lambda k: p50s[k])[(len(got) - 1) // 2]  # the lower median
        times, reads, first, status = got[mid]
        worst = (max(worst[0], p50s[mid]), max(worst[1], float(np.percentile(times, 99))))
        spread = f" (rounds p50 {min(p50s):.1f}-{max(p50s):.1f})" if len(got) > 1 else ""
        print(
            f"  {label:38s} {settings.stiffness_pose:8s} {_stats(times)}{spread}; "
            f"first cycle {first:6.0f} us; state read p50 {np.percentile(reads, 50):5.1f} us; {status}"
        )
    print(
        f"  worst p50 {worst[0]:.1f} us, worst p99 {worst[1]:.1f} us over the schemes above "
        f"(each row its median round of {max(1, args.repeats)})"
    )

    print("\n== transients (slower while they last): cycles inside a ramp or blend only")
    base = slide_settings()
    period = round(1.5 / DT)
    k_other = Stiffness2(3000.0, 0.0, 800.0)
    ramp_events = [
        (i, replace(base, stiffness=k_other if (i // period) % 2 == 0 else base.stiffness))
        for i in range(period, n, period)
    ]
    blend_events = [
        (i, replace(base, preload_correction=(i // period) % 2 == 0)) for i in range(period, n, period)
    ]
    for label, events in (
        ("stiffness ramp (K retargeted)", ramp_events),
        ("law blend (preload switch)", blend_events),
    ):
        times, trans, _, _, status = run(base, inputs, events)
        print(
            f"  {label:38s} in transient: {_stats(trans)}; all cycles p50 {np.percentile(times, 50):5.1f} us"
        )
    print(f"\nload average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print(f"host reference after: {host_reference():.1f} ns per iteration of a fixed float loop")
    return 0


if __name__ == "__main__":
    sys.exit(main())
