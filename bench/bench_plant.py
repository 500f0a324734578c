"""Real-time factor and CPU use of FingerPlant.step at 500 Hz and 1 kHz outer rates.

Run: .venv/bin/python bench/bench_plant.py [--seconds 5]

For each outer rate the plant is stepped by 1/rate for ``--seconds`` of
simulated time while a pressing torque holds the tip against the wall (the
wall experiment's working point) and the bridge-side reads (pots, F/T) run
once per outer step, as the bridge emulation does. Real-time factor =
simulated time / wall-clock time; CPU use = process CPU time / simulated time
(the share of one core the plant needs to keep up with real time; its
inverse is the real-time factor an idle core would give). The load average
is printed too: on a shared machine the wall-clock factor drops with it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
for pkg in ("finger_control", "finger_sim"):
    sys.path.insert(0, str(REPO / "src" / pkg))

from finger_sim.plant import FingerPlant  # noqa: E402
from machine import describe_machine  # noqa: E402


def _plant() -> FingerPlant:
    config = REPO / "config"
    plant = FingerPlant.from_params_files([config / n for n in ("finger.yaml", "hardware.yaml", "sim.yaml")])
    q = plant.kinematics.inverse((float(plant.tip()[0]), plant.wall.wall_y - 0.0005))
    plant.set_state((q[0], q[2]), (0.0, 0.0))
    A = plant.kinematics.closure_jacobian(q)[[0, 2, 3, 4]]
    c = np.linalg.pinv(A.T) @ plant.kinematics.forward_jacobian(q).T @ np.array([0.0, 2.0])
    c += np.sign(c) * np.array(plant.actuators.params.dead_band)
    plant.set_motor_commands(c.tolist(), [True] * 4)
    return plant


def run(rate: float, seconds: float) -> tuple[float, float, float]:
    """(real-time factor, CPU share of one core, mean us per outer step)."""
    plant = _plant()
    dt = 1.0 / rate
    steps = round(seconds * rate)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        plant.step(dt)
        plant.pot_counts()
        plant.ft_sample()
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    return seconds / wall, cpu / seconds, wall / steps * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per rate")
    args = parser.parse_args()
    plant = _plant()
    print(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}")
    print("machine: " + describe_machine("numpy " + np.__version__))
    print(f"internal integrator: RK4 at {plant.integrator_rate:.0f} Hz")
    if hasattr(os, "getloadavg"):
        print("load average: " + ", ".join(f"{v:.2f}" for v in os.getloadavg()))
    for rate in (500.0, 1000.0):
        rtf, cpu, per_step = run(rate, args.seconds)
        substeps = int(np.ceil(plant.integrator_rate / rate - 1e-9))
        print(
            f"outer {rate:6.0f} Hz ({substeps} substeps): real-time factor {rtf:5.2f}, "
            f"CPU {100 * cpu:5.1f} % of one core (real-time factor on an idle core {1.0 / cpu:4.2f}), "
            f"{per_step:7.1f} us per outer step"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
