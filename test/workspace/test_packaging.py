"""The three packages install so that the ROS tools find them.

A plain (non-editable) pip install must leave the ament index marker,
package.xml, the config files and the ``lib/<pkg>/`` executables under the
prefix, exactly where ``ros2 run`` looks (through ``AMENT_PREFIX_PATH``);
``colcon build`` must produce the same layout.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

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
            if "run_node" in calls:  # finger_control.ros_spin.run_node does it (checked below)
                continue
            assert "ensure_local_ros_env" in calls, f"{target} does not call ensure_local_ros_env()"
            assert calls.index("ensure_local_ros_env") < calls.index("init"), target


def test_run_node_keeps_discovery_on_localhost_before_init() -> None:
    tree = ast.parse((REPO / "src/finger_control/finger_control/ros_spin.py").read_text(encoding="utf-8"))
    run = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "run_node")
    calls = [
        n.func.id if isinstance(n.func, ast.Name) else getattr(n.func, "attr", "")
        for n in ast.walk(run)
        if isinstance(n, ast.Call)
    ]
    assert calls.index("ensure_local_ros_env") < calls.index("init")


def _check_ros_layout(prefix: Path, pkg: str) -> None:
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / pkg).is_file()
    assert (prefix / "share" / pkg / "package.xml").is_file()
    for name in ROS2_RUN_EXECUTABLES[pkg]:
        exe = prefix / "lib" / pkg / name
        assert exe.is_file(), exe
        assert os.access(exe, os.X_OK), f"{exe} is not executable"


def _ros2_run_lookup(prefixes: list[Path]) -> dict[str, list[str]]:
    """What ``ros2 run`` would find: packages via the ament index, executables in lib/<pkg>."""
    code = (
        "import json, os\n"
        "from ament_index_python.packages import get_package_prefix\n"
        "out = {}\n"
        f"for pkg in {list(PACKAGES)!r}:\n"
        "    lib = os.path.join(get_package_prefix(pkg), 'lib', pkg)\n"
        "    out[pkg] = sorted(f for f in os.listdir(lib) if os.access(os.path.join(lib, f), os.X_OK))\n"
        "print(json.dumps(out))\n"
    )
    env = dict(os.environ, AMENT_PREFIX_PATH=os.pathsep.join(str(p) for p in prefixes))
    result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    import json

    found: dict[str, list[str]] = json.loads(result.stdout)
    return found


@pytest.mark.slow
def test_plain_pip_install_is_visible_to_the_ros_tools(tmp_path: Path) -> None:
    prefix = tmp_path / "prefix"
    cmd = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
           "--disable-pip-version-check", "--prefix", str(prefix)]
    cmd += [str(REPO / "src" / pkg) for pkg in PACKAGES]
    subprocess.run(cmd, check=True, capture_output=True, cwd=tmp_path)
    for pkg in PACKAGES:
        _check_ros_layout(prefix, pkg)
    config = prefix / "share" / "finger_control" / "config"
    assert {p.name for p in config.glob("*.yaml")} >= {"finger.yaml", "hardware.yaml"}
    found = _ros2_run_lookup([prefix])
    for pkg, names in ROS2_RUN_EXECUTABLES.items():
        assert names <= set(found[pkg]), (pkg, found[pkg])


@pytest.mark.slow
def test_colcon_build_produces_the_ros_layout(tmp_path: Path) -> None:
    colcon = Path(sys.executable).parent / "colcon"
    if not colcon.exists() and shutil.which("colcon") is None:
        pytest.fail("colcon is not installed: requirements.txt pins colcon-common-extensions")
    exe = str(colcon) if colcon.exists() else "colcon"
    subprocess.run(
        [exe, "build", "--base-paths", str(REPO / "src"), "--build-base", str(tmp_path / "build"),
         "--install-base", str(tmp_path / "install")],
        check=True, capture_output=True, cwd=tmp_path,
    )
    prefixes = []
    for pkg in PACKAGES:
        prefix = tmp_path / "install" / pkg
        _check_ros_layout(prefix, pkg)
        prefixes.append(prefix)
    found = _ros2_run_lookup(prefixes)
    for pkg, names in ROS2_RUN_EXECUTABLES.items():
        assert names <= set(found[pkg]), (pkg, found[pkg])
