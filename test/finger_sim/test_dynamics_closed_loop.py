"""The dynamics scheme on the simulated finger, and the misplaced right base joint of the plant
(``geometry_error.base_offset``, seed 001 section 8.4).

ROS-free: ``finger_sim.closed_loop.ClosedLoop`` (simulator with backlash, friction, drive lag and
speed droop; driver core; the compliance controller with ``scheme: dynamics``) stepped one 1 ms
cycle at a time.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from finger_control.kinematics import FiveBar, FiveBarGeometry
from finger_control.params_file import load_params
from finger_sim.closed_loop import ClosedLoop
from finger_sim.errors import SimConfigError
from finger_sim.plant import FingerPlant
from finger_sim.sim_runner import CONFIG_FILES

CONFIG = Path(__file__).resolve().parents[2] / "config"
GEOMETRY = FiveBarGeometry.from_params_file(CONFIG / "finger.yaml")
NOMINAL = FiveBar(GEOMETRY)
#: 5 % of l1 along x, as seed 001 section 8.4 displaces a drive unit by 5 % of its triangle's side.
OFFSET = 0.05 * GEOMETRY.l1
DISPLACED = FiveBar(replace(GEOMETRY, base3=(GEOMETRY.base3[0] + OFFSET, GEOMETRY.base3[1])))
FREE = {
    "scheme": "dynamics",
    "task.mode": "free_slide",
    "task.hold_y": 0.080,
    "task.duration": 0.4,
    "task.dwell_time": 0.2,
    "task.approach_time": 0.5,
    "task.back_and_forth": True,
}


def plant_params(**changes: Any) -> dict[str, Any]:
    params = load_params([CONFIG / name for name in CONFIG_FILES], node_name="sim")
    params.update(changes)
    return params


def test_zero_base_offset_is_the_old_plant_bit_for_bit() -> None:
    old = FingerPlant(plant_params())
    assert "geometry_error.base_offset" in plant_params()  # the config declares it (default 0)
    without = {k: v for k, v in plant_params().items() if k != "geometry_error.base_offset"}
    zero = FingerPlant(plant_params(**{"geometry_error.base_offset": [0.0, 0.0]}))
    plants = [old, FingerPlant(without), zero]
    for n in range(300):
        tau = [0.3 * math.sin(0.02 * n), -0.2, 0.1 * math.cos(0.03 * n), 0.05]
        for p in plants:
            p.set_motor_commands(tau, [True] * 4)
            p.step(1e-3)
    ref = plants[0]
    counts = [p.pot_counts() for p in plants]  # one draw of each plant's (equally seeded) noise
    for p, c in zip(plants[1:], counts[1:], strict=True):
        np.testing.assert_array_equal(p.joint_angles(), ref.joint_angles())
        np.testing.assert_array_equal(p.joint_velocities(), ref.joint_velocities())
        np.testing.assert_array_equal(p.applied_torques(), ref.applied_torques())
        assert c == counts[0]
    assert np.abs(ref.joint_velocities()).max() > 0.1  # it did move


def test_base_offset_displaces_the_plants_joint_3() -> None:
    plant = FingerPlant(plant_params(**{"geometry_error.base_offset": [OFFSET, -0.001]}))
    bx, by = GEOMETRY.base3
    assert plant.kinematics.geometry.base3 == pytest.approx((bx + OFFSET, by - 0.001), abs=1e-15)
    assert plant.kinematics.closure_residual(plant.joint_angles()) < 1e-12  # its loop closes there
    with pytest.raises(SimConfigError, match="base_offset"):
        FingerPlant(plant_params(**{"geometry_error.base_offset": [0.011, 0.0]}))
    with pytest.raises(SimConfigError, match="base_offset"):
        FingerPlant(plant_params(**{"geometry_error.base_offset": [0.001]}))


def _hold(offset: float, cycles: int = 1500) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """Hold the configured hold point with the amended PD; the true pose and tip at the end."""
    overrides = {**FREE, "task.mode": "hold", "dynamics.law": "amended_pd"}
    with ClosedLoop(
        CONFIG, sim_overrides={"geometry_error.base_offset": [offset, 0.0]}, controller_overrides=overrides
    ) as loop:
        for _ in range(cycles):
            cycle = loop.step()
        st = loop.controller.state
        assert st is not None and st.status.value in ("running", "degraded")
        return np.array(cycle.truth.joint_angles), np.array(cycle.truth.tip), st.tip_desired


def test_offset_moves_the_closed_loop_pose_as_the_displaced_kinematics_says() -> None:
    """The controller holds theta1, theta3 at the nominal targets in both plants; the displaced plant's
    loop closes elsewhere, so its tip is where the displaced kinematics puts it at those angles."""
    q_nom, tip_nom, desired = _hold(0.0)
    q_off, tip_off, desired_off = _hold(OFFSET)
    assert desired == desired_off
    target = NOMINAL.inverse(desired)
    for q in (q_nom, q_off):
        assert abs(q[0] - target[0]) < 3e-3 and abs(q[2] - target[2]) < 3e-3  # q2 held [rad]
    np.testing.assert_allclose(tip_nom, NOMINAL.tip(NOMINAL.forward((q_nom[0], q_nom[2]))), atol=1e-9)
    predicted = DISPLACED.tip(DISPLACED.forward((q_off[0], q_off[2])))
    np.testing.assert_allclose(tip_off, predicted, atol=1e-9)
    shift = predicted - NOMINAL.tip(NOMINAL.forward((q_off[0], q_off[2])))
    assert np.linalg.norm(shift) > 2e-3  # the tip moves by mm for a 3.25 mm base error
    # The two closed-loop tips differ by that kinematic shift, up to the small q2 errors.
    assert np.linalg.norm((tip_off - tip_nom) - shift) < 0.1 * np.linalg.norm(shift)


@pytest.mark.parametrize(("law", "rms_bound"), [("amended_pd", 0.4e-3), ("amended_computed_torque", 0.6e-3)])
def test_dynamics_scheme_tracks_a_free_space_path(law: str, rms_bound: float) -> None:
    """The free slide (32 mm in 0.4 s, peak 150 mm/s), back and forth: the true tip follows the desired
    tip within ``rms_bound`` [m] RMS on the nominal plant, and the error is not the plan's standstill."""
    errors, speeds = [], []
    with ClosedLoop(CONFIG, controller_overrides={**FREE, "dynamics.law": law}) as loop:
        prev = None
        for n in range(2400):
            cycle = loop.step()
            st = loop.controller.state
            if n < 800 or st is None or not cycle.commanding:
                continue
            assert st.status.value == "running", st.message
            d = np.array(st.tip_desired)
            errors.append(np.linalg.norm(np.array(cycle.truth.tip) - d))
            if prev is not None:
                speeds.append(np.linalg.norm(d - prev) / loop.period)
            prev = d
    rms = float(np.sqrt(np.mean(np.square(errors))))
    assert rms < rms_bound, f"{law}: {rms * 1e3:.3f} mm RMS"
    assert max(errors) < 2.5 * rms_bound
    assert max(speeds) > 0.1  # the plan did move (m/s)
