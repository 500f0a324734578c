"""Configuration errors end every node with ONE line and exit status 2 (issue 13).

The real executables (``python -m`` of what ``ros2 run`` starts) are given bad input: a
wrong type, a value out of range, a typo'd name under the node's section, a wrong-typed
value in a later file that an earlier one had set, a missing or malformed params file, an
interface python-can does not know, a bus that cannot be opened with ``autostart``. Each
must exit 2, print exactly one line of its own naming the parameter, the value and where it
came from, and no traceback.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from finger_sim.stack import free_port

sys.path.insert(0, str(Path(__file__).resolve().parent))

from ros2_run import run_until_ready_then_interrupt

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config"


def _files(*names: str) -> list[str]:
    argv = []
    for name in names:
        argv += ["--params-file", str(CONFIG / name)]
    return argv


DRIVER = _files("finger.yaml", "hardware.yaml", "driver.yaml")
CONTROLLER = _files("finger.yaml", "controller.yaml")
STACK = _files("finger.yaml", "hardware.yaml", "driver.yaml", "controller.yaml")
SIM = [*_files("finger.yaml", "hardware.yaml", "sim.yaml"), "-p", "transport:=virtual"]
RECORDER = _files("recorder.yaml")

NODES = {
    "actuator_driver": ("finger_driver.actuator_driver_node", DRIVER, []),
    "ft_sensor": ("finger_driver.ft_sensor_node", DRIVER, []),
    "compliance_controller": ("finger_control.compliance_controller_node", CONTROLLER, []),
    "sim": ("finger_sim.sim_node", SIM, []),
    "finger-record": ("finger_sim.bags.recorder_node", RECORDER, []),
    "finger-replay": ("finger_sim.bags.replay_node", RECORDER, []),
    "control_stack": ("finger_driver.control_stack", STACK, ["--realtime-priority", "0"]),
}


def _yaml(tmp_path: Path, text: str, name: str = "extra.yaml") -> str:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return str(path)


def _run(label: str, extra: list[str], cwd: Path) -> tuple[int, str]:
    module, files, options = NODES[label]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.run(
        [sys.executable, "-m", module, *options, "--ros-args", *files, *extra],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=90.0,
        check=False,
    )
    return proc.returncode, proc.stdout + proc.stderr


def _section(node: str, body: str) -> str:
    return f"{node}:\n  ros__parameters:\n" + "".join(f"    {line}\n" for line in body.splitlines())


# (label, extra arguments (a callable of tmp_path gives them), words the one line must hold)
CASES = [
    (
        "actuator_driver",
        ["-p", "command_timeout:=abc"],
        ["command_timeout = 'abc'", "command line", "a number"],
    ),
    (
        "actuator_driver",
        ["-p", "command_timeout:=100.0"],
        ["command_timeout = 100.0", "out of range", "[0.001, 10]"],
    ),
    (
        "actuator_driver",
        lambda t: ["--params-file", _yaml(t, _section("actuator_driver", "comand_timeout: 0.1"))],
        ["comand_timeout", "extra.yaml, section actuator_driver", "unknown", "did you mean command_timeout?"],
    ),
    (
        "actuator_driver",
        lambda t: ["--params-file", _yaml(t, _section("actuator_driver", 'command_timeout: "x"'))],
        ["command_timeout = 'x'", "extra.yaml", "a number"],
    ),
    ("actuator_driver", ["-p", "interface:=sockcan"], ["interface = 'sockcan'", "socketcan", "command line"]),
    (
        "actuator_driver",
        lambda t: ["-p", "autostart:=true", "-p", f"bus_kwargs:=host=127.0.0.1,port={free_port()}"],
        ["cannot be opened", "127.0.0.1"],
    ),
    (
        "actuator_driver",
        lambda t: ["--params-file", str(t / "none.yaml")],
        ["cannot read params file", "none.yaml"],
    ),
    ("actuator_driver", lambda t: ["--params-file", _yaml(t, "a: [1\n")], ["extra.yaml", "not valid YAML"]),
    ("actuator_driver", ["-p", "bus_kwargs:="], ["bus_kwargs:=", "empty value", "bus_kwargs:=''"]),
    ("ft_sensor", ["-p", "ft_sensor:stale_timout:=0.1"], ["stale_timout", "did you mean stale_timeout?"]),
    ("ft_sensor", ["-p", "cutoff:=fast"], ["cutoff = 'fast'", "a number"]),
    (
        "compliance_controller",
        lambda t: ["--params-file", _yaml(t, _section("compliance_controller", "stifness:\n  k_yy: 800.0"))],
        ["stifness.k_yy = 800.0", "section compliance_controller", "did you mean stiffness.k_yy?"],
    ),
    ("compliance_controller", ["-p", "stiffness.k_yy:=-5.0"], ["stiffness.k_yy = -5.0", "out of range"]),
    (
        "compliance_controller",
        ["-p", "stiffness.matrix:=[5000.0, 0.0]"],
        ["stiffness.matrix", "three finite numbers", "command line"],
    ),
    ("compliance_controller", ["-p", "scheme:=impedance"], ["scheme", "'impedance'", "command line"]),
    (
        "sim",
        lambda t: ["--params-file", _yaml(t, _section("sim", "hub:\n  prot: 5"))],
        ["hub.prot = 5", "section sim", "did you mean hub.port?"],
    ),
    ("sim", ["-p", "faults:=['bogus actuator=1']"], ["faults", "bogus", "command line"]),
    ("sim", ["-p", "publish_rate:=fast"], ["publish_rate = 'fast'", "a number"]),
    ("finger-record", ["-p", "record:outptu:=x"], ["outptu", "did you mean output?"]),
    ("finger-record", ["-p", "chunk_size:=big"], ["chunk_size = 'big'", "an integer"]),
    ("finger-replay", ["-p", "rate:=fast"], ["rate = 'fast'", "a number"]),
    ("finger-replay", ["-p", "replay:bagg:=x"], ["bagg", "did you mean bag?"]),
    (
        "control_stack",
        lambda t: ["--params-file", _yaml(t, _section("compliance_controller", "command_timeout: 0.1"))],
        ["command_timeout", "section compliance_controller", "unknown parameter of compliance_controller"],
    ),
    ("control_stack", ["-p", "actuator_driver:ramp_time:=slow"], ["ramp_time = 'slow'", "a number"]),
    ("control_stack", ["-p", "comand_timeout:=0.1"], ["comand_timeout", "did you mean command_timeout?"]),
    (
        "control_stack",
        lambda t: [
            "-p",
            "actuator_driver:autostart:=true",
            "-p",
            f"actuator_driver:bus_kwargs:=host=127.0.0.1,port={free_port()}",
        ],
        ["cannot be opened", "127.0.0.1"],
    ),
]


@pytest.mark.parametrize(("label", "extra", "words"), CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_a_bad_configuration_gives_one_line_and_exit_2(
    label: str, extra: object, words: list[str], tmp_path: Path
) -> None:
    args = extra(tmp_path) if callable(extra) else list(extra)  # type: ignore[operator]
    code, output = _run(label, args, tmp_path)
    assert code == 2, output
    assert "Traceback" not in output, output
    assert "FATAL" not in output, output  # rclpy's EventsExecutor logs a callback's exception so
    ours = [line for line in output.splitlines() if line.startswith(f"{label}: ")]
    assert len(ours) == 1, output
    for word in words:
        assert word in ours[0], ours[0]


def test_an_integer_is_accepted_for_a_double(tmp_path: Path) -> None:
    """``800`` for a double (stiffness.k_yy), as rclpy alone would refuse it: the node comes up."""
    module, files, _ = NODES["compliance_controller"]
    run = run_until_ready_then_interrupt(
        [sys.executable, "-m", module, "--ros-args", *files, "-p", "stiffness.k_yy:=800"],
        dict(os.environ),
        "compliance controller ready",
        cwd=tmp_path,
    )
    assert run.ready and "K = (5000.0, 0.0, 800.0) N/m" in run.output, run.output
