"""ament_python package finger_sim: installs with colcon and with plain pip.

Besides the Python modules, the install carries what the ROS tools look for:
the ament index marker, package.xml and the `ros2 run` executables in
`lib/finger_sim/` (pip ignores setup.cfg's `install_scripts`, so those are shipped
as data files too; ../setup_lib_executables.py writes the installing interpreter
into their first line, as pip does for console scripts).
"""

from __future__ import annotations

import sys
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # src/: the shared build helper
from setup_lib_executables import lib_executables_cmdclass

package_name = "finger_sim"

data_files = [
    ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
    ("share/" + package_name, ["package.xml"]),
    ("lib/" + package_name, sorted(glob("scripts/*"))),
    ("share/" + package_name + "/launch", sorted(glob("launch/*.launch.py"))),
]


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["py.typed"]},
    data_files=data_files,
    cmdclass=lib_executables_cmdclass(package_name),
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="Five-bar finger maintainers",
    maintainer_email="finger-maintainers@example.com",
    description="Five-bar finger simulator behind an emulated CAN/VME bridge; bag record and replay.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "finger-sim = finger_sim.sim_node:main",
            "finger-record = finger_sim.bags.recorder_node:main",
            "finger-replay = finger_sim.bags.replay_node:main",
            "finger-bag = finger_sim.bags.cli:main",
            "finger-stack = finger_sim.stack:main",
            "finger-experiment = finger_sim.experiment:main",
        ],
    },
)
