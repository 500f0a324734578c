"""The paper's hybrid experiment through the controller core, on the simulator plant (no ROS).

Seed 000 section 5: position along x, force along y against a smooth wall;
K = diag(5000, 500) N/m, 3 N from a 6 mm commanded penetration (eq 41),
open-loop force (no F/T feedback). The fingertip slides 30 mm
(``experiment.x_start`` to ``experiment.x_end``). The contact force during
the slide is compared with the 3 N target for the three cases: joint-based
with and without the ``T_phi . H`` term (Figs 7 and 6) and the former
operational scheme (section 2). RMS and max errors are printed; the pots are
read as the driver does (12-bit, noisy), the plant is the default one.

Asserted, for the joint-based scheme with the correction, only what statics
guarantee: the contact is never lost during the slide, and at rest (the
dwell before the slide) the wall carries the force the joint springs
command, ``G^T tau`` (eq 28), up to friction. How close that force is to
3 N is a figure, not a guarantee: eq 41 is first order in the 6 mm
penetration.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from controller_harness import CASES, wall_experiment


@pytest.mark.slow
def test_wall_slide_three_cases() -> None:
    runs = {case: wall_experiment(case) for case in CASES}
    print()
    for case, r in runs.items():
        print(
            f"[wall 30 mm, 3 N] {case:28s} RMS error {r.rms_error:.3f} N, max error {r.max_error:.3f} N, "
            f"mean force {r.mean_force:.3f} N, max |x error| {1e3 * r.x_error_max:.2f} mm, "
            f"dwell force {r.dwell_force:.3f} N (springs command {r.dwell_model_force:.3f} N)"
        )
    best = runs["joint_based+correction"]
    assert len(best.force) > 100
    assert best.force.min() > 0.0  # contact kept along the slide
    assert abs(best.dwell_force - best.dwell_model_force) < 0.05 * best.dwell_model_force  # statics
