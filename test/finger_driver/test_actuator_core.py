"""Plain-pytest tests of the actuator driver's pure core, frame by frame with the codec."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from pathlib import Path

import pytest

from finger_control.params_file import load_params
from finger_driver.actuator_core import (
    COUNTER_SYNC_COMMANDS,
    FOREIGN_COMMANDER_REASON,
    FOREIGN_QUIET_TIME,
    POT_DATA_FAULTS,
    ActuatorDriverConfig,
    ActuatorDriverCore,
    ActuatorFault,
    CommandVerdict,
    CycleOutput,
    DriverConfigError,
    DriverMode,
    JointSample,
    SystemFault,
    passive_theta2,
)
from finger_driver.protocol import (
    FEEDBACK_IDS,
    ActuatorFeedback,
    ActuatorStatus,
    BridgeState,
    FtForce,
    Heartbeat,
    PotCalibration,
    TorqueCommand,
    decode,
    encode,
)

DT = 0.001  # [s] one bridge cycle at 1 kHz
ANGLES = (0.3, 1.2, -0.4, 0.5)  # [rad] actuator order (joints 1, 3, 4, 5)


@pytest.fixture
def config(config_dir: Path) -> ActuatorDriverConfig:
    return ActuatorDriverConfig.from_params(load_params(config_dir / "hardware.yaml"))


class Bridge:
    """A test-side bridge: builds wire frames with the codec and feeds the core."""

    def __init__(self, core: ActuatorDriverCore) -> None:
        self.core = core
        self.now = 0.0
        self.counters = [0, 0]
        self.hb_counter = 0
        self.angles = list(ANGLES)
        self.status = [ActuatorStatus.NONE] * 4
        self.counts_override: dict[int, int] = {}
        self.outputs: list[CycleOutput] = []
        self.sent = 0
        """Command frames the core answered with (a node would send each)."""

    def counts(self, index: int) -> int:
        if index in self.counts_override:
            return self.counts_override[index]
        return self.core.config.pots[index].to_adc(self.angles[index])

    def feedback(self, pair: int, counter: int | None = None) -> tuple[int, bytes]:
        a, b = 2 * pair, 2 * pair + 1
        frame = ActuatorFeedback(
            pair,
            (self.counts(a), self.counts(b)),
            (self.status[a], self.status[b]),
            (30 + a, 30 + b),
            self.counters[pair] if counter is None else counter,
        )
        return encode(frame)

    def send(self, can_id: int, data: bytes) -> CycleOutput | None:
        out = self.core.on_frame(can_id, data, self.now)
        if out is not None:
            self.outputs.append(out)
            if out.command is not None:
                self.sent += 1
        return out

    def pair(self, pair: int) -> CycleOutput | None:
        out = self.send(*self.feedback(pair))
        self.counters[pair] = (self.counters[pair] + 1) % 256
        return out

    def cycle(self, pairs: Sequence[int] = (0, 1)) -> CycleOutput | None:
        self.now += DT
        out = None
        for pair in pairs:
            out = self.pair(pair) or out
        return out

    def heartbeat(self, state: BridgeState, boot: int = 1, counter_errors: int = 0) -> None:
        self.send(*encode(Heartbeat(state, 0, counter_errors, boot, self.hb_counter)))
        self.hb_counter = (self.hb_counter + 1) % 256

    def run(self, cycles: int) -> CycleOutput | None:
        out = None
        for _ in range(cycles):
            out = self.cycle() or out
        return out


@pytest.fixture
def bridge(config: ActuatorDriverConfig) -> Bridge:
    core = ActuatorDriverCore(config)
    b = Bridge(core)
    b.heartbeat(BridgeState.READY)
    b.run(3)
    return b


def enabled_bridge(bridge: Bridge) -> Bridge:
    """Enable, then run past the soft start (``ramp_time``): torques apply in full."""
    assert bridge.core.enable().ok
    bridge.run(2 + math.ceil(bridge.core.config.ramp_time / DT))
    assert bridge.core.mode is DriverMode.ENABLED
    return bridge


# ---------------------------------------------------------------- config


def test_config_from_hardware_yaml(config: ActuatorDriverConfig) -> None:
    assert config.cycle_rate == 1000.0
    assert config.torque_limit == (1.5, 1.5, 1.0, 1.0)
    assert config.pots[0].gain == pytest.approx(651.9)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("command_timeout", 0.0),
        ("velocity_cutoff", -1.0),
        ("bad_frame_limit", 0),
        ("cycle_rate", math.nan),
        ("host_stall_threshold", 0.0),
    ],
)
def test_config_rejects_bad_values(config: ActuatorDriverConfig, field: str, value: float) -> None:
    kwargs = {f: getattr(config, f) for f in config.__dataclass_fields__}
    kwargs[field] = value
    with pytest.raises(DriverConfigError):
        ActuatorDriverConfig(**kwargs)


def test_config_from_params_missing_key() -> None:
    with pytest.raises(DriverConfigError, match="pots"):
        ActuatorDriverConfig.from_params({"actuators.torque_limit": [1, 1, 1, 1]})


# ---------------------------------------------------------------- joint states


def test_cycle_publishes_calibrated_angles_and_closure(bridge: Bridge) -> None:
    out = bridge.cycle()
    assert out is not None and out.sample is not None and out.command is not None
    q = out.sample.position
    lsb = 1.0 / 651.9  # [rad] one pot count
    for joint, angle in zip((0, 2, 3, 4), ANGLES, strict=True):
        assert q[joint] == pytest.approx(angle, abs=lsb)
    t1, t3, t4, t5 = ANGLES
    assert q[1] == pytest.approx(t3 + t4 + t5 - t1, abs=4 * lsb)  # eq (7)
    assert bridge.core.snapshot(bridge.now).cycles == 4


def test_passive_theta2_wraps() -> None:
    assert passive_theta2(-3.0, 1.0, 1.0, 1.0) == pytest.approx(6.0 - 2 * math.pi)


def test_only_complete_cycles_publish(bridge: Bridge) -> None:
    bridge.now += DT
    assert bridge.pair(0) is None  # waiting for 0x181
    out = bridge.pair(1)
    assert out is not None and out.sample is not None


def test_velocity_filter_converges_to_ramp_rate(config: ActuatorDriverConfig, bridge: Bridge) -> None:
    speed = 3.0  # [rad/s] on joint 1: ~2 pot counts per cycle
    velocities = []
    for _ in range(300):
        bridge.angles[0] += speed * DT
        out = bridge.cycle()
        assert out is not None and out.sample is not None
        velocities.append(out.sample.velocity)
    tail = velocities[-100:]  # the pot quantisation ripples around the mean
    assert sum(v[0] for v in tail) / len(tail) == pytest.approx(speed, rel=0.05)
    assert all(v[2] == 0.0 for v in tail)
    assert sum(v[1] for v in tail) / len(tail) == pytest.approx(-speed, rel=0.05)  # d/dt of eq (7)


def test_velocity_filter_step_response_matches_first_order(config: ActuatorDriverConfig) -> None:
    """alpha = 1 - exp(-2 pi fc dt): after one step the filter holds alpha * rate."""
    core = ActuatorDriverCore(config)
    b = Bridge(core)
    b.run(2)
    b.angles[0] += 0.01  # 6.5 counts: a rate of ~10 rad/s for one cycle
    out = b.cycle()
    assert out is not None and out.sample is not None
    rate = (round(config.pots[0].to_counts(b.angles[0])) - config.pots[0].to_adc(ANGLES[0])) / 651.9 / DT
    alpha = 1.0 - math.exp(-2 * math.pi * config.velocity_cutoff * DT)
    assert out.sample.velocity[0] == pytest.approx(alpha * rate, rel=1e-6)


# ---------------------------------------------------------------- commands


def test_command_applied_when_enabled(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    result = bridge.core.set_command([0.1, -0.2, 0.3, -0.4], bridge.now)
    assert result.verdict is CommandVerdict.ACCEPTED
    out = bridge.cycle()
    assert out is not None and out.command is not None and out.sample is not None
    assert out.command.enabled == (True, True, True, True)
    assert out.command.torques == (0.1, -0.2, 0.3, -0.4)
    assert out.sample.effort == (0.1, 0.0, -0.2, 0.3, -0.4)


def test_enable_sends_one_all_clear_frame_first(bridge: Bridge) -> None:
    bridge.core.set_command([0.1, 0.1, 0.1, 0.1], bridge.now)
    assert bridge.core.enable().ok
    first = bridge.cycle()
    second = bridge.cycle()
    assert first is not None and first.command is not None and not any(first.command.enabled)
    assert second is not None and second.command is not None and all(second.command.enabled)


def test_disabled_sends_zero_torque(bridge: Bridge) -> None:
    bridge.core.set_command([0.5, 0.5, 0.5, 0.5], bridge.now)
    out = bridge.cycle()
    assert out is not None and out.command is not None
    assert out.command.torques == (0.0,) * 4 and not any(out.command.enabled)


@pytest.mark.parametrize(
    ("torques", "verdict"),
    [
        ([0.1, 0.2, 0.3], CommandVerdict.WRONG_LENGTH),
        ([0.1, math.nan, 0.0, 0.0], CommandVerdict.NOT_FINITE),
        ([0.1, math.inf, 0.0, 0.0], CommandVerdict.NOT_FINITE),
        ([0.0] * 5, CommandVerdict.WRONG_LENGTH),
    ],
)
def test_bad_commands_rejected_and_counted(
    bridge: Bridge, torques: list[float], verdict: CommandVerdict
) -> None:
    enabled_bridge(bridge)
    bridge.core.set_command([0.1, 0.1, 0.1, 0.1], bridge.now)
    result = bridge.core.set_command(torques, bridge.now)
    assert result.verdict is verdict and not result.verdict.accepted and result.torques is None
    snap = bridge.core.snapshot(bridge.now)
    assert snap.commands_rejected == {verdict.value: 1}
    out = bridge.cycle()
    assert out is not None and out.command is not None
    assert out.command.torques == (0.1,) * 4  # the previous command stays


def test_commands_clamped_to_limits_and_reported(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    result = bridge.core.set_command([2.0, -0.5, -3.0, 0.99], bridge.now)
    assert result.verdict is CommandVerdict.CLAMPED
    assert result.clamped == (True, False, True, False)
    assert result.torques == (1.5, -0.5, -1.0, 0.99)
    out = bridge.run(3)  # from zero, at most torque_slew_limit (0.5 N*m) per cycle
    assert out is not None and out.command is not None
    assert out.command.torques == (1.5, -0.5, -1.0, 0.99)
    snap = bridge.core.snapshot(bridge.now)
    assert snap.commands_clamped == 1 and snap.commands_over_limit == 1
    assert [a.clamp_count for a in snap.actuators] == [1, 0, 1, 0]


def test_command_timeout_ramps_to_zero(bridge: Bridge, config: ActuatorDriverConfig) -> None:
    enabled_bridge(bridge)
    bridge.core.set_command([1.0, 1.0, 1.0, 1.0], bridge.now)
    torques = []
    for _ in range(round((config.command_timeout + config.ramp_time) / DT) + 5):
        out = bridge.cycle()
        assert out is not None and out.command is not None
        torques.append(out.command.torques[0])
    fresh = round(config.command_timeout / DT)
    assert torques[0] == config.torque_slew_limit  # the step from zero is slew-limited
    assert torques[1 : fresh - 1] == [1.0] * (fresh - 2)
    ramp = torques[fresh + 1 : -6]
    assert all(b < a for a, b in itertools.pairwise(ramp))  # strictly decreasing
    assert torques[-1] == 0.0
    snap = bridge.core.snapshot(bridge.now)
    assert snap.command_timeouts == 1 and snap.command_stale
    assert bridge.core.mode is DriverMode.ENABLED  # a timeout is not a fault
    bridge.core.set_command([0.2, 0.2, 0.2, 0.2], bridge.now)
    out = bridge.cycle()
    assert out is not None and out.command is not None and out.command.torques[0] == 0.2


# ---------------------------------------------------------------- estop / reset


def test_estop_latches_until_reset(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.core.set_command([0.3, 0.3, 0.3, 0.3], bridge.now)
    bridge.core.estop()
    assert bridge.core.mode is DriverMode.ESTOP
    out = bridge.run(5)
    assert out is not None and out.command is not None and not any(out.command.enabled)
    assert not bridge.core.enable().ok  # activate does not clear an estop
    result = bridge.core.reset(bridge.now, enable=True)
    assert result.ok, result.reason
    bridge.core.set_command([0.3, 0.3, 0.3, 0.3], bridge.now)
    bridge.run(2)
    assert bridge.core.mode is DriverMode.ENABLED


def test_reenabling_forgets_the_old_command_and_ramps_in(bridge: Bridge) -> None:
    """A command stored while the drives were off (estop) must not come out as a
    torque step when they come on again: it is dropped, and a new one ramps in
    over ramp_time."""
    enabled_bridge(bridge)
    bridge.core.estop()
    bridge.core.set_command([0.8, 0.8, 0.8, 0.8], bridge.now)  # arrives while braked
    bridge.run(3)
    assert bridge.core.reset(bridge.now, enable=True).ok
    out = bridge.run(3)
    assert out is not None and out.command is not None
    assert bridge.core.mode is DriverMode.ENABLED
    assert out.command.torques == (0.0,) * 4, "the command from before the reset is gone"
    torques = []
    for _ in range(math.ceil(bridge.core.config.ramp_time / DT) + 3):
        bridge.core.set_command([0.8, 0.8, 0.8, 0.8], bridge.now)
        cycle = bridge.cycle()
        assert cycle is not None and cycle.command is not None
        torques.append(cycle.command.torques[0])
    assert 0.0 < torques[0] < 0.2, "soft start"
    assert all(b >= a for a, b in itertools.pairwise(torques))
    assert torques[-1] == 0.8


def test_late_feedback_sends_nothing_from_the_timer(bridge: Bridge) -> None:
    """With the feedback late the timer checks send no frame: no torque computed on
    stale joints, no zero-torque step while the drives are on; the bridge holds the
    last command until the feedback faults latch."""
    enabled_bridge(bridge)
    bridge.core.set_command([0.4, 0.4, 0.4, 0.4], bridge.now)
    bridge.cycle()
    limit = bridge.core.config.missed_cycle_limit
    for late in (2.0, limit + 1.0):
        assert bridge.core.on_tick(bridge.now + late * DT) is None  # type: ignore[func-returns-value]
    assert bridge.core.mode is DriverMode.ENABLED
    assert bridge.core.snapshot(bridge.now).applied == (0.4,) * 4


class Law:
    """An in-cycle law that answers each sample with a torque made from its cycle."""

    def __init__(self) -> None:
        self.samples: list[JointSample] = []
        self.offs: list[str] = []
        self.published = 0

    def on_cycle(self, sample: JointSample) -> list[float]:
        self.samples.append(sample)
        return [0.001 * (sample.cycle % 100)] * 4

    def on_drives_off(self, reason: str) -> None:
        self.offs.append(reason)

    def publish(self) -> None:
        self.published += 1


def test_in_cycle_law_answers_the_cycle_it_was_given(config: ActuatorDriverConfig) -> None:
    """The command that closes a cycle carries the law's answer to that very sample (no
    cycle of delay through a stored command); the law runs only with the drives on."""
    law = Law()
    bridge = Bridge(ActuatorDriverCore(config, controller=law))
    bridge.heartbeat(BridgeState.READY)
    bridge.run(3)
    assert law.samples == []  # drives off: the law is not asked
    enabled_bridge(bridge)
    bridge.run(5)
    for out in bridge.outputs[-5:]:
        assert out.command is not None and out.sample is not None
        expected = 0.001 * (out.sample.cycle % 100)
        assert out.command.torques[0] == pytest.approx(expected, abs=1e-3)
        assert out.sample.effort[0] == out.command.torques[0]  # effort: what this cycle applies
    assert law.samples[-1].cycle == bridge.outputs[-1].sample.cycle  # type: ignore[union-attr]


def test_in_cycle_law_is_told_when_the_drives_go_off(config: ActuatorDriverConfig) -> None:
    law = Law()
    bridge = Bridge(ActuatorDriverCore(config, controller=law))
    bridge.heartbeat(BridgeState.READY)
    bridge.run(3)
    enabled_bridge(bridge)
    bridge.core.estop()
    bridge.run(2)
    assert len(law.offs) == 1 and "estop" in law.offs[0]
    asked = len(law.samples)
    bridge.run(3)
    assert len(law.samples) == asked  # not asked again while off


def test_sample_clock_counts_bridge_cycles_with_lost_frames(bridge: Bridge) -> None:
    """The sample time is the bridge's: counter steps of 0x180 times the period, lost
    frames included, whatever the host's receive times."""
    first = bridge.cycle()
    assert first is not None and first.sample is not None
    bridge.counters = [(c + 2) % 256 for c in bridge.counters]  # two cycles lost on the wire
    bridge.now += 0.5  # the host was late, too: no effect on the bridge's clock
    out = bridge.cycle()
    assert out is not None and out.sample is not None
    assert out.sample.cycle - first.sample.cycle == 3
    assert out.sample.time == pytest.approx(out.sample.cycle / bridge.core.config.cycle_rate)


def test_deferred_answer_skips_stale_cycles(config: ActuatorDriverConfig) -> None:
    """A host that reads every waiting frame first answers only the newest cycle, once."""
    law = Law()
    core = ActuatorDriverCore(config, controller=law)
    bridge = Bridge(core)
    bridge.heartbeat(BridgeState.READY)
    bridge.run(3)
    enabled_bridge(bridge)
    asked = len(law.samples)
    samples = []
    for _ in range(3):  # three cycles waiting in the socket
        bridge.now += DT
        for pair in (0, 1):
            out = core.on_frame(*bridge.feedback(pair), bridge.now, defer=True)
            bridge.counters[pair] = (bridge.counters[pair] + 1) % 256
            assert out is None or out.command is None
            if out is not None and out.sample is not None:
                samples.append(out.sample)
    command = core.answer(bridge.now)
    assert command is not None and len(samples) == 3
    assert len(law.samples) == asked + 1 and law.samples[-1].cycle == samples[-1].cycle
    assert core.answer(bridge.now) is None  # answered once
    assert core.snapshot(bridge.now).superseded_cycles == 2


def test_soft_start_counts_cycles_not_host_time(config: ActuatorDriverConfig) -> None:
    """The same cycles give the same soft-start torques however late the host ran."""

    def ramp(host_step: float) -> list[float]:
        bridge = Bridge(ActuatorDriverCore(config))
        bridge.heartbeat(BridgeState.READY)
        bridge.run(3)
        assert bridge.core.enable().ok
        torques = []
        for _ in range(8):
            bridge.core.set_command([0.8] * 4, bridge.now)
            bridge.now += host_step - DT  # cycle() adds DT
            out = bridge.cycle()
            assert out is not None and out.command is not None
            torques.append(out.command.torques[0])
        return torques

    assert ramp(DT) == ramp(3.7 * DT)
    assert 0.0 < ramp(DT)[2] < 0.8


def test_safe_command_is_all_clear(bridge: Bridge) -> None:
    command = bridge.core.safe_command()
    assert command.torques == (0.0,) * 4 and command.enabled == (False,) * 4
    assert decode(*encode(command)) == command


# ---------------------------------------------------------------- frame faults


def test_unknown_ids_ignored_and_counted(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    assert bridge.send(0x123, b"\x00" * 8) is None
    assert bridge.send(0x7FF, b"") is None
    snap = bridge.core.snapshot(bridge.now)
    assert snap.unknown_ids == 2 and bridge.core.mode is DriverMode.ENABLED


def test_ft_frames_are_not_unknown(bridge: Bridge) -> None:
    bridge.send(*encode(FtForce((1, 2, 3), 0)))
    assert bridge.core.snapshot(bridge.now).unknown_ids == 0


def _corrupt(data: bytes) -> bytes:
    return data[:-1] + bytes(((data[-1] ^ 0x5A),))


def test_single_bad_crc_dropped_and_counted(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.now += DT
    can_id, data = bridge.feedback(0)
    bridge.send(can_id, _corrupt(data))
    snap = bridge.core.snapshot(bridge.now)
    assert snap.crc_errors == 1 and bridge.core.mode is DriverMode.ENABLED
    bridge.run(3)
    assert bridge.core.mode is DriverMode.ENABLED


def test_three_bad_crc_in_a_row_fault_the_pair(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    for _ in range(3):
        bridge.now += DT
        can_id, data = bridge.feedback(1)
        bridge.send(can_id, _corrupt(data))
        bridge.counters[1] += 1
    assert bridge.core.mode is DriverMode.FAULT
    snap = bridge.core.snapshot(bridge.now)
    assert snap.crc_errors == 3
    assert [bool(a.faults & ActuatorFault.BAD_FRAMES) for a in snap.actuators] == [False, False, True, True]
    assert "BAD_FRAMES" in snap.fault_reason


def test_bad_length_counts_as_bad_frame(bridge: Bridge) -> None:
    can_id, data = bridge.feedback(0)
    bridge.send(can_id, data[:6])
    assert bridge.core.snapshot(bridge.now).malformed == 1


def test_repeated_counter_dropped_three_in_a_row_fault(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    frozen = (bridge.counters[0] - 1) % 256
    bridge.now += DT
    bridge.send(*bridge.feedback(0, counter=frozen))
    snap = bridge.core.snapshot(bridge.now)
    assert snap.counter_errors == 1 and bridge.core.mode is DriverMode.ENABLED
    bridge.send(*bridge.feedback(0, counter=frozen))
    bridge.send(*bridge.feedback(0, counter=frozen))
    assert bridge.core.mode is DriverMode.FAULT
    faults = [a.faults for a in bridge.core.snapshot(bridge.now).actuators]
    assert faults[0] & ActuatorFault.BAD_FRAMES and faults[1] & ActuatorFault.BAD_FRAMES
    assert not faults[2]


def test_good_frame_breaks_the_bad_run(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    for _ in range(4):
        can_id, data = bridge.feedback(0)
        bridge.send(can_id, _corrupt(data))
        bridge.send(can_id, _corrupt(data))
        bridge.cycle()
    assert bridge.core.mode is DriverMode.ENABLED
    assert bridge.core.snapshot(bridge.now).crc_errors == 8


def test_missing_pair_for_three_cycles_is_fault(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    outs = [bridge.cycle(pairs=(0,)) for _ in range(3)]
    assert bridge.core.mode is DriverMode.ENABLED  # first 0x180 only waits for its partner
    outs.append(bridge.cycle(pairs=(0,)))
    # every closed-incomplete cycle still sends a command, but publishes nothing
    assert all(o is not None and o.sample is None and o.command is not None for o in outs[1:])
    assert bridge.core.mode is DriverMode.FAULT
    snap = bridge.core.snapshot(bridge.now)
    assert snap.incomplete_cycles == 3
    assert [bool(a.faults & ActuatorFault.NO_FEEDBACK) for a in snap.actuators] == [False, False, True, True]


def test_two_missed_cycles_recover(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.cycle(pairs=(0,))
    bridge.cycle(pairs=(0,))
    bridge.cycle(pairs=(0,))  # closes two incomplete cycles, then waits
    bridge.pair(1)
    bridge.run(3)
    assert bridge.core.mode is DriverMode.ENABLED


def test_counter_gap_of_three_is_fault(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.counters = [(c + 3) % 256 for c in bridge.counters]
    bridge.cycle()
    assert bridge.core.mode is DriverMode.FAULT
    assert bridge.core.snapshot(bridge.now).counter_gaps >= 2


def test_counter_gap_of_one_is_counted_only(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.counters = [(c + 1) % 256 for c in bridge.counters]
    bridge.cycle()
    snap = bridge.core.snapshot(bridge.now)
    assert snap.counter_gaps == 2 and bridge.core.mode is DriverMode.ENABLED


def ticks(bridge: Bridge, until: float, step: float = DT) -> None:
    """Tick the core every ``step`` [s] (the receive thread's idle period) up to ``until``."""
    while bridge.now + step <= until + 1e-12:
        bridge.now += step
        bridge.core.on_tick(bridge.now)


def test_silence_times_out_into_fault(bridge: Bridge, config: ActuatorDriverConfig) -> None:
    enabled_bridge(bridge)
    start = bridge.now
    ticks(bridge, start + 0.5 * config.feedback_timeout)
    assert bridge.core.mode is DriverMode.ENABLED  # late, not yet silent
    ticks(bridge, start + 1.1 * config.feedback_timeout)
    assert bridge.core.mode is DriverMode.FAULT
    command = bridge.core.safe_command()  # what the node sends at once on the fault
    assert not any(command.enabled) and command.torques == (0.0,) * 4
    assert all(a.faults & ActuatorFault.NO_FEEDBACK for a in bridge.core.snapshot(bridge.now).actuators)
    assert bridge.core.snapshot(bridge.now).host_stalls == 0  # ticked all along: no stall


def test_a_host_stall_is_not_the_bridges_silence(bridge: Bridge, config: ActuatorDriverConfig) -> None:
    """The whole machine froze for twice ``feedback_timeout``: the driver did not run, so
    it cannot blame the bridge; the feedback that comes right after keeps it enabled."""
    enabled_bridge(bridge)
    stall = 2.0 * config.feedback_timeout
    bridge.now += stall
    bridge.core.on_tick(bridge.now)
    assert bridge.core.mode is DriverMode.ENABLED
    bridge.run(3)
    snap = bridge.core.snapshot(bridge.now)
    assert bridge.core.mode is DriverMode.ENABLED
    assert snap.host_stalls == 1 and snap.longest_host_stall == pytest.approx(stall)


def test_after_a_host_stall_the_silence_while_awake_still_faults(
    bridge: Bridge, config: ActuatorDriverConfig
) -> None:
    """Silence before the stall, the stall's first ``host_stall_threshold`` and the
    silence after it add up: the fault comes once they reach ``feedback_timeout``, not
    earlier and not never."""
    enabled_bridge(bridge)
    timeout, threshold = config.feedback_timeout, config.host_stall_threshold
    start = bridge.now
    before = 0.2 * timeout
    ticks(bridge, start + before)  # awake, silent
    bridge.now += 3.0 * timeout  # frozen: counts as the threshold only
    bridge.core.on_tick(bridge.now)
    resumed = bridge.now
    left = timeout - before - threshold
    assert left > 0.01
    ticks(bridge, resumed + left - 0.005)
    assert bridge.core.mode is DriverMode.ENABLED, bridge.core.fault_reason
    ticks(bridge, resumed + left + 0.005)
    assert bridge.core.mode is DriverMode.FAULT
    assert "NO_FEEDBACK" in bridge.core.fault_reason


def test_turns_regularly_beyond_the_threshold_still_fault(config: ActuatorDriverConfig) -> None:
    """A thread that turns only every 20 ms (threshold 5 ms) takes each gap for a stall,
    but every gap still adds the threshold: the silent bridge faults, later."""
    core = ActuatorDriverCore(dataclasses.replace(config, host_stall_threshold=0.005))
    bridge = enabled_bridge(_ready_bridge(core))
    start = bridge.now
    ticks(bridge, start + 0.5 * config.feedback_timeout / 0.005 * 0.02, step=0.02)
    assert core.snapshot(bridge.now).host_stalls > 0
    assert core.mode is DriverMode.ENABLED  # half the budget: 5 ms of each 20 ms gap
    ticks(bridge, start + 1.2 * config.feedback_timeout / 0.005 * 0.02, step=0.02)
    assert core.mode is DriverMode.FAULT and "NO_FEEDBACK" in core.fault_reason


def test_a_host_stall_is_left_out_of_the_wait_for_the_drives(
    bridge: Bridge, config: ActuatorDriverConfig
) -> None:
    """The drives must show on ``enable_timeout`` after enabling, counted while the
    driver runs (this test bridge never reports them on)."""
    enabled = bridge.now
    enabled_bridge(bridge)
    while bridge.now < enabled + 0.5 * config.enable_timeout:
        bridge.cycle()
    awake = bridge.now - enabled  # counted so far (to within a cycle)
    bridge.now += 2.0 * config.enable_timeout  # frozen: counts as the threshold only
    bridge.cycle()
    assert bridge.core.snapshot(bridge.now).host_stalls == 1
    left = config.enable_timeout - awake - config.host_stall_threshold
    resumed = bridge.now
    while bridge.now < resumed + left - 0.01:
        bridge.cycle()
        bridge.core.on_tick(bridge.now)
    assert bridge.core.mode is DriverMode.ENABLED, bridge.core.fault_reason
    while bridge.now < resumed + left + 0.01:
        bridge.cycle()
        bridge.core.on_tick(bridge.now)
    assert bridge.core.mode is DriverMode.FAULT and "DRIVE_OFF" in bridge.core.fault_reason


def test_an_older_time_is_no_turn(bridge: Bridge) -> None:
    """A call with a time before the last turn's (another thread's clock reading) neither
    moves the turn clock back nor makes the next gap look like a stall."""
    enabled_bridge(bridge)
    bridge.core.on_tick(bridge.now)
    bridge.core.on_tick(bridge.now - 0.05)
    bridge.core.on_tick(bridge.now + 0.001)
    assert bridge.core.snapshot(bridge.now).host_stalls == 0


def _ready_bridge(core: ActuatorDriverCore) -> Bridge:
    bridge = Bridge(core)
    bridge.heartbeat(BridgeState.READY)
    bridge.run(3)
    return bridge


def test_without_a_bus_the_slow_turns_are_no_stall(bridge: Bridge, config: ActuatorDriverConfig) -> None:
    """While the bus is lost the receive thread turns every 10 ms or more on purpose:
    that silence is real and counts in full, and the first turn back is no stall."""
    enabled_bridge(bridge)
    start = bridge.now
    while bridge.now < start + 1.1 * config.feedback_timeout:
        bridge.now += 2.0 * config.host_stall_threshold
        bridge.core.on_tick(bridge.now, listening=False)
    assert bridge.core.mode is DriverMode.FAULT and "NO_FEEDBACK" in bridge.core.fault_reason
    bridge.now += 2.0 * config.host_stall_threshold
    bridge.core.on_tick(bridge.now)  # the bus is back
    assert bridge.core.snapshot(bridge.now).host_stalls == 0


def test_a_gap_up_to_the_stall_threshold_counts_as_silence(
    config: ActuatorDriverConfig,
) -> None:
    """Ticks just under ``host_stall_threshold`` apart (30 ms here, not the default) are a
    slow driver, not a stall: the whole silence counts."""
    core = ActuatorDriverCore(dataclasses.replace(config, host_stall_threshold=0.03))
    bridge = enabled_bridge(_ready_bridge(core))
    start = bridge.now
    ticks(bridge, start + 3 * 0.029, step=0.029)  # 87 ms > feedback_timeout, in gaps under 30 ms
    assert core.mode is DriverMode.FAULT
    assert core.snapshot(bridge.now).host_stalls == 0


# ---------------------------------------------------------------- pot faults


@pytest.mark.parametrize("counts", [0, 4095, 39, 4056])
def test_pot_out_of_range_faults_joint_and_publishes_nan(bridge: Bridge, counts: int) -> None:
    enabled_bridge(bridge)
    bridge.counts_override[2] = counts
    out = bridge.cycle()
    assert bridge.core.mode is DriverMode.FAULT
    assert out is not None and out.sample is not None and out.command is not None
    assert not any(out.command.enabled)
    q = out.sample.position
    assert math.isnan(q[3]) and math.isnan(q[1])  # joint 4 and the closure joint 2
    assert math.isfinite(q[0]) and math.isfinite(q[2]) and math.isfinite(q[4])
    snap = bridge.core.snapshot(bridge.now)
    assert snap.actuators[2].faults == ActuatorFault.OUT_OF_RANGE
    assert snap.actuators[2].pot_counts == counts
    # reset refused while the reading is still bad
    result = bridge.core.reset(bridge.now, enable=True)
    assert not result.ok and "joint4" in result.reason


def test_pot_recovers_after_reset(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.counts_override[0] = 0
    bridge.cycle()
    del bridge.counts_override[0]
    out = bridge.cycle()
    assert out is not None and out.sample is not None and math.isnan(out.sample.position[0])  # latched
    assert bridge.core.reset(bridge.now, enable=False).ok
    bridge.cycle()
    out = bridge.cycle()
    assert out is not None and out.sample is not None and math.isfinite(out.sample.position[0])
    assert bridge.core.mode is DriverMode.DISABLED


def test_impossible_jump_faults_joint(bridge: Bridge, config: ActuatorDriverConfig) -> None:
    enabled_bridge(bridge)
    bridge.angles[1] += config.max_joint_speed * DT + config.jump_tolerance + 0.01
    out = bridge.cycle()
    assert bridge.core.mode is DriverMode.FAULT
    assert bridge.core.snapshot(bridge.now).actuators[1].faults == ActuatorFault.JUMP
    assert out is not None and out.sample is not None and math.isnan(out.sample.position[2])


def test_plausible_motion_is_no_jump(bridge: Bridge, config: ActuatorDriverConfig) -> None:
    enabled_bridge(bridge)
    for _ in range(50):
        bridge.angles[1] += 0.9 * config.max_joint_speed * DT
        bridge.cycle()
    assert bridge.core.mode is DriverMode.ENABLED


def test_non_finite_angle_faults_joint() -> None:
    pots = (PotCalibration(2048.0, 651.9, 40, 4055),) * 3 + (PotCalibration(1e308, -1e-308, 0, 4095),)
    core = ActuatorDriverCore(ActuatorDriverConfig(pots=pots, torque_limit=(1.0, 1.0, 1.0, 1.0)))
    b = Bridge(core)
    b.counts_override[3] = 2000
    b.run(2)
    assert core.snapshot(b.now).actuators[3].faults & ActuatorFault.NOT_FINITE
    assert core.mode is DriverMode.FAULT


@pytest.mark.parametrize(
    ("bit", "fault"),
    [
        (ActuatorStatus.FAULT, ActuatorFault.MOTOR_FAULT),
        (ActuatorStatus.NO_RESPONSE, ActuatorFault.NO_RESPONSE),
    ],
)
def test_bridge_status_bits_fault_actuator(bridge: Bridge, bit: ActuatorStatus, fault: ActuatorFault) -> None:
    enabled_bridge(bridge)
    bridge.status[3] = bit
    out = bridge.cycle()
    assert bridge.core.mode is DriverMode.FAULT
    assert bridge.core.snapshot(bridge.now).actuators[3].faults == fault
    assert out is not None and out.sample is not None
    assert math.isnan(out.sample.position[4]) == bool(fault & POT_DATA_FAULTS)
    assert not bridge.core.check_ready(bridge.now).ok


# ---------------------------------------------------------------- bus and bridge faults


def test_send_failure_is_safe_state(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.core.on_send_failed(bridge.now, "bus-off")
    assert bridge.core.mode is DriverMode.FAULT
    snap = bridge.core.snapshot(bridge.now)
    assert snap.send_failures == 1 and snap.system_faults == SystemFault.SEND_FAILED
    out = bridge.cycle()
    assert out is not None and out.command is not None and not any(out.command.enabled)
    assert bridge.core.reset(bridge.now, enable=True).ok  # nothing is wrong any more


def test_bus_off_error_frame(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.core.on_error_frame(bridge.now, bus_off=False)
    assert bridge.core.mode is DriverMode.ENABLED
    bridge.core.on_error_frame(bridge.now, bus_off=True)
    assert bridge.core.mode is DriverMode.FAULT
    snap = bridge.core.snapshot(bridge.now)
    assert snap.error_frames == 2 and snap.system_faults == SystemFault.BUS_ERROR


def test_bridge_fault_state(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.heartbeat(BridgeState.FAULT)
    assert bridge.core.mode is DriverMode.FAULT
    assert bridge.core.snapshot(bridge.now).system_faults == SystemFault.BRIDGE_FAULT
    assert not bridge.core.reset(bridge.now, enable=True).ok
    bridge.heartbeat(BridgeState.READY)
    assert bridge.core.reset(bridge.now, enable=True).ok


def test_bridge_reboot_is_fault(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.heartbeat(BridgeState.READY, boot=2)
    assert bridge.core.mode is DriverMode.FAULT
    assert bridge.core.snapshot(bridge.now).system_faults == SystemFault.BRIDGE_REBOOT
    bridge.counters = [0, 0]  # the rebooted bridge restarts its counters: not "repeated"
    bridge.run(2)
    assert bridge.core.snapshot(bridge.now).counter_errors == 0


def test_watchdog_after_active_is_fault(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.heartbeat(BridgeState.WATCHDOG)  # left over from before enabling: tolerated
    assert bridge.core.mode is DriverMode.ENABLED
    bridge.heartbeat(BridgeState.ACTIVE)
    bridge.heartbeat(BridgeState.WATCHDOG)
    assert bridge.core.mode is DriverMode.FAULT
    assert bridge.core.snapshot(bridge.now).system_faults == SystemFault.BRIDGE_WATCHDOG


def test_first_fault_reason_kept(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.core.on_send_failed(bridge.now, "first")
    bridge.core.on_bus_error(bridge.now, "second")
    snap = bridge.core.snapshot(bridge.now)
    assert "first" in snap.fault_reason
    assert snap.system_faults == SystemFault.SEND_FAILED | SystemFault.BUS_ERROR


# ---------------------------------------------------------------- readiness and reporting


def test_check_ready(config: ActuatorDriverConfig) -> None:
    core = ActuatorDriverCore(config)
    b = Bridge(core)
    assert "heartbeat" in core.check_ready(0.0).reason
    b.heartbeat(BridgeState.BOOT)
    assert "BOOT" in core.check_ready(0.0).reason
    b.heartbeat(BridgeState.READY)
    assert "0x180" in core.check_ready(0.0).reason
    b.run(2)
    assert core.check_ready(b.now).ok


def test_snapshot_counts_frames_and_bridge_fields(bridge: Bridge) -> None:
    bridge.core.on_sent()
    snap = bridge.core.snapshot(bridge.now + 0.2)
    assert snap.frames_received == 7 and snap.frames_sent == 1
    assert snap.bridge_state is BridgeState.READY and snap.boot_count == 1
    assert snap.heartbeat_age == pytest.approx(0.2 + 3 * DT)
    assert snap.actuators[0].temperature_c == 30 and snap.actuators[0].joint == 1
    assert snap.cycle_period_mean == pytest.approx(DT)


def test_closure_residual_uses_given_function(config: ActuatorDriverConfig) -> None:
    seen = []

    def residual(q: tuple[float, ...]) -> float:
        seen.append(q)
        return 0.001

    core = ActuatorDriverCore(config, residual=residual)
    assert math.isnan(core.closure_residual())
    Bridge(core).run(2)
    assert core.closure_residual() == 0.001 and len(seen[0]) == 5


def test_torque_command_frame_round_trip(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.core.set_command([0.123, -0.5, 0.0, 1.0], bridge.now)
    out = bridge.cycle()
    assert out is not None and isinstance(out.command, TorqueCommand)
    can_id, data = encode(out.command)
    assert decode(can_id, data) == out.command and can_id == 0x100
    assert FEEDBACK_IDS == (0x180, 0x181)


def test_frames_lost_before_a_reset_are_no_gap_after_it(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.counters = [(c + 10) % 256 for c in bridge.counters]
    bridge.cycle()
    assert bridge.core.mode is DriverMode.FAULT
    assert bridge.core.reset(bridge.now, enable=True).ok
    bridge.counters = [(c + 10) % 256 for c in bridge.counters]
    bridge.run(3)
    assert bridge.core.mode is DriverMode.ENABLED


def test_drive_reported_off_after_all_were_on_is_fault(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.status = [ActuatorStatus.ENABLED] * 4
    bridge.run(3)
    assert bridge.core.mode is DriverMode.ENABLED
    bridge.status[2] = ActuatorStatus.NONE  # e.g. the bridge's watchdog turned it off
    bridge.cycle()
    assert bridge.core.mode is DriverMode.FAULT
    snap = bridge.core.snapshot(bridge.now)
    assert snap.system_faults == SystemFault.DRIVE_OFF and "joint4" in snap.fault_reason


def test_drives_not_on_within_enable_timeout_is_fault(bridge: Bridge, config: ActuatorDriverConfig) -> None:
    assert bridge.core.enable().ok  # the test bridge never reports ENABLED
    bridge.run(2)
    for _ in range(round(config.enable_timeout / DT) - 5):
        bridge.cycle()
        bridge.core.on_tick(bridge.now)
    assert bridge.core.mode is DriverMode.ENABLED
    for _ in range(10):
        bridge.cycle()
        bridge.core.on_tick(bridge.now)
    assert bridge.core.mode is DriverMode.FAULT
    assert bridge.core.snapshot(bridge.now).system_faults & SystemFault.DRIVE_OFF


def test_foreign_frames_counted_as_unknown(bridge: Bridge) -> None:
    bridge.core.on_foreign_frame()
    assert bridge.core.snapshot(bridge.now).unknown_ids == 1


# ---------------------------------------------------------------- a second commander


def test_a_foreign_command_frame_faults_at_once(bridge: Bridge) -> None:
    """Any 0x100 the core is given was sent by another node (the node drops its own):
    fault on that very frame, the reason says so, and the next command is all-clear."""
    enabled_bridge(bridge)
    forged = TorqueCommand((0.3, -0.1, 0.0, 0.2), (True, True, True, True), 5)
    assert bridge.send(*encode(forged)) is None
    assert bridge.core.mode is DriverMode.FAULT
    snap = bridge.core.snapshot(bridge.now)
    assert snap.system_faults == SystemFault.FOREIGN_COMMANDER and snap.foreign_commands == 1
    assert snap.fault_reason.startswith(f"FOREIGN_COMMANDER: {FOREIGN_COMMANDER_REASON}")
    assert "counter 5" in snap.fault_reason
    out = bridge.cycle()
    assert out is not None and out.command is not None
    assert not any(out.command.enabled) and out.command.torques == (0.0,) * 4


def test_a_malformed_foreign_command_frame_faults_too(bridge: Bridge) -> None:
    can_id, data = encode(TorqueCommand((0.0,) * 4, (False,) * 4, 1))
    bridge.send(can_id, data[:-1] + bytes([data[-1] ^ 0xFF]))  # bad CRC
    assert bridge.core.snapshot(bridge.now).system_faults == SystemFault.FOREIGN_COMMANDER
    assert "malformed" in bridge.core.fault_reason


def test_reset_waits_until_the_other_commander_is_quiet(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.send(*encode(TorqueCommand((0.0,) * 4, (False,) * 4, 3)))
    bridge.run(5)
    result = bridge.core.reset(bridge.now, enable=True)
    assert not result.ok and FOREIGN_COMMANDER_REASON in result.reason
    for _ in range(round(FOREIGN_QUIET_TIME / DT) + 1):
        bridge.cycle()
    assert bridge.core.reset(bridge.now, enable=True).ok


def test_counter_errors_rising_while_in_step_are_a_second_commander(bridge: Bridge) -> None:
    """While the driver syncs its counter with the bridge's (its first commands may be
    rejected) a rise of heartbeat byte 2 is expected; after that, any rise is another
    sender's frames."""
    bridge.heartbeat(BridgeState.READY, counter_errors=0)
    bridge.heartbeat(BridgeState.READY, counter_errors=9)  # own first commands rejected
    assert bridge.sent < COUNTER_SYNC_COMMANDS and bridge.core.mode is DriverMode.DISABLED
    bridge.run(COUNTER_SYNC_COMMANDS)
    bridge.heartbeat(BridgeState.READY, counter_errors=9)
    enabled_bridge(bridge)
    bridge.heartbeat(BridgeState.ACTIVE, counter_errors=9)
    assert bridge.core.mode is DriverMode.ENABLED
    bridge.heartbeat(BridgeState.ACTIVE, counter_errors=11)
    assert bridge.core.mode is DriverMode.FAULT
    snap = bridge.core.snapshot(bridge.now)
    assert snap.system_faults == SystemFault.FOREIGN_COMMANDER and snap.foreign_counter_errors == 1
    assert FOREIGN_COMMANDER_REASON in snap.fault_reason and "9 -> 11" in snap.fault_reason


def test_a_restarted_bridge_counting_from_zero_is_no_second_commander(config: ActuatorDriverConfig) -> None:
    bridge = Bridge(ActuatorDriverCore(config))
    bridge.heartbeat(BridgeState.READY, counter_errors=7)  # counted before this driver started
    bridge.run(COUNTER_SYNC_COMMANDS)
    bridge.heartbeat(BridgeState.READY, counter_errors=7)
    bridge.heartbeat(BridgeState.READY, counter_errors=0)  # fewer: the count restarted
    bridge.heartbeat(BridgeState.READY, boot=2, counter_errors=3)  # a reboot: sync again
    bridge.run(COUNTER_SYNC_COMMANDS // 2)
    bridge.heartbeat(BridgeState.READY, boot=2, counter_errors=5)  # still syncing
    assert not bridge.core.snapshot(bridge.now).system_faults & SystemFault.FOREIGN_COMMANDER


# ---------------------------------------------------------------- torque slew limit


def test_applied_torque_moves_at_most_the_slew_limit_per_cycle(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    step = bridge.core.config.torque_slew_limit
    result = bridge.core.set_command([1e6, -1e6, 0.2, 0.0], bridge.now)
    assert result.verdict is CommandVerdict.CLAMPED
    applied = []
    for _ in range(5):
        out = bridge.cycle()
        assert out is not None and out.command is not None
        applied.append(out.command.torques)
    assert applied[0] == (step, -step, 0.2, 0.0)
    assert applied[1] == (2 * step, -2 * step, 0.2, 0.0)
    assert applied[2] == applied[4] == (1.5, -1.5, 0.2, 0.0)
    snap = bridge.core.snapshot(bridge.now)
    assert snap.slew_limited == 2 and snap.commands_over_limit == 1  # the third step is 0.5 exactly
    bridge.core.estop()  # torque off is immediate, not slew-limited
    out = bridge.cycle()
    assert out is not None and out.command is not None and out.command.torques == (0.0,) * 4


def test_in_cycle_law_torques_are_clamped_counted_and_slew_limited(config: ActuatorDriverConfig) -> None:
    class Wild(Law):
        def on_cycle(self, sample: JointSample) -> list[float]:
            self.samples.append(sample)
            return [1e6, 0.0, 0.0, 0.0]

    law = Wild()
    bridge = Bridge(ActuatorDriverCore(config, controller=law))
    bridge.heartbeat(BridgeState.READY)
    bridge.run(3)
    assert bridge.core.enable().ok
    bridge.run(2)
    first = [o.command.torques[0] for o in bridge.outputs[-2:] if o.command is not None]
    ramp_cycles = config.ramp_time / DT
    assert first[-1] == pytest.approx(min(1.5 / ramp_cycles, config.torque_slew_limit), abs=1e-3)
    bridge.run(round(ramp_cycles) + 2)
    torques = [o.command.torques[0] for o in bridge.outputs if o.command is not None]
    assert all(abs(b - a) <= config.torque_slew_limit + 1e-9 for a, b in itertools.pairwise(torques))
    assert torques[-1] == 1.5
    snap = bridge.core.snapshot(bridge.now)
    assert snap.commands_over_limit == len(law.samples) > 0


def test_slew_limit_must_be_positive(config: ActuatorDriverConfig) -> None:
    with pytest.raises(DriverConfigError, match="torque_slew_limit"):
        ActuatorDriverConfig(pots=config.pots, torque_limit=config.torque_limit, torque_slew_limit=0.0)


# ---------------------------------------------------------------- lost bus


def test_a_lost_bus_faults_and_a_restored_one_takes_counters_afresh(bridge: Bridge) -> None:
    enabled_bridge(bridge)
    bridge.core.on_bus_lost(bridge.now, "end of stream")
    assert bridge.core.mode is DriverMode.FAULT
    assert bridge.core.fault_reason == "BUS_ERROR: bus connection lost: end of stream"
    bridge.now += 1.0
    assert not bridge.core.reset(bridge.now, enable=True).ok  # no feedback yet
    bridge.core.on_bus_restored(bridge.now)
    bridge.counters = [0, 0]  # a restarted simulator counts from zero: no repeat, no gap
    bridge.hb_counter = 0
    bridge.heartbeat(BridgeState.READY, boot=7)  # another boot count: no reboot fault either
    bridge.run(3)
    snap = bridge.core.snapshot(bridge.now)
    assert snap.system_faults == SystemFault.BUS_ERROR and snap.boot_count == 7
    assert bridge.core.reset(bridge.now, enable=True).ok
    bridge.run(3)
    assert bridge.core.mode is DriverMode.ENABLED
