"""finger-stack: the whole stack on the simulator, as separate processes.

The run test starts the real executables for a few seconds and checks that
every one of them came up, exchanged data over the CAN hub and ROS, and
stopped cleanly on SIGINT, and that the bag holds the loop's traffic. It says
nothing about timing or force tracking (that is the benchmark's job).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from finger_sim.bags.series import read_series
from finger_sim.stack import StackOptions, free_port, main, stack_params


def _options(tmp_path: Path, config_dir: Path, **changes: object) -> StackOptions:
    base = {
        "duration": 6.0, "output": tmp_path / "run", "config_dir": config_dir, "cycle_rate": 500.0,
        "scheme": "joint_based", "preload_correction": True, "record": True, "domain_id": 0,
    }
    base.update(changes)
    return StackOptions(**base)  # type: ignore[arg-type]


def test_stack_params_point_every_node_at_one_hub(tmp_path: Path, config_dir: Path) -> None:
    port = free_port()
    params = stack_params(_options(tmp_path, config_dir, scheme="operational"), port)
    sim = params["sim"]["ros__parameters"]  # type: ignore[index]
    assert sim["transport"] == "hub" and sim["hub"] == {"host": "127.0.0.1", "port": port}
    for node in ("actuator_driver", "ft_sensor"):
        kwargs = yaml.safe_load(params[node]["ros__parameters"]["bus_kwargs"])  # type: ignore[index]
        assert kwargs == {"host": "127.0.0.1", "port": port}
    assert params["actuator_driver"]["ros__parameters"]["autostart"] is True  # type: ignore[index]
    ctl = params["compliance_controller"]["ros__parameters"]  # type: ignore[index]
    assert ctl["scheme"] == "operational" and ctl["preload_correction"] is True
    assert params["record"]["ros__parameters"]["output"] == str(tmp_path / "run" / "bag")  # type: ignore[index]


@pytest.mark.slow
@pytest.mark.ros
def test_the_stack_runs_and_stops_cleanly(
    tmp_path: Path, config_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code = main(["--duration", "6", "--output", str(out), "--config-dir", str(config_dir)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    for name in ("sim", "actuator_driver", "ft_sensor", "compliance_controller", "record"):
        assert f"{name} exited with 0" in printed
    series = read_series(out / "bag")
    assert not series.torques.empty, "the controller commanded the driver"
    assert not series.force.empty, "the F/T reader published"
    assert not series.sim_tip.empty, "the simulator published ground truth"
    assert (out / "figures" / "contact_force.png").is_file()
