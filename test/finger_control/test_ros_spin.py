"""finger_control.ros_spin: the spin loop ends on shutdown, and shutting down
twice (the signal handler first, then main's finally) is not an error."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from finger_control.ros_spin import shutdown, spin_until_shutdown, take_waiting  # noqa: E402


def test_spin_ends_when_done_and_runs_callbacks(ros_context: Any) -> None:
    node = rclpy.create_node("spin_probe", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    ticks: list[int] = []
    node.create_timer(0.001, lambda: ticks.append(1))
    spin_until_shutdown(executor, lambda: len(ticks) >= 5, timeout_sec=0.01)
    assert len(ticks) >= 5
    node.destroy_node()


def test_a_pause_after_each_turn_lets_messages_gather_for_one_burst(ros_context: Any) -> None:
    from std_msgs.msg import Int32

    node = rclpy.create_node("spin_pause_probe", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    publisher = node.create_publisher(Int32, "/spin_pause_probe", 100)
    turns: list[int] = []  # messages waiting per executor turn: 1 + what the callback drains
    subscription: Any = None

    def burst(msg: Int32) -> None:
        turns.append(1 + take_waiting(subscription, lambda _: None, 1000))

    subscription = node.create_subscription(Int32, "/spin_pause_probe", burst, 100)
    stop = threading.Event()

    def publish() -> None:  # not the executor's timer: that would run once per turn too
        while not stop.wait(0.001):
            publisher.publish(Int32())

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 20.0
        spin_until_shutdown(
            executor,
            lambda: sum(turns) >= 40 or time.monotonic() > deadline,
            timeout_sec=0.01,
            pause_sec=0.02,
        )
        assert sum(turns) >= 40
        # With 20 ms pauses a message every millisecond gives many per turn; without the
        # pause (pause_sec=0) the subscription is served as each one comes, one a turn.
        assert max(turns) >= 3
    finally:
        stop.set()
        thread.join()
        node.destroy_node()


def test_spin_ends_when_the_context_shuts_down(ros_context: Any) -> None:
    node = rclpy.create_node("spin_probe2", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    node.create_timer(0.005, ros_context.shutdown)
    spin_until_shutdown(executor, timeout_sec=0.01)  # returns instead of raising
    assert not ros_context.ok()
    node.destroy_node()


def test_shutdown_twice_is_quiet() -> None:
    context = rclpy.context.Context()
    rclpy.init(context=context)
    context.shutdown()
    shutdown(context)  # already shut down: no error
    assert not context.ok()


def test_run_node_turns_a_listed_error_into_an_exit_status(capsys: pytest.CaptureFixture[str]) -> None:
    from finger_control.errors import FingerControlError
    from finger_control.ros_spin import run_node

    def broken() -> Any:
        raise FingerControlError("stiffness.k_yy must be > 0")

    assert run_node(broken, [], (FingerControlError,), "probe", error_code=3) == 3
    assert "probe: stiffness.k_yy must be > 0" in capsys.readouterr().err
    assert not rclpy.ok()  # shut down on the way out


class _RaisingExecutor:
    """An executor whose spin_once fails as rclpy's does when a shutdown has begun to
    invalidate its entities; ``shut_down_after`` [s]: when its context then reports it."""

    def __init__(self, shut_down_after: float | None) -> None:
        import threading

        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self._timer = threading.Timer(shut_down_after, self.context.shutdown) if shut_down_after else None

    def spin_once(self, timeout_sec: float) -> None:
        if self._timer is not None and not self._timer.is_alive() and self.context.ok():
            self._timer.start()
        raise RuntimeError("Unable to convert call argument '0' to Python object")


def test_an_error_from_a_shutdown_that_has_begun_ends_the_spin() -> None:
    executor = _RaisingExecutor(shut_down_after=0.1)  # the context says so 0.1 s later
    spin_until_shutdown(executor, timeout_sec=0.01)  # returns instead of raising
    assert not executor.context.ok()


def test_an_error_without_a_shutdown_is_raised() -> None:
    executor = _RaisingExecutor(shut_down_after=None)
    try:
        with pytest.raises(RuntimeError, match="Unable to convert"):
            spin_until_shutdown(executor, timeout_sec=0.01)
    finally:
        shutdown(executor.context)


SIGINT_PROBE = """
import os, signal, sys, threading
import rclpy
from finger_control.ros_spin import shutdown, spin_until_shutdown, start_ros
for run in (1, 2):  # twice in one process: as tests that call main() more than once
    assert start_ros([], "probe") is None
    node = rclpy.create_node("sigint_probe")
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    node.create_timer(0.0005, lambda: None)  # the main thread is inside spin_once all the time
    threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT)).start()
    try:
        spin_until_shutdown(executor, timeout_sec=0.05, done=lambda: False)
        print(f"run {run}: spin ended; context ok: {rclpy.ok()}", flush=True)
    except KeyboardInterrupt:
        print(f"run {run}: KeyboardInterrupt out of the spin", flush=True)
    node.destroy_node()
    executor.shutdown()
    shutdown()
    print(f"run {run}: default handler back:", signal.getsignal(signal.SIGINT) is signal.default_int_handler)
"""


def test_a_sigint_during_the_spin_ends_it_without_a_keyboard_interrupt() -> None:
    """rclpy's handler shuts the context down; the Python handler raises nothing while
    the loop spins (Python's default one would, anywhere in ``spin_once``)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    src = Path(__file__).resolve().parents[2] / "src"
    env = dict(os.environ)  # the session's own ROS domain, local discovery (conftest)
    packages = [str(src / pkg) for pkg in ("finger_control", "finger_driver", "finger_sim")]
    env["PYTHONPATH"] = os.pathsep.join(packages + [p for p in [env.get("PYTHONPATH", "")] if p])
    result = subprocess.run(
        [sys.executable, "-c", SIGINT_PROBE], capture_output=True, text=True, timeout=30, check=False, env=env
    )
    output = result.stdout + result.stderr
    assert result.returncode == 0, output
    for run in (1, 2):  # the second run fails if the first displaced rclpy's own handler
        assert f"run {run}: spin ended; context ok: False" in result.stdout, output
        assert f"run {run}: default handler back: True" in result.stdout, output
    assert "Traceback" not in result.stderr, result.stderr


def test_a_sigint_outside_the_spin_still_raises() -> None:
    """Start-up and clean-up keep Python's behaviour: KeyboardInterrupt."""
    import signal

    from finger_control.ros_spin import SigintDuringSpin

    handler = SigintDuringSpin()
    with pytest.raises(KeyboardInterrupt):
        handler(signal.SIGINT, None)
    handler = SigintDuringSpin()
    handler.spinning = True
    handler(signal.SIGINT, None)  # the first one while spinning: nothing
    with pytest.raises(KeyboardInterrupt):
        handler(signal.SIGINT, None)  # a second one: the stop hangs
    assert handler.count == 2
