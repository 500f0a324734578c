"""USM actuator model: lag, saturation, dead band, backlash, brake, faults."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from finger_control.params_file import load_params
from finger_sim.actuators import ActuatorParams, RotorMode, UltrasonicActuators

J_LOAD = 1.0e-4  # [kg*m^2] joint-side load inertia of the test rig


def _actuators(config_dir: Path) -> UltrasonicActuators:
    params = load_params([config_dir / "hardware.yaml", config_dir / "sim.yaml"], node_name="sim")
    return UltrasonicActuators(ActuatorParams.from_params(params))


def _run(
    act: UltrasonicActuators, seconds: float, state: list[float], h: float = 1e-5
) -> list[tuple[float, ...]]:
    """Actuator 0 against a free inertia; semi-implicit Euler at 100 kHz.
    state = [joint angle, joint rate, rotor angle, rotor rate]; returns
    (t, drive, joint torque, joint angle) samples."""
    out = []
    t = 0.0
    for _ in range(round(seconds / h)):
        act.update_drive(h)
        mesh = act.mesh_torque(0, state[2] - state[0], state[3] - state[1])
        rates = [state[3], 0.0, 0.0, 0.0]
        act.update_modes([mesh, 0.0, 0.0, 0.0], rates)
        state[3] = rates[0]
        mesh = act.mesh_torque(0, state[2] - state[0], state[3] - state[1])
        tau = act.joint_torque(0, mesh, state[1])
        state[3] += h * act.rotor_acceleration(0, mesh, state[3])
        state[1] += h * tau / J_LOAD
        state[2] += h * state[3]
        state[0] += h * state[1]
        t += h
        out.append((t, act.drive[0], tau, state[0]))
    return out


def test_drive_lag_is_first_order(config_dir: Path) -> None:
    act = _actuators(config_dir)
    act.set_commands([0.5, 0.0, 0.0, 0.0], [True] * 4)
    tau = act.params.time_constant[0]
    target = 0.5 - act.params.dead_band[0]
    h = 1e-4
    for _ in range(round(tau / h)):
        act.update_drive(h)
    assert act.drive[0] == pytest.approx(target * (1.0 - math.exp(-1.0)), rel=1e-9)
    for _ in range(round(10 * tau / h)):
        act.update_drive(h)
    assert act.drive[0] == pytest.approx(target, rel=1e-4)


def test_saturation_and_dead_band(config_dir: Path) -> None:
    act = _actuators(config_dir)
    p = act.params
    act.set_commands([10.0, -10.0, 0.5 * p.dead_band[2], -0.3], [True] * 4)
    assert act.target(0) == p.max_torque[0]
    assert act.target(1) == -p.max_torque[1]
    assert act.target(2) == 0.0
    assert act.target(3) == pytest.approx(-0.3 + p.dead_band[3])
    act.set_commands([0.3] * 4, [False] * 4)
    assert act.target(0) == 0.0  # disabled: no drive


def test_step_response_shows_backlash_then_torque(config_dir: Path) -> None:
    """A torque step on a free load: nothing reaches the joint until the rotor
    has crossed the gap, then the gear passes eta * drive."""
    act = _actuators(config_dir)
    p = act.params
    act.set_commands([0.2, 0.0, 0.0, 0.0], [True, False, False, False])
    half = 0.5 * p.backlash[0]
    samples = _run(act, 0.02, [0.0, 0.0, 0.0, 0.0])
    first_contact = next(t for t, _, tau, _ in samples if abs(tau) > 1e-6)
    assert first_contact > 1e-4  # the gap took time to cross
    # During the free flight the drive was already non-zero:
    assert any(d > 0.01 and abs(tau) < 1e-9 for _, d, tau, _ in samples)
    # After the transients the rotor and the load accelerate together: the
    # joint gets eta * mesh with drive - mesh = J_rotor * eta * mesh / J_load.
    _, drive, tau, angle = samples[-1]
    eta = p.efficiency[0]
    j_rotor = act.params.reflected_inertia[0]
    assert tau == pytest.approx(eta * drive / (1.0 + eta * j_rotor / J_LOAD), rel=0.03)
    assert angle > half


def test_disabled_motor_is_a_brake_and_slips_beyond_holding(config_dir: Path) -> None:
    act = _actuators(config_dir)
    hold = act.params.hold_torque[0]
    rates = [0.0] * 4
    act.update_modes([0.5 * hold, 0.0, 0.0, 0.0], rates)
    assert act.mode[0] is RotorMode.STICK
    assert act.rotor_acceleration(0, 0.5 * hold, 0.0) == 0.0
    act.update_modes([1.2 * hold, 0.0, 0.0, 0.0], rates)
    assert act.mode[0] is RotorMode.SLIP
    assert act.rotor_acceleration(0, 1.2 * hold, 0.0) < 0.0
    rates[0] = 0.1 * act.slip_direction[0] * -1.0  # reversed: it stops
    act.settle_slip(rates)
    assert act.mode[0] is RotorMode.STICK and rates[0] == 0.0


def test_faults_lock_and_weaken(config_dir: Path) -> None:
    act = _actuators(config_dir)
    act.set_commands([0.5] * 4, [True] * 4)
    act.weak_factor[1] = 0.25
    act.locked[2] = True
    assert act.target(1) == pytest.approx(0.25 * (0.5 - act.params.dead_band[1]))
    assert act.target(2) == 0.0
    rates = [0.0, 0.0, 3.0, 0.0]
    act.update_modes([0.0] * 4, rates)
    assert act.mode[2] is RotorMode.LOCKED and rates[2] == 0.0
    assert act.rotor_acceleration(2, 1.0, 0.0) == 0.0


def test_thermal_model_heats_with_drive(config_dir: Path) -> None:
    act = _actuators(config_dir)
    act.set_commands([1.0, 0.0, 0.0, 0.0], [True, False, False, False])
    for _ in range(100):
        act.update_drive(0.01)
    act.update_temperature(60.0)
    assert act.temperature[0] > act.temperature[1] == act.params.ambient
