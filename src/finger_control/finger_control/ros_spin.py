"""The spin loop and shutdown every node's ``main()`` uses.

A SIGINT or SIGTERM shuts the default context down from rclpy's signal
handler, asynchronously to the main thread. Two races follow, and both are
a normal shutdown, not an error:

* the signal lands between the ``ok()`` check and ``spin_once``, which then
  raises an ``RCLError`` (a ``RuntimeError``) about an invalid context;
* the handler's shutdown runs while ``main()``'s ``finally`` calls
  ``try_shutdown``, which then raises "rcl_shutdown already called";
* the shutdown invalidates the entities a ``spin_once`` is taking from a
  moment before ``context.ok()`` turns false (seen on a loaded machine: a
  ``RuntimeError`` from ``take_message`` while the context still said ok).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import rclpy
import rclpy.executors
from rclpy.executors import ExternalShutdownException


def spin_until_shutdown(
    executor: Any, done: Callable[[], bool] = lambda: False, timeout_sec: float = 0.05
) -> None:
    """``spin_once`` until the executor's context shuts down or ``done()`` is true.

    Args:
        executor: a SingleThreadedExecutor with the node(s) added.
        done: polled between spins; True ends the loop.
        timeout_sec: [s] longest wait of one ``spin_once``.

    Raises:
        RuntimeError: an rclpy error while the context is still valid.
    """
    context = executor.context
    while context.ok() and not done():
        try:
            executor.spin_once(timeout_sec=timeout_sec)
        except ExternalShutdownException:
            return
        except RuntimeError:  # rclpy's RCLError derives from RuntimeError
            if _shutting_down(context):
                return
            raise


SHUTDOWN_GRACE = 0.5
"""[s] after an rclpy error in ``spin_once``, how long the context may take to report
the shutdown that caused it before the error counts as real."""


def _shutting_down(context: Any, grace: float = SHUTDOWN_GRACE) -> bool:
    """Whether the context goes down within ``grace`` [s] (polled every 10 ms)."""
    import time

    deadline = time.monotonic() + grace
    while context.ok():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def shutdown(context: Any = None) -> None:
    """``rclpy.try_shutdown`` that tolerates the signal handler having shut down first."""
    try:
        rclpy.try_shutdown(context=context)
    except RuntimeError:
        if context is not None and context.ok():
            raise


CONFIG_ERROR = 2
"""Exit status of a node refused for its configuration."""


def _rclpy_config_errors() -> tuple[type[BaseException], ...]:
    from rclpy.exceptions import ParameterException

    from finger_control.errors import ParameterConfigError, ParamsFileError

    return (ParameterException, ParameterConfigError, ParamsFileError)


def start_ros(argv: list[str] | None, label: str) -> str | None:
    """Local discovery, the command line's params read and checked
    (:func:`finger_control.node_config.use_arguments`), then ``rclpy.init``.

    Returns:
        ``None`` when ROS is up, else the one-line reason it is not (a params file
        missing or malformed, a bad ``-p``, or rcl's own refusal of the arguments).
    """
    import sys

    from finger_control.errors import ParamsFileError
    from finger_control.node_config import use_arguments
    from finger_control.ros_env import ensure_local_ros_env

    ensure_local_ros_env()
    try:
        use_arguments(sys.argv if argv is None else argv)
    except ParamsFileError as err:
        return f"{label}: {err}"
    try:
        rclpy.init(args=argv)
    except RuntimeError as err:  # rcl's RCLError: arguments it cannot parse
        text = " ".join(str(err).split())
        return f"{label}: cannot start: {text}"
    return None


def config_error_line(err: BaseException, label: str, node_names: tuple[str, ...]) -> str:
    """The one line printed for a configuration error (see ``node_config.describe_error``)."""
    from finger_control.node_config import describe_error

    return f"{label}: {describe_error(err, node_names)}"


def run_node(
    make_node: Callable[[], Any],
    args: list[str] | None,
    errors: tuple[type[BaseException], ...],
    label: str,
    error_code: int = CONFIG_ERROR,
    *,
    node_names: tuple[str, ...] | None = None,
) -> int:
    """The Jazzy-safe ``main()`` of a node: local discovery, the command line checked,
    ``rclpy.init(args=args)``, spin until shutdown, then destroy the node and shut down
    in every case.

    Args:
        make_node: builds the node (after ``rclpy.init``).
        args: command-line arguments (``--ros-args ...``), or None for ``sys.argv``.
        errors: this package's errors that end the process with one line instead of
            a traceback (bad parameters, a bus that cannot open); rclpy's parameter
            errors and unknown parameter names are added.
        label: name for that message.
        error_code: exit status after one of ``errors`` (2: configuration).
        node_names: the node's name(s), to say where a bad value came from
            (default: ``label``).

    Returns:
        The process exit status: 0 after SIGINT/SIGTERM, ``error_code`` after ``errors``,
        2 when the command line or params files are unusable.
    """
    import sys

    from finger_control.node_config import check_names

    refused = start_ros(args, label)
    if refused is not None:
        print(refused, file=sys.stderr)
        return CONFIG_ERROR
    node: Any = None
    try:
        # Before the node: a SIGINT once the node says it is ready then lands in the spin,
        # not inside the executor's constructor (rclpy would print a traceback from __del__).
        executor = rclpy.executors.SingleThreadedExecutor()
        node = make_node()
        check_names([node])
        executor.add_node(node)
        spin_until_shutdown(executor, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except errors + _rclpy_config_errors() as err:
        print(config_error_line(err, label, node_names or (label,)), file=sys.stderr)
        return error_code
    finally:
        if node is not None:
            node.destroy_node()
        shutdown()
    return 0
