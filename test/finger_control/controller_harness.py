"""Drive the pure controller core against the simulator plant, without ROS.

Shared by test_controller.py, test_wall_experiment_closed_loop.py and
bench/bench_controller.py. Not a test module itself.

* :func:`make_plant`: the plant of config/{finger,hardware,sim}.yaml with
  overrides; the start pose and the wall come from ``experiment.*`` so the
  scenario follows the shared wall experiment.
* :func:`pot_angles`: the four pot readings converted with the calibration of
  config/hardware.yaml (what the driver does), noise included.
* :func:`measure_stiffness`: the realised tip stiffness from small external
  tip forces and the equilibrium displacements they cause (central
  differences in x and y).
* :func:`wall_experiment`: the 30 mm slide against the wall at 3 N.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from finger_control.controller import ComplianceController
from finger_control.controller_settings import ControllerSettings, Scheme
from finger_control.hybrid_task import TaskMode
from finger_control.kinematics import FiveBarGeometry
from finger_control.params_file import load_params

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config"
PLANT_FILES = [CONFIG / "finger.yaml", CONFIG / "hardware.yaml", CONFIG / "sim.yaml"]
CONTROLLER_FILES = [CONFIG / "finger.yaml", CONFIG / "controller.yaml"]
ACT = [0, 2, 3, 4]
#: Control period of these runs [s] (the stack's 1 kHz cycle).
DT = 0.001
#: Smoothing of the pot-difference velocity the driver publishes: a 50 Hz first-order low-pass at DT
#: (config/driver.yaml velocity_cutoff). Used by the ``pots`` sensor only when the controller takes the
#: given velocities (velocity_cutoff 0).
VELOCITY_ALPHA = 1.0 - math.exp(-2.0 * math.pi * 50.0 * DT)

#: The three cases of the paper's comparison (seed 000 section 5, Figs 6-7, section 2).
CASES: dict[str, dict[str, Any]] = {
    "joint_based+correction": {"scheme": Scheme.JOINT_BASED, "preload_correction": True},
    "joint_based, no correction": {"scheme": Scheme.JOINT_BASED, "preload_correction": False},
    "operational (former)": {"scheme": Scheme.OPERATIONAL, "preload_correction": False},
}


def shared_params() -> dict[str, Any]:
    """The ``/**`` parameters of config/finger.yaml (geometry.*, experiment.*)."""
    return load_params(CONFIG / "finger.yaml")


def controller_settings(**changes: Any) -> ControllerSettings:
    """The settings of config/controller.yaml (with experiment.* defaults), changed."""
    settings = ControllerSettings.from_params(load_params(CONTROLLER_FILES, "compliance_controller"))
    return replace(settings, **changes) if changes else settings


def make_plant(
    frictionless: bool = False, wall: bool = True, start: tuple[float, float] | None = None, **overrides: Any
) -> Any:
    """The simulator plant, starting above the slide's start point.

    Args:
        frictionless: no Coulomb friction at the joints, a lossless gear
            (efficiency 1) and no speed droop of the motors (a damping). The
            smoothed friction of the plant vanishes at rest and the droop is
            a damping, so the equilibria are those of the default plant; only
            the creep towards them (seconds under load) is gone.
        wall: put the wall at ``experiment.wall_y``; False moves it out of reach.
        start: initial tip (x, y) [m]; default 10 mm in front of the slide start.
        **overrides: further flat plant parameters.
    """
    from finger_sim.plant import FingerPlant

    shared = shared_params()
    params = load_params(PLANT_FILES, "sim")
    wall_y = float(shared["experiment.wall_y"])
    params["experiment.wall_y"] = wall_y if wall else 10.0  # the plant's wall surface
    if start is None:
        start = (float(shared["experiment.x_start"]), wall_y - 0.010)
    params["initial.tip"] = [float(start[0]), float(start[1])]
    if frictionless:
        params["friction.coulomb"] = [0.0] * 5
        params["actuator_model.efficiency"] = [1.0] * 4
        params["actuator_model.speed_droop"] = [0.0] * 4
    params.update(overrides)
    return FingerPlant(params)


def pot_calibration() -> tuple[np.ndarray, np.ndarray]:
    """(offset [counts], gain [counts/rad]) of the four pots (config/hardware.yaml)."""
    hw = load_params(CONFIG / "hardware.yaml")
    return np.asarray(hw["pots.offset"], dtype=float), np.asarray(hw["pots.gain"], dtype=float)


def pot_angles(plant: Any, calibration: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Pot readings of joints 1, 3, 4, 5 converted to angles [rad] (hardware.yaml calibration)."""
    offset, gain = calibration if calibration is not None else pot_calibration()
    counts = np.asarray(plant.pot_counts(), dtype=float)
    return (counts - offset) / gain


class Loop:
    """Controller and plant stepped together at :data:`DT`.

    Args:
        plant: the plant.
        controller: the core.
        sensor: ``true`` joint angles, or ``pots`` (quantised, noisy readings).
    """

    def __init__(self, plant: Any, controller: ComplianceController, sensor: str = "true") -> None:
        self.plant = plant
        self.controller = controller
        self.sensor = sensor
        self._calibration = pot_calibration()
        self._prev_pots: np.ndarray | None = None
        self._vel = np.zeros(4)

    def _positions(self) -> tuple[np.ndarray, np.ndarray]:
        q = self.plant.joint_angles()
        v = self.plant.joint_velocities()
        if self.sensor == "true":
            return q[ACT], v[ACT]
        pots = pot_angles(self.plant, self._calibration)
        if self.sensor == "pots_truevel":
            return pots, v[ACT]
        if self.sensor == "true_filtvel":
            pots = q[ACT]
        if self._prev_pots is not None:
            # Pot differences through a first-order low-pass (as the driver's velocity_cutoff).
            raw = (pots - self._prev_pots) / DT
            self._vel += VELOCITY_ALPHA * (raw - self._vel)
        self._prev_pots = pots
        return pots, self._vel.copy()

    def step(self, n: int = 1) -> None:
        """Run ``n`` control cycles."""
        plant, ctl = self.plant, self.controller
        for _ in range(n):
            pos, vel = self._positions()
            wrench = plant.contact_wrench()
            tau = ctl.update(pos, vel, (float(wrench[0]), float(wrench[1])), plant.time)
            plant.set_motor_commands(tau, (True, True, True, True))
            plant.step(DT)

    def settle(self, seconds: float, average: float = 0.1) -> np.ndarray:
        """Run ``seconds``; the mean tip position [m] over the last ``average`` seconds."""
        n = round(seconds / DT)
        m = max(1, round(average / DT))
        self.step(n - m)
        tips = np.empty((m, 2))
        for i in range(m):
            self.step()
            tips[i] = self.plant.tip()
        return tips.mean(axis=0)


def measure_stiffness(
    loop: Loop,
    base_force: tuple[float, float] = (0.0, 0.0),
    probe: tuple[float, float] = (2.0, 0.5),
    settle: float = 0.5,
) -> np.ndarray:
    """The tip stiffness [N/m] the closed loop shows at its equilibrium under ``base_force``.

    Small forces ``+-probe[0]`` along x and ``+-probe[1]`` along y [N] are
    added to ``base_force`` in turn; the equilibrium tip displacements give
    the compliance by central differences, its inverse the stiffness.
    """
    fx0, fy0 = base_force
    loop.settle(settle)  # soft start and approach, unloaded
    ramp = round(0.3 / DT)  # then the base load, ramped in over 0.3 s
    for i in range(1, ramp + 1):
        loop.plant.set_external_force((fx0 * i / ramp, fy0 * i / ramp))
        loop.step()
    loop.settle(settle)
    cols = []
    for axis, df in enumerate(probe):
        ends = []
        for sign in (1.0, -1.0):
            f = [fx0, fy0]
            f[axis] += sign * df
            loop.plant.set_external_force(f)
            ends.append(loop.settle(settle))
        cols.append((ends[0] - ends[1]) / (2.0 * df))
    loop.plant.set_external_force((fx0, fy0))
    compliance = np.column_stack(cols)
    return np.asarray(np.linalg.inv(compliance))


def stiffness_error(measured: np.ndarray, desired: np.ndarray) -> float:
    """||measured - desired||_F / ||desired||_F."""
    return float(np.linalg.norm(measured - desired) / np.linalg.norm(desired))


def hold_settings(case: str, point: tuple[float, float], **changes: Any) -> ControllerSettings:
    """Settings of ``case`` holding the tip at ``point`` (no wall task)."""
    base = controller_settings()
    task = replace(base.task, mode=TaskMode.HOLD, hold_x=point[0], hold_y=point[1], approach_time=0.2)
    return replace(base, task=task, **CASES[case], **changes)


class WallRun(NamedTuple):
    """The contact force along the slide of one wall experiment."""

    case: str
    t: np.ndarray  # [s]
    x: np.ndarray  # tip x [m]
    force: np.ndarray  # contact force the tip applies to the wall, +y [N]
    rms_error: float  # [N] against the target
    max_error: float  # [N]
    mean_force: float  # [N]
    x_error_max: float  # largest |x - x_desired| during the slide [m]
    dwell_force: float  # measured contact force, mean over the last 0.3 s of the dwell [N]
    dwell_model_force: float  # the force the springs command then, G^T tau_spring (y) [N]


def wall_experiment(
    case: str,
    sensor: str = "pots",
    speed: float = 0.02,
    approach: float = 0.8,
    dwell: float = 0.7,
    **changes: Any,
) -> WallRun:
    """The paper's hybrid experiment on the plant: slide 30 mm along the wall at ``force.target``.

    The finger starts 10 mm in front of the slide start, approaches in
    ``approach`` s, dwells ``dwell`` s pressing, then slides from
    ``x_start`` to ``x_end`` at the mean ``speed`` [m/s]. The force is
    recorded during the slide only (the paper's Figs 6-7).
    """
    from finger_control.hybrid_task import TaskPhase

    base = controller_settings()
    task = replace(
        base.task,
        mode=TaskMode.WALL_SLIDE,
        speed=speed,
        duration=0.0,
        approach_time=approach,
        dwell_time=dwell,
        back_and_forth=False,
    )
    settings = replace(base, task=task, **CASES[case], **changes)
    geometry = FiveBarGeometry.from_params(shared_params())
    ctl = ComplianceController(geometry, settings)
    plant = make_plant()
    loop = Loop(plant, ctl, sensor)
    total = approach + dwell + task.slide_duration()
    n = math.ceil(total / DT)
    ts, xs, fs, xerr, dwell_f, model = [], [], [], [], [], []
    dwell_end = approach + dwell
    for _ in range(n):
        loop.step()
        st = ctl.state
        if st is not None and st.phase is TaskPhase.DWELL and plant.time > dwell_end - 0.3:
            dwell_f.append(float(plant.contact_wrench()[1]))
            model.append(st.tip_force[1])
        if st is not None and st.phase is TaskPhase.SLIDE:
            ts.append(plant.time)
            xs.append(float(plant.tip()[0]))
            fs.append(float(plant.contact_wrench()[1]))
            xerr.append(abs(float(plant.tip()[0]) - st.tip_desired[0]))
    force = np.asarray(fs)
    err = force - settings.force.target
    return WallRun(
        case,
        np.asarray(ts),
        np.asarray(xs),
        force,
        float(np.sqrt(np.mean(err**2))),
        float(np.max(np.abs(err))),
        float(np.mean(force)),
        float(max(xerr)),
        float(np.mean(dwell_f)),
        float(np.mean(model)),
    )
