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
