"""finger-experiment --quick end to end: lock-step runs of the stack, the table, the figures."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from finger_sim.experiment import main


@pytest.mark.slow
@pytest.mark.ros
def test_quick_experiment_writes_the_table_figures_and_measures_the_stack(
    tmp_path: Path, config_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "experiment"
    code = main(["--quick", "--output", str(out), "--config-dir", str(config_dir)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    table = (out / "results.md").read_text(encoding="utf-8")
    assert "| joint-based, with T_phi.H (Fig 7) | 20 | +x |" in table and "operational" in table
    assert table in printed  # the table is printed too
    for name in ("fig7_force_th.png", "force_operational.png", "fig8_preload_term.png", "fig9_position.png"):
        assert (out / name).stat().st_size > 1000, name
    results = json.loads((out / "results.json").read_text(encoding="utf-8"))
    slides = results["slides"]
    assert {(s["case"], s["direction"]) for s in slides} == {
        ("joint", 1), ("joint", -1), ("operational", 1), ("operational", -1)
    }
    for s in slides:
        assert abs(s["force"]["mean"]) < 1.5  # [N] it pressed about 3 N along the slide
        assert s["force"]["samples"] > 100
        assert s["x_error"]["rms"] < 1e-3  # [m] position along x followed
    (k,) = results["stiffness"]
    assert k["pose"] == "wall"
    # along the wall the probes see the 5000 N/m of K_xx (within 10 %)
    assert abs(k["measured"][0][0] - 5000.0) < 500.0
    assert abs(k["measured"][0][0] - k["reported"][0][0]) < 0.1 * k["reported"][0][0]


def test_a_run_cut_by_the_wall_bound_is_run_once_more(
    tmp_path: Path, config_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A stack run the wall-time bound ended (a stack that hung at start-up, a crawling
    simulated clock) has no whole task in its bag: ``run_checked`` runs it again."""
    import argparse

    from finger_sim import experiment

    setup = experiment.build_setup(argparse.Namespace(config_dir=config_dir, output=tmp_path, quick=True))
    runs: list[str] = []

    def cut_short(options: experiment.StackOptions) -> int:
        runs.append(options.output.name)
        options.output.mkdir(parents=True)
        verdict = "ok\n" if len(runs) > 1 else (
            "FAILED: the simulated time reached 0.00 s of 7.30 s within the 60.0 s wall-time bound\n"
        )
        (options.output / "verdict.txt").write_text(verdict, encoding="utf-8")
        return 0 if len(runs) > 1 else 1

    monkeypatch.setattr(experiment, "run_stack", cut_short)

    def attempt(name: str) -> Path:
        return experiment.run_once(setup, name, experiment.CASES[0], setup.task(), end=7.3)

    bag = experiment.run_checked(setup, "joint_probe_wall", attempt)
    assert runs == ["joint_probe_wall", "joint_probe_wall_retry1"]
    assert bag == tmp_path / "joint_probe_wall_retry1" / "bag"
