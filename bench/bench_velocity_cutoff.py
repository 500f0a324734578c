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
  without it), and the stiffness range it leaves: the largest stable K along diag(20000,
  20000) N/m for the configured scheme (``StiffnessGuard``, as the controller checks a new K);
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

from finger_control.controller_settings import ControllerSettings  # noqa: E402
from finger_control.maps import load_setup  # noqa: E402
from finger_control.params_file import load_params  # noqa: E402
from finger_control.stability import FeedbackScheme, StabilityResult, check_stiffness, worst  # noqa: E402
from finger_control.stiffness_guard import StiffnessGuard  # noqa: E402
from finger_control.stiffness_ramp import Stiffness2  # noqa: E402
from finger_sim.bags.series import iter_decoded  # noqa: E402
from machine import describe_machine  # noqa: E402

CHECK = re.compile(r"RMS error ([0-9.]+) N, max error ([0-9.]+) N")
WIDE_K = Stiffness2(20000.0, 0.0, 20000.0)
"""[N/m] the ray along which the stiffness range is measured (beyond the stable range)."""


def stiffness_range(cutoff: float, rate: float) -> float:
    """[N/m] xx of the largest stable K along :data:`WIDE_K` for the configured scheme at
    ``cutoff`` [Hz] (the K itself when it is stable)."""
    config = REPO / "config"
    setup = load_setup(config, rate=rate)
    params = load_params([config / "finger.yaml", config / "controller.yaml"], "compliance_controller")
    settings = replace(ControllerSettings.from_params(params), velocity_cutoff=cutoff)
    check = StiffnessGuard.from_config(setup.finger, config, rate=rate).check(settings, WIDE_K)
    if check.ok:
        return WIDE_K.xx
    return check.nearest.xx if check.nearest is not None else 0.0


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
    efforts = [list(item.msg.effort) for item in iter_decoded(bag, ["/joint_states"])]
    if len(efforts) < 4:
        return np.full(4, np.nan)
    e = np.array(efforts)[:, [0, 2, 3, 4]]
    steps = np.abs(np.diff(e[len(e) // 2 :], axis=0))
    return np.asarray(np.percentile(steps, 99, axis=0))


def run_stack(cutoff: float, rate: float, out: Path) -> tuple[str, float, float]:
    """A lock-step run at ``cutoff``; (verdict, RMS, max force error [N]) from its check line.
    A failed run's reason (its ``FAILED`` line) is printed."""
    argv = [str(REPO / ".venv" / "bin" / "finger-stack"), "--lockstep", "--output", str(out),
            "--cycle-rate", str(rate), "--set", f"compliance_controller:velocity_cutoff={cutoff}"]
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    try:
        done = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=600, check=False)
    except subprocess.TimeoutExpired:
        print(f"  {cutoff:g} Hz: finger-stack did not end within 600 s")
        return "timeout", float("nan"), float("nan")
    lines = done.stdout.splitlines()
    line = next((ln for ln in lines if "check (" in ln), "")
    match = CHECK.search(line)
    verdict = "ok" if done.returncode == 0 else f"exit {done.returncode}"
    if done.returncode != 0:
        failed = [ln for ln in lines if "FAILED" in ln] or done.stderr.strip().splitlines()[-1:]
        print(f"  {cutoff:g} Hz: {' '.join(failed) or 'no reason printed'}")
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
        parser.error("--cutoffs and --rate must be > 0 (0, the /joint_states velocities, is no cutoff)")
    print(describe_machine(), f"load average {os.getloadavg()[0]:.2f}")
    print(f"command: {' '.join([Path(sys.argv[0]).name, *sys.argv[1:]])}")
    print(f"{'cutoff Hz':>9s} {'model, droop: radius decay stable':>34s} {'no droop':>15s} "
          f"{'largest K N/m':>13s} {'p99 |d tau| per cycle, N*m (j1 j3 j4 j5)':>41s} {'run':>6s} "
          f"{'Fmax N':>7s} {'Frms N':>7s}")
    with tempfile.TemporaryDirectory(prefix="bench_vc_") as tmp:
        for cutoff in cutoffs:
            droop = model_verdict(cutoff, args.rate, droop=True)
            bare = model_verdict(cutoff, args.rate, droop=False)
            widest = stiffness_range(cutoff, args.rate)
            out = Path(tmp) / f"vc_{cutoff:g}"
            verdict, rms, fmax = run_stack(cutoff, args.rate, out)
            bag = out / "bag"
            jitter = torque_jitter(bag) if (bag / "metadata.yaml").exists() else np.full(4, np.nan)
            print(f"{cutoff:9g} {droop.spectral_radius:19.6f} {droop.decay_rate:6.2f} {droop.stable!s:>6s} "
                  f"{bare.spectral_radius:9.6f} {bare.stable!s:>5s} {widest:13.0f} "
                  f"{' '.join(f'{v:6.3f}' for v in jitter):>41s} {verdict:>6s} {fmax:7.3f} {rms:7.3f}")
    print("model: spectral radius and slowest decay rate [1/s] of the sampled loop, and the model's")
    print("verdict (stable: radius within its decay margin); largest K: xx of the largest stable K")
    print(f"along diag({WIDE_K.xx:g}, {WIDE_K.yy:g}) for the configured scheme, droop on")
    return 0


if __name__ == "__main__":
    sys.exit(main())
