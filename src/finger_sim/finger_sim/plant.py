"""The simulated finger: links, actuators, sensors and wall behind one facade.

:class:`FingerPlant` is what the bridge emulation, the sim node, tests and
benchmarks drive, without ROS::

    plant = FingerPlant.from_params_files(
        ["config/finger.yaml", "config/hardware.yaml", "config/sim.yaml"])
    plant.set_motor_commands([0.1, 0.0, 0.0, 0.0], [True, True, True, True])
    plant.step(0.001)                      # 1 ms, in fixed internal substeps
    counts = plant.pot_counts()            # what the bridge puts on the bus

Impacts: while a joint stop is engaged, or is reached within two substeps at the
present rates, each substep is cut into ``joint_limits.impact_substeps`` finer RK4
steps (the stop contact is far stiffer than anything else the 2 kHz step resolves).

State integrated (fixed-step RK4, :class:`finger_sim.dynamics.Rk4`):
theta1, theta3 [rad], their rates [rad/s], and the four rotor angles and
rates [rad, rad/s, joint side]. The dependent joints come from the closure
at every stage (:mod:`finger_sim.dynamics`). Drive lags are advanced exactly
per substep, rotor stick/slip modes are chosen at the start of each substep
(:mod:`finger_sim.actuators`), temperatures once per :meth:`step`.

Faults (each clearable, all cleared by :meth:`clear_faults`):

* :meth:`lock_actuator` ``(i, locked=True)``: rotor of actuator i cannot move.
* :meth:`weaken_actuator` ``(i, factor)``: drive torque scaled by ``factor``
  in [0, 1] (1 clears).
* :meth:`set_pot_open_wire` ``(i, level)``: pot i reads ``level`` (0 or
  4095); ``None`` clears.
* :meth:`set_pot_noise_burst` ``(i, std)``: extra pot noise [counts]; 0 clears.
* :meth:`set_ft_saturation` ``(forced)``: the F/T sensor reports saturation.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from finger_control.errors import FingerKinematicsError
from finger_control.kinematics import FiveBar, FiveBarGeometry
from finger_control.params_file import load_params
from finger_sim.actuators import COUNT, ActuatorParams, RotorMode, UltrasonicActuators
from finger_sim.contact import Wall
from finger_sim.dynamics import (
    FiveBarDynamics,
    FiveBarTerms,
    RigidBodyParams,
    Rk4,
    read_float,
    read_floats,
)
from finger_sim.errors import PlantSingularityError, SimConfigError
from finger_sim.sensors import ForceTorqueSensor, Potentiometers

FloatArray = NDArray[np.float64]

NODE_NAME = "sim"
#: Indices of the actuated joints 1, 3, 4, 5 in the joint vector.
ACTUATED = (0, 2, 3, 4)
_STATES = 12  # theta1, theta3, w1, w3, rotor angles (4), rotor rates (4)
#: Finer RK4 steps per substep while a joint stop is engaged or about to be
#: (``joint_limits.impact_substeps``): 10 at 2 kHz integrates the ~2e3 rad/s stop
#: contact at 20 kHz, where an undamped impact keeps > 99 % of its energy
#: (test_plant.py) against ~50 % at 2 kHz.
DEFAULT_IMPACT_SUBSTEPS = 10
#: Largest accepted ``geometry_error.base_offset`` [m] (a misplaced joint, not another finger).
MAX_BASE_OFFSET = 0.010


@dataclass(frozen=True)
class PlantFaults:
    """Snapshot of the injected faults.

    Attributes:
        locked: per actuator, rotor locked.
        weak_factor: per actuator, drive scale in [0, 1].
        pot_open_wire: per pot, the stuck reading (0 or 4095) or None.
        pot_noise_burst: per pot, extra noise std [counts].
        ft_saturation: the F/T sensor is forced into saturation.
    """

    locked: tuple[bool, ...]
    weak_factor: tuple[float, ...]
    pot_open_wire: tuple[int | None, ...]
    pot_noise_burst: tuple[float, ...]
    ft_saturation: bool


def base_offset(params: Mapping[str, Any]) -> tuple[float, float]:
    """``geometry_error.base_offset`` (dx, dy) [m, base frame]: how far the plant's joint 3
    (the right chain's base joint) sits from ``geometry.base3_*``; (0, 0) when absent.

    The plant's kinematics and dynamics use the displaced base; the controller keeps the
    nominal geometry of config/finger.yaml (a misplaced drive unit, seed 001 section 8.4).

    Raises:
        SimConfigError: not two finite numbers, or farther than 10 mm.
    """
    if "geometry_error.base_offset" not in params:
        return 0.0, 0.0
    dx, dy = read_floats(params, "geometry_error.base_offset", 2)
    if math.hypot(dx, dy) > MAX_BASE_OFFSET:
        raise SimConfigError(
            f"geometry_error.base_offset must be within {MAX_BASE_OFFSET * 1e3:g} mm, got ({dx}, {dy}) m"
        )
    return dx, dy


def _index(i: int) -> int:
    if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < COUNT:
        raise SimConfigError(f"actuator / pot index must be 0..{COUNT - 1}, got {i!r}")
    return i


class FingerPlant:
    """The five-bar finger, its four USM actuators, pots, F/T sensor and wall.

    Args:
        params: flat parameters: ``geometry.*``, ``experiment.wall_y`` (config/finger.yaml),
            ``actuators.*``, ``pots.*``, ``ft.*`` (config/hardware.yaml) and
            the ``sim`` node's (config/sim.yaml), including the optional
            ``geometry_error.base_offset`` (:func:`base_offset`).

    Raises:
        SimConfigError: a parameter is missing or invalid, or the initial
            pose is unreachable.
    """

    def __init__(self, params: Mapping[str, Any]) -> None:
        try:
            geometry = FiveBarGeometry.from_params(params)
            geometry = replace(geometry, max_condition=read_float(params, "max_condition"))
            dx, dy = base_offset(params)
            if dx != 0.0 or dy != 0.0:
                bx, by = geometry.base3
                geometry = replace(geometry, base3=(bx + dx, by + dy))
        except FingerKinematicsError as err:
            raise SimConfigError(f"invalid geometry: {err}") from err
        self.kinematics = FiveBar(geometry)
        modes = (geometry.left_elbow, geometry.right_elbow, geometry.coupler)
        self.dynamics = FiveBarDynamics(self.kinematics, RigidBodyParams.from_params(params, modes))
        self.actuators = UltrasonicActuators(ActuatorParams.from_params(params))
        seed = params.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise SimConfigError(f"sim parameter 'seed' must be an integer >= 0, got {seed!r}")
        # One noise stream per sensor: a draw of the F/T sensor (500 Hz) never shifts the
        # pots' noise (1 kHz), so a reading depends on its own sensor's draws alone.
        self.rng = np.random.default_rng(seed)
        self.ft_rng = np.random.default_rng((seed, 1))
        self.pots = Potentiometers.from_params(params, self.rng)
        self.ft = ForceTorqueSensor.from_params(params, self.ft_rng)
        wall_y = read_float(params, "experiment.wall_y")
        offset = read_floats(params, "ft_model.origin_offset", 3)
        origin = (offset[0], wall_y + offset[1], offset[2])
        stiffness, damping = read_float(params, "wall.stiffness"), read_float(params, "wall.damping")
        self.wall = Wall(wall_y, stiffness, damping, origin)
        if self.wall.stiffness < 0.0 or self.wall.damping < 0.0:
            raise SimConfigError("wall.stiffness and wall.damping must be >= 0")
        rate = read_float(params, "integrator_rate")
        if rate < 2000.0:
            raise SimConfigError(f"integrator_rate must be >= 2000 Hz, got {rate}")
        self.integrator_rate = rate
        substeps = params.get("joint_limits.impact_substeps", DEFAULT_IMPACT_SUBSTEPS)
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise SimConfigError(f"joint_limits.impact_substeps must be an integer >= 1, got {substeps!r}")
        self._impact_substeps = substeps
        self._x = [0.0] * _STATES
        self._scratch = [0.0] * _STATES
        self._terms = FiveBarTerms()
        self._rk4 = Rk4(_STATES, self._derivative)
        self._first_stage = False
        self._f_ext = [0.0, 0.0]
        self._meshes = [0.0] * COUNT
        self._joint_torques = [0.0] * COUNT
        self._rates = [0.0] * COUNT
        self._gaps = [0.0] * COUNT
        self._law: tuple[list[float], list[float]] = ([0.0] * COUNT, [0.0] * COUNT)
        self._normal = 0.0
        self._dirty = True
        self.time = 0.0
        ap = self.actuators.params
        self._half_gap = [0.5 * b for b in ap.backlash]
        self._k_gear = list(ap.gear_stiffness)
        self._c_gear = list(ap.gear_damping)
        self._loss = [1.0 - e for e in ap.efficiency]
        self._inv_eff_speed = 1.0 / ap.efficiency_speed
        self._rotor_visc = list(ap.rotor_viscous)
        self._droop = list(ap.speed_droop)
        self._massless = [False] * COUNT
        self._rotor_rate = [0.0] * COUNT
        tip = read_floats(params, "initial.tip", 2)
        try:
            q = self.kinematics.inverse(tip)
        except FingerKinematicsError as err:
            raise SimConfigError(f"initial.tip {tip} m is not a valid pose: {err}") from err
        self.set_state((float(q[0]), float(q[2])), (0.0, 0.0))

    @classmethod
    def from_params_files(cls, paths: str | Path | Iterable[str | Path]) -> FingerPlant:
        """Build from params files (config/finger.yaml, config/hardware.yaml, config/sim.yaml).

        Raises:
            SimConfigError: a parameter is missing or invalid.
            ParamsFileError: a file is missing or not a params file.
        """
        return cls(load_params(paths, node_name=NODE_NAME))

    # ----------------------------------------------------------------- inputs
    def noise_state(self) -> tuple[Mapping[str, Any], Mapping[str, Any]]:
        """The sensors' noise generators' states (pots, F/T), for :meth:`restore_noise`
        (numpy hands out a fresh dict each time and copies one it is given back)."""
        return self.rng.bit_generator.state, self.ft_rng.bit_generator.state

    def restore_noise(self, state: tuple[Mapping[str, Any], Mapping[str, Any]]) -> None:
        """Put the sensors' noise generators back at ``state`` (from :meth:`noise_state`):
        the readings from here repeat those that followed it."""
        self.rng.bit_generator.state, self.ft_rng.bit_generator.state = state

    def set_motor_commands(self, torques: Sequence[float], enabled: Sequence[bool]) -> None:
        """Torque commands [N*m, joint side, actuator order 1, 3, 4, 5] and enable flags.

        Raises:
            SimConfigError: not four finite torques and four flags.
        """
        self.actuators.set_commands(torques, enabled)

    @property
    def external_force(self) -> tuple[float, float]:
        """The force applied at the fingertip now (fx, fy) [N, base frame]."""
        return (self._f_ext[0], self._f_ext[1])

    def set_external_force(self, f_xy: Sequence[float]) -> None:
        """Force applied at the fingertip (fx, fy) [N, base frame], held until changed.

        Raises:
            SimConfigError: not two finite numbers.
        """
        fx, fy = (float(v) for v in f_xy)
        if not (math.isfinite(fx) and math.isfinite(fy)):
            raise SimConfigError(f"external force must be finite, got {f_xy!r}")
        self._f_ext[0], self._f_ext[1] = fx, fy
        self._dirty = True

    def set_state(self, qa: Sequence[float], qa_dot: Sequence[float]) -> None:
        """Put the links at (theta1, theta3) [rad] with rates [rad/s]; the rotors
        follow with centred backlash, the drives and modes are reset.

        Raises:
            PlantSingularityError: the pose cannot close or is outside the working mode.
        """
        x = self._x
        x[0], x[1] = float(qa[0]), float(qa[1])
        x[2], x[3] = float(qa_dot[0]), float(qa_dot[1])
        terms = self.dynamics.evaluate(x[0], x[1], x[2], x[3], self._terms)
        for i, j in enumerate(ACTUATED):
            x[4 + i] = terms.q[j]
            x[8 + i] = terms.qd[j]
            self.actuators.drive[i] = 0.0
            self.actuators.mode[i] = RotorMode.STICK
        self._dirty = True

    # ------------------------------------------------------------------- time
    def step(self, dt: float) -> None:
        """Advance by ``dt`` [s] in ``ceil(dt * integrator_rate)`` equal RK4 substeps.

        Raises:
            SimConfigError: ``dt`` is not positive and finite.
            PlantSingularityError: the mechanism reached a singular pose.
        """
        if not (math.isfinite(dt) and dt > 0.0):
            raise SimConfigError(f"step dt must be > 0 [s], got {dt!r}")
        n = max(1, math.ceil(dt * self.integrator_rate - 1e-9))
        h = dt / n
        act = self.actuators
        refine = self._impact_substeps
        near_stop = self.dynamics.near_stop
        for _ in range(n):
            act.update_drive(h)
            # self._terms holds the last stage's evaluation (within h of now): near a joint
            # stop, cut this substep into `refine` finer ones (energy-consistent impacts).
            if refine > 1 and near_stop(self._terms, 2.0 * h):
                hs = h / refine
                for _ in range(refine):
                    self._substep(hs)
            else:
                self._substep(h)
            self.time += h
        act.update_temperature(dt)
        self._dirty = True

    def _substep(self, h: float) -> None:
        """One RK4 step of ``h`` [s] with the rotor modes chosen at its start and slip settled after."""
        x = self._x
        rates = self._rates
        self._first_stage = True
        self._rk4.step(x, h)
        massless = self._massless
        for i in range(COUNT):
            if massless[i]:
                x[8 + i] = self._rotor_rate[i]
        rates[0], rates[1], rates[2], rates[3] = x[8], x[9], x[10], x[11]
        self.actuators.settle_slip(rates)
        x[8], x[9], x[10], x[11] = rates

    def _derivative(self, x: list[float], dx: list[float]) -> None:
        # Hot path (4 calls per substep): the laws of UltrasonicActuators.mesh_torque,
        # joint_torque and rotor_law, inlined.
        terms = self.dynamics.evaluate(x[0], x[1], x[2], x[3], self._terms)
        act = self.actuators
        q, qd = terms.q, terms.qd
        meshes, torques = self._meshes, self._joint_torques
        half, kg, cg = self._half_gap, self._k_gear, self._c_gear
        remainder, tau = math.remainder, math.tau
        gaps = self._gaps
        for i in range(COUNT):
            j = ACTUATED[i]
            gap = remainder(x[4 + i] - q[j], tau)
            gaps[i] = gap
            h = half[i]
            if gap > h:
                m = kg[i] * (gap - h) + cg[i] * (x[8 + i] - qd[j])
                meshes[i] = m if m > 0.0 else 0.0
            elif gap < -h:
                m = kg[i] * (gap + h) + cg[i] * (x[8 + i] - qd[j])
                meshes[i] = m if m < 0.0 else 0.0
            else:
                meshes[i] = 0.0
        if self._first_stage:
            # Stick/slip modes for this substep, from the state at its start.
            self._first_stage = False
            rates = self._rates
            rates[0], rates[1], rates[2], rates[3] = x[8], x[9], x[10], x[11]
            act.update_modes(meshes, rates)
            for i in range(COUNT):
                if rates[i] != x[8 + i]:
                    x[8 + i] = rates[i]
                    meshes[i] = act.mesh_torque(i, gaps[i], -qd[ACTUATED[i]])
            self._law = act.rotor_law()
        law_torque, law_inverse = self._law
        loss, inv_ws, visc = self._loss, self._inv_eff_speed, self._rotor_visc
        droop, massless = self._droop, self._massless
        tanh = math.tanh
        for i in range(COUNT):
            massless[i] = droop[i] > 0.0 and act.mode[i] is RotorMode.DRIVEN
            if massless[i]:
                # Driven USM against its torque-speed droop: a massless rotor whose rate
                # balances drive, droop and mesh (the mesh spring-damper solved with it).
                qdj = qd[ACTUATED[i]]
                b = droop[i] + visc[i]
                drive = law_torque[i]
                gap, h = gaps[i], half[i]
                # side: +1 / -1 teeth on the upper / lower flank, 0 inside the gap. Without
                # backlash (h = 0) the mesh is a bilateral spring: always in contact.
                side = 1.0 if gap > h else (-1.0 if gap < -h else 0.0)
                edge = h * side
                w = drive / b
                m = 0.0
                if side != 0.0 or h == 0.0:
                    w_contact = (drive - kg[i] * (gap - edge) + cg[i] * qdj) / (b + cg[i])
                    m_contact = kg[i] * (gap - edge) + cg[i] * (w_contact - qdj)
                    if h == 0.0 or m_contact * side > 0.0:  # teeth pressed in the gap's direction
                        w, m = w_contact, m_contact
                meshes[i] = m
                self._rotor_rate[i] = w
            m = meshes[i]
            torques[i] = m - loss[i] * abs(m) * tanh(qd[ACTUATED[i]] * inv_ws)
            w = self._rotor_rate[i] if massless[i] else x[8 + i]
            dx[4 + i] = w
            dx[8 + i] = 0.0 if massless[i] else (law_torque[i] - m - visc[i] * w) * law_inverse[i]
        normal = self.wall.normal_force(terms.tip_y, terms.tip_vy)
        self._normal = normal
        u1, u3 = self.dynamics.generalized_force(terms, torques, self._f_ext[0], self._f_ext[1] - normal)
        a1, a3 = self.dynamics.accelerations(terms, u1, u3)
        dx[0], dx[1], dx[2], dx[3] = x[2], x[3], a1, a3

    def _refresh(self) -> FiveBarTerms:
        if self._dirty:
            first = self._first_stage
            self._first_stage = False
            self._derivative(self._x, self._scratch)
            self._first_stage = first
            self._dirty = False
        return self._terms

    # ---------------------------------------------------------------- outputs
    def joint_angles(self) -> FloatArray:
        """theta1 .. theta5 [rad], each in (-pi, pi]."""
        return np.array(self._refresh().q)

    def joint_velocities(self) -> FloatArray:
        """Rates of joints 1..5 [rad/s]."""
        return np.array(self._refresh().qd)

    def tip(self) -> FloatArray:
        """Fingertip position (x, y) [m, base frame]."""
        t = self._refresh()
        return np.array([t.tip_x, t.tip_y])

    def tip_velocity(self) -> FloatArray:
        """Fingertip velocity (vx, vy) [m/s, base frame]."""
        t = self._refresh()
        return np.array([t.tip_vx, t.tip_vy])

    def contact_normal_force(self) -> float:
        """Normal force between tip and wall [N] (>= 0)."""
        self._refresh()
        return self._normal

    def contact_wrench(self) -> FloatArray:
        """Wrench the tip applies to the wall (Fx, Fy, Fz, Tx, Ty, Tz) [N, N*m],
        F/T sensor frame (base axes) about the sensor origin."""
        t = self._refresh()
        return np.array(self.wall.wrench_on_wall(t.tip_x, self._normal))

    def applied_torques(self) -> FloatArray:
        """Torques the gears apply at joints 1, 3, 4, 5 [N*m]."""
        self._refresh()
        return np.array(self._joint_torques)

    def drive_torques(self) -> FloatArray:
        """Motor drive torques after lag, dead band and saturation [N*m, joint side]."""
        return np.array(self.actuators.drive)

    def rotor_modes(self) -> tuple[RotorMode, ...]:
        """Mode of each rotor (driven, stick, slip, locked)."""
        return tuple(self.actuators.mode)

    def pot_counts(self) -> tuple[int, int, int, int]:
        """12-bit pot readings of joints 1, 3, 4, 5 (noise and faults included)."""
        q = self._refresh().q
        return self.pots.read((q[0], q[2], q[3], q[4]))

    def ft_sample(self) -> tuple[tuple[int, int, int, int, int, int], bool]:
        """Raw int16 F/T counts of the contact wrench and the saturation flag."""
        t = self._refresh()
        return self.ft.sample(self.wall.wrench_on_wall(t.tip_x, self._normal))

    def motor_temperatures(self) -> FloatArray:
        """Motor temperatures [degC], actuator order."""
        return np.array(self.actuators.temperature)

    def energy(self) -> float:
        """Mechanical energy [J]: links (kinetic + gravity), rotors, gear meshes, wall."""
        x = self._x
        t = self._refresh()
        kinetic, potential = self.dynamics.energy(x[0], x[1], x[2], x[3])
        total = kinetic + potential + self.actuators.rotor_kinetic_energy(x[8:12])
        for i, j in enumerate(ACTUATED):
            total += self.actuators.mesh_energy(i, math.remainder(x[4 + i] - t.q[j], math.tau))
        return total + self.wall.energy(t.tip_y)

    # ----------------------------------------------------------------- faults
    def lock_actuator(self, i: int, locked: bool = True) -> None:
        """Lock (or release) the rotor of actuator ``i``.

        Raises:
            SimConfigError: bad index.
        """
        self.actuators.locked[_index(i)] = bool(locked)
        if locked:
            self.actuators.drive[i] = 0.0
            self._x[8 + i] = 0.0
            self.actuators.mode[i] = RotorMode.LOCKED
        elif self.actuators.mode[i] is RotorMode.LOCKED:
            self.actuators.mode[i] = RotorMode.STICK
        self._dirty = True

    def weaken_actuator(self, i: int, factor: float) -> None:
        """Scale the drive of actuator ``i`` by ``factor`` in [0, 1]; 1 clears.

        Raises:
            SimConfigError: bad index or factor.
        """
        if not (math.isfinite(factor) and 0.0 <= factor <= 1.0):
            raise SimConfigError(f"weak-actuator factor must be in [0, 1], got {factor!r}")
        self.actuators.weak_factor[_index(i)] = float(factor)

    def set_pot_open_wire(self, i: int, level: int | None) -> None:
        """Pot ``i`` reads ``level`` (0 or 4095) as with an open wire; ``None`` clears.

        Raises:
            SimConfigError: bad index or level.
        """
        self.pots.set_open_wire(_index(i), level)

    def set_pot_noise_burst(self, i: int, std: float) -> None:
        """Extra noise of ``std`` [counts] on pot ``i``; 0 clears.

        Raises:
            SimConfigError: bad index or std.
        """
        self.pots.set_noise_burst(_index(i), std)

    def set_ft_saturation(self, forced: bool) -> None:
        """Force the F/T sensor into saturation (``False`` clears)."""
        self.ft.forced_saturation = bool(forced)

    def clear_faults(self) -> None:
        """Clear every injected fault."""
        for i in range(COUNT):
            self.lock_actuator(i, False)
            self.weaken_actuator(i, 1.0)
            self.set_pot_open_wire(i, None)
            self.set_pot_noise_burst(i, 0.0)
        self.set_ft_saturation(False)

    def faults(self) -> PlantFaults:
        """The faults in force."""
        return PlantFaults(
            locked=tuple(self.actuators.locked),
            weak_factor=tuple(self.actuators.weak_factor),
            pot_open_wire=tuple(self.pots.open_wire),
            pot_noise_burst=tuple(self.pots.burst),
            ft_saturation=self.ft.forced_saturation,
        )


__all__ = ["FingerPlant", "PlantFaults", "PlantSingularityError", "RotorMode"]
