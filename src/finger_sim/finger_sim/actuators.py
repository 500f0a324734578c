"""Ultrasonic-motor actuators with spur gears (seed 000 section 5).

Each of the four actuators (joints 1, 3, 4, 5, actuator order) is an
ultrasonic motor (USM) driven by a torque command through a ~15:1 spur gear.
Everything here is expressed on the **joint side** of the gear (angles
[rad], rates [rad/s], torques [N*m] at the joint); the rotor inertia is
reflected by the square of the ratio.

Drive chain of actuator i, per internal step ``h``:

1. Command ``c`` [N*m] -> dead band (a dead zone: ``0`` for ``|c| <= dead_band``,
   else ``c - dead_band * sign(c)``) -> scaled by the weak-actuator factor ->
   saturated at ``max_torque``.
2. First-order lag with time constant ``tau`` (exact discretization:
   ``drive += (1 - exp(-h/tau)) (target - drive)``).
3. The drive acts on the rotor (reflected inertia ``J = rotor_inertia N^2``,
   viscous ``rotor_viscous``). A disabled USM gets no drive and its stator
   holds the rotor by friction: a brake with stick-slip (Karnopp): it sticks
   while the gear torque stays within ``hold_torque`` and slides with
   ``slip_ratio * hold_torque`` beyond. A locked actuator (fault) never moves.
4. Gear mesh between rotor and joint with backlash (total gap ``backlash``
   [rad]): ``mesh = k * dz(gap) + c * gap'`` in contact, 0 inside the gap,
   never pulling (``dz`` the dead zone of half-width ``backlash/2``,
   ``gap = theta_rotor - theta_joint``).
5. Efficiency ``eta`` as a load-dependent Coulomb loss at the joint:
   ``joint = mesh - (1 - eta) |mesh| tanh(w_joint / w_s)``: ``eta * mesh``
   when the motor drives the joint, ``(2 - eta) * mesh`` (about ``mesh/eta``)
   when the joint back-drives the gear, the full mesh torque at rest.

Motor temperature: first-order thermal model, heating ``loss_per_torque
|drive| + standby_power`` (while enabled) [W] through ``thermal_resistance``
[K/W] with time constant ``thermal_time_constant`` [s].
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

from finger_sim.dynamics import read_float, read_floats
from finger_sim.errors import SimConfigError

COUNT = 4


class RotorMode(Enum):
    """What holds or moves an actuator's rotor."""

    DRIVEN = "driven"  # enabled: the drive torque acts
    STICK = "stick"  # disabled, held by the stator's friction
    SLIP = "slip"  # disabled, sliding against the stator's friction
    LOCKED = "locked"  # fault: the rotor cannot move at all


def _quad(values: tuple[float, ...]) -> tuple[float, float, float, float]:
    return values[0], values[1], values[2], values[3]


@dataclass(frozen=True)
class ActuatorParams:
    """Parameters of the four actuators (actuator order, joint side of the gear).

    Attributes:
        gear_ratio: motor turns per joint turn.
        time_constant: drive lag [s].
        max_torque: drive saturation [N*m].
        dead_band: dead zone of the command [N*m].
        hold_torque: holding torque of a disabled motor [N*m].
        slip_ratio: sliding / holding friction of a disabled motor.
        rotor_inertia: rotor inertia on the motor side [kg*m^2].
        rotor_viscous: rotor viscous friction [N*m*s/rad].
        backlash: total gear backlash [rad].
        gear_stiffness: mesh stiffness [N*m/rad].
        gear_damping: mesh damping [N*m*s/rad].
        efficiency: gear efficiency, in (0, 1].
        efficiency_speed: smoothing speed of the efficiency loss [rad/s].
        ambient: ambient temperature [degC].
        thermal_resistance: [K/W].
        thermal_time_constant: [s].
        loss_per_torque: heat per drive torque [W/(N*m)].
        standby_power: heat while enabled [W].
        speed_droop: slope of the driven motor's torque-speed line [N*m*s/rad,
            joint side]: an ultrasonic motor is a friction drive whose torque
            falls steeply with speed (stall torque over no-load speed). When it
            is > 0 a driven rotor is massless against it (its rate follows
            from the torque balance), which keeps the stiff rotor mode out of
            the explicit integrator; 0 keeps the rotor's inertia.

    Raises:
        SimConfigError: a value out of its range.
    """

    gear_ratio: tuple[float, float, float, float]
    time_constant: tuple[float, float, float, float]
    max_torque: tuple[float, float, float, float]
    dead_band: tuple[float, float, float, float]
    hold_torque: tuple[float, float, float, float]
    slip_ratio: tuple[float, float, float, float]
    rotor_inertia: tuple[float, float, float, float]
    rotor_viscous: tuple[float, float, float, float]
    backlash: tuple[float, float, float, float]
    gear_stiffness: tuple[float, float, float, float]
    gear_damping: tuple[float, float, float, float]
    efficiency: tuple[float, float, float, float]
    efficiency_speed: float
    ambient: float
    thermal_resistance: float
    thermal_time_constant: float
    loss_per_torque: float
    standby_power: float
    speed_droop: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        positive = ("gear_ratio", "time_constant", "max_torque", "rotor_inertia", "gear_stiffness")
        for name in positive:
            if min(getattr(self, name)) <= 0.0:
                raise SimConfigError(f"actuators.{name} must be > 0, got {getattr(self, name)}")
        for name in ("dead_band", "hold_torque", "rotor_viscous", "backlash", "gear_damping", "speed_droop"):
            if min(getattr(self, name)) < 0.0:
                raise SimConfigError(f"actuators.{name} must be >= 0, got {getattr(self, name)}")
        if not all(0.0 < e <= 1.0 for e in self.efficiency):
            raise SimConfigError(f"actuators.efficiency must be in (0, 1], got {self.efficiency}")
        if not all(0.0 <= r <= 1.0 for r in self.slip_ratio):
            raise SimConfigError(f"actuators.slip_ratio must be in [0, 1], got {self.slip_ratio}")
        for name in ("efficiency_speed", "thermal_resistance", "thermal_time_constant"):
            if not getattr(self, name) > 0.0:
                raise SimConfigError(f"actuators.{name} must be > 0, got {getattr(self, name)}")
        if self.loss_per_torque < 0.0 or self.standby_power < 0.0:
            raise SimConfigError("actuators.loss_per_torque and standby_power must be >= 0")

    @property
    def reflected_inertia(self) -> tuple[float, float, float, float]:
        """Rotor inertia seen at the joint, ``rotor_inertia * ratio^2`` [kg*m^2]."""
        return _quad(tuple(j * n * n for j, n in zip(self.rotor_inertia, self.gear_ratio, strict=True)))

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> ActuatorParams:
        """From flat parameters: ``actuators.gear_ratio`` (config/hardware.yaml) and
        ``actuator_model.*`` (config/sim.yaml).

        Raises:
            SimConfigError: a parameter is missing or invalid.
        """
        p = "actuator_model."

        def quad(name: str) -> tuple[float, float, float, float]:
            return _quad(read_floats(params, name, COUNT))

        return cls(
            gear_ratio=quad("actuators.gear_ratio"),
            time_constant=quad(p + "time_constant"),
            max_torque=quad(p + "max_torque"),
            dead_band=quad(p + "dead_band"),
            hold_torque=quad(p + "hold_torque"),
            slip_ratio=quad(p + "slip_ratio"),
            rotor_inertia=quad(p + "rotor_inertia"),
            rotor_viscous=quad(p + "rotor_viscous"),
            backlash=quad(p + "backlash"),
            gear_stiffness=quad(p + "gear_stiffness"),
            gear_damping=quad(p + "gear_damping"),
            efficiency=quad(p + "efficiency"),
            efficiency_speed=read_float(params, p + "efficiency_speed"),
            ambient=read_float(params, p + "ambient"),
            thermal_resistance=read_float(params, p + "thermal_resistance"),
            thermal_time_constant=read_float(params, p + "thermal_time_constant"),
            loss_per_torque=read_float(params, p + "loss_per_torque"),
            standby_power=read_float(params, p + "standby_power"),
            speed_droop=quad(p + "speed_droop") if p + "speed_droop" in params else (0.0, 0.0, 0.0, 0.0),
        )


class UltrasonicActuators:
    """State and laws of the four actuators (no integration of the rotor here:
    the plant integrates rotor angle and rate together with the links).

    Args:
        params: the actuator parameters.
    """

    def __init__(self, params: ActuatorParams) -> None:
        self.params = params
        self._inertia = params.reflected_inertia
        self._half_gap = tuple(0.5 * b for b in params.backlash)
        self._k = params.gear_stiffness
        self._c = params.gear_damping
        self._loss = tuple(1.0 - e for e in params.efficiency)
        self._ws = params.efficiency_speed
        self.command = [0.0] * COUNT
        self.enabled = [False] * COUNT
        self.drive = [0.0] * COUNT
        self.mode = [RotorMode.STICK] * COUNT
        self.slip_direction = [0.0] * COUNT
        self.weak_factor = [1.0] * COUNT
        self.locked = [False] * COUNT
        self.temperature = [params.ambient] * COUNT
        self._law_torque = [0.0] * COUNT
        self._law_inverse = [0.0] * COUNT
        self._lag_h = -1.0
        self._lag_alpha = [0.0] * COUNT

    # ---------------------------------------------------------------- inputs
    def set_commands(self, torques: Sequence[float], enabled: Sequence[bool]) -> None:
        """Latch the four torque commands [N*m, joint side] and enable flags.

        Raises:
            SimConfigError: not four finite torques and four flags.
        """
        if len(torques) != COUNT or len(enabled) != COUNT:
            raise SimConfigError(
                f"need {COUNT} torques and {COUNT} enable flags, got {len(torques)}, {len(enabled)}"
            )
        for i in range(COUNT):
            value = float(torques[i])
            if not math.isfinite(value):
                raise SimConfigError(f"torque command {i} is not finite: {torques[i]!r}")
            self.command[i] = value
            self.enabled[i] = bool(enabled[i])

    def target(self, i: int) -> float:
        """Drive torque actuator ``i`` heads for [N*m]: dead zone, weak factor, saturation."""
        if not self.enabled[i] or self.locked[i]:
            return 0.0
        c = self.command[i]
        db = self.params.dead_band[i]
        if abs(c) <= db:
            return 0.0
        c = (c - db if c > 0.0 else c + db) * self.weak_factor[i]
        limit = self.params.max_torque[i]
        return max(-limit, min(limit, c))

    # ------------------------------------------------------------ per step
    def update_drive(self, h: float) -> None:
        """Advance the drive lags by ``h`` [s] (exact for a constant target)."""
        if h != self._lag_h:
            self._lag_alpha = [1.0 - math.exp(-h / tau) for tau in self.params.time_constant]
            self._lag_h = h
        for i in range(COUNT):
            self.drive[i] += self._lag_alpha[i] * (self.target(i) - self.drive[i])

    def mesh_torque(self, i: int, gap: float, gap_rate: float) -> float:
        """Torque the gear mesh passes from rotor to joint [N*m].

        Args:
            i: actuator index.
            gap: rotor angle minus joint angle [rad, joint side].
            gap_rate: its rate [rad/s].
        """
        half = self._half_gap[i]
        if gap > half:
            return max(0.0, self._k[i] * (gap - half) + self._c[i] * gap_rate)
        if gap < -half:
            return min(0.0, self._k[i] * (gap + half) + self._c[i] * gap_rate)
        return 0.0

    def mesh_energy(self, i: int, gap: float) -> float:
        """Elastic energy of the mesh [J]."""
        half = self._half_gap[i]
        excess = gap - half if gap > half else (gap + half if gap < -half else 0.0)
        return 0.5 * self._k[i] * excess * excess

    def joint_torque(self, i: int, mesh: float, joint_rate: float) -> float:
        """Torque reaching the joint after the efficiency loss [N*m]."""
        return mesh - self._loss[i] * abs(mesh) * math.tanh(joint_rate / self._ws)

    def rotor_acceleration(self, i: int, mesh: float, rotor_rate: float) -> float:
        """Rotor angular acceleration [rad/s^2, joint side] in the current mode."""
        mode = self.mode[i]
        if mode is RotorMode.STICK or mode is RotorMode.LOCKED:
            return 0.0
        torque = -mesh - self.params.rotor_viscous[i] * rotor_rate
        if mode is RotorMode.DRIVEN:
            torque += self.drive[i]
        else:
            torque -= self.params.slip_ratio[i] * self.params.hold_torque[i] * self.slip_direction[i]
        return torque / self._inertia[i]

    def update_modes(self, meshes: Sequence[float], rotor_rates: list[float]) -> None:
        """Pick each rotor's mode for the coming step (Karnopp stick-slip).

        Args:
            meshes: current mesh torques [N*m].
            rotor_rates: current rotor rates [rad/s], zeroed in place where
                a rotor sticks or is locked.
        """
        for i in range(COUNT):
            if self.locked[i]:
                self.mode[i] = RotorMode.LOCKED
                rotor_rates[i] = 0.0
                continue
            if self.enabled[i]:
                self.mode[i] = RotorMode.DRIVEN
                continue
            w = rotor_rates[i]
            mode = self.mode[i]
            if mode is RotorMode.SLIP and w * self.slip_direction[i] > 0.0:
                continue
            if mode is RotorMode.DRIVEN and w != 0.0:
                self.mode[i] = RotorMode.SLIP
                self.slip_direction[i] = 1.0 if w > 0.0 else -1.0
                continue
            # At rest (or the slide just reversed): stick unless the load beats the holding torque.
            rotor_rates[i] = 0.0
            load = -meshes[i]
            if abs(load) > self.params.hold_torque[i]:
                self.mode[i] = RotorMode.SLIP
                self.slip_direction[i] = 1.0 if load > 0.0 else -1.0
            else:
                self.mode[i] = RotorMode.STICK

    def rotor_law(self) -> tuple[list[float], list[float]]:
        """The rotor equation of the coming step, for fast inlined evaluation.

        Returns:
            ``(torque, inverse_inertia)`` per rotor: the rotor acceleration is
            ``(torque - mesh - rotor_viscous * rate) * inverse_inertia``
            [rad/s^2]; ``inverse_inertia`` is 0 for a sticking or locked
            rotor. Same law as :meth:`rotor_acceleration`; the lists are reused.
        """
        torque, inverse = self._law_torque, self._law_inverse
        for i in range(COUNT):
            mode = self.mode[i]
            if mode is RotorMode.STICK or mode is RotorMode.LOCKED:
                torque[i] = 0.0
                inverse[i] = 0.0
                continue
            inverse[i] = 1.0 / self._inertia[i]
            if mode is RotorMode.DRIVEN:
                torque[i] = self.drive[i]
            else:
                torque[i] = -self.params.slip_ratio[i] * self.params.hold_torque[i] * self.slip_direction[i]
        return torque, inverse

    def settle_slip(self, rotor_rates: list[float]) -> None:
        """After a step: a sliding rotor whose rate crossed zero stops (set in place)."""
        for i in range(COUNT):
            if self.mode[i] is RotorMode.SLIP and rotor_rates[i] * self.slip_direction[i] <= 0.0:
                rotor_rates[i] = 0.0
                self.mode[i] = RotorMode.STICK

    def update_temperature(self, dt: float) -> None:
        """Advance the motor temperatures by ``dt`` [s]."""
        p = self.params
        alpha = 1.0 - math.exp(-dt / p.thermal_time_constant)
        for i in range(COUNT):
            power = p.loss_per_torque * abs(self.drive[i]) + (p.standby_power if self.enabled[i] else 0.0)
            steady = p.ambient + p.thermal_resistance * power
            self.temperature[i] += alpha * (steady - self.temperature[i])

    def rotor_kinetic_energy(self, rotor_rates: Sequence[float]) -> float:
        """Kinetic energy of the rotors [J]."""
        return sum(0.5 * self._inertia[i] * rotor_rates[i] ** 2 for i in range(COUNT))
