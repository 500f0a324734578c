"""The emulated bridge, seen from a python-can client (not the driver), through both
transports: python-can's virtual bus and the CAN hub with python-can's stock
socketcand interface. The real plant stands behind the bridge.

The simulation is stepped by hand in lock-step with the client: the client's
frames are waited for on the bridge's side before a cycle, and every frame the
bridge sent in a cycle is waited for on the client's side after it. Nothing
depends on wall-clock timing.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import can
import numpy as np
import pytest

from finger_control.params_file import load_params
from finger_driver.can_bus import open_bus
from finger_driver.errors import CanFrameError, CrcError
from finger_driver.protocol import (
    FEEDBACK_IDS,
    FT_FORCE_ID,
    FT_TORQUE_ID,
    HEARTBEAT_ID,
    TORQUE_COMMAND_ID,
    ActuatorFeedback,
    ActuatorStatus,
    BridgeState,
    CounterTracker,
    CounterVerdict,
    FtForce,
    FtStatus,
    FtTorque,
    Heartbeat,
    TorqueCommand,
    decode,
    encode,
    pot_calibrations,
)
from finger_sim.bridge import CAN_ERR_BUSOFF, CAN_ERR_CRTL, BridgeConfig
from finger_sim.can_hub import CanHub, CanHubError, HubBus
from finger_sim.faults import Fault, FaultKind, FaultSpecError, parse_faults
from finger_sim.sim_runner import RunnerStats, SimBridgeRunner

WAIT = 5.0  # [s] longest wait for a frame to cross the transport


@dataclass
class Heard:
    """Everything the client heard, decoded."""

    frames: list[Any] = field(default_factory=list)
    crc_errors: int = 0
    other_errors: int = 0
    unknown: list[int] = field(default_factory=list)
    error_frames: list[int] = field(default_factory=list)
    counters: CounterTracker = field(default_factory=CounterTracker)
    verdicts: list[tuple[int, CounterVerdict]] = field(default_factory=list)

    def of(self, kind: type) -> list[Any]:
        return [f for f in self.frames if isinstance(f, kind)]

    def feedback(self, pair: int) -> list[ActuatorFeedback]:
        return [f for f in self.of(ActuatorFeedback) if f.pair == pair]

    @property
    def last_heartbeat(self) -> Heartbeat:
        beats = self.of(Heartbeat)
        assert beats, "no heartbeat heard"
        return beats[-1]


class Client:
    """A python-can client of the bridge, in lock-step with the simulation."""

    def __init__(self, runner: SimBridgeRunner, bus: can.BusABC) -> None:
        self.runner = runner
        self.bus = bus
        self.counter = 0
        self.unanswered = 0
        self.received = 0
        self.heard = Heard()

    def _bridge_pending(self) -> int:
        bridge_bus = self.runner.bus
        if isinstance(bridge_bus, HubBus):
            return bridge_bus.pending
        return int(bridge_bus.queue.qsize())

    def send_raw(self, can_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        self.unanswered += 1

    def command(
        self, torques: tuple[float, ...] = (0.0,) * 4, enabled: tuple[bool, ...] = (False,) * 4
    ) -> None:
        can_id, data = encode(TorqueCommand(torques, enabled, self.counter))  # type: ignore[arg-type]
        self.counter = (self.counter + 1) % 16
        self.send_raw(can_id, data)

    def step(self, cycles: int = 1, command: Callable[[], None] | None = None) -> Heard:
        """Step ``cycles`` cycles (calling ``command`` before each) and collect the frames."""
        for _ in range(cycles):
            if command is not None:
                command()
            deadline = time.monotonic() + WAIT
            while self._bridge_pending() < self.unanswered:
                assert time.monotonic() < deadline, "the bridge did not get the client's frames"
                time.sleep(0.0002)
            self.unanswered = 0
            self.runner.step_cycle()
            self._collect()
        return self.heard

    def _collect(self) -> None:
        expected = self.runner.stats().tx_frames
        deadline = time.monotonic() + WAIT
        while self.received < expected:
            message = self.bus.recv(timeout=max(0.0, deadline - time.monotonic()))
            assert message is not None, f"heard {self.received} of {expected} frames"
            self.received += 1
            self._hear(message)

    def _hear(self, message: can.Message) -> None:
        heard = self.heard
        if message.is_error_frame:
            heard.error_frames.append(message.arbitration_id)
            return
        try:
            frame = decode(message.arbitration_id, bytes(message.data))
        except CrcError:
            heard.crc_errors += 1
            return
        except CanFrameError:
            if message.arbitration_id not in (*FEEDBACK_IDS, FT_FORCE_ID, FT_TORQUE_ID, HEARTBEAT_ID):
                heard.unknown.append(message.arbitration_id)
            else:
                heard.other_errors += 1
            return
        verdict = heard.counters.check_frame(frame)
        heard.verdicts.append((message.arbitration_id, verdict))
        if verdict.accepted:
            heard.frames.append(frame)

    def reset_heard(self) -> Heard:
        self.heard = Heard()
        return self.heard


@pytest.fixture(scope="module")
def hub() -> Iterator[CanHub]:
    with CanHub(port=0) as running:
        yield running


@pytest.fixture(params=["virtual", "hub"])
def client(request: pytest.FixtureRequest, config_dir: Path, hub: CanHub) -> Iterator[Client]:
    """A bridge and a client on the same bus, through one transport."""
    channel = f"{request.node.name}-{time.monotonic_ns()}"
    if request.param == "virtual":
        bridge_bus: can.BusABC = can.Bus(interface="virtual", channel=channel)
        client_bus = can.Bus(interface="virtual", channel=channel)
    else:
        bridge_bus = hub.local_bus(channel)
        client_bus = open_bus("socketcand", channel, kwargs={"host": "127.0.0.1", "port": hub.port})
        assert hub.wait_for_clients(1, WAIT)
    runner = SimBridgeRunner.from_config_dir(config_dir, bridge_bus, own_bus=True)
    try:
        yield Client(runner, client_bus)
    finally:
        runner.shutdown()
        client_bus.shutdown()


def _booted(client: Client) -> Heard:
    """Step through the boot and send the all-clear command a booted bridge needs before
    it enables; the bridge is READY afterwards."""
    heard = client.step(60)
    assert heard.last_heartbeat.state is BridgeState.READY
    client.step(1, client.command)
    assert heard.last_heartbeat.state is BridgeState.READY
    return client.reset_heard()


# ------------------------------------------------------------------------- boot, cycle


def test_boot_then_cyclic_frames(client: Client) -> None:
    config = client.runner.bridge.config
    heard = client.step(1)
    first = heard.last_heartbeat
    assert (first.state, first.boot_count, first.counter) == (BridgeState.BOOT, 1, 0)
    heard = client.step(int(config.boot_time * config.cycle_rate) - 2)
    assert heard.of(ActuatorFeedback) == [] and heard.of(FtForce) == [], "feedback while booting"
    heard = client.reset_heard()
    cycles = 200
    client.step(cycles)
    assert len(heard.feedback(0)) == pytest.approx(cycles, abs=2)
    assert len(heard.feedback(1)) == len(heard.feedback(0))
    assert len(heard.of(FtForce)) == pytest.approx(cycles * config.ft_rate / config.cycle_rate, abs=2)
    assert [f.seq for f in heard.of(FtForce)] == [f.seq for f in heard.of(FtTorque)]
    assert len(heard.of(Heartbeat)) == pytest.approx(
        cycles * config.heartbeat_rate / config.cycle_rate, abs=1
    )
    assert heard.last_heartbeat.state is BridgeState.READY
    assert all(v is not CounterVerdict.GAP and v is not CounterVerdict.REPEATED for _, v in heard.verdicts)
    assert heard.crc_errors == 0
    # Pots read the plant's pose through the calibration.
    truth = client.runner.ground_truth()
    feedback = heard.feedback(0)[-1]
    pots = pot_calibrations(load_params(Path(__file__).parents[2] / "config" / "hardware.yaml"))
    expected = pots[0].to_adc(truth.joint_angles[0]), pots[1].to_adc(truth.joint_angles[2])
    assert feedback.pot_counts == pytest.approx(expected, abs=6)
    assert feedback.temperature_c == (25, 25)
    assert feedback.status == (ActuatorStatus.NONE, ActuatorStatus.NONE)


def test_enable_command_and_feedback(client: Client) -> None:
    _booted(client)
    torques = (0.05, 0.0, 0.0, 0.0)
    start = client.heard.counters.stats(0x180).accepted
    heard = client.step(40, lambda: client.command(torques, (True, True, True, True)))
    assert heard.last_heartbeat.state is BridgeState.ACTIVE
    status = heard.feedback(0)[-1].status
    assert all(s & ActuatorStatus.ENABLED for s in status)
    assert not any(s & ActuatorStatus.CLAMPED for s in status)
    drive = client.runner.plant.drive_torques()
    assert drive[0] > 0.02  # past the dead band, through the lag
    assert abs(drive[1]) < 1e-9
    assert heard.counters.stats(0x180).accepted - start == pytest.approx(40, abs=1)
    # Torque beyond the joint's limit: saturated and CLAMPED.
    limit = client.runner.bridge.config.torque_limit[2]
    heard = client.step(2, lambda: client.command((0.0, 0.0, -(limit + 0.3), 0.0), (True,) * 4))
    assert heard.feedback(1)[-1].status[0] & ActuatorStatus.CLAMPED
    assert client.runner.bridge.drives[0][2] == -limit


# ------------------------------------------------------------------------- watchdog


def test_watchdog_and_its_re_enable_rule(client: Client) -> None:
    _booted(client)
    enabled = (True,) * 4
    client.step(5, lambda: client.command((0.0,) * 4, enabled))
    timeout_cycles = int(
        client.runner.bridge.config.watchdog_timeout * client.runner.bridge.config.cycle_rate
    )
    heard = client.step(timeout_cycles + 5)
    assert not client.runner.bridge.drives[1][0]
    assert not any(s & ActuatorStatus.ENABLED for s in heard.feedback(0)[-1].status)
    heard = client.step(100)
    assert heard.last_heartbeat.state is BridgeState.WATCHDOG
    # Resuming with the enable flags set does not re-enable.
    heard = client.step(110, lambda: client.command((0.0,) * 4, enabled))
    assert heard.last_heartbeat.state is BridgeState.WATCHDOG
    assert not any(s & ActuatorStatus.ENABLED for s in heard.feedback(0)[-1].status)
    assert client.runner.bridge_stats().ignored_commands >= 100
    # All clear first: READY (announced at once); then the flags enable.
    heard = client.step(1, client.command)
    assert heard.last_heartbeat.state is BridgeState.READY
    heard = client.step(20, client.command)
    assert heard.last_heartbeat.state is BridgeState.ACTIVE  # commands arriving, drives off
    assert not any(client.runner.bridge.drives[1])
    heard = client.step(100, lambda: client.command((0.0,) * 4, enabled))
    assert heard.last_heartbeat.state is BridgeState.ACTIVE
    assert all(s & ActuatorStatus.ENABLED for s in heard.feedback(1)[-1].status)
    assert client.runner.bridge_stats().watchdog_trips == 1


# ------------------------------------------------------------------------- rejected commands


def test_bad_crc_and_repeated_counter_are_dropped_and_counted(client: Client) -> None:
    _booted(client)
    client.step(3, lambda: client.command((0.04, 0.0, 0.0, 0.0), (True,) * 4))
    can_id, data = encode(TorqueCommand((0.9, 0.0, 0.0, 0.0), (True,) * 4, client.counter))
    corrupted = bytes((data[0] ^ 0x10,)) + data[1:]
    for _ in range(3):
        client.send_raw(can_id, corrupted)
    client.send_raw(can_id, data[:6])  # short frame: fails the integrity check too
    client.step(1)
    assert client.runner.bridge.drives[0][0] == pytest.approx(0.04), "a bad frame reached the drives"
    repeated = encode(TorqueCommand((0.9, 0.0, 0.0, 0.0), (True,) * 4, (client.counter - 1) % 16))
    for _ in range(2):
        client.send_raw(*repeated)
    client.send_raw(0x321, bytes(8))  # not a protocol id: ignored
    client.bus.send(can.Message(arbitration_id=0x100, data=data, is_extended_id=True))  # 29-bit: not ours
    client.unanswered += 1
    heard = client.step(100)
    assert client.runner.bridge.drives[0][0] == pytest.approx(0.0), "the watchdog should have tripped"
    beat = heard.last_heartbeat
    assert (beat.crc_errors, beat.counter_errors) == (4, 2)
    assert client.runner.bridge_stats().unknown_ids == 2


# ------------------------------------------------------------------------- faults on the wire


def test_fault_specs_parse_and_round_trip() -> None:
    lines = [
        "locked_actuator actuator=2",
        "weak_actuator actuator=1 factor=0.3",
        "pot_open_wire actuator=0 level=4095",
        "pot_noise_burst actuator=3 std=200 duration=0.5",
        "drop_frames rate=0.2 can_id=0x180",
        "corrupt_frames rate=0.5",
        "stale_counter can_id=0x181",
        "ft_saturation",
        "ft_stopped",
        "ft_fault",
        "actuator_no_response actuator=1",
        "foreign_frames rate=1 can_id=0x555",
        "bus_off duration=0.3",
        "bridge_fault",
        "reboot",
    ]
    faults = parse_faults([*lines, "  "])
    assert [f.spec for f in faults] == lines
    assert {f.kind for f in faults} == set(FaultKind)
    for bad in [
        "melt_down",
        "locked_actuator",
        "locked_actuator actuator=4",
        "weak_actuator actuator=0 factor=1.5",
        "pot_open_wire actuator=0 level=7",
        "drop_frames rate=-0.1",
        "drop_frames rate=x",
        "reboot duration=1",
        "bus_off actuator=1",
        "foreign_frames can_id=0x180",
        "ft_stopped duration",
        "",
    ]:
        with pytest.raises(FaultSpecError):
            Fault.parse(bad)


def test_drop_frames_shows_as_counter_gaps(client: Client) -> None:
    _booted(client)
    client.runner.inject(Fault.parse("drop_frames rate=0.3 can_id=0x180"))
    heard = client.step(200)
    stats0, stats1 = heard.counters.stats(0x180), heard.counters.stats(0x181)
    assert stats0.lost > 20 and stats0.gaps > 10
    assert stats1.lost == 0
    assert client.runner.bridge_stats().frames_dropped == stats0.lost
    client.runner.clear_faults()
    heard = client.reset_heard()
    client.step(50)
    assert heard.counters.stats(0x180).lost == 0


def test_corrupt_frames_show_as_crc_errors(client: Client) -> None:
    _booted(client)
    client.runner.inject(Fault.parse("corrupt_frames rate=0.5"))
    heard = client.step(100)
    assert heard.crc_errors == client.runner.bridge_stats().frames_corrupted > 50


def test_stale_counter_shows_as_repeated_counters(client: Client) -> None:
    _booted(client)
    client.runner.inject(Fault.parse("stale_counter"))
    heard = client.step(20)
    assert heard.counters.stats(0x180).repeated >= 18
    assert heard.counters.stats(0x181).repeated >= 18
    assert heard.counters.stats(HEARTBEAT_ID).repeated == 0


def test_ft_stopped_fault_and_saturation(client: Client) -> None:
    _booted(client)
    client.runner.inject(Fault(FaultKind.FT_STOPPED))
    heard = client.step(40)
    assert heard.of(FtForce) == [] and heard.of(FtTorque) == []
    assert len(heard.feedback(0)) >= 39
    client.runner.clear_faults(FaultKind.FT_STOPPED)
    client.runner.inject(Fault(FaultKind.FT_FAULT))
    heard = client.reset_heard()
    client.step(10)
    assert heard.of(FtForce) and all(f.status == FtStatus.FAULT for f in heard.of(FtForce))
    client.runner.clear_faults()
    client.runner.inject(Fault(FaultKind.FT_SATURATION))
    heard = client.reset_heard()
    client.step(10)
    samples = heard.of(FtForce)
    assert samples and all(f.status & FtStatus.SATURATED for f in samples)
    rated = client.runner.plant.ft.rated[0] * 1000.0  # counts_per_force
    assert all(abs(c) == pytest.approx(rated, abs=1) for c in samples[-1].counts)
    client.runner.clear_faults()
    heard = client.reset_heard()
    client.step(10)
    assert not any(f.status for f in heard.of(FtForce))


def test_bus_off_shows_error_frames_then_silence(client: Client) -> None:
    _booted(client)
    client.step(5, lambda: client.command((0.0,) * 4, (True,) * 4))
    heard = client.reset_heard()
    client.runner.inject(Fault.parse("bus_off duration=0.2"))
    client.step(150, lambda: client.command((0.0,) * 4, (True,) * 4))
    # The socketcand transport keeps the error class as the id (data is not carried).
    assert heard.error_frames == [CAN_ERR_CRTL, CAN_ERR_CRTL, CAN_ERR_BUSOFF]
    assert heard.frames == [], "the bridge talked while bus-off"
    # Recovery: traffic again, the watchdog tripped meanwhile (it heard no command).
    client.step(60, lambda: client.command((0.0,) * 4, (True,) * 4))
    assert heard.last_heartbeat.state is BridgeState.WATCHDOG
    assert heard.feedback(0), "no feedback after the bus-off recovery"
    assert client.runner.bridge_stats().watchdog_trips == 1


def test_reboot_restarts_counters_and_needs_the_boot_time(client: Client) -> None:
    _booted(client)
    client.step(20, lambda: client.command((0.0,) * 4, (True,) * 4))
    client.runner.inject(Fault(FaultKind.REBOOT))
    heard = client.reset_heard()
    client.step(2, lambda: client.command((0.0,) * 4, (True,) * 4))
    beat = heard.last_heartbeat
    assert (beat.state, beat.boot_count, beat.counter) == (BridgeState.BOOT, 2, 0)
    assert not any(client.runner.bridge.drives[1])
    client.step(30)
    assert heard.of(ActuatorFeedback) == []
    # The host streams enabled commands across the reboot: they do not re-enable.
    client.step(40, lambda: client.command((0.0,) * 4, (True,) * 4))
    assert heard.feedback(0)[0].counter == 0
    assert heard.last_heartbeat.state is BridgeState.READY
    assert not any(client.runner.bridge.drives[1])
    client.step(1, client.command)
    client.step(3, lambda: client.command((0.0,) * 4, (True,) * 4))
    assert all(client.runner.bridge.drives[1])
    assert client.runner.faults() == ()


def test_actuator_no_response(client: Client) -> None:
    _booted(client)
    client.runner.inject(Fault.parse("actuator_no_response actuator=3"))
    heard = client.step(30, lambda: client.command((0.0, 0.0, 0.0, 0.1), (True,) * 4))
    last = heard.feedback(1)[-1]
    assert last.status[1] == ActuatorStatus.NO_RESPONSE
    assert last.status[0] & ActuatorStatus.ENABLED
    assert len({f.pot_counts[1] for f in heard.feedback(1)}) == 1, "stale counts must freeze"
    assert not client.runner.bridge.drives[1][3]


def test_locked_weak_actuators_and_pot_faults(client: Client) -> None:
    _booted(client)
    runner = client.runner
    # Reference: the same torque on the unlocked joint 1 moves it (all drives on: a
    # disabled USM holds its joint, and any two held joints hold the 2-dof linkage).
    # (The motors' speed droop, 0.3 N*m*s/rad, and the three others' resisting it through
    # the loop make the joint slow: 0.5 N*m for 0.3 s moves it ~0.1 rad.)
    heard = client.step(300, lambda: client.command((0.5, 0.0, 0.0, 0.0), (True,) * 4))
    free = [f.pot_counts[0] for f in heard.feedback(0)]
    runner.reset_plant()
    runner.inject(Fault.parse("locked_actuator actuator=0"))
    runner.inject(Fault.parse("weak_actuator actuator=1 factor=0.25"))
    runner.inject(Fault.parse("pot_open_wire actuator=2 level=4095"))
    runner.inject(Fault.parse("pot_noise_burst actuator=3 std=300"))
    heard = client.reset_heard()
    client.step(60, lambda: client.command((0.5, 0.2, 0.0, 0.0), (True,) * 4))
    first, second = heard.feedback(0), heard.feedback(1)
    assert first[-1].status[0] & ActuatorStatus.FAULT
    assert not first[-1].status[1] & ActuatorStatus.FAULT
    locked = [f.pot_counts[0] for f in first]
    # Locked: within backlash (2 mrad), mesh compliance (~3 mrad) and pot noise, about
    # 10 counts at most; free: many times that.
    assert max(locked) - min(locked) <= 16, "a locked joint must not move"
    assert max(free) - min(free) > 64
    assert runner.plant.drive_torques()[1] == pytest.approx((0.2 - 0.02) * 0.25, rel=0.05)
    assert all(f.pot_counts[0] == 4095 for f in second[-5:])
    spread = np.std([f.pot_counts[1] for f in second])
    assert spread > 100.0
    runner.clear_faults()
    assert runner.plant.faults().locked == (False,) * 4
    heard = client.reset_heard()
    client.step(20)
    assert heard.feedback(1)[-1].pot_counts[0] < 4095
    assert np.std([f.pot_counts[1] for f in heard.feedback(1)]) < 20.0


def test_faults_with_a_duration_expire(client: Client) -> None:
    _booted(client)
    client.runner.inject(Fault.parse("ft_stopped duration=0.03"))
    heard = client.step(20)
    assert heard.of(FtForce) == []
    client.step(20)
    assert heard.of(FtForce)
    assert client.runner.faults() == ()


def test_foreign_frames_and_bridge_fault(client: Client) -> None:
    _booted(client)
    client.runner.inject(Fault.parse("foreign_frames rate=1 can_id=0x555"))
    heard = client.step(10)
    assert heard.unknown == [0x555] * 10
    client.runner.clear_faults()
    client.step(5, lambda: client.command((0.0,) * 4, (True,) * 4))
    client.runner.inject(Fault(FaultKind.BRIDGE_FAULT))
    heard = client.reset_heard()
    client.step(110, lambda: client.command((0.0,) * 4, (True,) * 4))
    assert heard.last_heartbeat.state is BridgeState.FAULT
    assert not any(client.runner.bridge.drives[1])
    client.runner.clear_faults()
    client.step(5, lambda: client.command((0.0,) * 4, (True,) * 4))
    assert not any(client.runner.bridge.drives[1]), "re-enabled without an all-clear command"
    client.step(2, client.command)
    client.step(110, lambda: client.command((0.0,) * 4, (True,) * 4))
    assert all(client.runner.bridge.drives[1])
    assert heard.last_heartbeat.state is BridgeState.ACTIVE


# ------------------------------------------------------------------------- real time


def test_real_time_thread_through_the_hub(config_dir: Path, hub: CanHub) -> None:
    """The runner in its own real-time thread; the client only talks on the bus."""
    channel = f"rt-{time.monotonic_ns()}"
    client_bus = open_bus("socketcand", channel, kwargs={"port": hub.port})
    overrides = {"can.cycle_rate": 250.0, "can.ft_rate": 125.0, "can.watchdog_timeout": 0.1}
    runner = SimBridgeRunner.from_config_dir(config_dir, hub.local_bus(channel), overrides, own_bus=True)
    try:
        assert hub.wait_for_clients(1, WAIT)
        runner.start()
        deadline = time.monotonic() + WAIT
        tracker = CounterTracker()
        state = None
        enabled_seen = False
        counter = 0
        next_command = time.monotonic()
        while time.monotonic() < deadline and not enabled_seen:
            if time.monotonic() >= next_command:
                # All clear until the bridge is ACTIVE, then enable.
                flags = (state is BridgeState.ACTIVE,) * 4
                data = encode(TorqueCommand((0.0,) * 4, flags, counter))[1]  # type: ignore[arg-type]
                client_bus.send(
                    can.Message(arbitration_id=TORQUE_COMMAND_ID, data=data, is_extended_id=False)
                )
                counter = (counter + 1) % 16
                next_command += 0.01
            message = client_bus.recv(timeout=0.005)
            if message is not None:
                frame = decode(message.arbitration_id, bytes(message.data))
                assert tracker.check_frame(frame).accepted
                if isinstance(frame, Heartbeat):
                    state = frame.state
                elif isinstance(frame, ActuatorFeedback):
                    enabled_seen = all(s & ActuatorStatus.ENABLED for s in frame.status)
        assert enabled_seen
        assert state is BridgeState.ACTIVE
        assert runner.error is None
        assert runner.stats().cycles > 10
        assert any(runner.bridge.drives[1])
        hub_thread = f"can-hub:{hub.port}"
        assert not any(t.name == hub_thread for t in threading.enumerate())  # the loop thread serves
        with pytest.raises(CanHubError):
            hub.serve(0.0)  # and no other thread may
        runner.stop()
        assert any(t.name == hub_thread for t in threading.enumerate())
        with hub.local_bus(channel) as listener:  # the hub thread serves them again
            client_bus.send(can.Message(arbitration_id=0x123, data=b"\x05", is_extended_id=False))
            message = listener.recv(timeout=WAIT)
            assert message is not None and bytes(message.data) == b"\x05"
    finally:
        runner.shutdown()
        client_bus.shutdown()
    assert not runner.running


def test_bridge_config_validation(config_dir: Path) -> None:
    from finger_control.params_file import load_params
    from finger_sim.errors import SimConfigError

    params = load_params(config_dir / "hardware.yaml")
    config = BridgeConfig.from_params(params)
    assert (config.cycle_rate, config.ft_rate, config.watchdog_timeout) == (1000.0, 500.0, 0.02)
    for key, value in [("can.ft_rate", 2000.0), ("can.cycle_rate", 0.0), ("actuators.torque_limit", [1.0])]:
        with pytest.raises(SimConfigError):
            BridgeConfig.from_params({**params, key: value})
    broken = dict(params)
    del broken["can.heartbeat_rate"]
    with pytest.raises(SimConfigError, match="heartbeat_rate"):
        BridgeConfig.from_params(broken)


# ------------------------------------------------------------------------- jam, reports


def test_a_jammed_plant_is_a_bridge_fault_until_reset(
    client: Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    from finger_sim.errors import PlantSingularityError

    _booted(client)
    runner = client.runner
    client.step(5, lambda: client.command((0.0,) * 4, (True,) * 4))

    def singular(dt: float) -> None:
        raise PlantSingularityError("plant left the working region (test)")

    heard = client.reset_heard()
    with monkeypatch.context() as patch:
        patch.setattr(runner.plant, "step", singular)
        client.step(1, lambda: client.command((0.0,) * 4, (True,) * 4))
    assert runner.plant_error is not None
    client.step(5, lambda: client.command((0.0,) * 4, (True,) * 4))
    assert heard.last_heartbeat.state is BridgeState.FAULT
    assert not any(runner.bridge.drives[1])
    frozen = runner.ground_truth().time
    client.step(5)
    assert runner.ground_truth().time == frozen, "a jammed plant must not move on"
    runner.reset_plant()
    assert runner.plant_error is None and runner.faults() == ()
    truth = runner.ground_truth()
    assert truth.time == pytest.approx(runner.time)
    assert max(abs(v) for v in truth.joint_velocities) == 0.0
    client.step(2, client.command)
    client.step(5, lambda: client.command((0.0,) * 4, (True,) * 4))
    assert all(runner.bridge.drives[1])


def test_diagnostic_reports() -> None:
    from finger_sim.bridge import BridgeStats
    from finger_sim.sim_report import ERROR, OK, WARN, diagnostic_reports

    stats = RunnerStats(100, 0.1, 0.1, 1.0, 0.99, 0, 0, 0.0001, 0.0005, 10, 300, 0)
    bridge = BridgeStats(*([0] * 12))
    reports = diagnostic_reports(
        stats, bridge, state=BridgeState.READY, boot_count=1, faults=(), transport="virtual bus x"
    )
    assert [(r.name, r.level) for r in reports] == [("simulation", OK), ("bridge", OK), ("transport", OK)]
    slow = RunnerStats(100, 0.1, 0.2, 0.5, 0.5, 40, 1, 0.01, 0.002, 10, 300, 2)
    reports = diagnostic_reports(
        slow,
        bridge,
        state=BridgeState.FAULT,
        boot_count=1,
        faults=(Fault.parse("ft_stopped"),),
        transport="t",
        plant_error=RuntimeError("singular"),
    )
    assert [r.level for r in reports] == [ERROR, ERROR, WARN]
    assert "ft_stopped" in reports[1].message and "reset_plant" in reports[0].message
    lagging = diagnostic_reports(
        slow, bridge, state=BridgeState.ACTIVE, boot_count=1, faults=(), transport="t"
    )
    assert lagging[0].level == WARN and dict(lagging[0].values)["overruns"] == "40"


# ------------------------------------------------------------------------- command counter


def test_only_the_next_command_counter_is_accepted(client: Client) -> None:
    _booted(client)
    client.step(3, lambda: client.command((0.04, 0.0, 0.0, 0.0), (True,) * 4))
    last = (client.counter - 1) % 16
    errors0 = client.runner.bridge_stats().counter_errors
    for step in (0, 3, 8, 15):  # a repeat, a jump of 3 and of 8, one behind
        client.send_raw(*encode(TorqueCommand((0.9, 0.0, 0.0, 0.0), (True,) * 4, (last + step) % 16)))
    client.step(1)
    assert client.runner.bridge.drives[0][0] == pytest.approx(0.04), "a stale or far counter got through"
    assert client.runner.bridge_stats().counter_errors - errors0 == 4
    gaps0 = client.runner.bridge_stats().command_gaps
    client.counter = (last + 2) % 16  # one command lost on the way: still taken
    client.step(1, lambda: client.command((0.05, 0.0, 0.0, 0.0), (True,) * 4))
    assert client.runner.bridge.drives[0][0] == pytest.approx(0.05)
    assert client.runner.bridge_stats().command_gaps - gaps0 == 1
    heard = client.step(100, lambda: client.command((0.05, 0.0, 0.0, 0.0), (True,) * 4))
    assert heard.last_heartbeat.counter_errors == 4


def test_every_replayed_command_leaves_a_counter_error(client: Client) -> None:
    """50 replays of one sniffed command, each after a genuine one: a replay is either
    rejected or, when its counter happens to be next, displaces the genuine command,
    which is then rejected. Either way one counter error (at least) per replay."""
    _booted(client)
    sniffed = encode(TorqueCommand((0.3, 0.0, 0.0, 0.0), (True,) * 4, client.counter))
    client.step(1, lambda: client.send_raw(*sniffed))
    client.counter = (client.counter + 1) % 16
    errors0 = client.runner.bridge_stats().counter_errors

    def genuine_then_replay() -> None:
        client.command((0.02, 0.0, 0.0, 0.0), (True,) * 4)
        client.send_raw(*sniffed)

    client.step(50, genuine_then_replay)
    assert client.runner.bridge_stats().counter_errors - errors0 >= 50


def test_the_watchdog_state_takes_any_counter_for_the_all_clear(client: Client) -> None:
    _booted(client)
    client.step(3, lambda: client.command((0.04, 0.0, 0.0, 0.0), (True,) * 4))
    heard = client.step(30)
    assert heard.last_heartbeat.state is BridgeState.WATCHDOG
    errors0 = client.runner.bridge_stats().counter_errors
    client.counter = (client.counter + 7) % 16  # a restarted host: its own sequence
    heard = client.step(1, client.command)
    assert heard.last_heartbeat.state is BridgeState.READY
    client.step(5, lambda: client.command((0.04, 0.0, 0.0, 0.0), (True,) * 4))
    assert client.runner.bridge.drives[0][0] == pytest.approx(0.04)
    assert client.runner.bridge_stats().counter_errors == errors0


def _feedback_gaps(config_dir: Path, hub: CanHub, min_gap: float, cycles: int) -> np.ndarray:
    """[s] gaps between the bridge's closing feedback frames (0x181) in real time, with
    every fifth cycle's step made 1.2 ms slow (a cycle hook): the step comes right after
    the feedback, so a step longer than a period makes the next cycle late."""
    channel = f"gap-{time.monotonic_ns()}"
    listener = hub.local_bus(channel)
    overrides = {"can.cycle_rate": 1000.0}
    runner = SimBridgeRunner.from_config_dir(
        config_dir, hub.local_bus(channel), overrides, own_bus=True, min_gap=min_gap
    )
    turns = [0]

    def slow_step(_: SimBridgeRunner) -> None:
        turns[0] += 1
        if turns[0] % 5 == 0:
            end = time.perf_counter() + 0.0012
            while time.perf_counter() < end:
                pass

    runner.add_cycle_hook(slow_step)
    stamps: list[float] = []
    try:
        runner.start()
        deadline = time.monotonic() + WAIT
        while len(stamps) < cycles and time.monotonic() < deadline:
            message = listener.recv(timeout=0.1)
            if message is not None and message.arbitration_id == FEEDBACK_IDS[-1]:
                stamps.append(float(message.timestamp))
    finally:
        runner.shutdown()
        listener.shutdown()
    assert len(stamps) == cycles
    return np.diff(np.asarray(stamps))


def test_min_gap_gives_the_host_its_cycle_after_a_late_one(config_dir: Path, hub: CanHub) -> None:
    """Without ``min_gap`` the cycle after a late one comes early (the schedule catches up
    in one go); with it no feedback follows the last sooner than ``min_gap``."""
    plain = _feedback_gaps(config_dir, hub, 0.0, 300)
    assert plain.min() < 0.0009 * 0.95  # the late cycles' lateness came out of the next ones
    gapped = _feedback_gaps(config_dir, hub, 0.0009, 300)
    assert gapped.min() >= 0.0009 * 0.95, np.sort(gapped)[:5]


class _CountingBus:
    """A virtual bus that logs, in order, each frame the bridge sends (its id) and
    each ``recv`` that returned a frame."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.events: list[tuple[str, int]] = []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        message = self.bus.recv(timeout=timeout)
        if message is not None:
            self.events.append(("recv", message.arbitration_id))
        return message

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.events.append(("send", msg.arbitration_id))
        self.bus.send(msg, timeout)

    def shutdown(self) -> None:
        self.bus.shutdown()


def test_in_real_time_the_plant_steps_right_after_the_feedback_not_on_the_answer(config_dir: Path) -> None:
    """A host answers every feedback at once; each step of the plant (a cycle hook) still
    comes between the feedback it follows and the answer: the answer never delays it."""
    channel = f"early-{time.monotonic_ns()}"
    bus = _CountingBus(channel)
    host = can.Bus(interface="virtual", channel=channel)
    runner = SimBridgeRunner.from_config_dir(config_dir, bus, {"can.cycle_rate": 500.0}, own_bus=True)  # type: ignore[arg-type]
    runner.add_cycle_hook(lambda _: bus.events.append(("step", 0)))
    answers = 0
    try:
        runner.start()
        deadline = time.monotonic() + WAIT
        while answers < 100 and time.monotonic() < deadline:
            message = host.recv(timeout=0.1)
            if message is not None and message.arbitration_id == FEEDBACK_IDS[-1]:
                host.send(can.Message(arbitration_id=0x7F0, data=b"\x00", is_extended_id=False))
                answers += 1
    finally:
        runner.shutdown()
        host.shutdown()
    assert answers == 100
    events = list(bus.events)
    feedbacks = [k for k, e in enumerate(events) if e == ("send", FEEDBACK_IDS[-1])]
    received = [k for k, e in enumerate(events) if e[0] == "recv"]
    assert len(received) >= 50  # the answers came in
    for k in feedbacks[:-1]:
        after = events[k + 1 :]
        first_step = after.index(("step", 0))
        assert all(e[0] == "send" for e in after[:first_step]), after[: first_step + 1]


def _real_time_runner(config_dir: Path, bus: Any) -> SimBridgeRunner:
    """A 1 kHz runner on ``bus`` (which it shuts down)."""
    return SimBridgeRunner.from_config_dir(config_dir, bus, {"can.cycle_rate": 1000.0}, own_bus=True)


def _run_until(runner: SimBridgeRunner, done: Callable[[RunnerStats], bool]) -> RunnerStats:
    """Run ``runner`` in real time until ``done`` of its stats (or ``WAIT`` passed), shut
    it down; its stats."""
    try:
        runner.start()
        deadline = time.monotonic() + WAIT
        while not done(runner.stats()) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        runner.shutdown()
    return runner.stats()


class _OversleepingBus:
    """A virtual bus whose first waiting ``recv`` (a timeout above 0) from the tenth call
    on returns 0.3 s after its timeout (a loop thread that was not run when its wait
    ended); polls (timeout 0) are not measured and never overrun."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.calls = 0
        self.overran = False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.calls += 1
        message = self.bus.recv(timeout=timeout)
        waiting = timeout is None or timeout > 0.0
        if self.calls >= 10 and not self.overran and waiting and message is None:
            self.overran = True
            time.sleep(0.3)
        return message

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)

    def shutdown(self) -> None:
        self.bus.shutdown()


def test_a_receive_wait_that_overran_its_timeout_is_counted_and_logged(
    config_dir: Path, caplog: pytest.LogCaptureFixture
) -> None:
    bus = _OversleepingBus(f"oversleep-{time.monotonic_ns()}")
    with caplog.at_level("WARNING", logger="finger_sim.sim_runner"):
        stats = _run_until(_real_time_runner(config_dir, bus), lambda stats: stats.overslept_receives > 0)
    assert stats.overslept_receives == 1, stats
    assert 0.25 < stats.max_oversleep < 0.5, stats
    assert any("took" in r.getMessage() and "without one" in r.getMessage() for r in caplog.records)


class _StuckOnceBus(_OversleepingBus):
    """A virtual bus whose first waiting ``recv`` (a timeout above 0) from the tenth call
    on does not end at its timeout: only ``wake`` ends it (as a frame from the host ended
    the simulator's stuck waits). Polls (timeout 0, the drain before each feedback) never
    stick: they do not wait, and the watchdog watches waits only."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel)
        self.woken = threading.Event()
        self.stuck = False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.calls += 1
        if self.calls >= 10 and not self.stuck and (timeout is None or timeout > 0.0):
            self.stuck = True
            self.woken.wait()
            return None
        return self.bus.recv(timeout=timeout)

    def wake(self) -> None:
        self.woken.set()


def test_a_receive_wait_stuck_past_its_timeout_is_woken_and_the_loop_runs_on(config_dir: Path) -> None:
    bus = _StuckOnceBus(f"stuck-{time.monotonic_ns()}")
    stats = _run_until(_real_time_runner(config_dir, bus), lambda stats: stats.cycles >= 200)
    assert bus.woken.is_set() and stats.woken_waits >= 1, stats
    assert stats.cycles >= 200, stats  # stuck for ever without the watchdog


def test_a_wake_ends_a_hub_bus_wait_with_no_frame_and_frames_still_come(hub: CanHub) -> None:
    channel = f"wake-{time.monotonic_ns()}"
    with hub.local_bus(channel) as waiting, hub.local_bus(channel) as other:
        threading.Timer(0.05, waiting.wake).start()
        start = time.monotonic()
        assert waiting._recv_internal(timeout=WAIT) == (None, False)  # the low-level wait ends
        assert time.monotonic() - start < WAIT / 2
        waiting.wake()  # nobody waits: the next recv takes it, then waits on for its time
        assert waiting.recv(timeout=0.05) is None
        other.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        message = waiting.recv(timeout=WAIT)
        assert message is not None and message.arbitration_id == 0x123


class _StallingSendBus(_OversleepingBus):
    """A virtual bus whose 100th, 200th and 300th ``send`` take 15, 60 and 20 ms (the loop
    thread held off its CPU), and whose waits are plain."""

    STALLS: ClassVar[dict[int, float]] = {100: 0.015, 200: 0.06, 300: 0.02}

    def __init__(self, channel: str) -> None:
        super().__init__(channel)
        self.sends = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.bus.recv(timeout=timeout)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sends += 1
        time.sleep(self.STALLS.get(self.sends, 0.0))
        self.bus.send(msg, timeout)


def test_a_cycle_started_late_in_real_time_is_logged(
    config_dir: Path, caplog: pytest.LogCaptureFixture
) -> None:
    bus = _StallingSendBus(f"late-{time.monotonic_ns()}")
    with caplog.at_level("WARNING", logger="finger_sim.sim_runner"):
        stats = _run_until(_real_time_runner(config_dir, bus), lambda stats: stats.cycles >= 500)
    assert bus.sends > 300 and stats.max_lateness > 0.05, stats
    late_ms = [
        float(r.getMessage().split("started ")[1].split(" ms late")[0])
        for r in caplog.records
        if "ms late" in r.getMessage()
    ]
    # The first stall is logged at once; the two after it within the second are counted and
    # written when the loop ends, as the worst of them (60 ms), not the last (20 ms).
    assert len(late_ms) >= 2 and late_ms[-1] > 50.0, late_ms
    assert max(late_ms) <= 1e3 * stats.max_lateness + 0.1, (late_ms, stats)
