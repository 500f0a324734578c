"""Every package.xml is a manifest colcon and rosdep accept, with resolvable dependencies.

colcon (colcon-ros) and rosdep read package.xml with catkin_pkg; a manifest it
rejects (e.g. the former ``finger@localhost`` maintainer address) makes colcon
treat the package as plain ``(python)``: no ament environment hook, no
``AMENT_PREFIX_PATH``, and ``ros2 run`` finds nothing. So each manifest must
parse without a single warning.

Each dependency must be one ``rosdep install --from-paths src`` can resolve: a
package of this workspace, a ROS 2 Jazzy package, or a key of rosdep's base
lists. There is no network here to fetch those lists, so the keys used are
listed below with where they are defined; a new dependency must be checked
and added here.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest
from catkin_pkg.package import InvalidPackage, Package, parse_package

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("finger_control", "finger_driver", "finger_sim")

# ROS 2 Jazzy packages depended on: each is released for Jazzy in ros/rosdistro
# jazzy/distribution.yaml (checked at rosdistro 8468e88, 2026-08-22): rclpy is its own
# repository there, the others are listed under common_interfaces (std_msgs, std_srvs,
# geometry_msgs, sensor_msgs, diagnostic_msgs), rcl_interfaces (rcl_interfaces,
# lifecycle_msgs, rosgraph_msgs) and ament_index (ament_index_python).
JAZZY_PACKAGES = frozenset({
    "rclpy", "std_msgs", "std_srvs", "geometry_msgs", "sensor_msgs", "diagnostic_msgs",
    "rcl_interfaces", "lifecycle_msgs", "rosgraph_msgs", "ament_index_python",
})

# Keys of rosdep's base lists (ros/rosdistro rosdep/python.yaml, checked at 8468e88,
# 2026-08-22) -> what they install on Ubuntu (Noble for Jazzy).
ROSDEP_BASE_KEYS: dict[str, str] = {
    "python3-numpy": "apt python3-numpy",
    "python3-scipy": "apt python3-scipy",
    "python3-yaml": "apt python3-yaml (PyYAML)",
    "python3-ruamel.yaml": "apt python3-ruamel.yaml",
    "python3-matplotlib": "apt python3-matplotlib",
    "python3-can": "apt python3-can (python-can)",
    # pip keys: no apt package exists; rosdep installs them with pip
    # (python3-rosbags-pip was added to rosdistro in #37795, 2023-06-26).
    "python3-rosbags-pip": "pip rosbags",
    "mcap-ros2-support": "pip mcap-ros2-support (pulls mcap; tests only)",
    "python3-pytest": "apt python3-pytest",
    "python3-hypothesis": "apt python3-hypothesis",
}

# Top-level module a package's code imports -> the dependency that provides it.
IMPORT_PROVIDERS: dict[str, str] = {
    **{name: name for name in JAZZY_PACKAGES},
    **{name: name for name in PACKAGES},
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "ruamel": "python3-ruamel.yaml",
    "matplotlib": "python3-matplotlib",
    "can": "python3-can",
    "rosbags": "python3-rosbags-pip",
    # No rosdep key anywhere (rosdistro rosdep/*.yaml has none for them): pip-installed,
    # documented in the README's colcon section instead of an invented key.
    "mcap": "",
    "lz4": "",
    "zstandard": "",
}
PIP_ONLY = frozenset(name for name, key in IMPORT_PROVIDERS.items() if not key)


def _parse(pkg: str) -> tuple[Package, list[str]]:
    warnings: list[str] = []
    try:
        package = parse_package(str(REPO / "src" / pkg / "package.xml"), warnings=warnings)
    except InvalidPackage as err:
        pytest.fail(f"catkin_pkg rejects {pkg}/package.xml: {err}")
    return package, warnings


@pytest.mark.parametrize("pkg", PACKAGES)
def test_manifest_parses_without_warnings(pkg: str) -> None:
    package, warnings = _parse(pkg)
    assert warnings == []
    assert package.name == pkg
    assert package.get_build_type() == "ament_python"
    package.validate()  # raises InvalidPackage, as colcon's identification does


@pytest.mark.parametrize("pkg", PACKAGES)
def test_maintainer_matches_setup_py(pkg: str) -> None:
    package, _ = _parse(pkg)
    (maintainer,) = package.maintainers
    setup_py = (REPO / "src" / pkg / "setup.py").read_text(encoding="utf-8")
    assert f'maintainer_email="{maintainer.email}"' in setup_py
    assert f'maintainer="{maintainer.name}"' in setup_py


@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_dependency_resolves_with_rosdep(pkg: str) -> None:
    package, _ = _parse(pkg)
    deps = [d.name for d in (*package.exec_depends, *package.test_depends, *package.build_depends)]
    known = set(PACKAGES) | JAZZY_PACKAGES | set(ROSDEP_BASE_KEYS)
    unknown = sorted(set(deps) - known)
    assert not unknown, f"{pkg}: not a workspace package, a Jazzy package or a rosdep base key: {unknown}"


def _third_party_imports(pkg: str) -> set[str]:
    """Top-level names of the non-stdlib modules a package's code imports (absolute imports)."""
    names: set[str] = set()
    for path in (REPO / "src" / pkg / pkg).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names - set(sys.stdlib_module_names) - {"__future__"}


@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_import_is_declared_as_exec_depend(pkg: str) -> None:
    package, _ = _parse(pkg)
    declared = {d.name for d in package.exec_depends} | {pkg}
    imports = _third_party_imports(pkg)
    unmapped = sorted(imports - set(IMPORT_PROVIDERS))
    assert not unmapped, f"{pkg} imports {unmapped}: add its provider to IMPORT_PROVIDERS and package.xml"
    missing = sorted({IMPORT_PROVIDERS[name] for name in imports if name not in PIP_ONLY} - declared)
    assert not missing, f"{pkg}/package.xml lacks exec_depend {missing}"


def test_pip_only_dependencies_are_in_the_readme_colcon_section() -> None:
    """A dependency without a rosdep key is installed by hand: the README says how."""
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    section = readme.split("### On a real Jazzy install (colcon)", 1)[1].split("\n### ", 1)[0]
    for name in PIP_ONLY:
        assert name in section, f"README's colcon section does not say how to install {name}"
