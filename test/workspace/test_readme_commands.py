"""The README's commands are the real ones (issue 13).

* *The main job / By hand*: the block is what ``finger-stack --print-commands`` prints for
  the defaults (from the checkout, ``--config-dir config``, ``ROS_DOMAIN_ID=42``), and every
  ``ros2 run ... -p name:=value`` line, started for real, ends up with that value (a ``-p``
  applies over the node's own section of the params files);
* *The simulator*: the fault table lists every fault with exactly the arguments it takes.
"""

from __future__ import annotations

import argparse
import itertools
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
README = (REPO / "README.md").read_text(encoding="utf-8")
#: ``ros2 run <pkg> <exe>`` -> the module its lib/<pkg>/<exe> runs (see src/*/setup.cfg).
MODULES = {
    ("finger_sim", "sim"): "finger_sim.sim_node",
    ("finger_sim", "record"): "finger_sim.bags.recorder_node",
    ("finger_sim", "replay"): "finger_sim.bags.replay_node",
    ("finger_driver", "actuator_driver"): "finger_driver.actuator_driver_node",
    ("finger_driver", "ft_sensor"): "finger_driver.ft_sensor_node",
    ("finger_driver", "control_stack"): "finger_driver.control_stack",
    ("finger_control", "compliance_controller"): "finger_control.compliance_controller_node",
}
NODE_OF = {
    "sim": "sim",
    "record": "record",
    "replay": "replay",
    "actuator_driver": "actuator_driver",
    "ft_sensor": "ft_sensor",
    "compliance_controller": "compliance_controller",
}


def _section(title: str) -> str:
    start = README.index(title)
    nxt = re.search(r"^#{2,3} ", README[start + len(title) :], flags=re.MULTILINE)
    return README[start : start + len(title) + (nxt.start() if nxt else len(README))]


def _blocks(text: str) -> list[str]:
    return re.findall(r"^```sh\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)


BY_HAND = _section("### By hand")


def test_the_by_hand_block_is_what_print_commands_prints(monkeypatch: pytest.MonkeyPatch) -> None:
    from finger_sim.stack import BY_HAND_OUTPUT, build_options, by_hand_commands

    monkeypatch.chdir(REPO)
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    args = argparse.Namespace(
        config_dir=Path("config"),
        duration=None,
        cycle_rate=None,
        output=BY_HAND_OUTPUT,
        scheme="joint_based",
        no_preload_correction=False,
        no_record=False,
        separate_processes=False,
        lockstep=False,
        hub_port=0,
        realtime_priority=None,
        sim_fault=[],
    )
    printed = "\n".join(by_hand_commands(build_options(args))).splitlines()
    block = _blocks(BY_HAND)[0].rstrip("\n").splitlines()
    py = [i for i, line in enumerate(printed) if line.startswith("export PY=")]
    assert len(py) == 1 and block[py[0]] == "export PY=.venv/bin/python"
    del printed[py[0]], block[py[0]]
    assert block == printed


def _ros2_run_lines() -> list[str]:
    return [line for line in _blocks(BY_HAND)[1].splitlines() if line.startswith("ros2 run ")]


def test_every_node_has_a_ros2_run_line() -> None:
    started = {tuple(shlex.split(line)[2:4]) for line in _ros2_run_lines()}
    assert started == set(MODULES)


def _overrides(argv: list[str]) -> dict[str, Any]:
    values = {}
    for flag, text in itertools.pairwise(argv):
        if flag == "-p":
            name, _, raw = text.partition(":=")
            values[name] = yaml.safe_load(raw)
    return values


# Lines whose overrides are read back from the running node. control_stack (autostart)
# and sim need each other and the hub port, replay needs a bag: the stack tests run those.
READ_BACK = [
    line
    for line in _ros2_run_lines()
    if " -p " in line and shlex.split(line)[3] in NODE_OF and shlex.split(line)[3] != "replay"
]


def test_there_are_override_lines_to_check() -> None:
    names = {shlex.split(line)[3] for line in READ_BACK}
    assert {"actuator_driver", "compliance_controller", "record"} <= names
    assert any("bus_kwargs:=\"''\"" in line and "interface:=socketcan" in line for line in READ_BACK)


@pytest.mark.ros
@pytest.mark.parametrize(
    "line", READ_BACK, ids=lambda line: " ".join(shlex.split(line)[3:4] + shlex.split(line)[-1:])
)
def test_a_readme_override_is_the_running_nodes_value(line: str, tmp_path: Path, ros_context: Any) -> None:
    from rclpy.node import Node
    from rclpy.parameter import parameter_value_to_python
    from rclpy.parameter_client import AsyncParameterClient

    config = Path(sys.prefix) / "share" / "finger_control" / "config"
    if not (config / "driver.yaml").is_file():
        pytest.skip("the config files are not installed in this venv (make install)")
    argv = shlex.split(line.replace("$CONFIG", str(config)))
    pkg, exe = argv[2], argv[3]
    wanted = _overrides(argv)
    proc = subprocess.Popen(
        [sys.executable, "-m", MODULES[(pkg, exe)], *argv[4:]],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    node = Node("readme_override_check", context=ros_context)
    try:
        client = AsyncParameterClient(node, NODE_OF[exe])
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=ros_context)
        executor.add_node(node)
        deadline = time.monotonic() + 60.0
        while not client.services_are_ready() and time.monotonic() < deadline and proc.poll() is None:
            executor.spin_once(timeout_sec=0.1)
        assert client.services_are_ready(), f"{exe} did not come up: {proc.poll()}"
        # Asked again after 5 s without an answer: right after discovery a response can be
        # lost (the reply's reader not yet matched on a loaded machine), not the node's value.
        result = None
        while result is None and time.monotonic() < deadline:
            future = client.get_parameters(list(wanted))
            ask_until = min(deadline, time.monotonic() + 5.0)
            while not future.done() and time.monotonic() < ask_until:
                executor.spin_once(timeout_sec=0.1)
            result = future.result() if future.done() else None
        assert result is not None, f"{exe} never answered get_parameters"
        got = [parameter_value_to_python(v) for v in result.values]
        executor.remove_node(node)
    finally:
        node.destroy_node()
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=30.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
    assert dict(zip(wanted, got, strict=True)) == wanted, out
    assert "Traceback" not in out


def test_the_fault_table_lists_every_fault_with_its_arguments() -> None:
    from finger_sim.faults import FaultKind, _keys

    section = _section("## The simulator (`finger_sim`)")
    rows = re.findall(r"^\| `(\w+)` \| ([^|]*) \|", section, flags=re.MULTILINE)
    table = {name: tuple(re.findall(r"`(\w+)`", args)) for name, args in rows}
    assert table == {kind.value: _keys(kind) for kind in FaultKind}
