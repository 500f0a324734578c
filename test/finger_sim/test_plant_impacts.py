"""Plant: energy-consistent end-stop impacts, and a gear without backlash under droop."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from finger_control.params_file import load_params
from finger_sim.errors import SimConfigError
from finger_sim.plant import FingerPlant


def _params(config_dir: Path, **overrides: Any) -> dict[str, Any]:
    files = [config_dir / n for n in ("finger.yaml", "hardware.yaml", "sim.yaml")]
    params = load_params(files, node_name="sim")
    params.update(overrides)
    return params


def _undamped_impact(
    config_dir: Path, substeps: int, rates: tuple[float, float]
) -> tuple[float, float, bool]:
    """Links flung at ``rates`` [rad/s] (theta1, theta3) into a joint stop with every
    dissipation off (joint friction, stop damping, gear losses, droop, wall) and the
    gears decoupled (a negligible mesh stiffness): only the links and the stops store
    energy. Returns (energy at the start [J], after 1 s [J], a stop was hit)."""
    params = _params(
        config_dir,
        gravity=[0.0, 0.0, 0.0],
        **{
            "friction.viscous": [0.0] * 5, "friction.coulomb": [0.0] * 5,
            "joint_limits.damping": 0.0, "joint_limits.impact_substeps": substeps,
            "actuator_model.speed_droop": [0.0] * 4, "actuator_model.efficiency": [1.0] * 4,
            "actuator_model.rotor_viscous": [0.0] * 4, "actuator_model.gear_damping": [0.0] * 4,
            "actuator_model.gear_stiffness": [1e-6] * 4, "actuator_model.dead_band": [0.0] * 4,
            "wall.stiffness": 0.0, "wall.damping": 0.0,
        },
    )
    plant = FingerPlant(params)
    plant.set_motor_commands([0.0] * 4, [True] * 4)
    q = plant.joint_angles()
    plant.set_state((float(q[0]), float(q[2])), rates)
    e0 = plant.energy()
    limits = plant.dynamics.params
    hit = False
    for _ in range(1000):
        plant.step(0.001)
        q = plant.joint_angles()
        hit = hit or bool(np.any((q < limits.lower_limits) | (q > limits.upper_limits)))
    return e0, plant.energy(), hit


@pytest.mark.parametrize("rates", [(3.0, -3.0), (-4.0, 2.0)])
def test_undamped_end_stop_impact_keeps_its_energy(config_dir: Path, rates: tuple[float, float]) -> None:
    """At the configured 2 kHz with the default refinement near the stops, an undamped
    impact keeps > 99.5 % of its energy over 1 s; the plain 2 kHz step (no refinement)
    loses > 5 % (measured 15-23 %): the test tells the two apart."""
    e0, e1, hit = _undamped_impact(config_dir, substeps=10, rates=rates)
    _, e1_plain, hit_plain = _undamped_impact(config_dir, substeps=1, rates=rates)
    print(f"rates {rates} rad/s: energy kept {e1 / e0:.5f} refined, {e1_plain / e0:.5f} plain 2 kHz")
    assert hit and hit_plain
    assert e0 > 1e-3  # [J] a real impact
    assert abs(e1 / e0 - 1.0) < 5e-3
    assert e1_plain / e0 < 0.95


def test_impact_substeps_must_be_a_positive_integer(config_dir: Path) -> None:
    with pytest.raises(SimConfigError, match="impact_substeps"):
        FingerPlant(_params(config_dir, **{"joint_limits.impact_substeps": 0}))


@pytest.mark.parametrize("backlash", [0.0, 0.002])
def test_gear_passes_torque_with_droop_with_and_without_backlash(config_dir: Path, backlash: float) -> None:
    """Droop on (massless driven rotors): a 0.2 N*m command on actuator 1 reaches joint 1
    through the gear, with the configured backlash and with none at all (that case passed
    no torque: the contact test keyed on the gap's edge, which is 0 without backlash)."""
    plant = FingerPlant(_params(config_dir, **{"actuator_model.backlash": [backlash] * 4}))
    assert plant.actuators.params.speed_droop[0] > 0.0
    plant.set_motor_commands([0.2, 0.0, 0.0, 0.0], [True] * 4)
    q0 = plant.joint_angles()
    for _ in range(20):
        plant.step(0.001)
    torques = plant.applied_torques()
    assert torques[0] > 0.05  # [N*m] the drive's torque (after lag, droop) reaches the joint
    assert plant.joint_angles()[0] - q0[0] > 1e-4  # [rad] and moves it
    assert np.all(np.isfinite(torques))
