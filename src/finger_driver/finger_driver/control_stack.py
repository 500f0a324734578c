"""``ros2 run finger_driver control_stack`` (``finger-control-stack``): the inner loop in one process.

The actuator driver, the F/T reader and the compliance controller, the same three
rclpy nodes (names, topics, parameters and services unchanged) that also run alone,
here in one process on one executor, as ros2_control runs the hardware interfaces and
the controllers:

* **one thread does sense, compute and command**: the driver's receive thread closes a
  feedback cycle, calls the controller's law on that very sample
  (:meth:`ActuatorDriverNode.attach_cycle_controller`) and sends the command frame
  answering it at once, before the next feedback cycle; ``/joint_states`` and
  ``/finger/effort_command`` still carry the samples and the commands, for the
  recorder and anyone else, but not the loop (the driver ignores
  ``/finger/effort_command`` then);
* **one bus connection**: the F/T reader takes its frames from the driver's receive
  thread (:meth:`ActuatorDriverNode.add_frame_listener`), in wire order, so the wrench
  the law sees in a cycle is a function of the bus traffic alone;
* **one executor** for parameters, services, diagnostics and the autostart of the
  driver: rclpy's ``EventsExecutor`` (:func:`make_executor`), whose wake-ups cost a
  tenth of the single-threaded executor's here, so they hold the interpreter the
  receive thread needs for less (the README's *The inner loop in one process*);
* **real-time priority** (``--realtime-priority``, default 50; 0 = off), asked for
  before any thread starts so that every thread of the process inherits it (see
  :mod:`finger_control.realtime`); refused without privileges, then logged.

The parameters come from the same params files as the separate nodes (each node reads
its own section and ``/**``)::

    ros2 run finger_driver control_stack --ros-args --params-file config/finger.yaml \\
        --params-file config/hardware.yaml --params-file config/driver.yaml \\
        --params-file config/controller.yaml
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

import rclpy
import rclpy.executors
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException

from finger_control.compliance_controller_node import ComplianceControllerNode
from finger_control.errors import FingerControlError
from finger_control.node_config import check_names
from finger_control.realtime import DEFAULT_FIFO_PRIORITY, quiet_gc, raise_priority
from finger_control.ros_env import ensure_local_ros_env
from finger_control.ros_spin import CONFIG_ERROR, config_error_line, shutdown, spin_until_shutdown, start_ros
from finger_driver.actuator_driver_node import ActuatorDriverNode
from finger_driver.errors import FingerDriverError
from finger_driver.ft_sensor_node import FtSensorNode

NODE_NAMES = ("actuator_driver", "ft_sensor", "compliance_controller")
"""The nodes of this process."""

SWITCH_INTERVAL = 0.0002
"""[s] Python's GIL switch interval in this process: a thread that wakes for the cycle gets
the interpreter within a fraction of a 1 ms period (the default, 5 ms, is five periods)."""


def make_executor(**kwargs: Any) -> Any:
    """The process's executor: rclpy's ``EventsExecutor``.

    The ``EventsExecutor`` waits and dispatches in C++: a timer or service wake-up of the
    three nodes took 0.40 ms of CPU (median, ``bench/bench_executor_wake.py``) against
    1.57 ms on the ``SingleThreadedExecutor``, which rebuilds its wait set in Python every
    turn; those turns, about sixteen a second, held the interpreter while the receive
    thread needed it, and the missed cycles at 1 kHz came in a 100 ms rhythm. It has no
    guard conditions (none of the three nodes uses one) and is driven with ``spin_once``
    (:func:`~finger_control.ros_spin.spin_until_shutdown`): its ``spin()`` ran no callback
    in this build. Falls back to the ``SingleThreadedExecutor`` where
    rclpy has no ``EventsExecutor``. ``kwargs`` go to the executor (``context``).
    """
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:  # pragma: no cover - every Jazzy rclpy has it
        return rclpy.executors.SingleThreadedExecutor(**kwargs)
    return EventsExecutor(**kwargs)


def build_nodes(
    *, raise_fatal: bool = True, **node_kwargs: Any
) -> tuple[ActuatorDriverNode, FtSensorNode, ComplianceControllerNode]:
    """The three nodes, wired as one inner loop (driver -> law -> driver, F/T on the
    driver's bus). ``raise_fatal`` goes to the driver, ``node_kwargs`` to every node
    (``context``, ``parameter_overrides``)."""
    driver = ActuatorDriverNode(raise_fatal=raise_fatal, **node_kwargs)
    ft = FtSensorNode(frame_source=driver, **node_kwargs)
    controller = ComplianceControllerNode(**node_kwargs)

    def wrench() -> tuple[float, float] | None:
        # The reader's own latch, read in wire order (deterministic, unlike /diagnostics):
        # a saturated or faulted sensor gives the force correction nothing.
        sample = ft.latest
        if sample is None or ft.fault_latched:
            return None
        return (sample.wrench[0], sample.wrench[1])

    period = 1.0 / float(driver.get_parameter("can.cycle_rate").value)
    law = controller.in_cycle_law(period, wrench)
    law.stamp = lambda sample: driver.sample_stamp(sample).to_msg()
    driver.attach_cycle_controller(law)
    return driver, ft, controller


def _split_args(argv: Sequence[str]) -> tuple[argparse.Namespace, list[str]]:
    """Our own options before ``--ros-args``; the rest goes to rclpy."""
    argv = list(argv)
    cut = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    parser = argparse.ArgumentParser(
        prog="control_stack",
        description="actuator driver, F/T reader and compliance controller in one process",
    )
    parser.add_argument(
        "--realtime-priority",
        type=int,
        default=DEFAULT_FIFO_PRIORITY,
        help=f"SCHED_FIFO priority of the process, 0 = off (default {DEFAULT_FIFO_PRIORITY})",
    )
    options = parser.parse_args(argv[1:cut])
    return options, [argv[0], *argv[cut:]]


def main(args: list[str] | None = None) -> int:
    """Entry point (Jazzy-safe: init, spin, destroy the nodes and shut down in every case).

    Returns:
        0 after SIGINT/SIGTERM; 2 for a configuration refused (one line on stderr: the
        parameter, its value, what is allowed and where it came from).
    """
    argv = sys.argv if args is None else args
    options, ros_args = _split_args(argv)
    ensure_local_ros_env()
    try:
        priority = raise_priority(options.realtime_priority)
    except ValueError as err:
        print(f"control_stack: {err}", file=sys.stderr)
        return CONFIG_ERROR
    sys.setswitchinterval(SWITCH_INTERVAL)
    refused = start_ros(ros_args, "control_stack")
    if refused is not None:
        print(refused, file=sys.stderr)
        return CONFIG_ERROR
    nodes: list[Any] = []
    executor: Any = None
    try:
        executor = make_executor()  # before the nodes (see run_node)
        driver, ft, controller = build_nodes(raise_fatal=False)
        nodes = [driver, ft, controller]
        check_names(nodes)
        driver.get_logger().info(
            f"one-process inner loop: {priority.message}, {type(executor).__name__}"
        )
        for node in nodes:
            executor.add_node(node)
        quiet_gc()  # what exists now is never walked again by a full collection
        # Wake-ups hold the interpreter the loop thread needs: only for events, not to poll.
        spin_until_shutdown(executor, done=lambda: driver.fatal_error is not None, timeout_sec=1.0)
        if driver.fatal_error is not None:
            raise driver.fatal_error
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (FingerDriverError, FingerControlError, ParameterException) as err:
        print(config_error_line(err, "control_stack", NODE_NAMES), file=sys.stderr)
        return CONFIG_ERROR
    finally:
        if executor is not None:
            executor.shutdown()  # before the nodes: the EventsExecutor holds their handles
        for node in reversed(nodes):
            node.destroy_node()
        shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
