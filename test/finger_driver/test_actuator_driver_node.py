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
from finger_sim.can_hub import CanHub  # noqa: E402
from finger_sim.faults import Fault  # noqa: E402
from finger_sim.sim_runner import SimBridgeRunner  # noqa: E402

pytestmark = pytest.mark.ros

SIM_OVERRIDES = {"gravity": [0.0, 0.0, -9.81], "can.watchdog_timeout": 0.3}
DRIVER_OVERRIDES = {"feedback_timeout": 0.5, "diagnostics_period": 0.2, "configure_timeout": 3.0}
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
        self.executor = SingleThreadedExecutor(context=self.context)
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

    def call(self, client: Any, request: Any, timeout: float = 8.0) -> Any:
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
        """Idempotent."""
        if self.closed:
            return
        self.closed = True
        self.sim.shutdown()
        self.executor.shutdown()
        self.driver.destroy_node()
        self.client.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def make_rig(config_dir: Path, spin_until: Callable[..., bool]) -> Iterator[Callable[..., Rig]]:
    rigs: list[Rig] = []

    def make(start_sim: bool = True, hub: CanHub | None = None, **driver_overrides: Any) -> Rig:
        rig = Rig(config_dir, spin_until, driver_overrides, hub, start_sim)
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
    assert math.isnan(rig.joints[-1].position[2])


def test_locked_actuator_reported_as_motor_fault(rig: Rig) -> None:
    rig.sim.inject(Fault.parse("locked_actuator actuator=0"))
    rig.assert_safe()
    assert rig.snapshot().actuators[0].faults & ActuatorFault.MOTOR_FAULT
    assert math.isfinite(rig.joints[-1].position[0])  # the pot still reads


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
