"""``finger-stiffness-table``: the joint-stiffness synthesis table of the wall experiment.

Prints, along the slide of seed 000 section 5 (see
:mod:`finger_control.wall_experiment`), the pose, the four joint stiffnesses
(bounded synthesis, and the sign of eq 40 alone), mu' and mu'' (seed 001
section 3), and the operational stiffness recomputed with eq 34 against the
desired one. Usage::

    finger-stiffness-table [PARAMS_FILE]

``PARAMS_FILE`` defaults to the project's ``config/finger.yaml``; anything
from ``--ros-args`` on is ignored (the program is not a ROS node).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from finger_control.errors import FingerControlError
from finger_control.kinematics import FiveBar, FiveBarGeometry
from finger_control.params_file import default_config_dir
from finger_control.wall_experiment import WallExperiment, WallSample, run_wall_experiment

HEADER = (
    f"{'x':>7} {'y':>6} {'th1':>7} {'th2':>7} {'th3':>7} {'th4':>7} {'th5':>7} {'cond':>5} "
    f"{'k1':>7} {'k3':>7} {'k4':>7} {'k5':>7} {'min40':>7} "
    f"{'mu1':>9} {'mu2':>6} {'Kxx':>8} {'Kxy':>8} {'Kyy':>7} {'|dK|':>8} {'Fx':>6} {'Fy':>6} {'it':>3}"
)
UNITS = (
    "units: x, y [mm]; th1..th5 [deg]; cond = cond(d(x,y)/d(th1,th3)) [-]; k1, k3, k4, k5, min40 [N*m/rad]; "
    "mu1 = mu' [rad^4/m^4]; mu2 = mu'' [-]; Kxx, Kxy, Kyy, |dK| [N/m]; Fx, Fy (tip on wall) [N]; "
    "it = fixed-point iterations"
)


def format_row(sample: WallSample) -> str:
    """One table row for ``sample`` (units as in :data:`UNITS`)."""
    deg = [math.degrees(v) for v in sample.q]
    k = sample.k
    K = sample.k_realised
    return (
        f"{sample.tip[0] * 1e3:7.2f} {sample.tip[1] * 1e3:6.2f} "
        + " ".join(f"{v:7.2f}" for v in deg)
        + f" {sample.condition:5.2f} "
        + " ".join(f"{v:7.3f}" for v in k)
        + f" {float(min(sample.k_eq40)):7.3f} "
        + f"{sample.mu_prime:9.3e} {sample.mu_double_prime:6.4f} "
        + f"{K[0, 0]:8.2f} {K[0, 1]:8.3f} {K[1, 1]:7.2f} {sample.stiffness_error:8.1e} "
        + f"{sample.force[0]:6.3f} {sample.force[1]:6.3f} {sample.iterations:3d}"
    )


def write_table(
    geometry: FiveBarGeometry, experiment: WallExperiment, samples: Sequence[WallSample], out: TextIO
) -> None:
    """Write the header, one row per sample and a summary to ``out``."""
    g = geometry
    K = experiment.k_matrix
    out.write(
        "Five-bar finger, wall experiment (seed 000 section 5): joint-based stiffness synthesis\n"
        f"geometry [mm]: l1={g.l1 * 1e3:g} l2={g.l2 * 1e3:g} l3={g.l3 * 1e3:g} l4={g.l4 * 1e3:g} "
        f"l5={g.l5 * 1e3:g} base3=({g.base3[0] * 1e3:g}, {g.base3[1] * 1e3:g}); "
        "mode (sign sin th2, th4, th5) = "
        f"({g.left_elbow:+d}, {g.right_elbow:+d}, {g.coupler:+d}); max_condition={g.max_condition:g}\n"
        f"wall y >= {experiment.wall_y * 1e3:g} mm, slide x {experiment.x_start * 1e3:g} -> "
        f"{experiment.x_end * 1e3:g} mm; "
        f"desired K = [[{K[0, 0]:g}, {K[0, 1]:g}], [{K[1, 0]:g}, {K[1, 1]:g}]] N/m; "
        f"force {experiment.force:g} N from a commanded penetration of {experiment.penetration * 1e3:g} mm\n"
        f"joint stiffness bounds {experiment.k_min:g} .. {experiment.k_max:g} N*m/rad (joints 1, 3, 4, 5); "
        "K recomputed with eq 34 from (k, tau), tau = k*(phi_cmd - phi) at the fixed point; "
        "min40 = smallest joint stiffness of eq 40 alone\n"
    )
    out.write(UNITS + "\n" + HEADER + "\n")
    for sample in samples:
        out.write(format_row(sample) + "\n")
    worst = max(s.stiffness_error for s in samples)
    k_low = min(float(min(s.k)) for s in samples)
    eq40_low = min(float(min(s.k_eq40)) for s in samples)
    out.write(
        f"summary: {len(samples)} samples, smallest joint stiffness {k_low:.4g} N*m/rad "
        f"(bound {experiment.k_min:g}), eq 40 alone down to {eq40_low:.4g} N*m/rad, "
        f"largest |K_realised - K_desired| = {worst:.3g} N/m\n"
    )


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    args = list(argv)
    if "--ros-args" in args:
        args = args[: args.index("--ros-args")]
    parser = argparse.ArgumentParser(prog="finger-stiffness-table", description=__doc__.splitlines()[0])
    parser.add_argument("params_file", nargs="?", type=Path, help="params file (default: config/finger.yaml)")
    return parser.parse_args(args)


def main(argv: Sequence[str] | None = None) -> int:
    """Print the table; 0 on success, 1 when the experiment cannot be computed.

    Args:
        argv: command-line arguments without the program name (``None``: ``sys.argv[1:]``).
    """
    ns = _parse(sys.argv[1:] if argv is None else argv)
    try:
        path = ns.params_file if ns.params_file is not None else default_config_dir() / "finger.yaml"
        geometry = FiveBarGeometry.from_params_file(path)
        experiment = WallExperiment.from_params_file(path)
        samples = run_wall_experiment(FiveBar(geometry), experiment)
    except FingerControlError as err:
        print(f"finger-stiffness-table: {err}", file=sys.stderr)
        return 1
    write_table(geometry, experiment, samples, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
