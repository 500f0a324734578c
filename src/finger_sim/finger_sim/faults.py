"""Fault descriptions shared by the bridge, the sim node's ``faults`` parameter and
its services.

A fault is written as one line: its kind, then ``key=value`` settings, separated by
spaces or commas::

    locked_actuator actuator=2
    weak_actuator actuator=1 factor=0.3
    pot_open_wire actuator=0 level=4095
    pot_noise_burst actuator=3 std=200 duration=0.5
    drop_frames rate=0.2 can_id=0x180
    bus_off duration=0.3
    reboot

:meth:`Fault.parse` reads such a line, :attr:`Fault.spec` writes it back. Every
fault is visible on the bus as the real fault would be (see ``docs/can_protocol.md``,
*Fault injection*). ``actuator`` is an index in actuator order (0..3 = joints 1, 3,
4, 5); ``duration`` [s] of simulated time, 0 = until cleared; ``rate`` a
probability per frame in [0, 1].
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from enum import Enum
from typing import Any

from finger_driver.protocol import NUM_ACTUATORS, POT_COUNTS_MAX, PROTOCOL_IDS
from finger_sim.errors import FingerSimError


class FaultSpecError(FingerSimError, ValueError):
    """A fault description does not parse or holds a value out of its range."""


class FaultKind(Enum):
    """Every fault the simulator can inject; the value is the name used in specs."""

    # -- plant level (passed to FingerPlant)
    LOCKED_ACTUATOR = "locked_actuator"
    """The rotor of ``actuator`` cannot move; the bridge reports ``FAULT`` (stalled drive)."""
    WEAK_ACTUATOR = "weak_actuator"
    """The drive torque of ``actuator`` is scaled by ``factor`` in [0, 1]."""
    POT_OPEN_WIRE = "pot_open_wire"
    """The pot of ``actuator`` reads ``level`` (0 or 4095)."""
    POT_NOISE_BURST = "pot_noise_burst"
    """Extra noise of ``std`` [counts] on the pot of ``actuator``."""
    FT_SATURATION = "ft_saturation"
    """The F/T sensor reads at its limits with the ``SATURATED`` bit set."""
    # -- bridge level (on the wire)
    DROP_FRAMES = "drop_frames"
    """Each frame the bridge sends (only ``can_id`` if given) is lost with probability
    ``rate``: the host sees counter gaps."""
    CORRUPT_FRAMES = "corrupt_frames"
    """Each frame the bridge sends (only ``can_id`` if given) gets one bit flipped with
    probability ``rate``: the host sees CRC errors."""
    STALE_COUNTER = "stale_counter"
    """The bridge stops advancing the alive counter of its frames (only ``can_id`` if
    given; else of both feedback frames): the host sees repeated counters."""
    FT_STOPPED = "ft_stopped"
    """No more 0x1C0 / 0x1C1 frames."""
    FT_FAULT = "ft_fault"
    """F/T frames carry the ``FAULT`` status bit (sensor electronics fault)."""
    ACTUATOR_NO_RESPONSE = "actuator_no_response"
    """The bridge lost ``actuator``'s link: its drive is off, its pot counts freeze and
    its status carries ``NO_RESPONSE``."""
    FOREIGN_FRAMES = "foreign_frames"
    """With probability ``rate`` per cycle the bridge also sends a frame with an
    identifier outside the protocol (``can_id``, default 0x555)."""
    BUS_OFF = "bus_off"
    """The bridge's controller goes bus-off: CAN error frames (error warning, error
    passive, bus-off), then silence for ``duration`` (0 = until cleared), during which
    it hears nothing either; then it recovers (commands stopped, so the watchdog has
    tripped)."""
    BRIDGE_FAULT = "bridge_fault"
    """The bridge reports state ``FAULT`` and turns every drive off; once cleared it
    needs an all-clear command before it enables again."""
    REBOOT = "reboot"
    """One shot: the bridge restarts (``BOOT`` for its boot time, then ``READY``;
    counters restarted, boot count incremented)."""


PLANT_KINDS = frozenset(
    {
        FaultKind.LOCKED_ACTUATOR,
        FaultKind.WEAK_ACTUATOR,
        FaultKind.POT_OPEN_WIRE,
        FaultKind.POT_NOISE_BURST,
        FaultKind.FT_SATURATION,
    }
)
"""Faults the bridge passes through to the plant."""

PER_ACTUATOR_KINDS = frozenset(
    {
        FaultKind.LOCKED_ACTUATOR,
        FaultKind.WEAK_ACTUATOR,
        FaultKind.POT_OPEN_WIRE,
        FaultKind.POT_NOISE_BURST,
        FaultKind.ACTUATOR_NO_RESPONSE,
    }
)
"""Faults that need an ``actuator``."""

RATE_KINDS = frozenset({FaultKind.DROP_FRAMES, FaultKind.CORRUPT_FRAMES, FaultKind.FOREIGN_FRAMES})
"""Faults whose ``rate`` matters."""

DEFAULT_FOREIGN_ID = 0x555
"""Identifier of :attr:`FaultKind.FOREIGN_FRAMES` unless one is given."""

_INT_FIELDS = {"actuator", "level", "can_id"}
_FLOAT_FIELDS = {"rate", "factor", "std", "duration"}


@dataclass(frozen=True, slots=True)
class Fault:
    """One fault to inject.

    Attributes:
        kind: what fails.
        actuator: actuator index 0..3 (actuator order) for per-actuator faults.
        rate: probability per frame (or per cycle) in [0, 1], for rate faults.
        factor: drive scale in [0, 1] of ``weak_actuator``.
        level: stuck reading [counts] of ``pot_open_wire``, 0 or 4095.
        std: extra noise [counts] of ``pot_noise_burst``, >= 0.
        duration: [s] of simulated time the fault lasts; 0 = until cleared.
        can_id: identifier a frame fault is limited to (``drop_frames``,
            ``corrupt_frames``, ``stale_counter``), or the foreign identifier.

    Raises:
        FaultSpecError: a field is missing for the kind or out of its range.
    """

    kind: FaultKind
    actuator: int | None = None
    rate: float = 1.0
    factor: float = 0.5
    level: int = 0
    std: float = 100.0
    duration: float = 0.0
    can_id: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.kind, FaultKind):
            raise FaultSpecError(f"fault kind must be a FaultKind, got {self.kind!r}")
        if self.kind in PER_ACTUATOR_KINDS:
            if self.actuator is None:
                raise FaultSpecError(f"{self.kind.value} needs actuator=0..{NUM_ACTUATORS - 1}")
            if not 0 <= self.actuator < NUM_ACTUATORS:
                raise FaultSpecError(f"actuator must be 0..{NUM_ACTUATORS - 1}, got {self.actuator}")
        for name in ("rate", "factor"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise FaultSpecError(f"{name} must be in [0, 1], got {value!r}")
        if self.level not in (0, POT_COUNTS_MAX):
            raise FaultSpecError(f"level must be 0 or {POT_COUNTS_MAX}, got {self.level!r}")
        if not (math.isfinite(self.std) and self.std >= 0.0):
            raise FaultSpecError(f"std must be >= 0 [counts], got {self.std!r}")
        if not (math.isfinite(self.duration) and self.duration >= 0.0):
            raise FaultSpecError(f"duration must be >= 0 [s], got {self.duration!r}")
        if self.can_id is not None:
            if not 0 <= self.can_id <= 0x7FF:
                raise FaultSpecError(f"can_id must be an 11-bit identifier, got {self.can_id!r}")
            if self.kind is FaultKind.FOREIGN_FRAMES and self.can_id in PROTOCOL_IDS:
                raise FaultSpecError(
                    f"foreign_frames needs an identifier outside the protocol, not 0x{self.can_id:X}"
                )

    @property
    def key(self) -> tuple[FaultKind, int | None]:
        """What a fault replaces when injected again: same kind, same actuator."""
        return (self.kind, self.actuator)

    @property
    def plant_level(self) -> bool:
        """Whether the plant implements it (else the bridge does)."""
        return self.kind in PLANT_KINDS

    @property
    def spec(self) -> str:
        """The canonical one-line description, the inverse of :meth:`parse`."""
        parts = [self.kind.value]
        for name in _keys(self.kind):
            value = getattr(self, name)
            if value is None or (name == "duration" and value == 0.0):
                continue
            if name == "can_id":
                parts.append(f"can_id=0x{value:X}")
            elif isinstance(value, float):
                parts.append(f"{name}={value:g}")
            else:
                parts.append(f"{name}={value}")
        return " ".join(parts)

    @classmethod
    def parse(cls, text: str) -> Fault:
        """Read a one-line fault description.

        >>> Fault.parse("weak_actuator actuator=1, factor=0.3").spec
        'weak_actuator actuator=1 factor=0.3'

        Args:
            text: ``kind key=value ...``; integers may be hex (``0x180``).

        Returns:
            The fault.

        Raises:
            FaultSpecError: unknown kind or key, malformed value, value out of range.
        """
        tokens = [t for t in re.split(r"[\s,]+", text.strip()) if t]
        if not tokens:
            raise FaultSpecError("empty fault description")
        try:
            kind = FaultKind(tokens[0].lower())
        except ValueError as err:
            names = ", ".join(k.value for k in FaultKind)
            raise FaultSpecError(f"unknown fault {tokens[0]!r}; known: {names}") from err
        settings: dict[str, Any] = {}
        for token in tokens[1:]:
            key, sep, value = token.partition("=")
            key = key.strip().lower()
            if not sep:
                raise FaultSpecError(f"{text!r}: {token!r} is not key=value")
            if not _relevant(kind, key):
                raise FaultSpecError(
                    f"{kind.value} takes no {key!r} (it takes: {', '.join(_keys(kind)) or 'nothing'})"
                )
            try:
                settings[key] = int(value, 0) if key in _INT_FIELDS else float(value)
            except ValueError as err:
                raise FaultSpecError(f"{text!r}: {key}={value!r} is not a number") from err
        return cls(kind, **settings)

    def with_duration(self, duration: float) -> Fault:
        """The same fault lasting ``duration`` [s]."""
        return replace(self, duration=duration)


def _keys(kind: FaultKind) -> tuple[str, ...]:
    keys: list[str] = []
    if kind in PER_ACTUATOR_KINDS:
        keys.append("actuator")
    if kind in RATE_KINDS:
        keys.append("rate")
    if kind is FaultKind.WEAK_ACTUATOR:
        keys.append("factor")
    if kind is FaultKind.POT_OPEN_WIRE:
        keys.append("level")
    if kind is FaultKind.POT_NOISE_BURST:
        keys.append("std")
    if kind in (
        FaultKind.DROP_FRAMES,
        FaultKind.CORRUPT_FRAMES,
        FaultKind.STALE_COUNTER,
        FaultKind.FOREIGN_FRAMES,
    ):
        keys.append("can_id")
    if kind is not FaultKind.REBOOT:
        keys.append("duration")
    return tuple(keys)


def _relevant(kind: FaultKind, key: str) -> bool:
    return key in _keys(kind)


def parse_faults(lines: list[str] | tuple[str, ...]) -> tuple[Fault, ...]:
    """Parse a list of fault descriptions (the sim node's ``faults`` parameter); blank
    entries are skipped.

    Raises:
        FaultSpecError: an entry does not parse.
    """
    return tuple(Fault.parse(line) for line in lines if line.strip())
