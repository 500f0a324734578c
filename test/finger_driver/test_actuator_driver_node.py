"""The actuator_driver lifecycle node against the simulator's bridge.

Real rclpy nodes: the driver and a test-side client (publishes effort commands, reads
/joint_states and /diagnostics, calls the lifecycle and Trigger services) on one
SingleThreadedExecutor; the simulated bridge runs in real time in its own thread on
python-can's in-process ``virtual`` bus (one channel per test) or behind the CAN hub
(socketcand over TCP on 127.0.0.1). Every fault is injected with the simulator's fault
injection and the resulting state and counters asserted. Tests wait on conditions
with deadlines (``spin_until``), never on fixed sleeps.

The simulated finger lies horizontal here (no gravity in its plane) so that enabling
the drives with a zero command holds it still, and the timeouts that depend on
wall-clock scheduling (bridge watchdog, feedback silence) are relaxed: the machine is
shared and the simulator runs in the same process.
"""

from __future__ import annotations

import itertools
import math
import queue
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
can = pytest.importorskip("can")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from finger_control.params_file import load_params  # noqa: E402
from finger_driver.actuator_core import ActuatorFault, DriverMode, SystemFault  # noqa: E402
from finger_driver.actuator_driver_node import ActuatorDriverNode  # noqa: E402
from finger_driver.control_stack import make_executor  # noqa: E402
from finger_driver.driver_reports import Level  # noqa: E402
from finger_sim.can_hub import CanHub  # noqa: E402
from finger_sim.faults import Fault  # noqa: E402
from finger_sim.sim_runner import SimBridgeRunner  # noqa: E402

pytestmark = pytest.mark.ros

SIM_OVERRIDES = {"gravity": [0.0, 0.0, -9.81], "can.watchdog_timeout": 0.3}
# On a loaded shared machine the simulator falls behind real time: the drives may show on
# later than 0.2 s after enabling (a spurious DRIVE_OFF in bring_up), and its 10 Hz
# heartbeat may come further apart than 0.5 s (reported as lost). CI runs saw no feedback
# for 0.71 s and, later, for 1.25 s in mid-test (the simulator's loop thread logged receive
# waits of under 1 ms that took 0.24-1.25 s, a dozen in one test: the stuck waits of the
# README's *Lock step*, here on python-can's virtual bus): tests that want the timeout
# set their own.
DRIVER_OVERRIDES = {
    "feedback_timeout": 3.0,  # above those 1.25 s
    "diagnostics_period": 0.2,
    "configure_timeout": 3.0,
    "enable_timeout": 1.0,
    "heartbeat_timeout": 3.0,
}
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class Rig:
    """The simulated bridge, the driver node and a test client, wired together."""

    def __init__(
        self,
        config_dir: Path,
        spin_until: Callable[..., bool],
        driver_overrides: dict[str, Any],
        hub: CanHub | None,
        start_sim: bool,
        *,
        events_executor: bool = False,
    ) -> None:
        self._spin_until = spin_until
        self.closed = False
        self.channel = f"drv-{uuid.uuid4().hex[:8]}"
        self.hub = hub
        sim_bus = (
            hub.local_bus("can0") if hub is not None else can.Bus(interface="virtual", channel=self.channel)
        )
        self.sim = SimBridgeRunner.from_config_dir(config_dir, sim_bus, overrides=SIM_OVERRIDES, own_bus=True)
        if start_sim:
            self.sim.start()
        try:
            self._make_nodes(config_dir, driver_overrides, hub, events_executor)
        except BaseException:
            # A driver that refused its parameters must not leave the simulator's 1 kHz loop
            # and a half-made node running into every later test.
            self.sim.shutdown()
            for name in ("driver", "client"):
                node = getattr(self, name, None)
                if node is not None:
                    node.destroy_node()
            if hasattr(self, "context"):
                rclpy.try_shutdown(context=self.context)
            raise

    def _make_nodes(
        self, config_dir: Path, driver_overrides: dict[str, Any], hub: CanHub | None, events_executor: bool
    ) -> None:
        params = load_params(
            [config_dir / "finger.yaml", config_dir / "hardware.yaml", config_dir / "driver.yaml"],
            node_name="actuator_driver",
        )
        if hub is not None:
            params.update(
                interface="socketcand", channel="can0", bus_kwargs=f"host=127.0.0.1,port={hub.port}"
            )
        else:
            params.update(interface="virtual", channel=self.channel, bus_kwargs="")
        params.update(DRIVER_OVERRIDES)
        params.update(driver_overrides)
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        overrides = [Parameter(k, value=v) for k, v in params.items() if v is not None]
        self.driver = ActuatorDriverNode(context=self.context, parameter_overrides=overrides)
        self.client = rclpy.create_node(f"driver_test_{self.channel.replace('-', '_')}", context=self.context)
        self.executor: Any = (
            make_executor(context=self.context)
            if events_executor
            else SingleThreadedExecutor(context=self.context)
        )
        self.executor.add_node(self.driver)
        self.executor.add_node(self.client)
        self.joints: list[JointState] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.client.create_subscription(
            JointState, "/joint_states", self.joints.append, qos_profile_sensor_data
        )
        self.client.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, RELIABLE)
        self.commands = self.client.create_publisher(Float64MultiArray, "/finger/effort_command", RELIABLE)
        name = self.driver.get_name()
        self.change_state_client = self.client.create_client(ChangeState, f"/{name}/change_state")
        self.get_state_client = self.client.create_client(GetState, f"/{name}/get_state")
        self.estop_client = self.client.create_client(Trigger, f"/{name}/estop")
        self.reset_client = self.client.create_client(Trigger, f"/{name}/reset")

    # ------------------------------------------------------------ helpers
    def spin_until(self, predicate: Callable[[], bool], timeout: float = 5.0) -> bool:
        return self._spin_until(self.executor, predicate, timeout)

    def call(self, client: Any, request: Any, timeout: float = 20.0) -> Any:
        assert self.spin_until(client.service_is_ready, timeout), f"service {client.srv_name} not ready"
        future = client.call_async(request)
        assert self.spin_until(future.done, timeout), f"service {client.srv_name} did not answer"
        return future.result()

    def transition(self, transition_id: int) -> bool:
        request = ChangeState.Request()
        request.transition.id = transition_id
        return bool(self.call(self.change_state_client, request).success)

    def state(self) -> str:
        return str(self.call(self.get_state_client, GetState.Request()).current_state.label)

    def bring_up(self) -> None:
        assert self.transition(Transition.TRANSITION_CONFIGURE)
        assert self.transition(Transition.TRANSITION_ACTIVATE)
        assert self.spin_until(lambda: self.mode() is DriverMode.ENABLED)
        assert self.spin_until(lambda: all(self.drives()[1]))
        # Torque ramps in over ramp_time after enabling: tests check exact efforts after it.
        assert self.spin_until(lambda: self.snapshot().soft_start_remaining == 0.0)

    def command(self, torques: list[float]) -> None:
        # A reliable message published before discovery matched the driver's
        # subscription is lost: wait for the match first.
        assert self.spin_until(lambda: self.commands.get_subscription_count() > 0), "driver not subscribed"
        self.commands.publish(Float64MultiArray(data=torques))

    def mode(self) -> DriverMode | None:
        snap = self.driver.snapshot()
        return None if snap is None else snap.mode

    def snapshot(self) -> Any:
        snap = self.driver.snapshot()
        assert snap is not None
        return snap

    def drives(self) -> tuple[tuple[float, ...], tuple[bool, ...]]:
        with self.sim.lock:
            return self.sim.bridge.drives

    def status(self, suffix: str) -> DiagnosticStatus | None:
        for array in reversed(self.diagnostics):
            for status in array.status:
                if status.name.endswith(suffix):
                    return status
        return None

    def value(self, suffix: str, key: str) -> str | None:
        status = self.status(suffix)
        if status is None:
            return None
        return next((kv.value for kv in status.values if kv.key == key), None)

    def fresh_diagnostics(self, predicate: Callable[[], bool], timeout: float = 5.0) -> bool:
        """Wait for a /diagnostics message published after now that satisfies ``predicate``."""
        self.diagnostics.clear()
        return self.spin_until(lambda: bool(self.diagnostics) and predicate(), timeout)

    def assert_safe(self) -> None:
        """Fault latched, torque off at the host and at the bridge, node alive (a
        pair missing: no joint states, but the all-clear command still goes out)."""
        assert self.spin_until(lambda: self.mode() is DriverMode.FAULT, 5.0), self.snapshot()
        assert self.spin_until(lambda: not any(self.drives()[1]), 5.0), self.drives()
        assert self.snapshot().applied == (0.0, 0.0, 0.0, 0.0)
        sent = self.snapshot().frames_sent  # still commanding (all clear) every cycle
        assert self.spin_until(lambda: self.snapshot().frames_sent > sent + 5, 5.0)

    def close(self) -> None:
        """Idempotent; every step runs even when one fails (a node left alive keeps its name's
        rosout publisher registered, and its DDS participant lives on, into later tests)."""
        if self.closed:
            return
        self.closed = True
        # Not context.destroy(): a participant destroyed at once, just before the next test
        # creates its own, left that test's services unmatched for 20 s, every time.
        steps = (self.sim.shutdown, self.executor.shutdown, self.driver.destroy_node,
                 self.client.destroy_node, lambda: rclpy.try_shutdown(context=self.context))
        errors = []
        for step in steps:
            try:
                step()
            except Exception as err:  # report after all steps ran
                errors.append(err)
        if errors:
            raise errors[0]


@pytest.fixture
def make_rig(config_dir: Path, spin_until: Callable[..., bool]) -> Iterator[Callable[..., Rig]]:
    rigs: list[Rig] = []

    def make(
        start_sim: bool = True,
        hub: CanHub | None = None,
        events_executor: bool = False,
        **driver_overrides: Any,
    ) -> Rig:
        rig = Rig(config_dir, spin_until, driver_overrides, hub, start_sim, events_executor=events_executor)
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.close()


@pytest.fixture
def rig(make_rig: Callable[..., Rig]) -> Rig:
    """A rig with the driver active (torque enabled)."""
    r = make_rig()
    r.bring_up()
    return r


# ---------------------------------------------------------------- lifecycle


def test_lifecycle_through_the_change_state_service(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig()
    assert rig.state() == "unconfigured"
    assert rig.driver.snapshot() is None
    assert rig.transition(Transition.TRANSITION_CONFIGURE)
    assert rig.state() == "inactive"
    assert rig.spin_until(lambda: len(rig.joints) > 5)  # states flow while inactive
    assert not any(rig.drives()[1])
    assert rig.transition(Transition.TRANSITION_ACTIVATE)
    assert rig.state() == "active"
    assert rig.spin_until(lambda: all(rig.drives()[1]))
    assert rig.transition(Transition.TRANSITION_DEACTIVATE)
    assert rig.state() == "inactive"
    assert rig.spin_until(lambda: not any(rig.drives()[1]))
    assert rig.mode() is DriverMode.DISABLED
    assert rig.transition(Transition.TRANSITION_CLEANUP)
    assert rig.state() == "unconfigured" and rig.driver.snapshot() is None
    assert rig.transition(Transition.TRANSITION_CONFIGURE)  # the bus opens again
    assert rig.spin_until(lambda: rig.snapshot().cycles > 5)
    assert rig.transition(Transition.TRANSITION_INACTIVE_SHUTDOWN)
    assert rig.state() == "finalized" and rig.driver.snapshot() is None


def test_configure_fails_without_a_bridge(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig(start_sim=False, configure_timeout=0.3)
    assert not rig.transition(Transition.TRANSITION_CONFIGURE)
    assert rig.state() == "unconfigured" and rig.driver.snapshot() is None


def test_configure_fails_without_hardware_params(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig(**{"pots.gain": None})
    assert not rig.transition(Transition.TRANSITION_CONFIGURE)
    assert rig.state() == "unconfigured"


def test_configure_fails_when_an_actuator_does_not_answer(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig(configure_timeout=0.5)
    rig.sim.inject(Fault.parse("actuator_no_response actuator=2"))
    assert not rig.transition(Transition.TRANSITION_CONFIGURE)
    assert rig.state() == "unconfigured"


def test_autostart_goes_active(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig(autostart=True)
    assert rig.spin_until(lambda: rig.driver.lifecycle_label == "active", 8.0)
    assert rig.state() == "active"
    assert rig.spin_until(lambda: all(rig.drives()[1]))


def test_open_bus_error_is_reported(make_rig: Callable[..., Rig]) -> None:
    from finger_sim.stack import free_port

    # A known interface whose bus cannot open: the configure transition fails, the node stays.
    kwargs = f"host=127.0.0.1,port={free_port()},connect_timeout=0.2"
    rig = make_rig(interface="socketcand", bus_kwargs=kwargs)
    assert not rig.transition(Transition.TRANSITION_CONFIGURE)
    assert rig.state() == "unconfigured"


def test_an_unknown_interface_is_refused_at_start(make_rig: Callable[..., Rig]) -> None:
    from finger_driver.errors import CanBusConfigError

    with pytest.raises(CanBusConfigError, match=r"interface = 'no_such_interface'.*socketcan"):
        make_rig(interface="no_such_interface")


# ---------------------------------------------------------------- joint states and commands


def test_joint_states_match_the_plant(rig: Rig) -> None:
    assert rig.spin_until(lambda: len(rig.joints) > 20)
    msg = rig.joints[-1]
    truth = rig.sim.ground_truth()
    assert list(msg.name) == ["joint1", "joint2", "joint3", "joint4", "joint5"]
    lsb = 1.0 / 651.9  # [rad] one pot count
    for joint in (0, 2, 3, 4):
        assert msg.position[joint] == pytest.approx(truth.joint_angles[joint], abs=8 * lsb)
    t1, t2, t3, t4, t5 = msg.position
    assert t2 == pytest.approx(truth.joint_angles[1], abs=0.03)  # eq (7) sums four pots
    assert t2 == pytest.approx(math.remainder(t3 + t4 + t5 - t1, 2 * math.pi), abs=1e-9)
    # At rest: the velocities are pot noise (0.8 counts, ~0.7 rad/s rms through the 50 Hz
    # filter, correlated over ~3 ms; theta2 sums four pots) and average out to ~0.
    assert rig.spin_until(lambda: len(rig.joints) > 400)
    recent = np.array([m.velocity for m in rig.joints[-400:]])
    assert np.all(np.isfinite(recent)) and np.all(np.abs(recent.mean(axis=0)) < 0.5)
    assert list(msg.effort) == [0.0] * 5
    # the four pots agree with the geometry (FiveBar.closure_residual), within pot noise
    assert rig.fresh_diagnostics(lambda: rig.value("driver", "closure_residual_mm") not in (None, "nan"))
    assert float(rig.value("driver", "closure_residual_mm") or "nan") < 1.0


def test_effort_command_applied_clamped_and_rejected(make_rig: Callable[..., Rig]) -> None:
    # Torques inside the motors' 0.02 N*m dead band: the finger stays put. A low host
    # limit on joint 5 shows the clamping.
    rig = make_rig(**{"actuators.torque_limit": [1.5, 1.5, 1.0, 0.015]})
    rig.bring_up()
    command = [0.01, -0.012, 0.005, 5.0]

    def streamed(predicate: Callable[[], bool]) -> Callable[[], bool]:
        # Keep commanding while waiting, as a controller does: one command alone ramps
        # to zero after command_timeout (50 ms).
        def check() -> bool:
            rig.command(command)
            return predicate()

        return check

    assert rig.spin_until(streamed(lambda: bool(rig.joints) and rig.joints[-1].effort[4] == 0.015))
    assert list(rig.joints[-1].effort) == [0.01, 0.0, -0.012, 0.005, 0.015]
    assert rig.spin_until(streamed(lambda: rig.drives()[0] == (0.01, -0.012, 0.005, 0.015)))
    rig.command([0.1, 0.1, 0.1])
    rig.command([0.1, math.nan, 0.1, 0.1])
    assert rig.spin_until(lambda: sum(rig.snapshot().commands_rejected.values()) == 2)
    assert rig.snapshot().commands_rejected == {"wrong_length": 1, "not_finite": 1}
    assert rig.fresh_diagnostics(lambda: rig.value("command", "rejected") == "2")
    # Every streamed command had joint 5 clamped, and only joint 5.
    clamped = rig.snapshot().commands_clamped
    assert clamped >= 1
    assert rig.value("command", "clamped") == rig.value("joint5", "clamp_count") == str(clamped)
    assert rig.value("joint1", "clamp_count") == "0"
    assert rig.mode() is DriverMode.ENABLED


def test_stale_command_ramps_to_zero(rig: Rig) -> None:
    start = len(rig.joints)
    rig.command([0.015, 0.015, 0.015, 0.015])  # inside the motors' dead band
    # The one command lives command_timeout (50 ms): look at every joint state since it,
    # not only the latest one when the test thread gets to look.
    assert rig.spin_until(lambda: any(m.effort[0] == 0.015 for m in rig.joints[start:]))
    assert rig.spin_until(lambda: rig.joints[-1].effort[0] == 0.0, 3.0)  # no further command
    snap = rig.snapshot()
    assert snap.command_timeouts == 1 and snap.command_stale and snap.mode is DriverMode.ENABLED
    assert rig.fresh_diagnostics(lambda: rig.status("command") is not None)
    status = rig.status("command")
    assert status is not None and status.level == DiagnosticStatus.WARN


def test_estop_latches_until_reset(rig: Rig) -> None:
    response = rig.call(rig.estop_client, Trigger.Request())
    assert response.success and "estop" in response.message
    assert rig.spin_until(lambda: not any(rig.drives()[1]))
    assert rig.mode() is DriverMode.ESTOP
    rig.command([0.015, 0.015, 0.015, 0.015])
    assert rig.spin_until(lambda: rig.snapshot().commands_accepted == 1)
    assert not any(rig.drives()[1])  # still latched
    response = rig.call(rig.reset_client, Trigger.Request())
    assert response.success, response.message
    assert rig.spin_until(lambda: all(rig.drives()[1]))
    assert rig.mode() is DriverMode.ENABLED


def test_services_without_bus_answer_false(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig()
    assert not rig.call(rig.estop_client, Trigger.Request()).success
    assert not rig.call(rig.reset_client, Trigger.Request()).success


def test_diagnostics_report_every_part(rig: Rig) -> None:
    assert rig.fresh_diagnostics(lambda: rig.status("joint5") is not None)
    names = {s.name for s in rig.diagnostics[-1].status}
    assert names == {
        f"actuator_driver: {p}"
        for p in ("driver", "bus", "command", "cycle", "joint1", "joint3", "joint4", "joint5")
    }
    assert int(rig.value("bus", "frames_sent") or 0) > 0
    assert int(rig.value("bus", "frames_received") or 0) > 0
    assert rig.value("bus", "bridge_state") == "ACTIVE"
    assert rig.value("joint1", "temperature_c") not in (None, "none")
    assert float(rig.value("cycle", "period_mean_ms") or 0) > 0.0
    driver = rig.status("driver")
    assert driver is not None and driver.level == DiagnosticStatus.OK


# ---------------------------------------------------------------- faults from the simulator


def test_unknown_ids_ignored_and_counted(rig: Rig) -> None:
    rig.sim.inject(Fault.parse("foreign_frames rate=1 can_id=0x555"))
    assert rig.spin_until(lambda: rig.snapshot().unknown_ids >= 10)
    assert rig.mode() is DriverMode.ENABLED and all(rig.drives()[1])
    with can.Bus(interface="virtual", channel=rig.channel) as other:  # an extended-id frame too
        before = rig.snapshot().unknown_ids
        other.send(can.Message(arbitration_id=0x180, is_extended_id=True, data=bytes(8)))
        assert rig.spin_until(lambda: rig.snapshot().unknown_ids > before)
    assert rig.mode() is DriverMode.ENABLED
    assert rig.fresh_diagnostics(lambda: int(rig.value("bus", "unknown_ids") or 0) >= 10)


def test_corrupt_feedback_three_in_a_row_faults(rig: Rig) -> None:
    rig.sim.inject(Fault.parse("corrupt_frames rate=1 can_id=0x181"))
    rig.assert_safe()
    snap = rig.snapshot()
    assert snap.crc_errors + snap.malformed >= 3
    assert [bool(a.faults & ActuatorFault.BAD_FRAMES) for a in snap.actuators] == [False, False, True, True]
    assert rig.fresh_diagnostics(lambda: "BAD_FRAMES" in (rig.value("joint4", "faults") or ""))
    status = rig.status("driver")
    assert status is not None and status.level == DiagnosticStatus.ERROR
    rig.sim.clear_faults()

    # Frames corrupted just before the clear may still be in flight and latch a new fault
    # right after a reset: reset again then, as an operator would.
    def reset_and_drives_on() -> bool:
        if not rig.call(rig.reset_client, Trigger.Request()).success:
            return False
        return rig.spin_until(lambda: all(rig.drives()[1]), 1.0)

    assert rig.spin_until(reset_and_drives_on, 8.0), repr(rig.snapshot())[:2000]


def test_repeated_counter_three_in_a_row_faults(rig: Rig) -> None:
    rig.sim.inject(Fault.parse("stale_counter can_id=0x180"))
    rig.assert_safe()
    snap = rig.snapshot()
    assert snap.counter_errors >= 3
    assert [bool(a.faults & ActuatorFault.BAD_FRAMES) for a in snap.actuators] == [True, True, False, False]


def test_missing_feedback_for_three_cycles_faults(rig: Rig) -> None:
    rig.sim.inject(Fault.parse("drop_frames rate=1 can_id=0x181"))
    rig.assert_safe()
    snap = rig.snapshot()
    assert snap.incomplete_cycles >= 3
    assert [bool(a.faults & ActuatorFault.NO_FEEDBACK) for a in snap.actuators] == [False, False, True, True]


def test_feedback_silence_times_out(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig(feedback_timeout=0.1)
    rig.bring_up()
    rig.sim.stop()
    assert rig.spin_until(lambda: rig.mode() is DriverMode.FAULT)
    # The two feedback pairs time out a cycle or so apart: wait for both.
    assert rig.spin_until(lambda: all(a.faults & ActuatorFault.NO_FEEDBACK for a in rig.snapshot().actuators))
    assert rig.mode() is DriverMode.FAULT
    assert rig.snapshot().applied == (0.0,) * 4


def test_pot_open_wire_faults_joint(rig: Rig) -> None:
    rig.sim.inject(Fault.parse("pot_open_wire actuator=2 level=4095"))
    rig.assert_safe()
    snap = rig.snapshot()
    assert snap.actuators[2].faults & ActuatorFault.OUT_OF_RANGE and snap.actuators[2].pot_counts == 4095
    # The executor may not have delivered the fault cycle's joint states yet (a CI run read
    # an older one): wait for one published after the fault.
    assert rig.spin_until(lambda: bool(rig.joints) and math.isnan(rig.joints[-1].position[3]))
    msg = rig.joints[-1]
    assert math.isnan(msg.position[3]) and math.isnan(msg.position[1])
    assert math.isfinite(msg.position[0])
    reset = rig.call(rig.reset_client, Trigger.Request())
    assert not reset.success and "joint4" in reset.message


def test_pot_noise_burst_is_an_impossible_jump(rig: Rig) -> None:
    rig.sim.inject(Fault.parse("pot_noise_burst actuator=1 std=300"))
    rig.assert_safe()
    faults = rig.snapshot().actuators[1].faults
    assert faults & (ActuatorFault.JUMP | ActuatorFault.OUT_OF_RANGE)
    # The joint states taken so far may still be from before the fault (a sensor-data
    # reader holds the newest few): wait for one published after it.
    assert rig.spin_until(lambda: math.isnan(rig.joints[-1].position[2]))


def test_locked_actuator_reported_as_motor_fault(rig: Rig) -> None:
    rig.sim.inject(Fault.parse("locked_actuator actuator=0"))
    rig.assert_safe()
    assert rig.snapshot().actuators[0].faults & ActuatorFault.MOTOR_FAULT
    assert math.isfinite(rig.joints[-1].position[0])  # the pot still reads


def test_on_the_events_executor_a_latched_fault_still_deactivates_the_lifecycle(
    make_rig: Callable[..., Rig],
) -> None:
    """The one-process stack's executor (rclpy's EventsExecutor) has no guard conditions:
    the receive thread's restart of the driver's one-shot fault timer hands the fault to
    the lifecycle; ``~/reset`` then activates it again."""
    rig = make_rig(events_executor=True)
    assert type(rig.executor).__name__ == "EventsExecutor"  # this rclpy has it
    rig.bring_up()
    rig.sim.inject(Fault.parse("locked_actuator actuator=0"))
    assert rig.spin_until(lambda: rig.mode() is DriverMode.FAULT)
    assert rig.spin_until(lambda: rig.driver.lifecycle_label == "inactive")
    assert rig.state() == "inactive"
    rig.sim.clear_faults()
    assert rig.spin_until(lambda: rig.call(rig.reset_client, Trigger.Request()).success, 8.0)
    assert rig.state() == "active"


def test_actuator_no_response(rig: Rig) -> None:
    rig.sim.inject(Fault.parse("actuator_no_response actuator=3"))
    rig.assert_safe()
    assert rig.snapshot().actuators[3].faults & ActuatorFault.NO_RESPONSE


def test_bus_off_goes_safe_and_node_survives(rig: Rig) -> None:
    rig.sim.inject(Fault.parse("bus_off duration=0.2"))
    rig.assert_safe()
    snap = rig.snapshot()
    assert snap.system_faults & SystemFault.BUS_ERROR and snap.error_frames >= 3
    # the bridge comes back (its watchdog tripped): reset re-enables through an all-clear frame
    assert rig.spin_until(lambda: rig.call(rig.reset_client, Trigger.Request()).success, 5.0)
    assert rig.spin_until(lambda: all(rig.drives()[1]))


def test_bridge_fault_state(rig: Rig) -> None:
    rig.sim.inject(Fault.parse("bridge_fault"))
    rig.assert_safe()
    assert rig.snapshot().system_faults & SystemFault.BRIDGE_FAULT
    assert not rig.call(rig.reset_client, Trigger.Request()).success  # still in FAULT
    rig.sim.clear_faults()
    assert rig.spin_until(lambda: rig.call(rig.reset_client, Trigger.Request()).success, 5.0)
    assert rig.spin_until(lambda: all(rig.drives()[1]))


def test_bridge_reboot(rig: Rig) -> None:
    before = rig.snapshot().boot_count
    rig.sim.inject(Fault.parse("reboot"))
    rig.assert_safe()
    snap = rig.snapshot()
    assert snap.system_faults & SystemFault.BRIDGE_REBOOT and snap.boot_count == (before + 1) % 256


def test_send_failure_goes_safe_without_killing_the_node(rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    bus = rig.driver._bus

    def broken_send(msg: Any, timeout: float | None = None) -> None:
        raise can.CanOperationError("Transmit buffer full (bus-off)")

    monkeypatch.setattr(bus, "send", broken_send)
    assert rig.spin_until(lambda: rig.mode() is DriverMode.FAULT)
    snap = rig.snapshot()
    assert snap.system_faults & SystemFault.SEND_FAILED and snap.send_failures >= 1
    # no commands reach the bridge any more: its own watchdog turns the drives off
    assert rig.spin_until(lambda: not any(rig.drives()[1]), 5.0)
    count = len(rig.joints)
    assert rig.spin_until(lambda: len(rig.joints) > count + 5)  # still reading and publishing
    assert rig.fresh_diagnostics(lambda: int(rig.value("bus", "send_failures") or 0) >= 1)
    status = rig.status("bus")
    assert status is not None and status.level == DiagnosticStatus.ERROR


def test_receive_thread_survives_a_handler_exception(rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    core = rig.driver._core
    original = core.on_frame
    calls = {"n": 0}

    def flaky(can_id: int, data: bytes, now: float, defer: bool = False) -> Any:
        calls["n"] += 1
        if calls["n"] <= 3:
            raise RuntimeError("listener blew up")
        return original(can_id, data, now, defer)

    monkeypatch.setattr(core, "on_frame", flaky)
    count = len(rig.joints)
    assert rig.spin_until(lambda: len(rig.joints) > count + 10)
    assert rig.driver._pump is not None and rig.driver._pump.handler_errors == 3
    assert rig.fresh_diagnostics(lambda: rig.value("cycle", "handler_errors") == "3")


def test_a_host_stall_is_counted_and_logged_once(rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    # The receive thread stands still 60 ms in a frame handler (the host held it off):
    # counted as a host stall and logged once, by the next report or when the driver closes.
    real = rig.driver.get_logger()
    warnings: list[str] = []

    class Logger:
        def warning(self, text: str, **_: Any) -> None:
            warnings.append(text)

        def __getattr__(self, name: str) -> Any:
            return getattr(real, name)

    monkeypatch.setattr(rig.driver, "get_logger", Logger)
    rig.driver._diag_timer.cancel()  # the test makes the reports itself
    core = rig.driver._core
    assert core is not None
    original = core.on_frame
    stall_at = {5, 400}
    calls = {"n": 0}

    def stalling(can_id: int, data: bytes, now: float, defer: bool = False) -> Any:
        calls["n"] += 1
        if calls["n"] in stall_at:
            time.sleep(0.06)
        return original(can_id, data, now, defer)

    baseline = rig.snapshot().host_stalls
    monkeypatch.setattr(core, "on_frame", stalling)
    assert rig.spin_until(lambda: rig.snapshot().host_stalls > baseline)
    rig.driver.reports()
    rig.driver.reports()  # nothing new: no second line
    stalls = [w for w in warnings if "host stall(s) since the last report" in w]
    assert len(stalls) == 1, warnings
    counted = rig.snapshot().host_stalls
    assert rig.spin_until(lambda: calls["n"] > 400 and rig.snapshot().host_stalls > counted)
    rig.driver._close()  # the stall after the last report is not lost with the core
    stalls = [w for w in warnings if "host stall(s) since the last report" in w]
    assert len(stalls) == 2, warnings


def test_watchdog_trip_while_enabled_is_a_fault(rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    # The bridge stops hearing the host (its frames vanish on the way): it trips its
    # watchdog, the heartbeat says so at once, and the driver latches the fault.
    monkeypatch.setattr(rig.sim.bridge, "receive", lambda *args, **kwargs: None)
    rig.assert_safe()
    assert rig.snapshot().system_faults & (SystemFault.BRIDGE_WATCHDOG | SystemFault.DRIVE_OFF)


# ---------------------------------------------------------------- over the TCP hub


def test_over_the_can_hub(make_rig: Callable[..., Rig]) -> None:
    with CanHub(host="127.0.0.1", port=0) as hub:
        rig = make_rig(hub=hub)
        rig.bring_up()
        assert rig.spin_until(lambda: len(rig.joints) > 20)
        assert math.isfinite(rig.joints[-1].position[1])
        rig.command([0.015, 0.0, 0.0, 0.0])
        assert rig.spin_until(lambda: rig.drives()[0][0] == 0.015)
        rig.sim.inject(Fault.parse("pot_open_wire actuator=0 level=0"))
        rig.assert_safe()
        assert rig.snapshot().actuators[0].faults & ActuatorFault.OUT_OF_RANGE
        rig.close()  # before the hub goes


def test_parameters_validated_as_a_whole_and_applied(rig: Rig) -> None:
    result = rig.driver.set_parameters([Parameter("actuators.torque_limit", value=[1.0, 1.0, 1.0])])
    assert not result[0].successful and "torque_limit" in result[0].reason
    result = rig.driver.set_parameters([Parameter("command_timeout", value=0.2)])
    assert result[0].successful
    assert rig.driver._core is not None and rig.driver._core.config.command_timeout == 0.2
    # A stall threshold near the receive timeout would take every wait for frames for a
    # stall: refused, whichever of the two changes.
    result = rig.driver.set_parameters([Parameter("host_stall_threshold", value=0.004)])
    assert not result[0].successful and "idle_period" in result[0].reason
    result = rig.driver.set_parameters([Parameter("idle_period", value=0.01)])
    assert not result[0].successful and "host_stall_threshold" in result[0].reason
    result = rig.driver.set_parameters([Parameter("host_stall_threshold", value=0.03)])
    assert result[0].successful and rig.driver._core.config.host_stall_threshold == 0.03


def run_until_logged(command: list[str], text: str, timeout: float = 20.0) -> tuple[bool, int]:
    """Start ``command``, wait (deadline) for ``text`` on its stderr, SIGINT it; (seen, rc)."""
    process = subprocess.Popen(command, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(line) for line in process.stderr or []], daemon=True)
    reader.start()
    seen = False
    deadline = time.monotonic() + timeout
    try:
        while not seen and time.monotonic() < deadline:
            try:
                seen = text in lines.get(timeout=0.1)
            except queue.Empty:
                continue
    finally:
        process.send_signal(signal.SIGINT)
        rc = process.wait(timeout=10.0)
    return seen, rc


def test_executable_takes_ros_args_and_stops_on_sigint(config_dir: Path, repo_root: Path) -> None:
    command = [
        sys.executable,
        str(repo_root / "src/finger_driver/scripts/actuator_driver"),
        "--ros-args",
        *("--params-file", str(config_dir / "finger.yaml")),
        *("--params-file", str(config_dir / "hardware.yaml")),
        *("--params-file", str(config_dir / "driver.yaml")),
        *("-p", "actuator_driver:interface:=virtual", "-p", "actuator_driver:channel:=nobody-here"),
        *("-p", "actuator_driver:autostart:=true", "-p", "actuator_driver:configure_timeout:=0.2"),
    ]
    seen, rc = run_until_logged(command, "autostart: configure failed")
    assert seen and rc == 0


# ---------------------------------------------------------------- CAN path safety (issue 12)


def _hub_client(hub: CanHub) -> Any:
    """A third node on the hub: python-can's stock socketcand client."""
    return can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=hub.port)


def _thread_cpu_ticks(thread: threading.Thread) -> int:
    """CPU time [clock ticks] a thread of this process used so far (Linux /proc)."""
    fields = Path(f"/proc/self/task/{thread.native_id}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])  # utime + stime


def test_a_third_client_commanding_is_caught_and_reset_waits_for_it(
    make_rig: Callable[..., Rig], capfd: pytest.CaptureFixture[str]
) -> None:
    from finger_driver.actuator_core import FOREIGN_COMMANDER_REASON
    from finger_driver.protocol import TorqueCommand, encode

    with CanHub(host="127.0.0.1", port=0) as hub:
        rig = make_rig(hub=hub)
        rig.bring_up()
        with _hub_client(hub) as other:
            assert hub.wait_for_clients(2, 5.0)
            sniffed = None
            deadline = time.monotonic() + 5.0
            while sniffed is None and time.monotonic() < deadline:  # the driver's own frames
                message = other.recv(0.1)
                if message is not None and message.arbitration_id == 0x100:
                    sniffed = message
            assert sniffed is not None
            # A forged command: correct CRC, drives on, a small torque.
            can_id, data = encode(TorqueCommand((0.01, 0.0, 0.0, 0.0), (True,) * 4, 7))
            other.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            assert rig.spin_until(lambda: rig.mode() is DriverMode.FAULT)
            snap = rig.snapshot()
            assert snap.system_faults == SystemFault.FOREIGN_COMMANDER and snap.foreign_commands == 1
            assert FOREIGN_COMMANDER_REASON in snap.fault_reason and "counter 7" in snap.fault_reason
            # The latched fault shows in the lifecycle state.
            assert rig.spin_until(lambda: rig.driver.lifecycle_label == "inactive")
            assert rig.state() == "inactive"
            assert rig.fresh_diagnostics(lambda: rig.status("driver") is not None)
            driver = rig.status("driver")
            assert driver is not None and driver.level == DiagnosticStatus.ERROR
            assert FOREIGN_COMMANDER_REASON in driver.message
            bus = rig.status("bus")
            assert bus is not None and bus.level == DiagnosticStatus.ERROR
            # A replay of a sniffed frame is caught the same way; no reset while it goes on.
            other.send(sniffed)
            assert rig.spin_until(lambda: rig.snapshot().foreign_commands == 2)
            refused = rig.call(rig.reset_client, Trigger.Request())
            assert not refused.success and FOREIGN_COMMANDER_REASON in refused.message
        # The other node is gone: once it has been quiet, ~/reset brings the driver back.
        assert rig.spin_until(lambda: rig.call(rig.reset_client, Trigger.Request()).success, 8.0)
        assert rig.state() == "active"
        assert rig.spin_until(lambda: all(rig.drives()[1]))
        rig.close()
    log = capfd.readouterr().err
    faults = [line for line in log.splitlines() if "FAULT latched" in line]
    assert len(faults) == 1 and FOREIGN_COMMANDER_REASON in faults[0], faults
    assert sum("lifecycle active -> inactive" in line for line in log.splitlines()) == 1


def test_counter_errors_from_replays_are_caught_without_hearing_the_frames(
    make_rig: Callable[..., Rig],
) -> None:
    """The bridge reports what the driver cannot see itself (a sender it does not hear):
    replayed frames rejected by the bridge's counter rule raise heartbeat byte 2."""
    from finger_driver.actuator_core import FOREIGN_COMMANDER_REASON

    with CanHub(host="127.0.0.1", port=0) as hub:
        rig = make_rig(hub=hub)
        rig.bring_up()
        core = rig.driver._core
        assert core is not None
        original = core.on_frame

        def deaf(can_id: int, data: Any, now: float, defer: bool = False) -> Any:
            return None if can_id == 0x100 else original(can_id, data, now, defer)

        core.on_frame = deaf  # type: ignore[method-assign]  # the driver does not hear 0x100
        with _hub_client(hub) as other:
            assert hub.wait_for_clients(2, 5.0)
            sniffed = None
            while sniffed is None:
                message = other.recv(1.0)
                assert message is not None
                if message.arbitration_id == 0x100:
                    sniffed = message
            for _ in range(5):
                other.send(sniffed)
            assert rig.spin_until(lambda: rig.mode() is DriverMode.FAULT)
        snap = rig.snapshot()
        assert snap.system_faults == SystemFault.FOREIGN_COMMANDER and snap.foreign_counter_errors >= 1
        assert "heartbeat byte 2" in snap.fault_reason and FOREIGN_COMMANDER_REASON in snap.fault_reason
        rig.close()


def test_a_dead_hub_is_survived_and_reset_brings_the_driver_back(
    make_rig: Callable[..., Rig], config_dir: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    from finger_driver.ft_sensor_node import FtSensorNode

    hub = CanHub(host="127.0.0.1", port=0).start()
    port = hub.port
    # ~/reset must find the feedback stale within the wait below: not the rig's 3 s.
    rig = make_rig(hub=hub, reconnect_period=0.2, feedback_timeout=1.0)
    ft_params = load_params([config_dir / "hardware.yaml", config_dir / "driver.yaml"], node_name="ft_sensor")
    ft_params.update(
        interface="socketcand",
        channel="can0",
        bus_kwargs=f"host=127.0.0.1,port={port}",
        stale_timeout=0.3,
        reconnect_period=0.2,
    )
    overrides = [Parameter(k, value=v) for k, v in ft_params.items()]
    ft_own = FtSensorNode("ft_own", context=rig.context, parameter_overrides=overrides)
    ft_shared = FtSensorNode(
        "ft_shared", frame_source=rig.driver, context=rig.context, parameter_overrides=overrides
    )
    hub2: CanHub | None = None
    try:
        rig.executor.add_node(ft_own)
        rig.executor.add_node(ft_shared)
        rig.bring_up()
        assert rig.spin_until(lambda: ft_own.latest is not None and ft_shared.latest is not None)
        # The simulator dies, its hub with it: every client's stream ends.
        rig.sim.shutdown()
        hub.shutdown()
        assert rig.spin_until(lambda: rig.mode() is DriverMode.FAULT and rig.driver._pump is not None)
        pump = rig.driver._pump
        assert pump is not None and rig.spin_until(lambda: pump.losses == 1)
        snap = rig.snapshot()
        assert snap.system_faults & SystemFault.BUS_ERROR and "Traceback" not in snap.fault_reason
        assert rig.spin_until(lambda: rig.driver.lifecycle_label == "inactive")
        assert rig.state() == "inactive"
        own_pump = ft_own._pump
        assert own_pump is not None and rig.spin_until(lambda: own_pump.losses == 1)
        # No receive thread spins on the dead stream (one would use ~100 ticks a second).
        threads = (pump._thread, own_pump._thread)
        before = [_thread_cpu_ticks(t) for t in threads]
        start = time.monotonic()
        rig.spin_until(lambda: time.monotonic() - start > 1.0, 2.0)
        used = [_thread_cpu_ticks(t) - b for t, b in zip(threads, before, strict=True)]
        assert all(u < 30 for u in used), used
        # The true state on /diagnostics: the bus is lost, the bridge is not "ACTIVE".
        assert rig.fresh_diagnostics(lambda: rig.status("bus") is not None)
        bus = rig.status("bus")
        assert bus is not None and bus.level == DiagnosticStatus.ERROR
        assert "connection lost" in bus.message and "bridge ACTIVE" not in bus.message
        for node in (ft_own, ft_shared):
            (report,) = node.reports()
            assert report.level is Level.ERROR and "lost" in report.message, report
        refused = rig.call(rig.reset_client, Trigger.Request())
        assert not refused.success and "no feedback" in refused.message
        # The simulator restarts on the same port: the drivers reconnect, ~/reset brings it back.
        hub2 = CanHub(host="127.0.0.1", port=port).start()
        rig.sim = SimBridgeRunner.from_config_dir(
            config_dir, hub2.local_bus("can0"), overrides=SIM_OVERRIDES, own_bus=True
        )
        rig.sim.start()
        assert rig.spin_until(lambda: pump.reconnects == 1 and own_pump.reconnects == 1, 10.0)
        assert rig.spin_until(lambda: rig.call(rig.reset_client, Trigger.Request()).success, 10.0)
        assert rig.state() == "active"
        assert rig.spin_until(lambda: all(rig.drives()[1]))
        assert rig.spin_until(
            lambda: all(n.reports()[0].level is Level.OK for n in (ft_own, ft_shared))
        )
        assert rig.fresh_diagnostics(lambda: rig.value("bus", "bridge_state") == "ACTIVE")
        log = capfd.readouterr().err
        assert sum("connection lost" in line for line in log.splitlines()) >= 2  # driver + own F/T
        assert "Traceback" not in log
    finally:
        for node in (ft_shared, ft_own):
            rig.executor.remove_node(node)
            node.destroy_node()
        rig.close()
        hub.shutdown()
        if hub2 is not None:
            hub2.shutdown()


def test_an_absurd_effort_command_is_clamped_counted_and_slew_limited(make_rig: Callable[..., Rig]) -> None:
    # Inside the motors' dead band: joint 5 limited to 0.015 N*m, slewed 0.002 N*m per cycle.
    rig = make_rig(**{"actuators.torque_limit": [1.5, 1.5, 1.0, 0.015], "torque_slew_limit": 0.002})
    applied: list[float] = []
    rig.sim.add_cycle_hook(lambda runner: applied.append(runner.bridge.drives[0][3]))
    rig.bring_up()
    start = len(applied)

    def streamed() -> bool:
        rig.command([0.0, 0.0, 0.0, 1e6])
        return rig.drives()[0][3] == 0.015

    assert rig.spin_until(streamed)
    seen = applied[start:]
    assert len({round(t, 6) for t in seen}) >= 5  # a ramp, not a step
    steps = [abs(b - a) for a, b in itertools.pairwise(seen)]
    assert max(steps) <= 2 * 0.002 + 1e-9  # two commands may land in one simulated cycle
    snap = rig.snapshot()
    assert snap.commands_over_limit >= 1 and snap.slew_limited >= 5
    # One report with both counts: a report composed before the snapshot can still arrive after it
    # (it waited in the subscription's queue), so wait on both, not on the first and then read the second.
    assert rig.fresh_diagnostics(
        lambda: int(rig.value("command", "rejected_and_clamped") or 0) >= 1
        and int(rig.value("command", "slew_limited") or 0) >= 5
    ), (rig.value("command", "rejected_and_clamped"), rig.value("command", "slew_limited"))
    assert rig.mode() is DriverMode.ENABLED


def test_a_shutdown_under_the_receive_thread_logs_no_error(
    rig: Rig, capfd: pytest.CaptureFixture[str]
) -> None:
    """SIGINT shuts the context down (rclpy's handler) while the receive thread still runs
    cycles: its publishes then fail, and that is the end of the run, not an error."""
    capfd.readouterr()
    rclpy.try_shutdown(context=rig.context)
    cycles = rig.snapshot().cycles
    deadline = time.monotonic() + 5.0
    while rig.snapshot().cycles < cycles + 50 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert rig.snapshot().cycles >= cycles + 50  # the thread ran on after the shutdown
    errors = [line for line in capfd.readouterr().err.splitlines() if "receive thread" in line]
    assert errors == []
