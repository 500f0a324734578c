"""ament_python package finger_control: installs with colcon and with plain pip.

Besides the Python modules, the install carries what the ROS tools look for:
the ament index marker, package.xml, the params files of config/ and the `ros2 run` executables in
`lib/finger_control/` (pip ignores setup.cfg's `install_scripts`, so those are shipped
as data files too).
"""

from __future__ import annotations

from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

package_name = "finger_control"
here = Path(__file__).resolve().parent


data_files = [
    ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
    ("share/" + package_name, ["package.xml"]),
    ("lib/" + package_name, sorted(glob("scripts/*"))),
]
# The workspace-level params files live in ../../config; finger_control owns them.
config_dir = here.parent.parent / "config"
data_files.append(("share/" + package_name + "/config", sorted(str(p) for p in config_dir.glob("*.yaml"))))
data_files.append(("share/" + package_name + "/launch", sorted(glob("launch/*.py"))))

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["py.typed"]},
    data_files=data_files,
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="Five-bar finger maintainers",
    maintainer_email="finger@localhost",
    description="Five-bar finger kinematics, stiffness synthesis and compliance controller.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "finger-compliance-controller = finger_control.compliance_controller_node:main",
            "finger-stiffness-table = finger_control.stiffness_table:main",
            "finger-maps = finger_control.maps:main",
        ],
    },
)
