"""finger_sim.stack_monitor: task time and the probes, in real time and in lock step."""

from __future__ import annotations

import math
from typing import Any

import pytest

pytest.importorskip("rclpy")

from geometry_msgs.msg import WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from finger_sim.stack_monitor import StackMonitor

pytestmark = pytest.mark.ros

PROBES = ((1.0, 0.5, 0.0), (1.8, 0.0, -2.0), (2.6, 0.0, 0.0))


def _stamp_s(msg: WrenchStamped) -> float:
    return float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)


def test_lockstep_sends_the_whole_probe_schedule_once_stamped_on_simulated_time(
    ros_context: Any, spin_until: Any
) -> None:
    monitor = StackMonitor(probes=PROBES, lockstep=True, context=ros_context)
    peer = Node("monitor_peer", context=ros_context)
    got: list[WrenchStamped] = []
    peer.create_subscription(
        WrenchStamped,
        "/sim/external_wrench",
        got.append,
        QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
    )
    truth = peer.create_publisher(
        WrenchStamped, "/sim/contact_wrench", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    )
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(monitor)
    executor.add_node(peer)
    try:
        assert spin_until(executor, lambda: monitor._probe_pub.get_subscription_count() > 0, timeout=10.0)
        monitor.update_probes()
        assert monitor.task_time() == -math.inf  # no simulated time yet: nothing sent
        spin_until(executor, lambda: bool(got), timeout=0.3)
        assert got == []
        sample = WrenchStamped()
        sample.header.stamp.nanosec = 20_000_000  # the simulator's clock at 0.02 s
        assert spin_until(executor, lambda: truth.get_subscription_count() > 0, timeout=10.0)
        truth.publish(sample)
        assert spin_until(executor, lambda: not math.isnan(monitor.sim_time), timeout=10.0)
        assert monitor.task_time() == pytest.approx(0.02)  # lock step: task time is simulated time
        for _ in range(3):
            monitor.update_probes()
        assert spin_until(executor, lambda: len(got) >= len(PROBES), timeout=10.0)
        spin_until(executor, lambda: len(got) > len(PROBES), timeout=0.3)
        assert [(_stamp_s(m), m.wrench.force.x, m.wrench.force.y) for m in got] == [
            pytest.approx(p) for p in PROBES
        ]
    finally:
        executor.shutdown()
        peer.destroy_node()
        monitor.destroy_node()


def test_real_time_task_time_starts_at_the_first_command_seen(ros_context: Any) -> None:
    monitor = StackMonitor(probes=PROBES, lockstep=False, context=ros_context)
    try:
        monitor._on_wrench(_wrench_at(3.5))
        assert monitor.task_time() == -math.inf
        from std_msgs.msg import Float64MultiArray

        monitor._on_command(Float64MultiArray())
        monitor._on_wrench(_wrench_at(4.0))
        assert monitor.task_time() == pytest.approx(0.5)
    finally:
        monitor.destroy_node()


def test_one_executor_turn_takes_everything_waiting_on_all_three_subscriptions(
    ros_context: Any, spin_until: Any
) -> None:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from std_msgs.msg import Float64MultiArray

    monitor = StackMonitor(lockstep=False, context=ros_context)
    peer = Node("monitor_peer_burst", context=ros_context)
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    truth = peer.create_publisher(WrenchStamped, "/sim/contact_wrench", reliable)
    commands = peer.create_publisher(Float64MultiArray, "/finger/effort_command", reliable)
    diagnostics = peer.create_publisher(DiagnosticArray, "/diagnostics", reliable)
    turns: list[str] = []
    for sub in (monitor._wrench_sub, monitor._diag_sub, monitor._command_sub):
        inner = sub.callback
        sub.callback = lambda msg, inner=inner, name=sub.topic_name: (turns.append(name), inner(msg))
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(monitor)
    try:
        assert spin_until(
            executor,
            lambda: all(p.get_subscription_count() > 0 for p in (truth, commands, diagnostics)),
            timeout=10.0,
        )
        for i, fy in enumerate((1.0, 4.5, 2.0, 3.0)):
            msg = _wrench_at(0.1 * (i + 1))
            msg.wrench.force.y = fy
            truth.publish(msg)
        fault = DiagnosticArray()
        fault.status = [
            DiagnosticStatus(level=DiagnosticStatus.ERROR, name="actuator_driver: driver", message="X")
        ]
        diagnostics.publish(fault)
        for _ in range(3):
            commands.publish(Float64MultiArray())
        assert spin_until(
            executor, lambda: monitor.faults and monitor.fy == 3.0 and monitor.first_command, timeout=10.0
        )
        assert monitor.fy_max == 4.5
        assert monitor.first_command == pytest.approx(0.4)  # the newest simulated time before it
        assert monitor.faults == ["actuator_driver: driver: X"]
        assert "/finger/effort_command" not in _topics(monitor)
        assert len(turns) < 8  # eight messages, fewer executor turns
    finally:
        executor.shutdown()
        peer.destroy_node()
        monitor.destroy_node()


def _topics(monitor: StackMonitor) -> set[str]:
    return {sub.topic_name for sub in monitor.subscriptions}


def test_the_command_stream_is_taken_only_in_real_time_and_only_until_its_first_message(
    ros_context: Any,
) -> None:
    from std_msgs.msg import Float64MultiArray

    lockstep = StackMonitor(lockstep=True, context=ros_context)
    real_time = StackMonitor(lockstep=False, context=ros_context)
    try:
        assert "/finger/effort_command" not in _topics(lockstep)
        assert "/finger/effort_command" in _topics(real_time)
        real_time._on_command(Float64MultiArray())  # before any ground truth: not yet used
        assert "/finger/effort_command" in _topics(real_time)
        real_time._on_wrench(_wrench_at(1.0))
        real_time._on_command(Float64MultiArray())
        assert real_time.first_command == pytest.approx(1.0)
        assert "/finger/effort_command" not in _topics(real_time)
        assert "/sim/contact_wrench" in _topics(real_time)
    finally:
        lockstep.destroy_node()
        real_time.destroy_node()


def _wrench_at(t: float) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp.sec = int(t)
    msg.header.stamp.nanosec = round((t - int(t)) * 1e9)
    return msg
