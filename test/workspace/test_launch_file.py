"""finger_sim/launch/finger.launch.py: parsed with ast (``launch`` is not installable here).

Checked: every Node it names is an installed ``ros2 run`` executable (a script under
src/<package>/scripts, which setup.py installs into lib/<package>), every params file it names
is one of finger-stack's and exists in config/ (installed as share/finger_control/config),
the layout and lock-step arguments exist, and setup.py installs the file under
share/finger_sim/launch.
"""

from __future__ import annotations

import ast
from pathlib import Path

from finger_sim import stack

REPO = Path(__file__).resolve().parents[2]
LAUNCH = REPO / "src" / "finger_sim" / "launch" / "finger.launch.py"


def _tree() -> ast.Module:
    return ast.parse(LAUNCH.read_text(encoding="utf-8"), filename=str(LAUNCH))


def _calls(name: str) -> list[ast.Call]:
    return [
        node for node in ast.walk(_tree())
        if isinstance(node, ast.Call)
        and ((isinstance(node.func, ast.Name) and node.func.id == name)
             or (isinstance(node.func, ast.Attribute) and node.func.attr == name))
    ]


def _keyword(call: ast.Call, key: str) -> object:
    for kw in call.keywords:
        if kw.arg == key:
            return ast.literal_eval(kw.value)
    raise AssertionError(f"{ast.unparse(call)} has no literal {key}=")


def test_every_node_is_an_installed_executable() -> None:
    nodes = {(_keyword(c, "package"), _keyword(c, "executable")) for c in _calls("Node")}
    assert nodes == {
        ("finger_sim", "record"), ("finger_sim", "sim"), ("finger_driver", "control_stack"),
        ("finger_driver", "actuator_driver"), ("finger_driver", "ft_sensor"),
        ("finger_control", "compliance_controller"),
    }
    for package, executable in nodes:
        assert (REPO / "src" / str(package) / "scripts" / str(executable)).is_file(), (package, executable)


def test_params_files_are_finger_stacks_and_exist() -> None:
    (assign,) = [
        node for node in _tree().body
        if isinstance(node, ast.Assign)
        and any(isinstance(t, ast.Name) and t.id == "CONFIG_FILES" for t in node.targets)
    ]
    files = ast.literal_eval(assign.value)
    assert tuple(files) == stack.CONFIG_FILES
    for name in files:
        assert (REPO / "config" / name).is_file(), name
        assert (REPO / "src" / "finger_control" / "config" / name).is_file(), name  # installed from here


def test_layout_and_lockstep_arguments() -> None:
    declared = _calls("DeclareLaunchArgument")
    arguments = {ast.literal_eval(c.args[0]) for c in declared if c.args}
    assert {"layout", "lockstep", "scheme", "preload_correction", "hub_port"} <= arguments
    (layout,) = [c for c in declared if c.args and ast.literal_eval(c.args[0]) == "layout"]
    assert _keyword(layout, "choices") == list(stack.LAYOUTS)
    names = {n.name for n in _tree().body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in names


def test_setup_installs_the_launch_file() -> None:
    setup = (REPO / "src" / "finger_sim" / "setup.py").read_text(encoding="utf-8")
    assert '"share/" + package_name + "/launch"' in setup and 'glob("launch/*.launch.py")' in setup
    assert LAUNCH.name.endswith(".launch.py")
