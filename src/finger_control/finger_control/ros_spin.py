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

import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import rclpy
import rclpy.executors
from rclpy.executors import ExternalShutdownException


def spin_until_shutdown(
    executor: Any, done: Callable[[], bool] = lambda: False, timeout_sec: float = 0.05, pause_sec: float = 0.0
) -> None:
    """``spin_once`` until the executor's context shuts down or ``done()`` is true.

    Args:
        executor: a SingleThreadedExecutor (or the one-process stack's EventsExecutor)
            with the node(s) added.
        done: polled between spins; True ends the loop.
        timeout_sec: [s] longest wait of one ``spin_once``.
        pause_sec: [s] sleep after each ``spin_once`` (0 = none): messages that arrive
            meanwhile wait in their subscriptions' queues, for nodes whose callbacks take
            every waiting message at once (the recorder).

    Raises:
        RuntimeError: an rclpy error while the context is still valid.
    """
    context = executor.context
    sigint = _sigint_handler()
    if sigint is not None:
        sigint.count = 0
        sigint.spinning = True  # a SIGINT now only ends the loop (rclpy shuts the context)
    try:
        while context.ok() and not done():
            try:
                executor.spin_once(timeout_sec=timeout_sec)
                if pause_sec > 0.0:
                    time.sleep(pause_sec)
            except ExternalShutdownException:
                return
            except RuntimeError:  # rclpy's RCLError derives from RuntimeError
                if shutting_down(context):
                    return
                raise
    finally:
        if sigint is not None:
            sigint.spinning = False


def take_waiting(
    subscription: Any, handle_message: Callable[[Any], object], limit: int, raw: bool = False
) -> int:
    """Hand ``handle_message`` the messages already waiting on ``subscription`` (at most
    ``limit``), in order, without another executor turn: rclpy's executor rebuilds its wait
    set for every callback it runs, which costs more than the message (about 400 us here,
    ``bench/bench_message_cost.py``). ``raw``: serialized bytes instead of messages.

    Returns:
        How many were taken.
    """
    handle, msg_type = subscription.handle, subscription.msg_type
    for taken_count in range(limit):
        with handle:
            taken = handle.take_message(msg_type, raw)
        if taken is None:
            return taken_count
        handle_message(taken[0])
    return limit


SHUTDOWN_GRACE = 0.5
"""[s] after an rclpy error (in ``spin_once``, or a publication of the simulator's loop
thread), how long the context may take to report the shutdown that caused it before the
error counts as real."""


def shutting_down(context: Any, grace: float = SHUTDOWN_GRACE) -> bool:
    """Whether the context goes down within ``grace`` [s] (polled every 10 ms)."""
    deadline = time.monotonic() + grace
    while context.ok():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def shutdown(context: Any = None) -> None:
    """``rclpy.try_shutdown`` that tolerates the signal handler having shut down first;
    Python's default SIGINT handler back (:func:`restore_sigint_handler`)."""
    try:
        rclpy.try_shutdown(context=context)
    except RuntimeError:
        if context is not None and context.ok():
            raise
    finally:
        if context is None:  # the default context: the one main() started
            restore_sigint_handler()


CONFIG_ERROR = 2
"""Exit status of a node refused for its configuration."""


def _rclpy_config_errors() -> tuple[type[BaseException], ...]:
    from rclpy.exceptions import ParameterException

    from finger_control.errors import ParameterConfigError, ParamsFileError

    return (ParameterException, ParameterConfigError, ParamsFileError)


class SigintDuringSpin:
    """The Python-level SIGINT handler of a node's process, installed before
    ``rclpy.init`` (rclpy's own handler, in C, chains to it). rclpy's handler shuts the
    context down and :func:`spin_until_shutdown` ends by itself; Python's default handler
    would also raise ``KeyboardInterrupt`` wherever the main thread happens to be. Seen
    once on a loaded machine: inside rclpy's ``Task`` constructor in ``spin_once``, whose
    ``__del__`` then printed a traceback. So while the spin loop runs (:attr:`spinning`)
    the first SIGINT raises nothing; before and after it (start-up, clean-up), and for a
    second SIGINT (a stop that hangs), ``KeyboardInterrupt`` as usual.
    """

    def __init__(self) -> None:
        self.spinning = False
        self.count = 0
        """SIGINTs received."""

    def __call__(self, signum: int, frame: Any) -> None:
        self.count += 1
        if not self.spinning or self.count > 1:
            raise KeyboardInterrupt


def _sigint_handler() -> SigintDuringSpin | None:
    """The installed :class:`SigintDuringSpin`, if this is the main thread and it is."""
    if threading.current_thread() is not threading.main_thread():
        return None
    handler = signal.getsignal(signal.SIGINT)
    return handler if isinstance(handler, SigintDuringSpin) else None


def _install_sigint_handler() -> None:
    """:class:`SigintDuringSpin` as the SIGINT handler, when this is the main thread,
    Python's default handler is in place and rclpy's is not (else nothing: an embedding
    program's own handler stays, and ``signal.signal`` would displace rclpy's C handler
    without rclpy knowing, so that its next ``init`` would not put it back)."""
    from rclpy.signals import SignalHandlerOptions, get_current_signal_handlers_options

    if threading.current_thread() is not threading.main_thread():
        return
    if get_current_signal_handlers_options() != SignalHandlerOptions.NO:
        return
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, SigintDuringSpin())


def restore_sigint_handler() -> None:
    """Python's default SIGINT handler back, if :func:`start_ros` installed its own
    (called by :func:`shutdown`): rclpy's handlers are uninstalled first (they put the
    one they chain to back), so that a later ``rclpy.init`` in this process installs them
    again and :func:`start_ros` can put its own in front."""
    from rclpy.signals import uninstall_signal_handlers

    if _sigint_handler() is not None:
        uninstall_signal_handlers()
        signal.signal(signal.SIGINT, signal.default_int_handler)


def start_ros(argv: list[str] | None, label: str) -> str | None:
    """Local discovery, the command line's params read and checked
    (:func:`finger_control.node_config.use_arguments`), the SIGINT handler
    (:class:`SigintDuringSpin`), then ``rclpy.init``.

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
    _install_sigint_handler()  # before rclpy.init, which chains its own handler to it
    try:
        rclpy.init(args=argv)
    except RuntimeError as err:  # rcl's RCLError: arguments it cannot parse
        restore_sigint_handler()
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
