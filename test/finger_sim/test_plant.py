"""FingerPlant facade: construction, stepping, outputs, faults, wall contact."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from finger_control.params_file import load_params
from finger_sim.dynamics import FiveBarTerms
from finger_sim.errors import SimConfigError
from finger_sim.plant import FingerPlant, PlantSingularityError, RotorMode


def _files(config_dir: Path) -> list[Path]:
    return [config_dir / n for n in ("finger.yaml", "hardware.yaml", "sim.yaml")]


@pytest.fixture
def plant(config_dir: Path) -> FingerPlant:
    return FingerPlant.from_params_files(_files(config_dir))


@pytest.fixture
def vertical_plant(config_dir: Path) -> FingerPlant:
    """The finger plane vertical, gravity along +y (into the wall)."""
    params = load_params(_files(config_dir), node_name="sim")
    return FingerPlant({**params, "gravity": [0.0, 9.81, 0.0]})


def _experiment(config_dir: Path) -> tuple[float, float]:
    """(x at mid-slide, wall_y) [m] of the wall experiment in config/finger.yaml."""
    p = load_params(config_dir / "finger.yaml")
    return 0.5 * (p["experiment.x_start"] + p["experiment.x_end"]), p["experiment.wall_y"]


def _press(plant: FingerPlant, force: float, fx: float = 0.0) -> np.ndarray:
    """Torques whose tip force is (fx, force) at the current pose (plus dead band)."""
    kin = plant.kinematics
    q = plant.joint_angles()
    A = kin.closure_jacobian(q)[[0, 2, 3, 4]]
    c = np.linalg.pinv(A.T) @ kin.forward_jacobian(q).T @ np.array([fx, force])
    db = np.array(plant.actuators.params.dead_band)
    return c + np.sign(c) * db


def test_facade_outputs_and_time(plant: FingerPlant, config_dir: Path) -> None:
    start = load_params(config_dir / "sim.yaml", node_name="sim")["initial.tip"]
    np.testing.assert_allclose(plant.tip(), start, atol=1e-12)
    assert plant.wall.wall_y == _experiment(config_dir)[1]
    assert plant.joint_angles().shape == (5,)
    assert plant.joint_velocities().shape == (5,)
    assert plant.contact_wrench().shape == (6,)
    assert plant.applied_torques().shape == (4,)
    assert plant.motor_temperatures().shape == (4,)
    counts = plant.pot_counts()
    assert len(counts) == 4 and all(isinstance(c, int) and 0 <= c <= 4095 for c in counts)
    ft, saturated = plant.ft_sample()
    assert len(ft) == 6 and not saturated
    for _ in range(10):
        plant.step(0.001)
    assert plant.time == pytest.approx(0.01, abs=1e-12)
    plant.step(0.0013)  # not a multiple of the internal step: cut into equal substeps
    assert plant.time == pytest.approx(0.0113, abs=1e-12)
    with pytest.raises(SimConfigError):
        plant.step(0.0)
    with pytest.raises(SimConfigError):
        plant.set_motor_commands([0.0] * 3, [True] * 3)


def test_disabled_motors_hold_the_finger_against_gravity(vertical_plant: FingerPlant) -> None:
    plant = vertical_plant
    start = plant.joint_angles()
    for _ in range(300):
        plant.step(0.001)
    # Only the backlash (half a gap each way) and the mesh compliance give way.
    gap = max(plant.actuators.params.backlash)
    assert np.max(np.abs(plant.joint_angles() - start)) < 2.0 * gap
    assert all(m is RotorMode.STICK for m in plant.rotor_modes())
    assert np.max(np.abs(plant.joint_velocities())) < 1e-3


def test_seeded_noise_is_reproducible(config_dir: Path) -> None:
    a = FingerPlant.from_params_files(_files(config_dir))
    b = FingerPlant.from_params_files(_files(config_dir))
    assert [a.pot_counts() for _ in range(20)] == [b.pot_counts() for _ in range(20)]
    assert [a.ft_sample() for _ in range(20)] == [b.ft_sample() for _ in range(20)]


def test_pot_counts_track_the_joint_angles(plant: FingerPlant, config_dir: Path) -> None:
    hw = load_params(config_dir / "hardware.yaml")
    q = plant.joint_angles()[[0, 2, 3, 4]]
    counts = np.array([plant.pot_counts() for _ in range(200)], dtype=float).mean(axis=0)
    angles = (counts - np.array(hw["pots.offset"])) / np.array(hw["pots.gain"])
    np.testing.assert_allclose(angles, q, atol=3e-3)


def test_contact_with_the_wall(vertical_plant: FingerPlant, config_dir: Path) -> None:
    """Pressing with ~2 N (plus gravity, which points into the wall here) while
    a 1 kHz PD loop holds x (a constant push would slide along the frictionless
    wall): the wall pushes back so that the statics balance, the F/T sensor
    sees Fy > 0 and the penetration is F / k_wall."""
    plant = vertical_plant
    x_mid, wall_y = _experiment(config_dir)
    q = plant.kinematics.inverse((x_mid, wall_y - 0.0005))
    plant.set_state((q[0], q[2]), (0.0, 0.0))
    for _ in range(3000):
        x, vx = plant.tip()[0], plant.tip_velocity()[0]
        plant.set_motor_commands(_press(plant, 2.0, 200.0 * (x_mid - x) - 2.0 * vx).tolist(), [True] * 4)
        plant.step(0.001)
    wrench = plant.contact_wrench()
    normal = plant.contact_normal_force()
    # Near rest: the smoothed Coulomb friction (tanh over 0.05 rad/s) lets it creep
    # at ~1 mrad/s towards the PD's equilibrium instead of sticking.
    assert np.max(np.abs(plant.joint_velocities())) < 3e-3
    # Statics at the final pose: A^T c + b(gravity) = J_E^T (0, F_n).
    q = plant.joint_angles()
    terms = plant.dynamics.evaluate(q[0], q[2], 0.0, 0.0, FiveBarTerms())
    kin = plant.kinematics
    rhs = kin.closure_jacobian(q)[[0, 2, 3, 4]].T @ plant.applied_torques() + np.array([terms.b1, terms.b3])
    col = kin.forward_jacobian(q).T @ np.array([0.0, 1.0])
    expected = float(col @ rhs / (col @ col))
    assert np.max(np.abs(rhs - col * expected)) < 2e-3 * np.max(np.abs(rhs))
    assert normal == pytest.approx(expected, rel=2e-3)
    assert 2.0 < normal < 3.5
    assert wrench[1] == pytest.approx(normal) and wrench[0] == 0.0 and wrench[2] == 0.0
    tip = plant.tip()
    assert tip[1] - plant.wall.wall_y == pytest.approx(normal / plant.wall.stiffness, rel=0.05)
    assert wrench[5] == pytest.approx((tip[0] - plant.wall.origin[0]) * normal)
    hw = load_params(config_dir / "hardware.yaml")
    fy = np.mean([plant.ft_sample()[0][1] for _ in range(200)]) / hw["ft.counts_per_force"]
    assert fy == pytest.approx(normal + plant.ft.bias[1], abs=0.01)


def test_rates_match_the_motion_in_contact(vertical_plant: FingerPlant, config_dir: Path) -> None:
    """Pressing on the wall with constant torques, the integrated rates must be
    the rates of change of the angles (a stiff friction or mesh mode beyond the
    RK4 stability bound shows as a mismatch here)."""
    plant = vertical_plant
    x_mid, wall_y = _experiment(config_dir)
    q = plant.kinematics.inverse((x_mid, wall_y - 0.0005))
    plant.set_state((q[0], q[2]), (0.0, 0.0))
    plant.set_motor_commands(_press(plant, 2.0).tolist(), [True] * 4)
    for _ in range(300):
        plant.step(0.001)
    dt = 0.0005  # one internal step
    for _ in range(4):
        before, rates = plant.joint_angles(), plant.joint_velocities()
        plant.step(dt)
        after, rates_after = plant.joint_angles(), plant.joint_velocities()
        np.testing.assert_allclose((after - before) / dt, 0.5 * (rates + rates_after), rtol=0.05, atol=2e-4)
    assert plant.contact_normal_force() > 1.0


def test_external_force_moves_the_tip(plant: FingerPlant) -> None:
    y0 = plant.tip()[1]
    e0 = plant.energy()
    plant.set_motor_commands([0.0] * 4, [True] * 4)  # enabled, zero torque: no brake
    plant.set_external_force((0.0, -0.5))
    for _ in range(30):
        plant.step(0.001)
    assert plant.tip()[1] < y0 - 1e-4
    # Passive: the stored energy grew by no more than the work the force did on the tip.
    work = -0.5 * (plant.tip()[1] - y0)
    assert work > 0.0
    assert plant.energy() - e0 <= work + 1e-9


def test_fault_locked_actuator_holds_its_joint(plant: FingerPlant) -> None:
    plant.lock_actuator(0)
    assert plant.faults().locked == (True, False, False, False)
    plant.set_motor_commands([0.05, 0.0, 0.0, 0.0], [True] * 4)
    start = plant.joint_angles()[0]
    for _ in range(50):
        plant.step(0.001)
    assert abs(plant.joint_angles()[0] - start) < plant.actuators.params.backlash[0]
    assert plant.rotor_modes()[0] is RotorMode.LOCKED
    assert plant.drive_torques()[0] == 0.0
    plant.lock_actuator(0, False)
    for _ in range(20):
        plant.step(0.001)
    assert plant.drive_torques()[0] > 0.02


def test_fault_weak_actuator_scales_the_drive(plant: FingerPlant) -> None:
    plant.weaken_actuator(1, 0.5)
    plant.set_motor_commands([0.0, 0.22, 0.0, 0.0], [False, True, False, False])
    for _ in range(30):
        plant.step(0.001)
    db = plant.actuators.params.dead_band[1]
    assert plant.drive_torques()[1] == pytest.approx(0.5 * (0.22 - db), rel=1e-3)
    with pytest.raises(SimConfigError):
        plant.weaken_actuator(1, 1.5)
    plant.clear_faults()
    assert plant.faults().weak_factor == (1.0,) * 4


def test_fault_pots_and_ft(plant: FingerPlant) -> None:
    plant.set_pot_open_wire(2, 0)
    plant.set_pot_noise_burst(3, 300.0)
    plant.set_ft_saturation(True)
    readings = [plant.pot_counts() for _ in range(200)]
    assert all(r[2] == 0 for r in readings)
    assert np.std([r[3] for r in readings]) > 100.0
    assert plant.ft_sample()[1]
    faults = plant.faults()
    assert faults.pot_open_wire[2] == 0 and faults.pot_noise_burst[3] == 300.0 and faults.ft_saturation
    plant.clear_faults()
    assert plant.pot_counts()[2] > 0
    assert not plant.ft_sample()[1]
    with pytest.raises(SimConfigError):
        plant.set_pot_open_wire(4, 0)


def test_set_state_and_singularity(plant: FingerPlant, config_dir: Path) -> None:
    x_mid, wall_y = _experiment(config_dir)
    q = plant.kinematics.inverse((x_mid + 0.01, wall_y - 0.01))
    plant.set_state((q[0], q[2]), (0.1, -0.1))
    np.testing.assert_allclose(plant.joint_angles(), q, atol=1e-12)
    np.testing.assert_allclose(plant.joint_velocities()[[0, 2]], [0.1, -0.1])
    with pytest.raises(PlantSingularityError):
        plant.set_state((0.0, 0.0), (0.0, 0.0))
    for bad in (math.inf, math.nan):
        with pytest.raises(PlantSingularityError):
            plant.dynamics.closure(bad, q[2])


@pytest.mark.parametrize("droop", [0.0, None])
def test_unactuated_plant_is_passive_and_stops_keep_it_regular(config_dir: Path, droop: float | None) -> None:
    """Motors enabled at zero torque (no brake): under gravity the finger falls
    onto the wall and slides along it into a joint stop. Friction, gear losses,
    wall damping, the motors' speed droop: its energy must never grow; the
    stops keep it regular and the loop stays closed to round-off. With the
    configured droop the fall is slow (the droop is a strong damping), so it
    runs longer."""
    params = {**load_params(_files(config_dir), node_name="sim"), "gravity": [0.0, 9.81, 0.0]}
    if droop is not None:
        params["actuator_model.speed_droop"] = [droop] * 4
    plant = FingerPlant(params)
    plant.set_motor_commands([0.0] * 4, [True] * 4)
    energies = [plant.energy()]
    touched = False
    for _ in range(1000 if droop == 0.0 else 6000):
        plant.step(0.001)
        energies.append(plant.energy())
        touched = touched or plant.contact_normal_force() > 0.0
    increases = np.diff(energies)
    assert touched
    assert increases.max() < 1e-9  # [J], against a drop of ~1e-3 J
    assert energies[0] - energies[-1] > 5e-4
    q = plant.joint_angles()
    assert plant.kinematics.condition_number(q) < 200.0
    assert plant.kinematics.closure_residual(q) < 1e-15
