"""Cost per call of the kinematics and stiffness core at the wall experiment's pose.

Run: .venv/bin/python bench/bench_kinematics.py [--repeat 2000]

These calls sit in the 1 kHz control path (inverse kinematics of the target,
Jacobian and Hessian at the measured pose, eq 34 and the bounded synthesis of
eq 40), so their sum is the floor of one controller update. Each figure is
the best of 3 runs of ``--repeat`` calls, in microseconds per call.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import timeit
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "src" / "finger_control"))

from finger_control.kinematics import FiveBar, FiveBarGeometry  # noqa: E402
from finger_control.stiffness import operational_stiffness, synthesize_joint_stiffness  # noqa: E402
from finger_control.wall_experiment import WallExperiment  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2000, help="calls per timing run")
    args = parser.parse_args()
    config = REPO / "config" / "finger.yaml"
    finger = FiveBar(FiveBarGeometry.from_params_file(config))
    exp = WallExperiment.from_params_file(config)
    tip = np.array([0.5 * (exp.x_start + exp.x_end), exp.wall_y])
    q = finger.inverse(tip)
    G = finger.actuated_jacobian(q)
    H = finger.actuated_hessian(q)
    K = np.array(exp.k_desired)
    tau = np.array([0.05, -0.05, 0.02, 0.01])
    k = synthesize_joint_stiffness(G, H, K, tau, k_min=exp.k_min, k_max=exp.k_max)
    calls: dict[str, Callable[[], object]] = {
        "inverse": lambda: finger.inverse(tip),
        "forward": lambda: finger.forward((q[0], q[2])),
        "forward_jacobian": lambda: finger.forward_jacobian(q),
        "actuated_jacobian": lambda: finger.actuated_jacobian(q),
        "actuated_hessian": lambda: finger.actuated_hessian(q),
        "operational_stiffness": lambda: operational_stiffness(G, H, k, tau),
        "synthesize (eq 40)": lambda: synthesize_joint_stiffness(G, H, K, tau),
        "synthesize (bounded)": lambda: synthesize_joint_stiffness(
            G, H, K, tau, k_min=exp.k_min, k_max=exp.k_max
        ),
    }
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, load average {os.getloadavg()[0]:.2f}")
    print(f"command: .venv/bin/python bench/bench_kinematics.py --repeat {args.repeat}")
    total = 0.0
    for name, call in calls.items():
        best = min(timeit.repeat(call, number=args.repeat, repeat=3)) / args.repeat * 1e6
        total += best
        print(f"{name:24s} {best:8.1f} us/call")
    print(f"{'sum (one update floor)':24s} {total:8.1f} us  = {total / 1000:.1%} of a 1 kHz cycle")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
