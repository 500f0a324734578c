"""``ros2 launch finger_sim finger.launch.py``: the graph of ``finger-stack`` under ros2 launch.

The same processes from the same params files as ``finger-stack``
(finger_sim.stack): the recorder, the simulator with its CAN hub on
127.0.0.1, and the inner loop, by default ONE process (``finger_driver
control_stack``: actuator driver, F/T reader and compliance controller on one
executor) or, with ``layout:=separate``, three (``actuator_driver``,
``ft_sensor``, ``compliance_controller``). The params files are those of
finger-stack (``share/finger_control/config``: finger.yaml, hardware.yaml,
sim.yaml, driver.yaml, controller.yaml, recorder.yaml) plus the stack's own
overrides, which finger_sim.stack.stack_params writes into
``<output>/stack.yaml`` exactly as finger-stack does (hub port, autostart,
cycle rate, scheme, lock step and simulated time).

Arguments:
    layout: ``one_process`` (default) or ``separate``.
    lockstep: ``true``: deterministic lock step (the simulator waits for each
        cycle's answer; ``/clock`` and ``use_sim_time``); one_process only.
    scheme: ``joint_based`` (default) or ``operational``.
    preload_correction: ``true`` (default) or ``false``.
    hub_port: TCP port of the CAN hub (default 29536).
    output: run folder (default ``runs/launch``): stack.yaml and the bag.
    record: ``true`` (default) runs the recorder.
    realtime_priority: SCHED_FIFO priority of the inner loop and the simulator (0 = off).
    start_delay: [s] wait after starting the simulator before the inner loop
        connects to its hub (finger-stack waits for the port instead).

Run with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of
its own. Stop it with Ctrl-C; judge the bag with ``finger-bag``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction, TimerAction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

#: The params files of finger-stack, in its order (finger_sim.stack.CONFIG_FILES).
CONFIG_FILES = ("finger.yaml", "hardware.yaml", "sim.yaml", "driver.yaml", "controller.yaml", "recorder.yaml")
CONFIG_PACKAGE = "finger_control"


def _flag(context: Any, name: str) -> bool:
    return LaunchConfiguration(name).perform(context).strip().lower() in ("1", "true", "yes", "on")


def _graph(context: Any) -> list[Any]:
    from finger_control.params_file import load_params
    from finger_sim.run_check import RunCheckConfig
    from finger_sim.stack import StackOptions, stack_params

    config_dir = Path(get_package_share_directory(CONFIG_PACKAGE)) / "config"
    shared = load_params([config_dir / "finger.yaml", config_dir / "hardware.yaml"])
    output = Path(LaunchConfiguration("output").perform(context)).resolve()
    port = int(LaunchConfiguration("hub_port").perform(context))
    priority = int(LaunchConfiguration("realtime_priority").perform(context))
    options = StackOptions(
        duration=1.0,  # unused: ros2 launch runs until stopped
        output=output,
        config_dir=config_dir,
        cycle_rate=float(shared["can.cycle_rate"]),
        ft_rate=float(shared["can.ft_rate"]),
        scheme=LaunchConfiguration("scheme").perform(context),
        preload_correction=_flag(context, "preload_correction"),
        record=_flag(context, "record"),
        domain_id=0,  # unused: the environment's ROS_DOMAIN_ID applies
        layout=LaunchConfiguration("layout").perform(context),
        lockstep=_flag(context, "lockstep"),
        hub_port=port,
        realtime_priority=priority,
        check=RunCheckConfig(target=float(shared["experiment.force"])),
    )
    output.mkdir(parents=True, exist_ok=True)
    overrides = output / "stack.yaml"
    overrides.write_text(yaml.safe_dump(stack_params(options, port), sort_keys=False), encoding="utf-8")
    params = [str(config_dir / name) for name in CONFIG_FILES] + [str(overrides)]

    first: list[Any] = []
    if options.record:
        first.append(Node(package="finger_sim", executable="record", output="screen", parameters=params))
    first.append(Node(package="finger_sim", executable="sim", output="screen", parameters=params))
    if options.layout == "one_process":
        inner = [
            Node(
                package="finger_driver",
                executable="control_stack",
                output="screen",
                arguments=["--realtime-priority", str(priority)],
                parameters=params,
            )
        ]
    else:
        inner = [
            Node(package="finger_driver", executable="actuator_driver", output="screen", parameters=params),
            Node(package="finger_driver", executable="ft_sensor", output="screen", parameters=params),
            Node(
                package="finger_control", executable="compliance_controller", output="screen",
                parameters=params,
            ),
        ]
    delay = float(LaunchConfiguration("start_delay").perform(context))
    return [*first, TimerAction(period=delay, actions=inner)]


def generate_launch_description() -> LaunchDescription:
    """The launch description (arguments in the module docstring)."""
    return LaunchDescription(
        [
            DeclareLaunchArgument("layout", default_value="one_process", choices=["one_process", "separate"],
                                  description="inner loop in one process or as three"),
            DeclareLaunchArgument("lockstep", default_value="false", choices=["true", "false"],
                                  description="deterministic lock step on simulated time (one_process only)"),
            DeclareLaunchArgument("scheme", default_value="joint_based",
                                  choices=["joint_based", "operational"],
                                  description="controller scheme"),
            DeclareLaunchArgument("preload_correction", default_value="true", choices=["true", "false"],
                                  description="include T_phi . H of eq 34"),
            DeclareLaunchArgument("hub_port", default_value="29536", description="TCP port of the CAN hub"),
            DeclareLaunchArgument("output", default_value="runs/launch", description="run folder"),
            DeclareLaunchArgument("record", default_value="true", choices=["true", "false"],
                                  description="run the bag recorder"),
            DeclareLaunchArgument("realtime_priority", default_value="50",
                                  description="SCHED_FIFO priority of the inner loop and the simulator, "
                                  "0 = off"),
            DeclareLaunchArgument("start_delay", default_value="3.0",
                                  description="[s] before the inner loop connects to the simulator's hub"),
            OpaqueFunction(function=_graph),
        ]
    )
