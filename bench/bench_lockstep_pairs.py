"""Many pairs of ROS-free lock-step runs: how often the two runs of a pair differ.

Run: ``.venv/bin/python bench/bench_lockstep_pairs.py [--pairs 200] [--cycles 100] [--busy]``
(after ``make install``; no ROS, loopback TCP only).

Each pair is what ``test_two_runs_give_the_same_physics_sample_for_sample`` runs
(``test/finger_sim/lockstep_loop.py``): the simulator in lock step with the driver core and
the compliance controller, at 500 Hz, once on python-can virtual buses with an unpaced
simulator, once through the TCP hub with the host sleeping 3 ms every 7th cycle and the
simulator at most at real time. The ground truth of the first ``--cycles`` armed cycles
(time, joint angles and rates) is compared sample for sample. ``--busy`` keeps one core
busy with another program (``python3 -c 'while True: pass'``) for the whole run, which is
what made the pairs differ before the frozen finger's settle (README *Lock step*).

Prints the machine, the command, every differing pair with the first differing sample,
and the count.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "test" / "finger_sim"))
from lockstep_loop import run_lockstep  # type: ignore[import-not-found]  # noqa: E402

from machine import describe_machine  # noqa: E402

RATE = {"can.cycle_rate": 500.0}


def _physics(truth: list[Any]) -> list[tuple[float, ...]]:
    return [(g.time, *g.joint_angles, *g.joint_velocities) for g in truth]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=200, help="pairs of runs (default 200)")
    parser.add_argument("--cycles", type=int, default=100, help="armed cycles compared per run (default 100)")
    parser.add_argument("--busy", action="store_true", help="keep one core busy meanwhile")
    args = parser.parse_args()
    print(f"machine: {describe_machine()}")
    print(f"command: {' '.join(sys.argv)}")
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.busy else None
    differing = 0
    try:
        for pair in range(args.pairs):
            quiet = _physics(run_lockstep(args.cycles, overrides=RATE))
            loaded = _physics(
                run_lockstep(args.cycles, overrides=RATE, pause_every=7, pause=0.003, hub=True, max_rtf=1.0)
            )
            if quiet != loaded:
                differing += 1
                first = next(i for i, (a, b) in enumerate(zip(quiet, loaded, strict=True)) if a != b)
                print(f"  pair {pair}: differs from armed cycle {first}", flush=True)
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    load = ", one core busy" if args.busy else ""
    print(f"{differing} of {args.pairs} pairs differ ({args.cycles} cycles each{load})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
