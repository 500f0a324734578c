"""Pure core of the actuator driver: every decision the ``actuator_driver`` node makes.

No rclpy, no python-can. The node feeds it received frames ``(can_id, payload, now)``,
effort commands and time ticks; the core answers with the :class:`CycleOutput` of each
feedback cycle (the command frame to send and the joint sample to publish) and keeps
the fault bookkeeping the node reports on ``/diagnostics``. ``now`` is always a
monotonic time [s]; the core never reads a clock itself, so tests drive it frame by
frame.

The cycle. The bridge sends ``0x180`` then ``0x181`` every ``1 / cycle_rate``
(``docs/can_protocol.md``). A cycle *completes* when both pairs arrived; the core then
returns the joint sample and the next :class:`~finger_driver.protocol.TorqueCommand`
(so the host answers every feedback cycle with exactly one command). When a pair
arrives twice before the other one, the cycle closes incomplete: a command is still
sent, no joint sample is published, and the missing pair's missed-cycle count goes up.

Joint angles (joint order 1..5). The four actuated joints (actuator order 1, 3, 4, 5)
come from the calibrated pots, ``theta = (counts - offset) / gain``
(:class:`~finger_driver.protocol.PotCalibration`). The passive joint 2 follows from the
orientation closure of seed 000, eq (7), ``theta1 + theta2 = theta3 + theta4 + theta5``:
``theta2 = theta3 + theta4 + theta5 - theta1`` (wrapped to (-pi, pi]); it uses the four
measured angles, needs no link lengths and cannot fail at a singular pose. Whether the
four readings are consistent with the geometry is reported separately
(:meth:`ActuatorDriverCore.closure_residual`, through ``FiveBar.closure_residual``).

Velocity filter. Per actuated joint, the backward difference of the angle over the
*bridge's* time step ``dt = (counter step) / cycle_rate`` (the alive counters, not the
host's receive time, which jitters), then a first-order low-pass,
``v += alpha * (dtheta / dt - v)`` with ``alpha = 1 - exp(-2 pi f_c dt)`` (exact
discretisation of ``1 / (1 + s / (2 pi f_c))``; ``f_c = velocity_cutoff`` [Hz];
``f_c = 0`` disables the filter). The velocity of joint 2 is the derivative of eq (7),
``v2 = v3 + v4 + v5 - v1``.

Faults. Any fault is latched and puts the driver into :attr:`DriverMode.FAULT`: every
enable flag clear, zero torque (the ultrasonic motors hold by friction), until
:meth:`ActuatorDriverCore.reset` succeeds. See :class:`ActuatorFault` and
:class:`SystemFault` for what is detected.

The commander watch (``docs/can_protocol.md``, *Threat model*). The driver is meant to be
the only node that sends ``0x100``. A bus does not hand a node its own frames back (the
node drops any that come marked as its own), so every ``0x100`` frame the core is given
was sent by another node: :attr:`SystemFault.FOREIGN_COMMANDER` at once. The bridge counts
every command it rejects for its counter in heartbeat byte 2; a host that sends every
cycle never causes one, so once the driver's own counter is in step with the bridge
(:data:`COUNTER_SYNC_COMMANDS` commands after it starts sending or the bus came back) a
rise of that count is a second sender too: the same fault, at the heartbeat that shows it.

Torque slew. In ``ENABLED`` each command frame's torque differs from the previous frame's
by at most ``torque_slew_limit`` [N*m] per actuator (counted in ``slew_limited``); the soft
start and the command-timeout ramp are applied before it. Going to zero on a fault, an
estop or a disable is not slew-limited: torque off is immediate.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum, IntFlag
from typing import Any, Protocol

from finger_driver.errors import (
    CalibrationError,
    CanFrameError,
    CrcError,
    FingerDriverError,
    UnknownFrameIdError,
)
from finger_driver.protocol import (
    COUNTER_MODULI,
    FEEDBACK_IDS,
    FT_FORCE_ID,
    FT_TORQUE_ID,
    HEARTBEAT_ID,
    NUM_ACTUATORS,
    TORQUE_COMMAND_ID,
    ActuatorFeedback,
    ActuatorStatus,
    BridgeState,
    CounterTracker,
    CounterVerdict,
    Heartbeat,
    PotCalibration,
    TorqueCommand,
    decode,
    pot_calibrations,
    quantize_torque,
)

Quad = tuple[float, float, float, float]
Five = tuple[float, float, float, float, float]

ACTUATED_JOINT_INDEX: tuple[int, int, int, int] = (0, 2, 3, 4)
"""Index in joint order (joint1..joint5) of each actuator (actuator order 1, 3, 4, 5)."""
JOINT_NAMES: tuple[str, ...] = ("joint1", "joint2", "joint3", "joint4", "joint5")
"""Joint names in joint order, as published on ``/joint_states``."""

_NAN = math.nan
# Status bits as plain ints for the per-frame tests: ``IntFlag & IntFlag`` makes a new
# flag object (microseconds each, a dozen per cycle); ``int & int`` does not.
_ENABLED_BIT = int(ActuatorStatus.ENABLED)
_FAULT_BIT = int(ActuatorStatus.FAULT)
_NO_RESPONSE_BIT = int(ActuatorStatus.NO_RESPONSE)


class DriverConfigError(FingerDriverError, ValueError):
    """An actuator-driver parameter is out of its range or inconsistent."""


class DriverMode(Enum):
    """What the driver does with the drives."""

    DISABLED = "disabled"
    """Drives off (lifecycle unconfigured/inactive): all enable flags clear."""
    ENABLING = "enabling"
    """Sending one all-clear command (leaves the bridge's WATCHDOG state), then ENABLED."""
    ENABLED = "enabled"
    """Drives on: the (validated, clamped, timed-out-ramped) effort command is applied."""
    ESTOP = "estop"
    """Emergency stop latched: drives off until reset."""
    FAULT = "fault"
    """A fault is latched: drives off until reset."""


class ActuatorFault(IntFlag):
    """Latched faults of one actuator (joint)."""

    NONE = 0
    OUT_OF_RANGE = 0x01
    """Pot reading outside ``pots.min_counts .. pots.max_counts`` (open wire, end stop)."""
    NOT_FINITE = 0x02
    """The calibrated angle is NaN or infinite."""
    JUMP = 0x04
    """The angle moved further in one step than ``max_joint_speed * dt + jump_tolerance``."""
    NO_FEEDBACK = 0x08
    """No feedback frame for ``missed_cycle_limit`` cycles or ``feedback_timeout``."""
    BAD_FRAMES = 0x10
    """``bad_frame_limit`` feedback frames in a row with a bad CRC/length or a repeated counter."""
    MOTOR_FAULT = 0x20
    """The bridge reports the motor faulted (status bit FAULT)."""
    NO_RESPONSE = 0x40
    """The bridge lost the actuator's link (status bit NO_RESPONSE): stale pot."""


POT_DATA_FAULTS = (
    ActuatorFault.OUT_OF_RANGE
    | ActuatorFault.NOT_FINITE
    | ActuatorFault.JUMP
    | ActuatorFault.NO_FEEDBACK
    | ActuatorFault.BAD_FRAMES
    | ActuatorFault.NO_RESPONSE
)
"""Faults after which the joint's angle is not trusted: published as NaN until reset."""


class SystemFault(IntFlag):
    """Latched faults of the bus or the bridge."""

    NONE = 0
    SEND_FAILED = 0x01
    """``send()`` raised: the command did not reach the bus."""
    BUS_ERROR = 0x02
    """The bus reported bus-off (error frame) or receiving raised."""
    BRIDGE_FAULT = 0x04
    """The heartbeat reports ``BridgeState.FAULT``."""
    BRIDGE_REBOOT = 0x08
    """The heartbeat's boot count changed: the bridge rebooted (drives off, counters restarted)."""
    BRIDGE_WATCHDOG = 0x10
    """The bridge went from ACTIVE to WATCHDOG while enabled: commands did not arrive."""
    DRIVE_OFF = 0x20
    """While enabled, the feedback shows a drive off (after all four were seen on), or
    the drives did not come on within ``enable_timeout``: the bridge is not applying
    the commands (watchdog, refused enable)."""
    FOREIGN_COMMANDER = 0x40
    """Another node commands the actuators: a ``0x100`` frame this driver did not send
    arrived, or the bridge's count of rejected command counters (heartbeat byte 2) rose
    while this driver, in step with the bridge, was the only sender."""


FOREIGN_COMMANDER_REASON = "another node commands the actuators"
"""The words every :attr:`SystemFault.FOREIGN_COMMANDER` fault reason starts with."""

COUNTER_SYNC_COMMANDS = 32
"""Commands the driver sends before it holds the bridge's counter-error count against a
second sender: the bridge accepts only the next command counter (or the one after it), so
a driver that starts with its own counter may see up to 14 of its first commands
rejected, and a heartbeat may be in flight; 32 commands (32 ms at 1 kHz) cover both."""

FOREIGN_QUIET_TIME = 0.5
"""[s] a reset is refused until no foreign command frame (nor counter-error rise) came
for this long: the other commander must have stopped first."""


class CommandVerdict(Enum):
    """What :meth:`ActuatorDriverCore.set_command` made of an effort command."""

    ACCEPTED = "accepted"
    CLAMPED = "clamped"
    """At least one torque beyond its limit: the command is clamped to the limit and
    applied, and counted as rejected-and-clamped (``commands_over_limit``)."""
    WRONG_LENGTH = "wrong_length"
    """Rejected: not four torques."""
    NOT_FINITE = "not_finite"
    """Rejected: a torque is NaN or infinite."""

    @property
    def accepted(self) -> bool:
        """Whether the command is applied."""
        return self in (CommandVerdict.ACCEPTED, CommandVerdict.CLAMPED)


@dataclass(frozen=True, slots=True)
class ActuatorDriverConfig:
    """Everything the core needs, in SI units.

    Attributes:
        pots: calibration of each pot (actuator order).
        torque_limit: [N*m] per actuator; commands are clamped to +-limit.
        cycle_rate: [Hz] the bridge's feedback cycle (``can.cycle_rate``).
        command_timeout: [s] a command older than this ramps to zero torque.
        ramp_time: [s] duration of that ramp from the last torque to zero (0: step).
        velocity_cutoff: [Hz] velocity low-pass cutoff; 0 disables the filter.
        max_joint_speed: [rad/s] fastest plausible joint speed (jump check).
        jump_tolerance: [rad] allowance on top of ``max_joint_speed * dt`` (pot noise).
        bad_frame_limit: consecutive bad frames of one feedback identifier that fault its actuators.
        missed_cycle_limit: consecutive cycles without a pair's feedback that fault its actuators.
        feedback_timeout: [s] no feedback of a pair for this long faults its actuators,
            counted only while the driver runs (see ``host_stall_threshold``).
        host_stall_threshold: [s] a gap longer than this between two turns of the driver
            (frames or ticks, normally ``idle_period`` = 1 ms apart) is the host's stall,
            not the bridge's silence: the driver could not listen, so the gap beyond the
            threshold is not counted against ``feedback_timeout`` (counted in
            ``host_stalls`` instead). A frozen host cannot fault the bridge for it; the
            bridge's own command watchdog still turns the drives off when the commands
            stopped for real, and the driver latches that. Keep it well above the receive
            timeout (the node requires at least 5 x ``idle_period``): a wait for frames is
            listening, not a stall.
        heartbeat_timeout: [s] no heartbeat for this long is reported (warning, not a fault).
        enable_timeout: [s] the feedback must show all four drives on this soon after enabling
            (host stalls left out, as for ``feedback_timeout``).
        torque_slew_limit: [N*m per cycle] largest change of an actuator's applied torque
            from one command frame to the next while enabled.

    Raises:
        DriverConfigError: a value is out of range.
    """

    pots: tuple[PotCalibration, ...]
    torque_limit: Quad
    cycle_rate: float = 1000.0
    command_timeout: float = 0.05
    ramp_time: float = 0.05
    velocity_cutoff: float = 50.0
    max_joint_speed: float = 10.0
    jump_tolerance: float = 0.02
    bad_frame_limit: int = 3
    missed_cycle_limit: int = 3
    feedback_timeout: float = 0.05
    host_stall_threshold: float = 0.02
    heartbeat_timeout: float = 0.5
    enable_timeout: float = 0.2
    torque_slew_limit: float = 0.5

    def __post_init__(self) -> None:
        if len(self.pots) != NUM_ACTUATORS:
            raise DriverConfigError(f"need {NUM_ACTUATORS} pot calibrations, got {len(self.pots)}")
        if len(self.torque_limit) != NUM_ACTUATORS or not all(
            math.isfinite(v) and v > 0.0 for v in self.torque_limit
        ):
            raise DriverConfigError(
                f"torque_limit must be 4 positive finite N*m values, got {self.torque_limit}"
            )
        positive = (
            "cycle_rate",
            "command_timeout",
            "max_joint_speed",
            "feedback_timeout",
            "host_stall_threshold",
            "heartbeat_timeout",
            "enable_timeout",
            "torque_slew_limit",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise DriverConfigError(f"{name} must be positive and finite, got {value!r}")
        for name in ("ramp_time", "velocity_cutoff", "jump_tolerance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise DriverConfigError(f"{name} must be >= 0 and finite, got {value!r}")
        for name in ("bad_frame_limit", "missed_cycle_limit"):
            if getattr(self, name) < 1:
                raise DriverConfigError(f"{name} must be >= 1, got {getattr(self, name)!r}")

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> ActuatorDriverConfig:
        """From flat parameters: ``pots.*``, ``actuators.torque_limit``, ``can.cycle_rate``
        (``config/hardware.yaml``) and the node's own (``config/driver.yaml``); missing
        node parameters take the dataclass defaults.

        Raises:
            DriverConfigError: a value is missing or invalid.
        """
        try:
            pots = pot_calibrations(params)
            limits = tuple(float(v) for v in params["actuators.torque_limit"])
            own = {
                name: params[name]
                for name in (
                    "command_timeout",
                    "ramp_time",
                    "velocity_cutoff",
                    "max_joint_speed",
                    "jump_tolerance",
                    "bad_frame_limit",
                    "missed_cycle_limit",
                    "feedback_timeout",
                    "host_stall_threshold",
                    "heartbeat_timeout",
                    "enable_timeout",
                    "torque_slew_limit",
                )
                if name in params
            }
            cycle_rate = float(params.get("can.cycle_rate", 1000.0))
        except CalibrationError as err:
            raise DriverConfigError(str(err)) from err
        except KeyError as err:
            raise DriverConfigError(f"parameter {err.args[0]!r} is missing") from err
        except (TypeError, ValueError) as err:
            raise DriverConfigError(f"bad actuator driver parameter: {err}") from err
        if len(limits) != NUM_ACTUATORS:
            raise DriverConfigError(f"actuators.torque_limit must list {NUM_ACTUATORS} values")
        return cls(pots=pots, torque_limit=limits, cycle_rate=cycle_rate, **own)


@dataclass(frozen=True, slots=True)
class JointSample:
    """One completed feedback cycle, in joint order (joint1..joint5).

    Attributes:
        position: [rad]; NaN for a joint whose pot is faulted (and for joint 2 then).
        velocity: [rad/s] filtered (see the module docstring); NaN as ``position``.
        effort: [N*m] the torque applied in this cycle (joint 2 is passive: 0).
        stamp: [s] monotonic receive time of the cycle's last frame.
        time: [s] the bridge's sample time of the cycle, ``cycle / cycle_rate``: on the
            bridge's clock, not the host's.
        cycle: the bridge's feedback periods since the driver's first cycle, counted by
            the alive counter of ``0x180`` (lost frames included): an exact, integer clock
            (differences of it are the same in every run, bit for bit).
    """

    position: Five
    velocity: Five
    effort: Five
    stamp: float
    time: float = 0.0
    cycle: int = 0


@dataclass(frozen=True, slots=True)
class CycleOutput:
    """What the node does after a frame.

    Attributes:
        command: the frame to send now, or ``None``.
        sample: the joint sample to publish, or ``None`` (incomplete cycle).
    """

    command: TorqueCommand | None
    sample: JointSample | None


@dataclass(frozen=True, slots=True)
class CommandResult:
    """Outcome of one effort command.

    Attributes:
        verdict: accepted / clamped / why rejected.
        torques: [N*m] the torques kept (clamped), actuator order; ``None`` if rejected.
        clamped: per actuator, whether its torque was saturated at the limit.
    """

    verdict: CommandVerdict
    torques: Quad | None
    clamped: tuple[bool, bool, bool, bool] = (False, False, False, False)


@dataclass(frozen=True, slots=True)
class ReadyCheck:
    """Whether the bridge and all four actuators answer (lifecycle configure check).

    Attributes:
        ok: ready.
        reason: what is missing when not ready ("" when ok).
    """

    ok: bool
    reason: str


@dataclass(frozen=True, slots=True)
class ActuatorInfo:
    """Latest view of one actuator, for diagnostics.

    Attributes:
        joint: joint number (1, 3, 4, 5).
        pot_counts: last pot reading [counts], -1 before the first one.
        angle: [rad] last calibrated angle (NaN before the first one).
        status: last bridge status bits.
        temperature_c: [degC] last motor temperature, ``None`` before the first frame.
        faults: latched faults.
        missed_cycles: current run of cycles without this actuator's feedback.
        clamp_count: commands whose torque for this actuator was clamped.
    """

    joint: int
    pot_counts: int
    angle: float
    status: ActuatorStatus
    temperature_c: int | None
    faults: ActuatorFault
    missed_cycles: int
    clamp_count: int


@dataclass(frozen=True, slots=True)
class DriverSnapshot:
    """Counters and state of the driver at one instant (for ``/diagnostics``).

    Attributes:
        mode: the driver mode.
        fault_reason: the first fault's cause since the last reset ("" when none).
        fault_time: [s] monotonic time that fault latched (``None`` when none).
        system_faults: latched bus/bridge faults.
        actuators: per actuator, actuator order.
        frames_received: frames handed to the core (any identifier).
        frames_sent: command frames the node reported sent.
        send_failures: sends that raised.
        crc_errors: frames with a bad CRC.
        malformed: frames with a bad length or field.
        counter_errors: frames dropped for a repeated alive counter.
        counter_gaps: forward jumps of alive counters (frames lost).
        unknown_ids: frames with an identifier outside the protocol (ignored).
        error_frames: CAN error frames seen.
        cycles: completed feedback cycles (joint samples).
        incomplete_cycles: cycles closed with a pair missing.
        commands_accepted: effort commands accepted (clamped ones included).
        commands_clamped: effort commands with a torque clamped.
        commands_rejected: effort commands rejected, by verdict name.
        command_timeouts: times the command went stale (older than ``command_timeout``).
        command_stale: whether the command is stale now.
        applied: [N*m] torques of the last command frame, actuator order.
        bridge_state: last heartbeat state, ``None`` before the first one.
        bridge_crc_errors: the bridge's count of bad-CRC commands.
        bridge_counter_errors: the bridge's count of repeated command counters.
        boot_count: the bridge's boot count, ``None`` before the first heartbeat.
        heartbeat_age: [s] since the last heartbeat (inf before the first one).
        cycle_period_mean: [s] mean interval between completed cycles (host receive time).
        cycle_period_max: [s] largest such interval since the previous snapshot.
        soft_start_remaining: [s] until torque applies in full after enabling (0 when
            done or not enabled).
        superseded_cycles: cycles closed but not answered because a newer one closed
            before the host got to answer (the host fell a cycle behind).
        foreign_commands: ``0x100`` frames received that this driver did not send.
        foreign_counter_errors: rises of the bridge's counter-error count while this
            driver was in step and the only sender (commands of another node).
        slew_limited: command frames in which ``torque_slew_limit`` held a torque back.
        commands_over_limit: effort commands beyond ``torque_limit`` (rejected-and-clamped).
        host_stalls: gaps between two turns of the driver longer than
            ``host_stall_threshold`` (the host did not run it), not counted as feedback silence.
        longest_host_stall: [s] the longest such gap since the start.
    """

    mode: DriverMode
    fault_reason: str
    fault_time: float | None
    system_faults: SystemFault
    actuators: tuple[ActuatorInfo, ...]
    frames_received: int
    frames_sent: int
    send_failures: int
    crc_errors: int
    malformed: int
    counter_errors: int
    counter_gaps: int
    unknown_ids: int
    error_frames: int
    cycles: int
    incomplete_cycles: int
    commands_accepted: int
    commands_clamped: int
    commands_rejected: Mapping[str, int]
    command_timeouts: int
    command_stale: bool
    applied: Quad
    bridge_state: BridgeState | None
    bridge_crc_errors: int
    bridge_counter_errors: int
    boot_count: int | None
    heartbeat_age: float
    cycle_period_mean: float
    cycle_period_max: float
    soft_start_remaining: float = 0.0
    superseded_cycles: int = 0
    foreign_commands: int = 0
    foreign_counter_errors: int = 0
    slew_limited: int = 0
    commands_over_limit: int = 0
    host_stalls: int = 0
    longest_host_stall: float = 0.0


class CycleController(Protocol):
    """A control law run inside the driver's cycle (sense, compute, command in one thread).

    :meth:`on_cycle` gets each complete feedback cycle while the drives are on and
    returns the four torques [N*m] (actuator order) that answer it, or ``None`` to
    command nothing new (the stored command then ages towards ``command_timeout``).
    :meth:`on_drives_off` is called once when the drives leave the enabled mode (fault,
    estop, deactivate), with the reason, so the law resets and ramps in afresh later.
    :meth:`publish` is called by the node after the command frame went out.
    """

    def on_cycle(self, sample: JointSample) -> Sequence[float] | None: ...

    def on_drives_off(self, reason: str) -> None: ...

    def publish(self) -> None:
        """Called once the command answering a cycle is on the bus: publish what the cycle
        produced (topics for others), never before the command."""


def wrap_angle(angle: float) -> float:
    """Wrap an angle [rad] to (-pi, pi]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def passive_theta2(theta1: float, theta3: float, theta4: float, theta5: float) -> float:
    """Joint 2's angle [rad] from the orientation closure, seed 000 eq (7):
    ``theta1 + theta2 = theta3 + theta4 + theta5``; wrapped to (-pi, pi].

    >>> round(passive_theta2(0.5, 1.0, -0.5, 0.2), 12)
    0.2
    """
    return wrap_angle(theta3 + theta4 + theta5 - theta1)


@dataclass(slots=True)
class _Actuator:
    """Mutable per-actuator state (private)."""

    pot_counts: int = -1
    angle: float = _NAN
    velocity: float = 0.0
    have_previous: bool = False
    status: ActuatorStatus = ActuatorStatus.NONE
    temperature_c: int | None = None
    faults: ActuatorFault = ActuatorFault.NONE
    clamp_count: int = 0


@dataclass(slots=True)
class _Pair:
    """Mutable per-feedback-identifier state (private)."""

    fresh: bool = False
    last_rx: float | None = None
    bad_in_row: int = 0
    missed_cycles: int = 0
    last_counter: int | None = None


@dataclass(slots=True)
class _Counters:
    frames_received: int = 0
    frames_sent: int = 0
    send_failures: int = 0
    crc_errors: int = 0
    malformed: int = 0
    unknown_ids: int = 0
    error_frames: int = 0
    cycles: int = 0
    incomplete_cycles: int = 0
    commands_accepted: int = 0
    commands_clamped: int = 0
    commands_rejected: dict[str, int] = field(default_factory=dict)
    command_timeouts: int = 0
    superseded_cycles: int = 0
    foreign_commands: int = 0
    foreign_counter_errors: int = 0
    slew_limited: int = 0
    commands_over_limit: int = 0
    host_stalls: int = 0
    longest_host_stall: float = 0.0


class ActuatorDriverCore:
    """The actuator driver's state machine and fault bookkeeping.

    Not thread-safe: the node serialises calls with one lock.

    Args:
        config: the driver configuration.
        residual: optional loop-closure residual ``q (5 joint angles, rad) -> m``
            (``FiveBar.closure_residual``), used by :meth:`closure_residual` only.
        controller: optional in-cycle control law (:class:`CycleController`): when set,
            every complete cycle with the drives on asks it for the torques and the
            command answering that very cycle carries them (no topic, no queue, no
            cycle of delay in between).
    """

    def __init__(
        self,
        config: ActuatorDriverConfig,
        residual: Callable[[Five], float] | None = None,
        controller: CycleController | None = None,
    ) -> None:
        self.config = config
        self._residual = residual
        self.controller = controller
        """The in-cycle control law, or ``None`` (commands come through :meth:`set_command`)."""
        self._controller_on = False
        self._unanswered = False
        self._pending: JointSample | None = None
        self._sample_cycle = 0
        self._sample_time_started = False
        self._mode = DriverMode.DISABLED
        self._fault_reason = ""
        self._fault_time: float | None = None
        self._system_faults = SystemFault.NONE
        self._actuators = [_Actuator() for _ in range(NUM_ACTUATORS)]
        self._pairs = [_Pair() for _ in FEEDBACK_IDS]
        self._tracker = CounterTracker()
        self._counters = _Counters()
        self._command: Quad = (0.0, 0.0, 0.0, 0.0)
        self._command_time: float | None = None
        self._command_stale = False
        self._applied: Quad = (0.0, 0.0, 0.0, 0.0)
        self._tx_counter = 0
        self._heartbeat: Heartbeat | None = None
        self._heartbeat_time: float | None = None
        self._boot_count: int | None = None
        self._seen_active_since_enable = False
        self._enabled_since: float | None = None
        self._enabled_cycles = 0
        self._drive_seen_on = [False] * NUM_ACTUATORS
        self._last_cycle_time: float | None = None
        self._last_tx_time: float | None = None
        self._period_mean = 0.0
        self._period_max = 0.0
        self._last_sample: JointSample | None = None
        self._counter_baseline: int | None = None
        self._commands_issued = 0
        """Command frames made (:meth:`next_command`, :meth:`safe_command`), for the sync."""
        self._sync_until_sent = COUNTER_SYNC_COMMANDS
        self._foreign_time: float | None = None
        self._last_turn: float | None = None
        """[s] monotonic time of the last frame or tick handed to the core."""

    # ------------------------------------------------------------------ mode
    @property
    def mode(self) -> DriverMode:
        """The current mode."""
        return self._mode

    @property
    def faulted(self) -> bool:
        """Whether a fault is latched."""
        return self._mode is DriverMode.FAULT

    @property
    def fault_reason(self) -> str:
        """The first fault's cause since the last reset ("" when none)."""
        return self._fault_reason

    def enable(self) -> ReadyCheck:
        """Enable the drives (lifecycle activate): one all-clear command, then the
        effort commands. Refused while a fault or the estop is latched.

        Returns:
            Whether enabling started, and why not.
        """
        if self._mode is DriverMode.FAULT:
            return ReadyCheck(False, f"fault latched ({self._fault_reason}); call reset first")
        if self._mode is DriverMode.ESTOP:
            return ReadyCheck(False, "estop latched; call reset first")
        if self._mode is not DriverMode.ENABLED:
            self._mode = DriverMode.ENABLING
            self._forget_command()
        self._seen_active_since_enable = False
        return ReadyCheck(True, "")

    def _forget_command(self) -> None:
        """Drop the stored effort command: one received while the drives were off must
        not come out as a torque step when they come on again."""
        self._command = (0.0, 0.0, 0.0, 0.0)
        self._command_time = None

    def disable(self) -> None:
        """Drives off (lifecycle deactivate/cleanup). A latched fault or estop stays latched."""
        if self._mode in (DriverMode.ENABLED, DriverMode.ENABLING):
            self._mode = DriverMode.DISABLED
        self._enabled_since = None

    def estop(self) -> str:
        """Latch the emergency stop: drives off until :meth:`reset`.

        Returns:
            A message for the service response.
        """
        previous = self._mode
        if previous is not DriverMode.FAULT:
            self._mode = DriverMode.ESTOP
        return f"estop latched (was {previous.value}); torque off"

    def reset(self, now: float, enable: bool) -> ReadyCheck:
        """Clear the estop and the latched faults, if nothing is wrong any more.

        Args:
            now: [s] monotonic time.
            enable: re-enable the drives (the lifecycle node is active) or leave them
                disabled (inactive).

        Returns:
            Whether the reset happened, and what still is wrong when not.
        """
        problems = self._present_problems(now)
        if problems:
            return ReadyCheck(False, "cannot reset: " + "; ".join(problems))
        for actuator in self._actuators:
            actuator.faults = ActuatorFault.NONE
            actuator.have_previous = False
            actuator.velocity = 0.0
        for can_id, pair in zip(FEEDBACK_IDS, self._pairs, strict=True):
            pair.bad_in_row = 0
            pair.missed_cycles = 0
            pair.last_counter = None  # frames lost before the reset are no gap after it
            self._tracker.reset(can_id)
        self._system_faults = SystemFault.NONE
        self._fault_reason = ""
        self._mode = DriverMode.ENABLING if enable else DriverMode.DISABLED
        self._forget_command()
        self._seen_active_since_enable = False
        return ReadyCheck(True, "reset; drives " + ("enabling" if enable else "disabled"))

    def _present_problems(self, now: float) -> list[str]:
        """Conditions that are still true now (a reset cannot clear them)."""
        problems = []
        for index, pair in enumerate(self._pairs):
            if pair.last_rx is None or now - pair.last_rx > self.config.feedback_timeout:
                problems.append(f"no feedback on 0x{FEEDBACK_IDS[index]:X}")
        for index, actuator in enumerate(self._actuators):
            joint = JOINT_NAMES[ACTUATED_JOINT_INDEX[index]]
            if actuator.pot_counts >= 0 and not self.config.pots[index].in_range(actuator.pot_counts):
                problems.append(f"{joint} pot at {actuator.pot_counts} counts, outside its range")
            if actuator.status & ActuatorStatus.FAULT:
                problems.append(f"{joint} motor fault reported")
            if actuator.status & ActuatorStatus.NO_RESPONSE:
                problems.append(f"{joint} not responding")
        if self._heartbeat is not None and self._heartbeat.state is BridgeState.FAULT:
            problems.append("bridge in FAULT")
        if self._foreign_time is not None and now - self._foreign_time < FOREIGN_QUIET_TIME:
            problems.append(f"{FOREIGN_COMMANDER_REASON} ({(now - self._foreign_time) * 1e3:.0f} ms ago)")
        return problems

    def _fault(self, now: float, reason: str) -> None:
        """Latch a fault: drives off."""
        if self._mode is not DriverMode.FAULT:
            self._fault_reason = reason
            self._fault_time = now
        self._mode = DriverMode.FAULT

    def _actuator_fault(self, now: float, index: int, fault: ActuatorFault, detail: str) -> None:
        actuator = self._actuators[index]
        if not actuator.faults & fault:
            actuator.faults |= fault
            joint = JOINT_NAMES[ACTUATED_JOINT_INDEX[index]]
            self._fault(now, f"{joint}: {fault.name}: {detail}")

    def _system_fault(self, now: float, fault: SystemFault, detail: str) -> None:
        if not self._system_faults & fault:
            self._system_faults |= fault
            self._fault(now, f"{fault.name}: {detail}")

    # --------------------------------------------------------------- commands
    def set_command(self, torques: Sequence[float], now: float) -> CommandResult:
        """Validate and store an effort command (actuator order, [N*m]).

        Non-finite values or a length other than four are rejected and counted (the
        previous command keeps ageing towards the timeout); torques beyond
        ``torque_limit`` are clamped to it (and applied), counted per actuator and as
        rejected-and-clamped. The in-cycle law's torques come through here too.

        Args:
            torques: four joint torques [N*m], actuator order (joints 1, 3, 4, 5).
            now: [s] monotonic receive time.

        Returns:
            The verdict and the torques kept.
        """
        counters = self._counters
        if len(torques) != NUM_ACTUATORS:
            verdict = CommandVerdict.WRONG_LENGTH
        elif not all(math.isfinite(t) for t in torques):
            verdict = CommandVerdict.NOT_FINITE
        else:
            limits = self.config.torque_limit
            kept = tuple(min(max(float(t), -lim), lim) for t, lim in zip(torques, limits, strict=True))
            clamped = tuple(abs(float(t)) > lim for t, lim in zip(torques, limits, strict=True))
            for index, flag in enumerate(clamped):
                if flag:
                    self._actuators[index].clamp_count += 1
            self._command = kept  # type: ignore[assignment]
            self._command_time = now
            self._command_stale = False
            counters.commands_accepted += 1
            if any(clamped):
                counters.commands_clamped += 1
                counters.commands_over_limit += 1
                return CommandResult(CommandVerdict.CLAMPED, self._command, clamped)  # type: ignore[arg-type]
            return CommandResult(CommandVerdict.ACCEPTED, self._command)
        counters.commands_rejected[verdict.value] = counters.commands_rejected.get(verdict.value, 0) + 1
        return CommandResult(verdict, None)

    def _ramp_scale(self, now: float) -> float:
        """Factor applied to the stored command: 1 while fresh, then a linear ramp to
        0 over ``ramp_time`` once older than ``command_timeout``; and a ramp from 0 to 1
        over ``ramp_time`` after the drives came on (a soft start)."""
        if self._command_time is None:
            return 0.0
        # The soft start counts command cycles, not host time: the same torques come out of
        # the same cycles however the host is scheduled (the lock-step mode relies on it).
        ramp_cycles = self.config.ramp_time * self.config.cycle_rate
        start = 1.0 if ramp_cycles <= 1.0 else min(1.0, self._enabled_cycles / ramp_cycles)
        late = now - self._command_time - self.config.command_timeout
        if late <= 0.0:
            return start
        if not self._command_stale:
            self._command_stale = True
            self._counters.command_timeouts += 1
        if self.config.ramp_time <= 0.0:
            return 0.0
        return start * max(0.0, 1.0 - late / self.config.ramp_time)

    def next_command(self, now: float) -> TorqueCommand:
        """The command frame for this cycle (and the counter advanced).

        ENABLED: the stored torques times the timeout and soft-start ramps, all enable
        flags set. ENABLING: one all-clear frame (zero torque, flags clear), then ENABLED.
        Any other mode: zero torque, all flags clear.
        """
        self._last_tx_time = now
        if self._mode is DriverMode.ENABLED:
            self._enabled_cycles += 1
            scale = self._ramp_scale(now)
            torques = self._slew(tuple(quantize_torque(t * scale) for t in self._command))
            enabled = (True, True, True, True)
        else:
            torques = (0.0, 0.0, 0.0, 0.0)
            enabled = (False, False, False, False)
            if self._mode is DriverMode.ENABLING:
                self._mode = DriverMode.ENABLED
                self._enabled_since = now
                self._enabled_cycles = 0
                self._drive_seen_on = [False] * NUM_ACTUATORS
        self._tx_counter = (self._tx_counter + 1) % COUNTER_MODULI[TORQUE_COMMAND_ID]
        self._commands_issued += 1
        self._applied = torques  # type: ignore[assignment]
        return TorqueCommand(torques, enabled, self._tx_counter)  # type: ignore[arg-type]

    def _slew(self, wanted: tuple[float, ...]) -> tuple[float, ...]:
        """``wanted`` [N*m] moved at most ``torque_slew_limit`` from the last frame's torques."""
        step = self.config.torque_slew_limit
        kept = []
        limited = False
        for target, last in zip(wanted, self._applied, strict=True):
            value = min(max(target, last - step), last + step)
            if value != target:
                value, limited = quantize_torque(value), True
            kept.append(value)
        if limited:
            self._counters.slew_limited += 1
        return tuple(kept)

    def safe_command(self) -> TorqueCommand:
        """An all-clear command frame (zero torque, flags clear), counter advanced.

        Sent at once when a fault or the estop latches, and on cleanup.
        """
        self._tx_counter = (self._tx_counter + 1) % COUNTER_MODULI[TORQUE_COMMAND_ID]
        self._commands_issued += 1
        self._applied = (0.0, 0.0, 0.0, 0.0)
        return TorqueCommand((0.0, 0.0, 0.0, 0.0), (False, False, False, False), self._tx_counter)

    # ------------------------------------------------------------ bus events
    def on_sent(self) -> None:
        """The node sent a command frame."""
        self._counters.frames_sent += 1

    def on_bus_lost(self, now: float, reason: str) -> None:
        """The connection to the bus ended (end of stream, receive keeps failing): latch
        :attr:`SystemFault.BUS_ERROR` (safe state; nothing can be sent any more)."""
        self._system_fault(now, SystemFault.BUS_ERROR, f"bus connection lost: {reason}")

    def on_bus_restored(self, now: float) -> None:
        """A new connection to the bus is open (after :meth:`on_bus_lost`): the bridge
        behind it may have restarted, so every counter is taken afresh (no gap, no reboot
        is inferred from the first frames) and the command counter syncs again. The
        fault stays latched until :meth:`reset`."""
        self._tracker.reset()
        for pair in self._pairs:
            pair.last_counter = None
            pair.fresh = False
        self._boot_count = None
        self._heartbeat = None
        self._heartbeat_time = None
        self._counter_baseline = None
        self._sync_until_sent = self._commands_issued + COUNTER_SYNC_COMMANDS
        for actuator in self._actuators:
            actuator.have_previous = False

    def on_send_failed(self, now: float, reason: str) -> None:
        """``send()`` raised: latch :attr:`SystemFault.SEND_FAILED` (safe state)."""
        self._counters.send_failures += 1
        self._system_fault(now, SystemFault.SEND_FAILED, reason)

    def on_bus_error(self, now: float, reason: str) -> None:
        """The bus reported bus-off or receiving failed: latch :attr:`SystemFault.BUS_ERROR`."""
        self._system_fault(now, SystemFault.BUS_ERROR, reason)

    def on_error_frame(self, now: float, bus_off: bool) -> None:
        """A CAN error frame arrived; a bus-off one latches :attr:`SystemFault.BUS_ERROR`."""
        self._counters.error_frames += 1
        if bus_off:
            self.on_bus_error(now, "bus-off error frame")

    def on_foreign_frame(self) -> None:
        """A frame that cannot be a protocol frame (extended identifier, remote frame)
        arrived: ignored and counted with the unknown identifiers."""
        self._counters.frames_received += 1
        self._counters.unknown_ids += 1

    # ---------------------------------------------------------------- frames
    def on_frame(
        self, can_id: int, data: bytes | bytearray | memoryview, now: float, defer: bool = False
    ) -> CycleOutput | None:
        """Process one received frame.

        Unknown identifiers are ignored and counted; F/T identifiers are ignored
        (another node reads the F/T). A ``0x100`` command frame is another node's
        (the caller drops the driver's own): :attr:`SystemFault.FOREIGN_COMMANDER`.
        Bad CRC, bad length or a repeated counter drop the frame and count;
        ``bad_frame_limit`` in a row on a feedback identifier fault its actuators.

        Args:
            can_id: the 11-bit identifier.
            data: the payload, CRC included.
            now: [s] monotonic receive time.
            defer: do not answer a closed cycle here: the caller reads every frame that
                is waiting first and then asks :meth:`answer` for the one command that
                answers the newest cycle (a host that fell behind answers only the newest
                feedback, not each stale one in turn). The sample is returned at once, its
                effort the torque applied while it was taken.

        Returns:
            A :class:`CycleOutput` when a feedback cycle closed, else ``None``.
        """
        counters = self._counters
        counters.frames_received += 1
        self._turn(now)
        if can_id == TORQUE_COMMAND_ID:
            self._on_foreign_command(data, now)
            return None
        if can_id in (FT_FORCE_ID, FT_TORQUE_ID):
            return None
        try:
            frame = decode(can_id, data)
        except UnknownFrameIdError:
            counters.unknown_ids += 1
            return None
        except CanFrameError as err:
            if isinstance(err, CrcError):
                counters.crc_errors += 1
            else:
                counters.malformed += 1
            if can_id in FEEDBACK_IDS:
                self._bad_feedback(now, FEEDBACK_IDS.index(can_id), str(err))
            return None
        if isinstance(frame, Heartbeat):
            self._on_heartbeat(frame, now)
            return None
        if isinstance(frame, ActuatorFeedback):
            return self._on_feedback(frame, now, defer)
        return None

    def _on_foreign_command(self, data: bytes | bytearray | memoryview, now: float) -> None:
        """A ``0x100`` frame this driver did not send: another commander."""
        self._counters.foreign_commands += 1
        self._foreign_time = now
        try:
            frame = decode(TORQUE_COMMAND_ID, data)
        except CanFrameError as err:
            what = f"a malformed 0x100 frame ({err})"
        else:
            assert isinstance(frame, TorqueCommand)
            torques = " ".join(f"{t:.3f}" for t in frame.torques)
            what = f"a 0x100 frame this driver did not send (counter {frame.counter}, torques {torques} N*m)"
        self._system_fault(now, SystemFault.FOREIGN_COMMANDER, f"{FOREIGN_COMMANDER_REASON}: {what}")

    def _watch_counter_errors(self, frame: Heartbeat, now: float) -> None:
        """Heartbeat byte 2 rising while this driver, in step, is the only sender."""
        count = frame.counter_errors
        baseline = self._counter_baseline
        syncing = self._commands_issued < self._sync_until_sent
        self._counter_baseline = count
        if baseline is None or syncing or count < baseline:
            return  # first heartbeat, own counter not yet in step, or the bridge restarted
        if count > baseline:
            self._counters.foreign_counter_errors += 1
            self._foreign_time = now
            self._system_fault(
                now,
                SystemFault.FOREIGN_COMMANDER,
                f"{FOREIGN_COMMANDER_REASON}: the bridge rejected {count - baseline} command "
                f"counter(s) (heartbeat byte 2: {baseline} -> {count}) while this driver sends every cycle",
            )

    def _bad_feedback(self, now: float, pair_index: int, detail: str) -> None:
        pair = self._pairs[pair_index]
        pair.bad_in_row += 1
        if pair.bad_in_row >= self.config.bad_frame_limit:
            for index in (2 * pair_index, 2 * pair_index + 1):
                self._actuator_fault(
                    now, index, ActuatorFault.BAD_FRAMES, f"{pair.bad_in_row} bad frames: {detail}"
                )

    def _on_heartbeat(self, frame: Heartbeat, now: float) -> None:
        if not self._tracker.check(HEARTBEAT_ID, frame.counter).accepted:
            return
        if self._boot_count is not None and frame.boot_count != self._boot_count:
            self._system_fault(
                now, SystemFault.BRIDGE_REBOOT, f"boot count {self._boot_count} -> {frame.boot_count}"
            )
            self._tracker.reset()
            for pair in self._pairs:
                pair.last_counter = None
            self._counter_baseline = None
            self._sync_until_sent = self._commands_issued + COUNTER_SYNC_COMMANDS
        self._boot_count = frame.boot_count
        self._watch_counter_errors(frame, now)
        self._heartbeat = frame
        self._heartbeat_time = now
        if frame.state is BridgeState.FAULT:
            self._system_fault(now, SystemFault.BRIDGE_FAULT, "heartbeat reports FAULT")
        elif self._mode is DriverMode.ENABLED:
            if frame.state is BridgeState.ACTIVE:
                self._seen_active_since_enable = True
            elif frame.state is BridgeState.WATCHDOG and self._seen_active_since_enable:
                self._system_fault(now, SystemFault.BRIDGE_WATCHDOG, "bridge watchdog tripped while enabled")

    def _on_feedback(self, frame: ActuatorFeedback, now: float, defer: bool) -> CycleOutput | None:
        pair_index = frame.pair
        pair = self._pairs[pair_index]
        can_id = FEEDBACK_IDS[pair_index]
        verdict = self._tracker.check(can_id, frame.counter)
        if not verdict.accepted:
            self._bad_feedback(now, pair_index, f"repeated counter {frame.counter}")
            return None
        step = 1
        if verdict is CounterVerdict.GAP and pair.last_counter is not None:
            step = (frame.counter - pair.last_counter) % COUNTER_MODULI[can_id]
        pair.last_counter = frame.counter
        pair.bad_in_row = 0
        pair.last_rx = now
        if step - 1 >= self.config.missed_cycle_limit:
            for index in frame.actuators:
                self._actuator_fault(
                    now, index, ActuatorFault.NO_FEEDBACK, f"{step - 1} feedback frames lost"
                )
        pair.missed_cycles = 0
        dt = step / self.config.cycle_rate
        if pair_index == 0:
            # The bridge's sample clock: one feedback period per counter step of 0x180.
            if self._sample_time_started:
                self._sample_cycle += step
            self._sample_time_started = True
        for slot, index in enumerate(frame.actuators):
            self._update_actuator(index, frame, slot, dt, now)
        if self._mode is DriverMode.ENABLED:
            self._check_drives(frame, now)
        other = self._pairs[1 - pair_index]
        if pair.fresh:
            # This pair arrived twice: the other one missed a cycle.
            other.missed_cycles += 1
            self._counters.incomplete_cycles += 1
            if other.missed_cycles >= self.config.missed_cycle_limit:
                for index in (2 * (1 - pair_index), 2 * (1 - pair_index) + 1):
                    self._actuator_fault(
                        now,
                        index,
                        ActuatorFault.NO_FEEDBACK,
                        f"{other.missed_cycles} cycles without feedback",
                    )
            if defer:
                self._unanswered = True
                return None
            return CycleOutput(self.next_command(now), None)
        pair.fresh = True
        if not other.fresh:
            return None
        pair.fresh = other.fresh = False
        self._counters.cycles += 1
        if self._last_cycle_time is not None:
            period = now - self._last_cycle_time
            self._period_mean += 0.01 * (period - self._period_mean) if self._period_mean else period
            self._period_max = max(self._period_max, period)
        self._last_cycle_time = now
        sample = self._sample(now)
        if defer:
            if self._pending is not None:
                self._counters.superseded_cycles += 1  # a newer cycle came before its answer
            self._unanswered = True
            self._pending = sample
            self._last_sample = sample
            return CycleOutput(None, sample)
        self._run_controller(sample)
        command = self.next_command(now)
        applied = self._applied
        sample = JointSample(
            sample.position,
            sample.velocity,
            (applied[0], 0.0, applied[1], applied[2], applied[3]),
            now,
            sample.time,
            sample.cycle,
        )
        self._last_sample = sample
        return CycleOutput(command, sample)

    @property
    def pending_stamp(self) -> float | None:
        """[s] monotonic receive time of the cycle waiting for its answer, or ``None``."""
        return None if self._pending is None else self._pending.stamp

    def answer(self, now: float) -> TorqueCommand | None:
        """The command that answers the newest cycle closed with ``defer`` since the last
        answer (the in-cycle law run on its sample), or ``None`` when there is none.

        Args:
            now: [s] monotonic time.
        """
        if not self._unanswered:
            return None
        self._unanswered = False
        sample, self._pending = self._pending, None
        if sample is not None:
            self._run_controller(sample)
        return self.next_command(now)

    def _run_controller(self, sample: JointSample) -> None:
        """Ask the in-cycle law for this cycle's torques (drives on), or tell it they went off."""
        law = self.controller
        if law is None:
            return
        if self._mode is DriverMode.ENABLED:
            self._controller_on = True
            torques = law.on_cycle(sample)
            if torques is not None:
                self.set_command(torques, sample.stamp)
        elif self._controller_on:
            self._controller_on = False
            law.on_drives_off(self._fault_reason or f"drives {self._mode.value}")

    def _check_drives(self, frame: ActuatorFeedback, now: float) -> None:
        """Once the feedback showed all four drives on, a drive reported off means the
        bridge stopped applying the commands."""
        confirmed = all(self._drive_seen_on)
        for slot, index in enumerate(frame.actuators):
            on = bool(int(frame.status[slot]) & _ENABLED_BIT)
            if on:
                self._drive_seen_on[index] = True
            elif confirmed:
                joint = JOINT_NAMES[ACTUATED_JOINT_INDEX[index]]
                self._system_fault(now, SystemFault.DRIVE_OFF, f"the bridge reports {joint}'s drive off")

    def _update_actuator(self, index: int, frame: ActuatorFeedback, slot: int, dt: float, now: float) -> None:
        actuator = self._actuators[index]
        calibration = self.config.pots[index]
        counts = frame.pot_counts[slot]
        status = frame.status[slot]
        actuator.pot_counts = counts
        actuator.status = status
        actuator.temperature_c = frame.temperature_c[slot]
        bits = int(status)
        if bits & _FAULT_BIT:
            self._actuator_fault(now, index, ActuatorFault.MOTOR_FAULT, "bridge reports a motor fault")
        if bits & _NO_RESPONSE_BIT:
            self._actuator_fault(now, index, ActuatorFault.NO_RESPONSE, "bridge lost the actuator link")
            actuator.have_previous = False
            return
        if not calibration.in_range(counts):
            self._actuator_fault(
                now,
                index,
                ActuatorFault.OUT_OF_RANGE,
                f"{counts} counts outside {calibration.min_counts}..{calibration.max_counts}",
            )
            actuator.have_previous = False
            return
        angle = calibration.to_angle(counts)
        if not math.isfinite(angle):
            self._actuator_fault(now, index, ActuatorFault.NOT_FINITE, f"angle {angle} from {counts} counts")
            actuator.have_previous = False
            return
        if actuator.have_previous:
            delta = angle - actuator.angle
            allowed = self.config.max_joint_speed * dt + self.config.jump_tolerance
            if abs(delta) > allowed:
                self._actuator_fault(
                    now,
                    index,
                    ActuatorFault.JUMP,
                    f"moved {delta:.4f} rad in {dt * 1e3:.1f} ms (> {allowed:.4f})",
                )
                actuator.velocity = 0.0
            else:
                rate = delta / dt
                cutoff = self.config.velocity_cutoff
                if cutoff > 0.0:
                    alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff * dt)
                    actuator.velocity += alpha * (rate - actuator.velocity)
                else:
                    actuator.velocity = rate
        else:
            actuator.velocity = 0.0
        actuator.angle = angle
        actuator.have_previous = True

    def _sample(self, now: float) -> JointSample:
        angles = []
        rates = []
        for actuator in self._actuators:
            trusted = not (actuator.faults & POT_DATA_FAULTS) and actuator.have_previous
            angles.append(actuator.angle if trusted else _NAN)
            rates.append(actuator.velocity if trusted else _NAN)
        t1, t3, t4, t5 = angles
        v1, v3, v4, v5 = rates
        theta2 = passive_theta2(t1, t3, t4, t5) if all(math.isfinite(a) for a in angles) else _NAN
        v2 = v3 + v4 + v5 - v1
        applied = self._applied
        return JointSample(
            position=(t1, theta2, t3, t4, t5),
            velocity=(v1, v2, v3, v4, v5),
            effort=(applied[0], 0.0, applied[1], applied[2], applied[3]),
            stamp=now,
            time=self._sample_cycle / self.config.cycle_rate,
            cycle=self._sample_cycle,
        )

    # ----------------------------------------------------------------- ticks
    def _turn(self, now: float) -> None:
        """One turn of the driver at ``now`` [s, monotonic]. A gap since the previous turn
        longer than ``host_stall_threshold`` is a host stall: its part beyond the threshold
        is taken out of every pair's silence and of the wait for the drives after enabling
        (those start times move on by it, never past ``now``). The threshold itself still
        counts, so turns that come regularly further apart than it (a misconfigured or
        starved thread) still add up to a fault, only later."""
        last = self._last_turn
        if last is not None and now < last:
            return  # an older time (another caller's clock reading): no turn, no gap
        self._last_turn = now
        if last is None:
            return
        gap = now - last
        threshold = self.config.host_stall_threshold
        if gap <= threshold:
            return
        counters = self._counters
        counters.host_stalls += 1
        counters.longest_host_stall = max(counters.longest_host_stall, gap)
        credit = gap - threshold
        for pair in self._pairs:
            if pair.last_rx is not None:
                pair.last_rx += credit  # set at a turn (on_frame): no later than the last one
        if self._enabled_since is not None:
            # Set by the command after a batch, which can come after the last turn.
            self._enabled_since = min(now, self._enabled_since + credit)

    def on_tick(self, now: float, listening: bool = True) -> None:
        """Time-based checks, called between frames (when none is waiting).

        A pair silent for longer than ``feedback_timeout`` faults its actuators; drives
        not all reported on ``enable_timeout`` after enabling is a ``DRIVE_OFF`` fault.
        Nothing is sent from here: every command answers a feedback cycle (or is the
        all-clear of a fault), so no frame carries a torque computed on stale joints and
        none races the cycle's own command. While the feedback is late the bridge holds
        the last command (a zero-order hold, as between two cycles); the command timeout
        and the feedback faults bound how long.

        The silence is counted only while the driver ran: a gap between two of its
        turns longer than ``host_stall_threshold`` (a frozen or starved host) is left out.

        Args:
            now: [s] monotonic time.
            listening: the driver's last receive wait listened (it has a bus, and no
                receive error's back-off came before). ``False`` (the bus is lost and the
                turns slow down on purpose, or the thread waited out a receive error): the
                silence counts in full, and the next turn is no stall.
        """
        if listening:
            self._turn(now)
        else:
            self._last_turn = None
        for pair_index, pair in enumerate(self._pairs):
            if pair.last_rx is not None and now - pair.last_rx > self.config.feedback_timeout:
                for index in (2 * pair_index, 2 * pair_index + 1):
                    self._actuator_fault(
                        now,
                        index,
                        ActuatorFault.NO_FEEDBACK,
                        f"no 0x{FEEDBACK_IDS[pair_index]:X} for {(now - pair.last_rx) * 1e3:.1f} ms",
                    )
        since = self._enabled_since
        if (
            self._mode is DriverMode.ENABLED
            and since is not None
            and not all(self._drive_seen_on)
            and now - since > self.config.enable_timeout
        ):
            off = ", ".join(
                JOINT_NAMES[ACTUATED_JOINT_INDEX[i]] for i, on in enumerate(self._drive_seen_on) if not on
            )
            self._system_fault(
                now, SystemFault.DRIVE_OFF, f"{off} not on {self.config.enable_timeout} s after enabling"
            )

    # ------------------------------------------------------------- reporting
    def check_ready(self, now: float) -> ReadyCheck:
        """Whether the heartbeat and all four actuators answer (configure check)."""
        if self._heartbeat is None:
            return ReadyCheck(False, "no heartbeat from the bridge")
        if self._heartbeat.state in (BridgeState.BOOT, BridgeState.FAULT):
            return ReadyCheck(False, f"bridge in {self._heartbeat.state.name}")
        problems = self._present_problems(now)
        if problems:
            return ReadyCheck(False, "; ".join(problems))
        if any(actuator.faults for actuator in self._actuators) or self._system_faults:
            return ReadyCheck(False, f"fault latched: {self._fault_reason}")
        return ReadyCheck(True, "")

    def closure_residual(self) -> float:
        """[m] loop-closure residual of the last joint sample (NaN without one, or
        without a residual function, or with a faulted joint)."""
        sample = self._last_sample
        if self._residual is None or sample is None or not all(math.isfinite(q) for q in sample.position):
            return _NAN
        return float(self._residual(sample.position))

    def snapshot(self, now: float) -> DriverSnapshot:
        """Counters and state now; resets the "max since the previous snapshot" figures."""
        counters = self._counters
        actuators = tuple(
            ActuatorInfo(
                joint=ACTUATED_JOINT_INDEX[index] + 1,
                pot_counts=a.pot_counts,
                angle=a.angle,
                status=a.status,
                temperature_c=a.temperature_c,
                faults=a.faults,
                missed_cycles=self._pairs[index // 2].missed_cycles,
                clamp_count=a.clamp_count,
            )
            for index, a in enumerate(self._actuators)
        )
        stats = [self._tracker.stats(can_id) for can_id in (*FEEDBACK_IDS, HEARTBEAT_ID)]
        heartbeat = self._heartbeat
        snapshot = DriverSnapshot(
            mode=self._mode,
            fault_reason=self._fault_reason,
            fault_time=self._fault_time if self._mode is DriverMode.FAULT else None,
            system_faults=self._system_faults,
            actuators=actuators,
            frames_received=counters.frames_received,
            frames_sent=counters.frames_sent,
            send_failures=counters.send_failures,
            crc_errors=counters.crc_errors,
            malformed=counters.malformed,
            counter_errors=sum(s.repeated for s in stats),
            counter_gaps=sum(s.gaps for s in stats),
            unknown_ids=counters.unknown_ids,
            error_frames=counters.error_frames,
            cycles=counters.cycles,
            incomplete_cycles=counters.incomplete_cycles,
            commands_accepted=counters.commands_accepted,
            commands_clamped=counters.commands_clamped,
            commands_rejected=dict(counters.commands_rejected),
            command_timeouts=counters.command_timeouts,
            superseded_cycles=counters.superseded_cycles,
            foreign_commands=counters.foreign_commands,
            foreign_counter_errors=counters.foreign_counter_errors,
            slew_limited=counters.slew_limited,
            commands_over_limit=counters.commands_over_limit,
            host_stalls=counters.host_stalls,
            longest_host_stall=counters.longest_host_stall,
            command_stale=self._command_time is None
            or now - self._command_time > self.config.command_timeout,
            applied=self._applied,
            bridge_state=None if heartbeat is None else heartbeat.state,
            bridge_crc_errors=0 if heartbeat is None else heartbeat.crc_errors,
            bridge_counter_errors=0 if heartbeat is None else heartbeat.counter_errors,
            boot_count=self._boot_count,
            heartbeat_age=math.inf if self._heartbeat_time is None else now - self._heartbeat_time,
            cycle_period_mean=self._period_mean,
            cycle_period_max=self._period_max,
            soft_start_remaining=self._soft_start_remaining(now),
        )
        self._period_max = 0.0
        return snapshot

    def _soft_start_remaining(self, now: float) -> float:
        """[s] left of the soft start (its cycles at the nominal period)."""
        if self._mode is not DriverMode.ENABLED or self._enabled_since is None:
            return 0.0
        left = self.config.ramp_time * self.config.cycle_rate - self._enabled_cycles
        return max(0.0, left / self.config.cycle_rate)
