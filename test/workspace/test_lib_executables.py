"""The ``lib/<pkg>/`` executables run with the interpreter that installed them, whatever PATH holds.

``ros2 run`` executes ``<prefix>/lib/<pkg>/<exe>`` directly, so its first line
picks the Python. With ``#!/usr/bin/env python3`` any other Python first on PATH
(e.g. the one the ROS tools run in) died with ``ModuleNotFoundError: No module
named 'finger_control'``; src/setup_lib_executables.py now writes the installing
interpreter there, as pip's console scripts and colcon do.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import sysconfig
from pathlib import Path
from types import ModuleType

import pytest
import setuptools  # noqa: F401  (before the helper: setuptools provides its distutils)

sys.path.insert(0, str(Path(__file__).resolve().parent))

from ros2_run import FOREIGN_PATH, clean_env, run_until_ready_then_interrupt
from source_tree import copy_sources

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("finger_control", "finger_driver", "finger_sim")
ROS2_RUN_EXECUTABLES = {
    "finger_control": ("compliance_controller",),
    "finger_driver": ("actuator_driver", "ft_sensor"),
    "finger_sim": ("sim", "record", "replay"),
}
CONTROLLER_READY = "compliance controller ready"


def _helper() -> ModuleType:
    path = REPO / "src" / "setup_lib_executables.py"
    spec = importlib.util.spec_from_file_location("setup_lib_executables", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _first_lines(path: Path, n: int) -> str:
    return "".join(path.read_text(encoding="utf-8").splitlines(keepends=True)[:n])


def test_shebang_names_the_interpreter() -> None:
    assert _helper().shebang("/opt/venv/bin/python") == "#!/opt/venv/bin/python\n"


@pytest.mark.parametrize("where", ["dir with space", "d" * 130])
def test_shebang_through_sh_runs_that_interpreter(tmp_path: Path, where: str) -> None:
    """A path the kernel cannot take on a "#!" line (whitespace, > 127 bytes) goes through /bin/sh."""
    folder = tmp_path / where
    folder.mkdir()
    python = folder / "python"
    python.symlink_to(sys.executable)
    header = _helper().shebang(str(python))
    assert header.startswith("#!/bin/sh\n")
    script = tmp_path / "script"
    script.write_text(header + "import sys\nprint(sys.argv[1:])\n", encoding="utf-8")
    script.chmod(0o755)
    result = subprocess.run([str(script), "a b", "c"], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "['a b', 'c']"


def test_a_symlinked_launcher_becomes_a_file_and_its_source_stays(tmp_path: Path) -> None:
    source = tmp_path / "source"
    source.write_text("#!/usr/bin/env python3\nprint('hi')\n", encoding="utf-8")
    installed = tmp_path / "lib" / "pkg" / "exe"
    installed.parent.mkdir(parents=True)
    installed.symlink_to(source)
    assert _helper().write_with_interpreter(installed, "/x/bin/python")
    assert not installed.is_symlink()
    assert installed.read_text(encoding="utf-8") == "#!/x/bin/python\nprint('hi')\n"
    assert os.access(installed, os.X_OK)
    assert source.read_text(encoding="utf-8") == "#!/usr/bin/env python3\nprint('hi')\n"


def test_a_file_without_python_shebang_is_left_alone(tmp_path: Path) -> None:
    path = tmp_path / "run.sh"
    path.write_text("#!/bin/sh\necho hi\n", encoding="utf-8")
    assert not _helper().write_with_interpreter(path, "/x/bin/python")
    assert path.read_text(encoding="utf-8") == "#!/bin/sh\necho hi\n"


def test_a_foreign_python_comes_first_on_the_test_path() -> None:
    """The premise of the run below: with FOREIGN_PATH, `env python3` cannot import the project
    (an env shebang would die), so a node that starts proves its own first line."""
    result = subprocess.run(
        ["/usr/bin/env", "python3", "-c", "import finger_control"],
        env=clean_env(), capture_output=True, text=True, check=False,
    )
    assert result.returncode != 0
    assert "ModuleNotFoundError" in result.stderr
    assert not any(p.startswith(sys.prefix) for p in FOREIGN_PATH.split(os.pathsep))


def _fresh_venv_with_the_packages(root: Path) -> Path:
    """A new venv (no network: the pinned dependencies come from this venv through a .pth
    line, after the new venv's own site-packages) with the three packages pip-installed
    by its own interpreter, as `make install` does. Returns the venv's python."""
    src = copy_sources(root / "checkout")
    venv = root / "fresh"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)],
                   check=True, capture_output=True)
    python = venv / "bin" / "python"
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True,
    ).stdout.strip()
    dev_site = sysconfig.get_paths()["purelib"]
    Path(site, "dev_venv_dependencies.pth").write_text(dev_site + "\n", encoding="utf-8")
    cmd = [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--no-deps",
           "--no-build-isolation", "--ignore-installed", *(str(src / pkg) for pkg in PACKAGES)]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    subprocess.run(cmd, check=True, capture_output=True, cwd=root, env=env)
    return python


@pytest.mark.slow
@pytest.mark.ros
def test_fresh_venv_executable_runs_with_a_foreign_python_first_on_path(tmp_path: Path) -> None:
    python = _fresh_venv_with_the_packages(tmp_path)
    prefix = python.parent.parent
    expected = _helper().shebang(str(python))
    for pkg, names in ROS2_RUN_EXECUTABLES.items():
        for name in names:
            exe = prefix / "lib" / pkg / name
            assert _first_lines(exe, expected.count("\n")) == expected, exe
    config = prefix / "share" / "finger_control" / "config"
    # The ROS wheels find their shared libraries through LD_LIBRARY_PATH, which their
    # bootstrapper set for this (the dev venv's) process; the new venv has no such hook.
    env = clean_env(
        LD_LIBRARY_PATH=os.environ.get("LD_LIBRARY_PATH", ""),
        _ROS_WHEELS_BOOTSTRAP_COMPLETE=os.environ.get("_ROS_WHEELS_BOOTSTRAP_COMPLETE", ""),
    )
    cmd = [str(prefix / "lib" / "finger_control" / "compliance_controller"), "--ros-args",
           "--params-file", str(config / "finger.yaml"), "--params-file", str(config / "controller.yaml")]
    run = run_until_ready_then_interrupt(cmd, env, CONTROLLER_READY, cwd=tmp_path)
    assert "ModuleNotFoundError" not in run.output
    assert run.ready, run.output
    assert run.returncode == 0, run.output
