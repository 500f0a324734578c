"""The controller's ``velocity_cutoff``: torque jitter, wall force and loop stability per cutoff.

Run: ``.venv/bin/python bench/bench_velocity_cutoff.py [--cutoffs 1000,300,150,100,50] [--rate 1000]``
(after ``make install``; each run is a lock-step ``finger-stack``, about 20 s, ROS traffic on
loopback only).

The compliance controller damps each joint with the rate of its fused pose, differentiated
and low-passed at ``velocity_cutoff`` [Hz] (``config/controller.yaml``). Pot noise goes through
that derivative into the torques, so a high cutoff makes every cycle's torque jump. For each
cutoff this prints

- the loop model's verdict along the wall slide (``finger_control.stability``, the worst
  spectral radius and the slowest decay rate, with the simulator's motor speed droop and
  without it);
- from a lock-step ``finger-stack --set compliance_controller:velocity_cutoff=X`` run (same
  physics in every run, so the cutoffs compare sample for sample): the 99th percentile of the
  cycle-to-cycle change of each drive's applied torque in ``/joint_states`` over the second
  half of the run (pressing), and the run's check (max and RMS |Fy - 3 N| from the
  simulator's ground truth).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
for sub in ("src/finger_control", "src/finger_driver", "src/finger_sim"):
    sys.path.insert(0, str(REPO / sub))

from finger_control.maps import load_setup  # noqa: E402
from finger_control.stability import FeedbackScheme, StabilityResult, check_stiffness, worst  # noqa: E402
from finger_sim.bags.series import iter_decoded  # noqa: E402
from machine import describe_machine  # noqa: E402

CHECK = re.compile(r"RMS error ([0-9.]+) N, max error ([0-9.]+) N")


def model_verdict(cutoff: float, rate: float, droop: bool) -> StabilityResult:
    """The worst loop along the slide for the configured K, joint-based, at ``cutoff`` [Hz]."""
    setup = load_setup(REPO / "config", rate=rate, droop=droop)
    model = replace(setup.model, velocity_cutoff=cutoff)
    exp = setup.experiment
    poses = [setup.finger.inverse((float(x), exp.wall_y)) for x in exp.xs()]
    scheme = FeedbackScheme.JOINT_BASED
    return worst(check_stiffness(model, q, exp.k_matrix, scheme, bounds=setup.bounds) for q in poses)


def torque_jitter(bag: Path) -> np.ndarray:
    """p99 of |tau[k] - tau[k-1]| [N*m] of joints 1, 3, 4, 5 over the second half of ``bag``."""
    efforts = [list(item[-1].effort) for item in iter_decoded(bag, ["/joint_states"])]
    e = np.array(efforts)[:, [0, 2, 3, 4]]
    steps = np.abs(np.diff(e[len(e) // 2 :], axis=0))
    return np.asarray(np.percentile(steps, 99, axis=0))


def run_stack(cutoff: float, rate: float, out: Path) -> tuple[str, float, float]:
    """A lock-step run at ``cutoff``; (verdict, RMS, max force error [N]) from its check line."""
    argv = [str(REPO / ".venv" / "bin" / "finger-stack"), "--output", str(out), "--cycle-rate", str(rate),
            "--set", f"compliance_controller:velocity_cutoff={cutoff}"]
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    done = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=600, check=False)
    line = next((ln for ln in done.stdout.splitlines() if "check (" in ln), "")
    match = CHECK.search(line)
    verdict = "ok" if done.returncode == 0 else f"exit {done.returncode}"
    if match is None:
        return verdict, float("nan"), float("nan")
    return verdict, float(match.group(1)), float(match.group(2))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cutoffs", default="1000,300,150,100,50", help="[Hz] comma-separated")
    parser.add_argument("--rate", type=float, default=1000.0, help="[Hz] bridge cycle rate")
    args = parser.parse_args()
    try:
        cutoffs = [float(v) for v in args.cutoffs.split(",")]
    except ValueError:
        parser.error(f"--cutoffs: not numbers: {args.cutoffs!r}")
    if not cutoffs or min(cutoffs) <= 0.0 or args.rate <= 0.0:
        parser.error("--cutoffs and --rate must be > 0")
    print(describe_machine(), f"load average {os.getloadavg()[0]:.2f}")
    print(f"command: {' '.join([Path(sys.argv[0]).name, *sys.argv[1:]])}")
    print(f"{'cutoff Hz':>9s} {'model (droop): radius, decay 1/s':>33s} {'no droop':>16s} "
          f"{'p99 |d tau| per cycle, N*m (j1 j3 j4 j5)':>42s} {'run':>6s} {'Fmax N':>7s} {'Frms N':>7s}")
    with tempfile.TemporaryDirectory(prefix="bench_vc_") as tmp:
        for cutoff in cutoffs:
            droop = model_verdict(cutoff, args.rate, droop=True)
            bare = model_verdict(cutoff, args.rate, droop=False)
            out = Path(tmp) / f"vc_{cutoff:g}"
            verdict, rms, fmax = run_stack(cutoff, args.rate, out)
            bags = list(out.rglob("metadata.yaml"))
            jitter = torque_jitter(bags[0].parent) if bags else np.full(4, np.nan)
            print(f"{cutoff:9.0f} {droop.spectral_radius:22.6f}, {droop.decay_rate:8.2f} "
                  f"{bare.spectral_radius:16.6f} {' '.join(f'{v:6.3f}' for v in jitter):>42s} "
                  f"{verdict:>6s} {fmax:7.3f} {rms:7.3f}")
    print("model: spectral radius of the sampled loop (< 1 stable); decay: its slowest mode's rate")
    return 0


if __name__ == "__main__":
    sys.exit(main())
