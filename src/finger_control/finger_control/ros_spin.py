"""The spin loop and shutdown every node's ``main()`` uses.

A SIGINT or SIGTERM shuts the default context down from rclpy's signal
handler, asynchronously to the main thread. Two races follow, and both are
a normal shutdown, not an error:

* the signal lands between the ``ok()`` check and ``spin_once``, which then
  raises an ``RCLError`` (a ``RuntimeError``) about an invalid context;
* the handler's shutdown runs while ``main()``'s ``finally`` calls
  ``try_shutdown``, which then raises "rcl_shutdown already called".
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
            if context.ok():
                raise
            return


def shutdown(context: Any = None) -> None:
    """``rclpy.try_shutdown`` that tolerates the signal handler having shut down first."""
    try:
        rclpy.try_shutdown(context=context)
    except RuntimeError:
        if context is not None and context.ok():
            raise


def run_node(
    make_node: Callable[[], Any],
    args: list[str] | None,
    errors: tuple[type[BaseException], ...],
    label: str,
    error_code: int = 1,
) -> int:
    """The Jazzy-safe ``main()`` of a node: local discovery, ``rclpy.init(args=args)``,
    spin until shutdown, then destroy the node and shut down in every case.

    Args:
        make_node: builds the node (after ``rclpy.init``).
        args: command-line arguments (``--ros-args ...``), or None for ``sys.argv``.
        errors: this package's errors that end the process with a message instead of
            a traceback (bad parameters, a bus that cannot open).
        label: name for that message.
        error_code: exit status after one of ``errors``.

    Returns:
        The process exit status: 0 after SIGINT/SIGTERM, ``error_code`` after ``errors``.
    """
    import sys

    from finger_control.ros_env import ensure_local_ros_env

    ensure_local_ros_env()
    rclpy.init(args=args)
    node: Any = None
    try:
        node = make_node()
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        spin_until_shutdown(executor, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except errors as err:
        print(f"{label}: {err}", file=sys.stderr)
        return error_code
    finally:
        if node is not None:
            node.destroy_node()
        shutdown()
    return 0
