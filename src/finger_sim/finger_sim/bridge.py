"""Emulation of the finger's CAN/VME bridge, at the CAN-frame level.

Pure: frames in (:meth:`Bridge.receive`), frames out (:meth:`Bridge.tick`), no
python-can and no clock of its own: the caller passes the simulated time
``now`` [s] (the plant's). :class:`finger_sim.sim_runner.SimBridgeRunner` puts
it on a python-can bus. Behaviour is the one ``docs/can_protocol.md`` specifies:

* **Boot.** :meth:`Bridge.power_on` (and a reboot): state ``BOOT`` for
  ``boot_time`` (heartbeats only, commands ignored), then ``READY``; drives off,
  counters restarted, boot count incremented. As after the watchdog, a command with
  every enable flag clear must come before one that enables.
* **Cycle.** Every ``1 / cycle_rate`` the two feedback frames, every
  ``1 / ft_rate`` the F/T pair (force then torque, one sequence number), every
  ``1 / heartbeat_rate`` a heartbeat, and one more at once whenever the state
  changes. Cyclic: it does not wait for commands.
* **Commands.** Bad CRC or length: dropped, counted in heartbeat byte 1. An alive
  counter that is not the next one (or the one after it, see
  :data:`COMMAND_COUNTER_WINDOW`): dropped, counted in byte 2. A valid command's
  torques are saturated at ``torque_limit`` (``CLAMPED`` bit) and go to the hardware
  at once.
* **Watchdog.** ``ACTIVE`` and no valid command for ``watchdog_timeout``: every
  drive off, state ``WATCHDOG``. Only a command with every enable flag clear
  leaves it (to ``READY``); the next command may enable. Commands that merely
  resume after the gap with enable flags set are ignored.
* **Faults.** :meth:`Bridge.inject` takes a :class:`~finger_sim.faults.Fault`:
  plant-level ones go to the hardware's fault API, bridge-level ones change what
  goes on the wire (see :class:`~finger_sim.faults.FaultKind`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np

from finger_driver.errors import CanFrameError
from finger_driver.protocol import (
    COUNTER_MODULI,
    FEEDBACK_IDS,
    FT_FORCE_ID,
    FT_TORQUE_ID,
    HEARTBEAT_COUNT_MAX,
    HEARTBEAT_ID,
    NUM_ACTUATORS,
    POT_COUNTS_MAX,
    PROTOCOL_IDS,
    TEMPERATURE_MAX,
    TEMPERATURE_MIN,
    TORQUE_COMMAND_ID,
    ActuatorFeedback,
    ActuatorStatus,
    BridgeState,
    CounterTracker,
    CounterVerdict,
    FtStatus,
    Heartbeat,
    TorqueCommand,
    decode,
    encode,
    ft_sample_frames,
)
from finger_sim.errors import SimConfigError
from finger_sim.faults import DEFAULT_FOREIGN_ID, Fault, FaultKind

# SocketCAN error-frame classes (linux/can/error.h), used as the error frame's id.
CAN_ERR_CRTL = 0x004
"""Controller problem; data byte 1 says which."""
CAN_ERR_BUSOFF = 0x040
"""The controller went bus-off."""
CAN_ERR_CRTL_TX_WARNING = 0x08
"""Data byte 1 of a ``CAN_ERR_CRTL`` frame: transmit error counter reached the warning level."""
CAN_ERR_CRTL_TX_PASSIVE = 0x20
"""Data byte 1 of a ``CAN_ERR_CRTL`` frame: transmit error counter reached error passive."""


COMMAND_COUNTER_WINDOW = 2
"""How far the command counter may step (mod 16) past the last accepted command:
+1 (the next value) or +2 (one command lost on the way). Any other counter, a repeat
or a replay included, is rejected and counted in heartbeat byte 2. In ``WATCHDOG``
(every drive off, only an all-clear command leads out) any counter is taken and
restarts the sequence, so a restarted host is not locked out."""


class WireFrame(NamedTuple):
    """One frame on the wire.

    Attributes:
        can_id: 11-bit identifier, or for an error frame its SocketCAN error class.
        data: payload bytes (0..8).
        is_error: a CAN error frame rather than a data frame.
    """

    can_id: int
    data: bytes
    is_error: bool = False


class BridgeHardware(Protocol):
    """What the bridge needs from the finger (``FingerPlant`` satisfies it).

    Attributes:
        time: the hardware's clock [s].
    """

    time: float

    def set_motor_commands(self, torques: Sequence[float], enabled: Sequence[bool]) -> None:
        """Drive torques [N*m, joint side, actuator order] and enable flags."""

    def pot_counts(self) -> Sequence[int]:
        """The four 12-bit pot readings [counts], actuator order."""

    def ft_sample(self) -> tuple[Sequence[int], bool]:
        """Six raw F/T gauge counts (force x, y, z, torque x, y, z) and the saturation flag."""

    def motor_temperatures(self) -> Iterable[float]:
        """The four motor temperatures [degC], actuator order."""

    def step(self, dt: float) -> None:
        """Advance the hardware by ``dt`` [s]."""


class PlantFaultApi(Protocol):
    """The plant's fault injection (``FingerPlant`` satisfies it)."""

    def lock_actuator(self, i: int, locked: bool = True) -> None:
        """Lock (or release) actuator ``i``'s rotor."""

    def weaken_actuator(self, i: int, factor: float) -> None:
        """Scale actuator ``i``'s drive by ``factor`` in [0, 1]."""

    def set_pot_open_wire(self, i: int, level: int | None) -> None:
        """Pot ``i`` stuck at ``level`` (0 or 4095); ``None`` clears."""

    def set_pot_noise_burst(self, i: int, std: float) -> None:
        """Extra noise ``std`` [counts] on pot ``i``; 0 clears."""

    def set_ft_saturation(self, forced: bool) -> None:
        """Force the F/T sensor into saturation."""


class SimHardware(BridgeHardware, PlantFaultApi, Protocol):
    """Hardware with fault injection: what the simulated bridge drives."""


@dataclass(frozen=True, slots=True)
class BridgeConfig:
    """The bridge's timing and limits (``can.*``, ``actuators.torque_limit`` of
    ``config/hardware.yaml``).

    Attributes:
        cycle_rate: [Hz] feedback cycle.
        ft_rate: [Hz] F/T sample rate (<= cycle_rate).
        heartbeat_rate: [Hz].
        watchdog_timeout: [s] without a valid command before the drives go off.
        torque_limit: [N*m] per actuator, joint side; commands beyond are saturated.
        boot_time: [s] in ``BOOT`` after power-up or reboot.
        overtemp_c: [degC] motor temperature beyond which the ``FAULT`` bit is set.

    Raises:
        SimConfigError: a value out of its range.
    """

    cycle_rate: float = 1000.0
    ft_rate: float = 500.0
    heartbeat_rate: float = 10.0
    watchdog_timeout: float = 0.02
    torque_limit: tuple[float, float, float, float] = (1.5, 1.5, 1.0, 1.0)
    boot_time: float = 0.05
    overtemp_c: float = 80.0

    def __post_init__(self) -> None:
        for name in ("cycle_rate", "ft_rate", "heartbeat_rate", "watchdog_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise SimConfigError(f"bridge {name} must be > 0, got {value!r}")
        if self.ft_rate > self.cycle_rate:
            raise SimConfigError(f"can.ft_rate ({self.ft_rate} Hz) must not exceed can.cycle_rate")
        if not (math.isfinite(self.boot_time) and self.boot_time >= 0.0):
            raise SimConfigError(f"bridge boot_time must be >= 0, got {self.boot_time!r}")
        if len(self.torque_limit) != NUM_ACTUATORS or not all(
            math.isfinite(t) and t > 0.0 for t in self.torque_limit
        ):
            raise SimConfigError(f"actuators.torque_limit must be {NUM_ACTUATORS} values > 0")

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> BridgeConfig:
        """From flat parameters ``can.cycle_rate``, ``can.ft_rate``,
        ``can.heartbeat_rate``, ``can.watchdog_timeout``, ``actuators.torque_limit``
        and, optionally, ``bridge.boot_time``, ``bridge.overtemp_c``.

        Raises:
            SimConfigError: a parameter is missing or invalid.
        """
        try:
            limits = tuple(float(v) for v in params["actuators.torque_limit"])
            if len(limits) != NUM_ACTUATORS:
                raise SimConfigError(f"actuators.torque_limit must list {NUM_ACTUATORS} values")
            return cls(
                cycle_rate=float(params["can.cycle_rate"]),
                ft_rate=float(params["can.ft_rate"]),
                heartbeat_rate=float(params["can.heartbeat_rate"]),
                watchdog_timeout=float(params["can.watchdog_timeout"]),
                torque_limit=(limits[0], limits[1], limits[2], limits[3]),
                boot_time=float(params.get("bridge.boot_time", 0.05)),
                overtemp_c=float(params.get("bridge.overtemp_c", 80.0)),
            )
        except KeyError as err:
            raise SimConfigError(f"bridge parameter {err.args[0]!r} is missing") from err
        except (TypeError, ValueError) as err:
            if isinstance(err, SimConfigError):
                raise
            raise SimConfigError(f"bridge parameters: {err}") from err


@dataclass(frozen=True, slots=True)
class BridgeStats:
    """What the bridge counted since power-up (not only since the last boot).

    Attributes:
        commands_accepted: valid torque commands applied or considered.
        crc_errors: commands with bad CRC or length since the last boot (heartbeat byte 1,
            before saturation).
        counter_errors: commands rejected for their counter (not the next value, see
            :data:`COMMAND_COUNTER_WINDOW`) since the last boot (byte 2).
        command_gaps: forward jumps of the command counter since the last boot.
        unknown_ids: received frames with an identifier outside the protocol.
        ignored_commands: valid commands whose enable flags the re-enable rule ignored.
        frames_sent: data frames put on the wire.
        frames_dropped: frames a ``drop_frames`` fault swallowed.
        frames_corrupted: frames a ``corrupt_frames`` fault altered.
        error_frames: CAN error frames sent.
        watchdog_trips: times the watchdog turned the drives off.
        boots: power-ups and reboots.
    """

    commands_accepted: int
    crc_errors: int
    counter_errors: int
    command_gaps: int
    unknown_ids: int
    ignored_commands: int
    frames_sent: int
    frames_dropped: int
    frames_corrupted: int
    error_frames: int
    watchdog_trips: int
    boots: int


@dataclass(slots=True)
class _ActiveFault:
    fault: Fault
    started: float
    until: float  # math.inf: until cleared


class Bridge:
    """The bridge state machine.

    Args:
        hardware: the finger (plant) behind the bridge.
        config: timing and limits.
        seed: seed of the random generator of the rate faults.
        boot_count: the boot count before the first :meth:`power_on` (persistent on the
            real bridge).
    """

    def __init__(
        self, hardware: SimHardware, config: BridgeConfig | None = None, seed: int = 0, boot_count: int = 0
    ) -> None:
        self.hardware = hardware
        self.config = config or BridgeConfig()
        self._rng = np.random.default_rng(seed)
        self._boot_count = boot_count % 256
        self._faults: dict[tuple[FaultKind, int | None], _ActiveFault] = {}
        self._powered = False
        self._state = BridgeState.BOOT
        self._boot_until = 0.0
        self._need_clear = False
        self._last_command_time = -math.inf
        self._torques = [0.0] * NUM_ACTUATORS
        self._enabled = [False] * NUM_ACTUATORS
        self._clamped = [False] * NUM_ACTUATORS
        self._frozen_pots: list[int | None] = [None] * NUM_ACTUATORS
        self._rx = CounterTracker()
        self._tx_counter = {FEEDBACK_IDS[0]: 0, FEEDBACK_IDS[1]: 0, HEARTBEAT_ID: 0}
        self._ft_seq = 0
        self._next_feedback = 0.0
        self._next_ft = 0.0
        self._next_heartbeat = 0.0
        self._crc_errors = 0
        self._counter_errors = 0
        self._pending_errors: list[WireFrame] = []
        self._reported_state: BridgeState | None = None
        # statistics since power-up
        self._accepted = 0
        self._unknown = 0
        self._ignored = 0
        self._sent = 0
        self._dropped = 0
        self._corrupted = 0
        self._error_frames = 0
        self._watchdog_trips = 0
        self._boots = 0

    # ------------------------------------------------------------------ state

    @property
    def state(self) -> BridgeState:
        """The state the heartbeat reports."""
        if self._powered and self._active(FaultKind.BRIDGE_FAULT) is not None:
            return BridgeState.FAULT
        return self._state

    @property
    def boot_count(self) -> int:
        """Boots since power-up, modulo 256."""
        return self._boot_count

    @property
    def drives(self) -> tuple[tuple[float, ...], tuple[bool, ...]]:
        """The torques [N*m] and enable flags applied to the hardware now."""
        return tuple(self._torques), tuple(self._enabled)

    @property
    def bus_off(self) -> bool:
        """Whether a bus-off fault keeps the bridge off the bus."""
        return self._active(FaultKind.BUS_OFF) is not None

    def stats(self) -> BridgeStats:
        """Counters since power-up."""
        rx = self._rx.stats(TORQUE_COMMAND_ID)
        return BridgeStats(
            commands_accepted=self._accepted,
            crc_errors=self._crc_errors,
            counter_errors=self._counter_errors,
            command_gaps=rx.gaps,
            unknown_ids=self._unknown,
            ignored_commands=self._ignored,
            frames_sent=self._sent,
            frames_dropped=self._dropped,
            frames_corrupted=self._corrupted,
            error_frames=self._error_frames,
            watchdog_trips=self._watchdog_trips,
            boots=self._boots,
        )

    # ------------------------------------------------------------------ boot

    def power_on(self, now: float) -> None:
        """Start (or restart) the bridge at time ``now`` [s]: ``BOOT`` for ``boot_time``,
        drives off, counters restarted, boot count incremented."""
        self._powered = True
        self._boots += 1
        self._boot_count = (self._boot_count + 1) % 256
        self._state = BridgeState.BOOT
        self._boot_until = now + self.config.boot_time
        self._need_clear = True  # a host streaming enabled commands must not re-enable a rebooted bridge
        self._last_command_time = -math.inf
        self._rx = CounterTracker()
        for key in self._tx_counter:
            self._tx_counter[key] = 0
        self._ft_seq = 0
        self._crc_errors = 0
        self._counter_errors = 0
        self._clamped = [False] * NUM_ACTUATORS
        self._drives_off()
        self._next_heartbeat = now
        self._reported_state = None
        self._next_feedback = self._boot_until
        self._next_ft = self._boot_until

    def _drives_off(self) -> None:
        self._torques = [0.0] * NUM_ACTUATORS
        self._enabled = [False] * NUM_ACTUATORS
        self.hardware.set_motor_commands(self._torques, self._enabled)

    def _apply(self, command: TorqueCommand) -> None:
        torques = []
        for i, (torque, limit) in enumerate(zip(command.torques, self.config.torque_limit, strict=True)):
            self._clamped[i] = abs(torque) > limit
            torques.append(min(max(torque, -limit), limit))
        enabled = list(command.enabled)
        for i in range(NUM_ACTUATORS):
            if self._active(FaultKind.ACTUATOR_NO_RESPONSE, i) is not None:
                enabled[i] = False
            if not enabled[i]:
                torques[i] = 0.0
        self._torques, self._enabled = torques, enabled
        self.hardware.set_motor_commands(torques, enabled)

    # ------------------------------------------------------------------ receive

    def receive(
        self, can_id: int, data: bytes, now: float, is_error: bool = False, is_extended: bool = False
    ) -> None:
        """Take one frame heard on the bus at time ``now`` [s].

        Frames outside the protocol (other identifiers, 29-bit identifiers) are counted
        and ignored, and so is everything the bridge sends itself; error frames are
        ignored; commands are checked and applied (see the module docstring). Nothing is
        heard while off (before :meth:`power_on`), bus-off or booting.
        """
        if not self._powered or self.bus_off or is_error:
            return
        if can_id != TORQUE_COMMAND_ID or is_extended:
            if can_id not in PROTOCOL_IDS or is_extended:
                self._unknown += 1
            return
        if self._state is BridgeState.BOOT:
            return
        try:
            command = decode(can_id, data)
        except CanFrameError:
            self._crc_errors += 1
            return
        assert isinstance(command, TorqueCommand)
        if not self._command_counter_ok(command.counter):
            self._counter_errors += 1
            return
        self._accepted += 1
        self._last_command_time = now
        if self.state is BridgeState.FAULT:
            return
        any_enabled = any(command.enabled)
        if self._state is BridgeState.WATCHDOG or (self._state is BridgeState.READY and self._need_clear):
            if any_enabled:
                self._ignored += 1
                return
            self._state = BridgeState.READY
            self._need_clear = False
            self._apply(command)
            return
        self._state = BridgeState.ACTIVE
        self._apply(command)

    def _command_counter_ok(self, counter: int) -> bool:
        """The command counter rule (``docs/can_protocol.md``, *Command counter*): the
        first command after boot takes any counter; after that only a step of 1 ..
        :data:`COMMAND_COUNTER_WINDOW` (mod 16) past the last accepted one. In
        ``WATCHDOG`` every counter is taken and restarts the sequence. Accepted
        counters update the statistics (a step of 2 counts as a gap)."""
        if self._state is BridgeState.WATCHDOG:
            self._rx.reset(TORQUE_COMMAND_ID)
        last = self._rx.stats(TORQUE_COMMAND_ID).last
        modulus = COUNTER_MODULI[TORQUE_COMMAND_ID]
        if last is not None and not 1 <= (counter - last) % modulus <= COMMAND_COUNTER_WINDOW:
            return False
        return self._rx.check(TORQUE_COMMAND_ID, counter) is not CounterVerdict.REPEATED

    # ------------------------------------------------------------------ faults

    def _active(self, kind: FaultKind, actuator: int | None = None) -> _ActiveFault | None:
        if not self._faults:  # the common case, and Enum hashing is not free
            return None
        return self._faults.get((kind, actuator))

    def _frame_fault(self, kind: FaultKind, can_id: int) -> Fault | None:
        if not self._faults:
            return None
        entry = self._faults.get((kind, None))
        if entry is None or (entry.fault.can_id is not None and entry.fault.can_id != can_id):
            return None
        return entry.fault

    @property
    def faults(self) -> tuple[Fault, ...]:
        """The faults in force (expired ones removed at the last :meth:`tick`)."""
        return tuple(entry.fault for entry in self._faults.values())

    def inject(self, fault: Fault, now: float) -> None:
        """Inject a fault at time ``now`` [s]; it replaces one of the same kind and
        actuator. ``reboot`` acts at once and is not kept.

        Raises:
            SimConfigError: the plant rejects the fault's values.
        """
        if fault.kind is FaultKind.REBOOT:
            self.power_on(now)
            return
        self._remove(fault.key)
        until = now + fault.duration if fault.duration > 0.0 else math.inf
        self._faults[fault.key] = _ActiveFault(fault, now, until)
        self._set(fault, on=True)

    def clear(self, fault: Fault | FaultKind | None = None) -> None:
        """Clear one fault (by value or by kind, every actuator) or, with ``None``, all."""
        if fault is None:
            keys = list(self._faults)
        elif isinstance(fault, FaultKind):
            keys = [key for key in self._faults if key[0] is fault]
        else:
            keys = [fault.key]
        for key in keys:
            self._remove(key)

    def _remove(self, key: tuple[FaultKind, int | None]) -> None:
        entry = self._faults.pop(key, None)
        if entry is not None:
            self._set(entry.fault, on=False)

    def _set(self, fault: Fault, on: bool) -> None:
        hw = self.hardware
        i = fault.actuator if fault.actuator is not None else 0
        kind = fault.kind
        if kind is FaultKind.LOCKED_ACTUATOR:
            hw.lock_actuator(i, on)
        elif kind is FaultKind.WEAK_ACTUATOR:
            hw.weaken_actuator(i, fault.factor if on else 1.0)
        elif kind is FaultKind.POT_OPEN_WIRE:
            hw.set_pot_open_wire(i, fault.level if on else None)
        elif kind is FaultKind.POT_NOISE_BURST:
            hw.set_pot_noise_burst(i, fault.std if on else 0.0)
        elif kind is FaultKind.FT_SATURATION:
            hw.set_ft_saturation(on)
        elif kind is FaultKind.ACTUATOR_NO_RESPONSE:
            if on:
                self._frozen_pots[i] = None  # frozen at the next feedback
                if self._enabled[i]:
                    self._torques[i], self._enabled[i] = 0.0, False
                    hw.set_motor_commands(self._torques, self._enabled)
            else:
                self._frozen_pots[i] = None
        elif kind is FaultKind.BUS_OFF and on:
            self._pending_errors = [
                WireFrame(CAN_ERR_CRTL, bytes((0, CAN_ERR_CRTL_TX_WARNING, 0, 0, 0, 0, 0, 0)), True),
                WireFrame(CAN_ERR_CRTL, bytes((0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 0, 0)), True),
                WireFrame(CAN_ERR_BUSOFF, bytes(8), True),
            ]
        elif kind is FaultKind.BRIDGE_FAULT:
            if on:
                self._drives_off()
            self._need_clear = True
            if not on and self._state is BridgeState.ACTIVE:
                self._state = BridgeState.READY

    def _expire(self, now: float) -> None:
        for key, entry in list(self._faults.items()):
            if now >= entry.until:
                self._remove(key)

    # ------------------------------------------------------------------ tick

    @property
    def accepted_commands(self) -> int:
        """Valid torque commands heard since power-up (as :attr:`BridgeStats.commands_accepted`)."""
        return self._accepted

    def restart_schedule(self, now: float, seed: int) -> None:
        """Start the cyclic frames afresh at ``now`` [s] (feedback, F/T and heartbeat due at
        once, then at their rates) and reseed the fault randomness with ``seed``: the
        lock-step mode's start, so that every run from there is the same, frame for frame."""
        self._next_feedback = self._next_ft = self._next_heartbeat = now
        self._rng = np.random.default_rng(seed)

    def tick(self, now: float) -> list[WireFrame]:
        """Run the bridge at time ``now`` [s] (call it once per cycle, after the plant
        stepped) and return the frames it puts on the wire, in order.

        Returns:
            The frames; empty while off, bus-off, or between due times.
        """
        out: list[WireFrame] = []
        if not self._powered:
            return out
        self._expire(now)
        if self._pending_errors:
            out.extend(self._pending_errors)
            self._error_frames += len(self._pending_errors)
            self._pending_errors = []
        half = 0.5 / self.config.cycle_rate
        if self._state is BridgeState.BOOT and now + 1e-12 >= self._boot_until:
            self._state = BridgeState.READY
        if (
            self._state is BridgeState.ACTIVE
            and now - self._last_command_time > self.config.watchdog_timeout + 1e-9
        ):
            self._state = BridgeState.WATCHDOG
            self._need_clear = True
            self._watchdog_trips += 1
            self._drives_off()
        if self.bus_off:
            # Off the bus: nothing goes out; keep the schedule from piling up.
            self._next_feedback = max(self._next_feedback, now)
            self._next_ft = max(self._next_ft, now)
            self._next_heartbeat = max(self._next_heartbeat, now)
            return out
        frames: list[tuple[int, bytes]] = []
        if self._state is not BridgeState.BOOT:
            # The F/T pair first: a host that answers the feedback cycle at 0x181 has the
            # wrench of the same instant by then, whatever the transport's timing.
            if now + half >= self._next_ft:
                if self._active(FaultKind.FT_STOPPED) is None:
                    frames.extend(self._ft())
                self._next_ft = _advance(self._next_ft, 1.0 / self.config.ft_rate, now)
            if now + half >= self._next_feedback:
                frames.extend(self._feedback())
                self._next_feedback = _advance(self._next_feedback, 1.0 / self.config.cycle_rate, now)
        if now + half >= self._next_heartbeat:
            frames.append(self._heartbeat())
            self._next_heartbeat = _advance(self._next_heartbeat, 1.0 / self.config.heartbeat_rate, now)
        elif self.state is not self._reported_state:
            frames.append(self._heartbeat())  # at once on a state change, off the schedule
        foreign = self._active(FaultKind.FOREIGN_FRAMES)
        if foreign is not None and self._rng.random() < foreign.fault.rate:
            can_id = foreign.fault.can_id if foreign.fault.can_id is not None else DEFAULT_FOREIGN_ID
            frames.append((can_id, bytes(self._rng.integers(0, 256, 8, dtype=np.uint8))))
        for can_id, data in frames:
            frame = self._wire(can_id, data)
            if frame is not None:
                out.append(frame)
        return out

    def _wire(self, can_id: int, data: bytes) -> WireFrame | None:
        drop = self._frame_fault(FaultKind.DROP_FRAMES, can_id)
        if drop is not None and self._rng.random() < drop.rate:
            self._dropped += 1
            return None
        corrupt = self._frame_fault(FaultKind.CORRUPT_FRAMES, can_id)
        if corrupt is not None and data and self._rng.random() < corrupt.rate:
            flipped = bytearray(data)
            bit = int(self._rng.integers(0, 8 * len(data)))
            flipped[bit // 8] ^= 1 << (bit % 8)
            data = bytes(flipped)
            self._corrupted += 1
        self._sent += 1
        return WireFrame(can_id, data)

    def _next_counter(self, can_id: int) -> int:
        counter = self._tx_counter[can_id]
        stale = self._active(FaultKind.STALE_COUNTER)
        frozen = stale is not None and (
            stale.fault.can_id == can_id or (stale.fault.can_id is None and can_id in FEEDBACK_IDS)
        )
        if not frozen:
            self._tx_counter[can_id] = (counter + 1) % 256
        return counter

    def _feedback(self) -> list[tuple[int, bytes]]:
        counts = [int(min(max(int(c), 0), POT_COUNTS_MAX)) for c in self.hardware.pot_counts()]
        temperatures = [
            int(min(max(round(t), TEMPERATURE_MIN), TEMPERATURE_MAX))
            for t in self.hardware.motor_temperatures()
        ]
        status = []
        for i in range(NUM_ACTUATORS):
            bits = ActuatorStatus.NONE
            if self._active(FaultKind.ACTUATOR_NO_RESPONSE, i) is not None:
                frozen = self._frozen_pots[i]
                if frozen is None:
                    frozen = self._frozen_pots[i] = counts[i]
                counts[i] = frozen
                status.append(ActuatorStatus.NO_RESPONSE)
                continue
            if self._enabled[i]:
                bits |= ActuatorStatus.ENABLED
            if self._clamped[i]:
                bits |= ActuatorStatus.CLAMPED
            if (
                self._active(FaultKind.LOCKED_ACTUATOR, i) is not None
                or temperatures[i] > self.config.overtemp_c
            ):
                bits |= ActuatorStatus.FAULT
            status.append(bits)
        frames = []
        for pair, can_id in enumerate(FEEDBACK_IDS):
            a, b = 2 * pair, 2 * pair + 1
            frame = ActuatorFeedback(
                pair=pair,
                pot_counts=(counts[a], counts[b]),
                status=(status[a], status[b]),
                temperature_c=(temperatures[a], temperatures[b]),
                counter=self._next_counter(can_id),
            )
            frames.append(encode(frame))
        return frames

    def _ft(self) -> list[tuple[int, bytes]]:
        counts, saturated = self.hardware.ft_sample()
        status = FtStatus.NONE
        if saturated:
            status |= FtStatus.SATURATED
        if self._active(FaultKind.FT_FAULT) is not None:
            status |= FtStatus.FAULT
        force, torque = ft_sample_frames(counts, self._ft_seq, status)
        stale = self._active(FaultKind.STALE_COUNTER)
        if stale is None or stale.fault.can_id not in (FT_FORCE_ID, FT_TORQUE_ID):
            self._ft_seq = (self._ft_seq + 1) % 64
        return [encode(force), encode(torque)]

    def _heartbeat(self) -> tuple[int, bytes]:
        self._reported_state = self.state
        beat = Heartbeat(
            state=self.state,
            crc_errors=min(self._crc_errors, HEARTBEAT_COUNT_MAX),
            counter_errors=min(self._counter_errors, HEARTBEAT_COUNT_MAX),
            boot_count=self._boot_count,
            counter=self._next_counter(HEARTBEAT_ID),
        )
        return encode(beat)


def _advance(due: float, period: float, now: float) -> float:
    """The next due time after ``due``; re-anchored at ``now`` when it fell a period behind."""
    following = due + period
    return now + period if following <= now - period else following
