"""The three packages install so that the ROS tools find them.

A plain (non-editable) pip install must leave the ament index marker,
package.xml, the config files and the ``lib/<pkg>/`` executables (first line:
the installing interpreter) under the prefix, exactly where ``ros2 run`` looks
(through ``AMENT_PREFIX_PATH``); ``colcon build`` must produce the same layout
as ``(ros.ament_python)`` packages, so that ``install/setup.bash`` alone is
enough for ``ros2 run``: the environment it makes is what the colcon tests use,
not prefixes passed in by hand.
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from ros2_run import ROS2_RUN_CODE, clean_env, run_until_ready_then_interrupt
from source_tree import copy_sources

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("finger_control", "finger_driver", "finger_sim")
ROS2_RUN_EXECUTABLES = {
    "finger_control": {"compliance_controller"},
    "finger_driver": {"actuator_driver", "ft_sensor"},
    "finger_sim": {"sim", "record", "replay"},
}
PATH_EXECUTABLES = {
    "finger-actuator-driver",
    "finger-ft-sensor",
    "finger-compliance-controller",
    "finger-maps",
    "finger-sim",
    "finger-record",
    "finger-replay",
}


def _console_scripts(pkg: str) -> dict[str, str]:
    """``name -> module:function`` of a package's setup.py, read without running it."""
    tree = ast.parse((REPO / "src" / pkg / "setup.py").read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values, strict=True):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    assert isinstance(value, ast.List)
                    entries = [ast.literal_eval(elt) for elt in value.elts]
                    return {e.split("=")[0].strip(): e.split("=")[1].strip() for e in entries}
    raise AssertionError(f"{pkg}/setup.py declares no console_scripts")


def test_console_scripts_are_the_documented_names() -> None:
    names = set().union(*(_console_scripts(pkg) for pkg in PACKAGES))
    assert names >= PATH_EXECUTABLES
    bare = {"sim", "record", "replay", "actuator_driver", "ft_sensor"}
    assert not names & bare, "bare names collide on PATH"


def test_every_entry_point_resolves_to_a_main() -> None:
    import importlib

    targets = [t for pkg in PACKAGES for t in _console_scripts(pkg).values()]
    for pkg, names in ROS2_RUN_EXECUTABLES.items():
        for name in names:
            text = (REPO / "src" / pkg / "scripts" / name).read_text(encoding="utf-8")
            module = text.split("from ", 1)[1].split(" import", 1)[0]
            targets.append(f"{module}:main")
    for target in targets:
        module_name, func = target.split(":")
        module = importlib.import_module(module_name)
        assert callable(getattr(module, func)), target


def test_every_ros_main_keeps_discovery_on_localhost() -> None:
    """Each node module's main() calls ensure_local_ros_env() before rclpy.init."""
    for pkg in PACKAGES:
        for target in _console_scripts(pkg).values():
            module_name, func = target.split(":")
            path = REPO / "src" / pkg / Path(*module_name.split(".")).with_suffix(".py")
            source = path.read_text(encoding="utf-8")
            if "rclpy" not in source:
                continue
            tree = ast.parse(source)
            mains = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == func]
            assert mains, f"{path} has no {func}()"
            calls = [
                n.func.id if isinstance(n.func, ast.Name) else getattr(n.func, "attr", "")
                for n in ast.walk(mains[0])
                if isinstance(n, ast.Call)
            ]
            if "run_node" in calls or "start_ros" in calls:  # finger_control.ros_spin (checked below)
                continue
            assert "ensure_local_ros_env" in calls, f"{target} does not call ensure_local_ros_env()"
            if "init" in calls:  # else rclpy.init runs later, in a function main() calls
                assert calls.index("ensure_local_ros_env") < calls.index("init"), target


def test_run_node_keeps_discovery_on_localhost_before_init() -> None:
    tree = ast.parse((REPO / "src/finger_control/finger_control/ros_spin.py").read_text(encoding="utf-8"))

    def calls_of(name: str) -> list[str]:
        function = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == name)
        return [
            n.func.id if isinstance(n.func, ast.Name) else getattr(n.func, "attr", "")
            for n in ast.walk(function)
            if isinstance(n, ast.Call)
        ]

    start = calls_of("start_ros")
    assert start.index("ensure_local_ros_env") < start.index("init")
    assert "start_ros" in calls_of("run_node") and "init" not in calls_of("run_node")


def _check_ros_layout(prefix: Path, pkg: str, interpreter: str) -> None:
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / pkg).is_file()
    assert (prefix / "share" / pkg / "package.xml").is_file()
    for name in ROS2_RUN_EXECUTABLES[pkg]:
        exe = prefix / "lib" / pkg / name
        assert exe.is_file(), exe
        assert os.access(exe, os.X_OK), f"{exe} is not executable"
        first_line = exe.read_text(encoding="utf-8").split("\n", 1)[0]
        assert first_line == f"#!{interpreter}", f"{exe} does not start with the installing interpreter"


def _ros2_run_lookup(env: dict[str, str]) -> dict[str, dict[str, Any]]:
    """What ``ros2 run`` finds in ``env``: {pkg: {"prefix": ..., "executables": [...]}}."""
    result = subprocess.run(
        [sys.executable, "-c", ROS2_RUN_CODE, "executables", *PACKAGES],
        env=env, capture_output=True, text=True, check=True,
    )
    found: dict[str, dict[str, Any]] = json.loads(result.stdout)
    return found


@pytest.mark.slow
def test_plain_pip_install_is_visible_to_the_ros_tools(tmp_path: Path) -> None:
    prefix = tmp_path / "prefix"
    cmd = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
           "--disable-pip-version-check", "--prefix", str(prefix)]
    src = copy_sources(tmp_path / "checkout")
    cmd += [str(src / pkg) for pkg in PACKAGES]
    subprocess.run(cmd, check=True, capture_output=True, cwd=tmp_path)
    for pkg in PACKAGES:
        _check_ros_layout(prefix, pkg, sys.executable)
    config = prefix / "share" / "finger_control" / "config"
    assert {p.name for p in config.glob("*.yaml")} == {p.name for p in (REPO / "config").glob("*.yaml")}
    # A pip install has no setup.bash: AMENT_PREFIX_PATH names the prefix (README, pip path).
    found = _ros2_run_lookup(dict(os.environ, AMENT_PREFIX_PATH=str(prefix)))
    for pkg, names in ROS2_RUN_EXECUTABLES.items():
        assert Path(found[pkg]["prefix"]) == prefix
        assert names <= set(found[pkg]["executables"]), (pkg, found[pkg])


def _colcon() -> tuple[str, str]:
    """colcon's command and the interpreter it runs (and builds) with."""
    colcon = Path(sys.executable).parent / "colcon"
    if not colcon.exists():
        which = shutil.which("colcon")
        if which is None:
            pytest.fail("colcon is not installed: requirements.txt pins colcon-common-extensions")
        colcon = Path(which)
    first_line = colcon.read_text(encoding="utf-8").split("\n", 1)[0]
    assert first_line.startswith("#!"), colcon
    return str(colcon), first_line[2:].strip()


def _build_env() -> dict[str, str]:
    """This process's environment without anything that points at other installs."""
    drop = {"PYTHONPATH", "AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "CMAKE_PREFIX_PATH"}
    return {k: v for k, v in os.environ.items() if k not in drop}


@pytest.fixture(scope="module")
def colcon_workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A temporary workspace with ``colcon build`` of this checkout's src/ (build/, install/, log/)."""
    colcon, _ = _colcon()
    ws = tmp_path_factory.mktemp("colcon_ws")
    result = subprocess.run(
        [colcon, "build", "--base-paths", str(REPO / "src")],
        capture_output=True, text=True, cwd=ws, env=_build_env(), check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return ws


def test_colcon_identifies_every_package_as_ament_python(tmp_path: Path) -> None:
    colcon, _ = _colcon()
    result = subprocess.run(
        [colcon, "list", "--base-paths", str(REPO / "src")],
        capture_output=True, text=True, cwd=tmp_path, env=_build_env(), check=True,
    )
    types = {line.split()[0]: line.split()[-1] for line in result.stdout.splitlines() if line.strip()}
    assert types == {pkg: "(ros.ament_python)" for pkg in PACKAGES}, result.stdout + result.stderr


@pytest.mark.slow
def test_colcon_build_produces_the_ros_layout(colcon_workspace: Path) -> None:
    _, interpreter = _colcon()
    for pkg in PACKAGES:
        prefix = colcon_workspace / "install" / pkg
        _check_ros_layout(prefix, pkg, interpreter)
        # colcon-ros installs the hook that puts the prefix on AMENT_PREFIX_PATH
        assert (prefix / "share" / pkg / "hook" / "ament_prefix_path.dsv").is_file()


def _in_fresh_bash(script: str) -> tuple[list[str], dict[str, str]]:
    """Command and environment of ``bash -c '. install/setup.bash && <script>'`` (run it in the
    workspace) started clean: no venv on PATH, no AMENT_PREFIX_PATH, no PYTHONPATH. The ROS
    tools' Python (the one with ament_index_python) is given to the script as $ROS_TOOLS_PYTHON."""
    env = clean_env(ROS_TOOLS_PYTHON=sys.executable, ROS2_RUN_CODE=ROS2_RUN_CODE)
    return ["bash", "--noprofile", "--norc", "-c", f". install/setup.bash && {script}"], env


@pytest.mark.slow
def test_setup_bash_alone_lets_ros2_run_find_every_executable(colcon_workspace: Path) -> None:
    cmd, env = _in_fresh_bash(
        'printf "%s\\n" "$AMENT_PREFIX_PATH" && '
        '"$ROS_TOOLS_PYTHON" -c "$ROS2_RUN_CODE" executables finger_control finger_driver finger_sim',
    )
    result = subprocess.run(cmd, env=env, cwd=colcon_workspace, capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    ament_prefix_path, lookup = result.stdout.splitlines()[-2:]
    install = colcon_workspace / "install"
    assert {Path(p) for p in ament_prefix_path.split(os.pathsep)} == {install / pkg for pkg in PACKAGES}
    found = json.loads(lookup)
    for pkg, names in ROS2_RUN_EXECUTABLES.items():
        assert Path(found[pkg]["prefix"]) == install / pkg
        assert names <= set(found[pkg]["executables"]), (pkg, found[pkg])


@pytest.mark.slow
@pytest.mark.ros
def test_controller_runs_through_setup_bash_and_stops_on_sigint(colcon_workspace: Path) -> None:
    """``ros2 run finger_control compliance_controller`` with the installed params files,
    resolved through the ament index that setup.bash sets up, and a foreign python on PATH."""
    cmd, env = _in_fresh_bash(
        'exe=$("$ROS_TOOLS_PYTHON" -c "$ROS2_RUN_CODE" resolve finger_control compliance_controller) && '
        'share=$("$ROS_TOOLS_PYTHON" -c "$ROS2_RUN_CODE" share finger_control) && '
        'exec "$exe" --ros-args --params-file "$share/config/finger.yaml" '
        '--params-file "$share/config/controller.yaml"',
    )
    run = run_until_ready_then_interrupt(cmd, env, "compliance controller ready", cwd=colcon_workspace)
    assert run.ready, run.output
    assert run.returncode == 0, run.output
    assert "Traceback" not in run.output, run.output


@pytest.mark.slow
def test_colcon_symlink_install_writes_launchers_and_keeps_the_sources(tmp_path: Path) -> None:
    """Under --symlink-install the data files are links into the source, except the lib/<pkg>/
    launchers: those become files with colcon's interpreter, and the sources keep their line."""
    colcon, interpreter = _colcon()
    result = subprocess.run(
        [colcon, "build", "--symlink-install", "--base-paths", str(REPO / "src")],
        capture_output=True, text=True, cwd=tmp_path, env=_build_env(), check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    for pkg in PACKAGES:
        prefix = tmp_path / "install" / pkg
        _check_ros_layout(prefix, pkg, interpreter)
        assert (prefix / "share" / pkg / "package.xml").is_symlink()
        for name in ROS2_RUN_EXECUTABLES[pkg]:
            assert not (prefix / "lib" / pkg / name).is_symlink()
            source = REPO / "src" / pkg / "scripts" / name
            assert source.read_text(encoding="utf-8").startswith("#!/usr/bin/env python3\n"), source
    config = tmp_path / "install" / "finger_control" / "share" / "finger_control" / "config"
    assert (config / "controller.yaml").resolve() == (REPO / "config" / "controller.yaml").resolve()
