"""The wall experiment with the default geometry, and the stiffness-table entry point."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from finger_control import stiffness_table
from finger_control.errors import (
    ExperimentConfigError,
    FingerKinematicsError,
    FixedPointError,
    StiffnessInfeasibleError,
)
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.params_file import load_params
from finger_control.stiffness import operational_stiffness, synthesize_joint_stiffness
from finger_control.wall_experiment import WallExperiment, WallSample, run_wall_experiment, solve_sample

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config" / "finger.yaml"


@pytest.fixture(scope="module")
def finger() -> FiveBar:
    return FiveBar(FiveBarGeometry.from_params_file(CONFIG))


@pytest.fixture(scope="module")
def experiment() -> WallExperiment:
    return WallExperiment.from_params_file(CONFIG)


@pytest.fixture(scope="module")
def samples(finger: FiveBar, experiment: WallExperiment) -> list[WallSample]:
    return run_wall_experiment(finger, experiment)


def test_config_is_the_papers_experiment(experiment: WallExperiment) -> None:
    assert abs(experiment.x_end - experiment.x_start) >= 0.030
    assert np.allclose(experiment.k_matrix, np.diag([5000.0, 500.0]))
    assert math.isclose(experiment.force, 3.0)
    assert math.isclose(experiment.penetration, 0.006)
    assert experiment.k_min > 0.0


def test_bounded_synthesis_realises_k_along_the_slide(
    samples: list[WallSample], experiment: WallExperiment
) -> None:
    assert len(samples) == experiment.samples
    assert math.isclose(samples[0].tip[0], experiment.x_start) and math.isclose(
        samples[-1].tip[0], experiment.x_end
    )
    for s in samples:
        assert np.all(s.k >= experiment.k_min - 1e-12), s.k
        assert np.all(s.k <= experiment.k_max + 1e-12), s.k
        assert np.allclose(s.k_realised, experiment.k_matrix, rtol=1e-9, atol=1e-6)
        assert s.tip[1] == experiment.wall_y


def test_fixed_point_is_consistent(
    finger: FiveBar, samples: list[WallSample], experiment: WallExperiment
) -> None:
    """At the fixed point tau = k (phi_cmd - phi), and synthesising again with that tau returns k."""
    idx = list(ACTUATED_JOINTS)
    for s in samples:
        dphi = s.q_command[idx] - s.q[idx]
        assert np.allclose(s.tau, s.k * dphi, rtol=1e-8, atol=1e-9)
        G, H = finger.actuated_jacobian(s.q), finger.actuated_hessian(s.q)
        again = synthesize_joint_stiffness(
            G, H, s.k_desired, s.tau, k_min=experiment.k_min, k_max=experiment.k_max
        )
        assert np.allclose(again, s.k, rtol=1e-8, atol=1e-9)
        assert np.allclose(G.T @ s.tau, s.force)
        # the commanded tip is penetration inside the wall
        assert np.allclose(
            finger.tip(s.q_command), s.tip + np.array([0.0, experiment.penetration]), atol=1e-12
        )
        # the preload term is not negligible for the soft direction (seed 000, Figs 6-8)
        assert not np.allclose(operational_stiffness(G, H, s.k, np.zeros(4)), s.k_desired, rtol=1e-3)


def test_eq40_alone_goes_negative_where_the_bounded_synthesis_does_not(samples: list[WallSample]) -> None:
    negative = [s for s in samples if np.min(s.k_eq40) < 0.0]
    assert negative, "eq 40 stays positive everywhere: choose a pose where it does not"
    for s in negative:
        assert np.min(s.k) > 0.0
        assert np.allclose(s.k_realised, s.k_desired, rtol=1e-9, atol=1e-6)


def test_slide_keeps_far_from_singularities(finger: FiveBar, experiment: WallExperiment) -> None:
    """A band of +-5 mm in x and -3 .. +9 mm in y around the slide stays at cond <= max_condition / 4."""
    bound = finger.geometry.max_condition / 4
    for x in np.linspace(experiment.x_start - 0.005, experiment.x_end + 0.005, 15):
        for dy in np.linspace(-0.003, experiment.penetration + 0.003, 7):
            q = finger.inverse((x, experiment.wall_y + dy))
            assert finger.condition_number(q) <= bound


def test_finger_stays_below_the_wall(
    finger: FiveBar, samples: list[WallSample], experiment: WallExperiment
) -> None:
    for s in samples:
        points = finger.joint_points(s.q)
        body = np.delete(points, 3, axis=0)  # every joint but the tip
        assert np.all(body[:, 1] < experiment.wall_y - 0.005)


def test_manipulability_is_reported(samples: list[WallSample]) -> None:
    for s in samples:
        assert s.mu_prime > 0.0
        assert 0.0 < s.mu_double_prime <= 1.0


# ---------------------------------------------------------------- errors


def base_params() -> dict[str, object]:
    return load_params(CONFIG)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"experiment.x_end": -0.030}, "shorter than 30 mm"),
        ({"experiment.samples": 1}, "samples"),
        ({"experiment.k_yy": 0.0}, "k_yy"),
        ({"experiment.force": -1.0}, "force"),
        ({"experiment.k_min": 0.0}, "k_min"),
        ({"experiment.k_min": 200.0}, "k_min"),
        ({"experiment.weights": [1.0, 1.0, 1.0]}, "weights"),
        ({"experiment.weights": [1.0, 1.0, 1.0, -1.0]}, "weights"),
        ({"experiment.weights": "heavy"}, "weights"),
        ({"experiment.wall_y": "high"}, "finite number"),
        ({"experiment.fixed_point_tol": 0.0}, "fixed_point_tol"),
    ],
)
def test_invalid_experiment_raises(change: dict[str, object], match: str) -> None:
    params = base_params()
    params.update(change)
    with pytest.raises(ExperimentConfigError, match=match):
        WallExperiment.from_params(params)


def test_missing_experiment_key_raises(tmp_path: Path) -> None:
    params = base_params()
    del params["experiment.wall_y"]
    with pytest.raises(ExperimentConfigError, match="wall_y"):
        WallExperiment.from_params(params)
    partial = tmp_path / "partial.yaml"
    partial.write_text(
        CONFIG.read_text(encoding="utf-8").replace("      wall_y:", "      wall_height:"), encoding="utf-8"
    )
    with pytest.raises(ExperimentConfigError, match=r"partial\.yaml"):
        WallExperiment.from_params_file(partial)


def test_unreachable_wall_raises(finger: FiveBar, experiment: WallExperiment) -> None:
    far = dataclasses.replace(experiment, wall_y=0.5)
    with pytest.raises(FingerKinematicsError, match="wall experiment at x="):
        run_wall_experiment(finger, far)


def test_too_tight_bounds_raise_with_nearest(finger: FiveBar, experiment: WallExperiment) -> None:
    tight = dataclasses.replace(experiment, k_min=5.0, k_max=6.0)
    with pytest.raises(StiffnessInfeasibleError, match="wall experiment at x=") as info:
        run_wall_experiment(finger, tight)
    assert info.value.residual > 0.0
    assert np.asarray(info.value.nearest).shape == (2, 2)


def test_fixed_point_limit_raises(finger: FiveBar, experiment: WallExperiment) -> None:
    impatient = dataclasses.replace(experiment, fixed_point_max_iter=1)
    with pytest.raises(FixedPointError, match="did not converge"):
        solve_sample(finger, impatient, experiment.x_start)


# ----------------------------------------------------------- entry point


def test_table_prints_every_sample(capsys: pytest.CaptureFixture[str], experiment: WallExperiment) -> None:
    assert stiffness_table.main([str(CONFIG)]) == 0
    out = capsys.readouterr().out
    rows = [
        line
        for line in out.splitlines()
        if line.strip() and line.split()[0].lstrip("-").replace(".", "").isdigit()
    ]
    assert len(rows) == experiment.samples
    first = rows[0].split()
    assert math.isclose(float(first[0]), experiment.x_start * 1e3, abs_tol=0.01)
    assert math.isclose(float(first[1]), experiment.wall_y * 1e3, abs_tol=0.01)
    # realised Kxx, Kxy, Kyy columns equal the request
    assert math.isclose(float(first[15]), 5000.0, abs_tol=0.01)
    assert math.isclose(float(first[17]), 500.0, abs_tol=0.01)
    assert "summary:" in out


def test_table_default_path_and_ros_args(capsys: pytest.CaptureFixture[str]) -> None:
    assert stiffness_table.main(["--ros-args", "-p", "x:=1"]) == 0
    assert "summary:" in capsys.readouterr().out


def test_table_reports_errors(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert stiffness_table.main([str(tmp_path / "none.yaml")]) == 1
    assert "finger-stiffness-table:" in capsys.readouterr().err
