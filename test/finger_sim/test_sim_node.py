"""The sim node, as a real rclpy node: ground-truth topics, diagnostics, the external
wrench, fault injection by parameter and by service, and the bus it serves."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest

pytest.importorskip("rclpy")

import can
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from finger_driver.can_bus import open_bus
from finger_driver.protocol import BridgeState, FtForce, Heartbeat, decode
from finger_sim.faults import FaultKind
from finger_sim.sim_node import JOINT_NAMES, SimNode

pytestmark = pytest.mark.ros

# A slower bridge cycle keeps the real-time thread light on a shared test machine.
SLOW = [
    Parameter("can.cycle_rate", value=250.0),
    Parameter("can.ft_rate", value=125.0),
    Parameter("can.watchdog_timeout", value=0.1),
    Parameter("publish_rate", value=50.0),
    Parameter("diagnostics_rate", value=5.0),
]


class Probe:
    """A test-side node that records what the sim publishes."""

    def __init__(self, context: Any) -> None:
        self.node = Node("sim_probe", context=context)
        self.joints: list[JointState] = []
        self.tips: list[PointStamped] = []
        self.wrenches: list[WrenchStamped] = []
        self.diagnostics: list[DiagnosticArray] = []
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(
            JointState, "/sim/joint_states", self.joints.append, qos_profile_sensor_data
        )
        self.node.create_subscription(PointStamped, "/sim/tip", self.tips.append, qos_profile_sensor_data)
        self.node.create_subscription(
            WrenchStamped, "/sim/contact_wrench", self.wrenches.append, qos_profile_sensor_data
        )
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, reliable)
        self.wrench_pub = self.node.create_publisher(WrenchStamped, "/sim/external_wrench", reliable)

    def status(self, name: str) -> dict[str, str] | None:
        for array in reversed(self.diagnostics):
            for status in array.status:
                if status.name == f"sim: {name}":
                    return {kv.key: kv.value for kv in status.values} | {"_message": status.message}
        return None


@pytest.fixture
def sim(ros_context: Any, config_dir: Any) -> Iterator[tuple[SimNode, Probe, SingleThreadedExecutor]]:
    node = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("transport", value="hub"),
            Parameter("hub.port", value=0),
            Parameter("channel", value="can0"),
            Parameter("config_dir", value=str(config_dir)),
            *SLOW,
        ],
    )
    probe = Probe(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(probe.node)
    try:
        yield node, probe, executor
    finally:
        executor.shutdown()
        probe.node.destroy_node()
        node.destroy_node()


def _call(executor: SingleThreadedExecutor, spin_until: Any, client: Any, request: Any) -> Any:
    assert spin_until(executor, client.service_is_ready, timeout=10.0)
    future = client.call_async(request)
    assert spin_until(executor, future.done, timeout=10.0)
    return future.result()


def _heartbeats(bus: can.BusABC, executor: SingleThreadedExecutor, timeout: float) -> Iterator[Heartbeat]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.0)
        message = bus.recv(timeout=0.01)
        if message is None or message.is_error_frame:
            continue
        frame = decode(message.arbitration_id, bytes(message.data))
        if isinstance(frame, Heartbeat):
            yield frame


def test_ground_truth_topics_and_diagnostics(sim: Any, spin_until: Any) -> None:
    node, probe, executor = sim
    assert spin_until(
        executor, lambda: len(probe.joints) >= 3 and probe.tips and probe.wrenches, timeout=15.0
    )
    joints = probe.joints[-1]
    assert list(joints.name) == list(JOINT_NAMES)
    assert len(joints.position) == len(joints.velocity) == len(joints.effort) == 5
    truth = node.runner.ground_truth()
    assert joints.position[0] == pytest.approx(truth.joint_angles[0], abs=0.05)
    assert probe.tips[-1].header.frame_id == "finger_base"
    assert probe.tips[-1].point.x == pytest.approx(truth.tip[0], abs=0.005)
    assert probe.wrenches[-1].header.frame_id == "ft_sensor"
    assert spin_until(executor, lambda: probe.status("transport") is not None, timeout=10.0)
    transport = probe.status("transport")
    assert transport is not None and transport["hub_port"] == str(node.hub_port)
    simulation = probe.status("simulation")
    assert simulation is not None
    assert float(simulation["real_time_factor"]) > 0.0  # a figure, not a timing goal
    assert int(simulation["cycles"]) > 0
    # The bridge boots for 50 ms of simulated time, then waits for commands.
    assert spin_until(
        executor, lambda: (probe.status("bridge") or {}).get("state") == "READY", timeout=10.0
    )
    bridge = probe.status("bridge")
    assert bridge is not None and bridge["boot_count"] == "1"


def test_a_context_shut_down_under_the_running_loop_stops_nothing(sim: Any, spin_until: Any) -> None:
    """SIGINT shuts rclpy down (its handler) before ``destroy_node`` stops the loop thread:
    the ground truth published meanwhile is dropped, and the loop neither dies nor logs an
    error with a traceback."""
    import threading

    import rclpy

    node, probe, executor = sim
    assert spin_until(executor, lambda: bool(probe.joints))
    rclpy.try_shutdown(context=node.context)
    passed = threading.Event()
    count = [0]

    def after(runner: Any) -> None:
        count[0] += 1
        if count[0] > 3 * node._truth_every:  # at least two ground-truth publications due
            passed.set()

    node.runner.add_cycle_hook(after)
    assert passed.wait(5.0), "the loop stopped stepping"
    assert node.runner.running and node.runner.error is None, node.runner.error


def test_a_publication_error_with_a_live_context_stops_the_loop(sim: Any, spin_until: Any) -> None:
    """The shutdown case above must not swallow a real error: with the context up, a
    failing publication stops the loop and is kept as its error."""
    node, probe, executor = sim
    assert spin_until(executor, lambda: bool(probe.joints))

    def broken(sim_stamp: Any = None) -> None:
        raise RuntimeError("publisher broke")

    node._publish_truth = broken
    assert spin_until(executor, lambda: node.runner.error is not None, timeout=5.0)
    assert "publisher broke" in str(node.runner.error)


def test_external_wrench_reaches_the_plant(sim: Any, spin_until: Any) -> None:
    node, probe, executor = sim
    message = WrenchStamped()
    message.header.frame_id = "finger_base"
    message.wrench.force.x, message.wrench.force.y = 0.5, -1.0
    assert spin_until(executor, lambda: probe.wrench_pub.get_subscription_count() > 0, timeout=10.0)
    probe.wrench_pub.publish(message)
    assert spin_until(executor, lambda: node.external_force == (0.5, -1.0), timeout=10.0)
    assert node.runner.plant._f_ext == [0.5, -1.0]
    wrong = WrenchStamped()
    wrong.header.frame_id = "tool"
    wrong.wrench.force.x = 3.0
    probe.wrench_pub.publish(wrong)
    assert spin_until(executor, lambda: node.rejected_wrenches == 1, timeout=10.0)
    assert node.external_force == (0.5, -1.0)
    assert spin_until(
        executor,
        lambda: (probe.status("simulation") or {}).get("external_force [N]") == "0.500, -1.000",
        timeout=10.0,
    )


def test_faults_is_set_to_none_from_the_start(sim: Any) -> None:
    """``ros2 param get /sim faults`` answers [] (a string array), not "Parameter not set"."""
    node, _probe, _executor = sim
    parameter = node.get_parameter("faults")
    assert parameter.type_ == Parameter.Type.STRING_ARRAY and list(parameter.value) == []


def test_faults_by_parameter_and_services_show_on_the_bus(sim: Any, spin_until: Any) -> None:
    node, _probe, executor = sim
    bus = open_bus("socketcand", "can0", kwargs={"port": node.hub_port})
    try:
        assert node._transport.hub is not None and node._transport.hub.wait_for_clients(1, 10.0)
        # Parameter: a bad entry rejects the whole set, a good set applies.
        (result,) = node.set_parameters([Parameter("faults", value=["ft_stopped", "melt_down"])])
        assert not result.successful and "melt_down" in result.reason
        assert node.runner.faults() == ()
        (result,) = node.set_parameters([Parameter("faults", value=["ft_stopped", "bridge_fault"])])
        assert result.successful
        assert {f.kind for f in node.runner.faults()} == {FaultKind.FT_STOPPED, FaultKind.BRIDGE_FAULT}
        seen_fault = any(beat.state is BridgeState.FAULT for beat in _heartbeats(bus, executor, 5.0))
        assert seen_fault
        # No F/T frame while stopped.
        deadline = time.monotonic() + 0.3
        while time.monotonic() < deadline:
            message = bus.recv(timeout=0.01)
            assert message is None or message.arbitration_id not in (0x1C0, 0x1C1)
        # Removing an entry clears that fault only.
        (result,) = node.set_parameters([Parameter("faults", value=["ft_stopped"])])
        assert result.successful
        assert [f.kind for f in node.runner.faults()] == [FaultKind.FT_STOPPED]
        # Services.
        clear = node.create_client(Trigger, "/sim/clear_faults")
        response = _call(executor, spin_until, clear, Trigger.Request())
        assert response.success
        assert node.runner.faults() == ()
        assert list(node.get_parameter_or("faults").value or []) == []
        got_ft = False
        deadline = time.monotonic() + 5.0
        while not got_ft and time.monotonic() < deadline:
            message = bus.recv(timeout=0.05)
            if message is not None and not message.is_error_frame:
                got_ft = isinstance(decode(message.arbitration_id, bytes(message.data)), FtForce)
        assert got_ft
        reboot = node.create_client(Trigger, "/sim/reboot_bridge")
        response = _call(executor, spin_until, reboot, Trigger.Request())
        assert response.success
        assert any(beat.boot_count == 2 for beat in _heartbeats(bus, executor, 5.0))
        reset = node.create_client(Trigger, "/sim/reset_plant")
        assert _call(executor, spin_until, reset, Trigger.Request()).success
    finally:
        bus.shutdown()


def test_virtual_transport_and_port_file(ros_context: Any, config_dir: Any, tmp_path: Any) -> None:
    port_file = tmp_path / "port"
    node = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("transport", value="virtual"),
            Parameter("channel", value="sim-node-test"),
            Parameter("hub.port_file", value=str(port_file)),
            Parameter("config_dir", value=str(config_dir)),
            Parameter("faults", value=["ft_fault"]),
            *SLOW,
        ],
    )
    try:
        assert node.hub_port is None and not port_file.exists()
        assert [f.kind for f in node.runner.faults()] == [FaultKind.FT_FAULT]
        with can.Bus(interface="virtual", channel="sim-node-test") as bus:
            deadline = time.monotonic() + 5.0
            frame = None
            while time.monotonic() < deadline and not isinstance(frame, FtForce):
                message = bus.recv(timeout=0.1)
                if message is not None:
                    frame = decode(message.arbitration_id, bytes(message.data))
            assert isinstance(frame, FtForce) and frame.status.name == "FAULT"
        assert node.get_parameter("can.cycle_rate").value == 250.0
        assert node.runner.bridge.config.cycle_rate == 250.0
        assert node.runner.max_lag == node.runner.period  # max_lag 0: one period
    finally:
        node.destroy_node()


def test_max_lag_reaches_the_real_time_schedule(ros_context: Any, config_dir: Any) -> None:
    node = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("transport", value="virtual"),
            Parameter("channel", value="sim-node-max-lag"),
            Parameter("config_dir", value=str(config_dir)),
            Parameter("max_lag", value=0.0002),
            Parameter("min_gap", value=0.0007),
            *SLOW,
        ],
    )
    try:
        assert node.runner.max_lag == 0.0002
        assert node.runner.min_gap == 0.0007
        assert node.get_parameter("max_lag").value == 0.0002
    finally:
        node.destroy_node()


def test_hub_port_file_and_bad_config(ros_context: Any, config_dir: Any, tmp_path: Any) -> None:
    from finger_sim.errors import FingerSimError

    port_file = tmp_path / "port"
    node = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("hub.port", value=0),
            Parameter("hub.port_file", value=str(port_file)),
            Parameter("config_dir", value=str(config_dir)),
            *SLOW,
        ],
    )
    try:
        assert int(port_file.read_text()) == node.hub_port > 0
    finally:
        node.destroy_node()
    with pytest.raises(FingerSimError):
        SimNode(context=ros_context, parameter_overrides=[Parameter("config_dir", value=str(tmp_path))])
    with pytest.raises(FingerSimError):
        SimNode(
            context=ros_context,
            parameter_overrides=[
                Parameter("transport", value="virtual"),
                Parameter("config_dir", value=str(config_dir)),
                Parameter("faults", value=["nonsense"]),
            ],
        )


def test_executable_serves_the_hub_and_stops_on_sigint(tmp_path: Any, repo_root: Any) -> None:
    """``finger-sim --ros-args ...`` as a process: the port file, a heartbeat on the
    hub, a clean exit (code 0) on SIGINT."""
    import os
    import signal
    import subprocess
    import sys

    port_file = tmp_path / "port"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "finger_sim.sim_node",
            "--ros-args",
            "-p",
            "hub.port:=0",
            "-p",
            f"hub.port_file:={port_file}",
            "-p",
            "can.cycle_rate:=250.0",
            "-p",
            "can.ft_rate:=125.0",
        ],
        cwd=repo_root,
        env=os.environ.copy(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 30.0
        while not (port_file.exists() and port_file.read_text().strip()) and time.monotonic() < deadline:
            assert process.poll() is None, process.communicate()[0]
            time.sleep(0.05)
        port = int(port_file.read_text())
        bus = open_bus("socketcand", "can0", kwargs={"port": port})
        try:
            beat = None
            deadline = time.monotonic() + 10.0
            while beat is None and time.monotonic() < deadline:
                message = bus.recv(timeout=0.1)
                if message is not None and message.arbitration_id == 0x700:
                    beat = decode(message.arbitration_id, bytes(message.data))
            assert isinstance(beat, Heartbeat)
        finally:
            bus.shutdown()
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=20.0)
        assert process.returncode == 0, output
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()


def test_lockstep_a_stamped_external_wrench_waits_for_its_simulated_time(
    ros_context: Any, config_dir: Any, spin_until: Any
) -> None:
    """Lock step: a stamp is simulated time, and the force waits for it (the plant is
    frozen at t = 0 until a host enables the drives); an unstamped one acts at once."""
    node = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("transport", value="virtual"),
            Parameter("channel", value=f"lockstep-wrench-{time.monotonic_ns()}"),
            Parameter("config_dir", value=str(config_dir)),
            Parameter("lockstep.enabled", value=True),
            *SLOW,
        ],
    )
    probe = Probe(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(probe.node)
    try:
        assert spin_until(executor, lambda: probe.wrench_pub.get_subscription_count() > 0, timeout=10.0)
        later = WrenchStamped()
        later.header.stamp.sec = 5
        later.wrench.force.y = 2.0
        probe.wrench_pub.publish(later)
        assert spin_until(executor, lambda: node.runner.scheduled_forces == 1, timeout=10.0)
        assert node.runner.plant.external_force == (0.0, 0.0)
        assert node.late_wrenches == 0
        now = WrenchStamped()
        now.wrench.force.x = -0.5
        probe.wrench_pub.publish(now)
        assert spin_until(executor, lambda: node.runner.plant.external_force == (-0.5, 0.0), timeout=10.0)
        assert node.runner.scheduled_forces == 1  # the stamped one still waits
    finally:
        executor.shutdown()
        probe.node.destroy_node()
        node.destroy_node()
