"""Stability validation of a requested tip stiffness (issue 10), for the controller's parameters.

Realisable (eq 34 of seed 000 within the joint-stiffness bounds, checked by
:meth:`finger_control.controller_settings.ControllerSettings.check_stiffness`)
is not enough: the sampled loop around the plant's inertia, its damping and
one cycle of delay must also decay. :class:`StiffnessGuard` runs
:func:`finger_control.stability.check_stiffness` for the settings' scheme at
the poses the task rests at (free space) and, when the worst is unstable,
:func:`finger_control.stability.nearest_stable_stiffness` for the reason.

The plant model it validates against (:class:`finger_control.stability.PlantModel`)
comes from a folder of params files (the controller's ``stability.plant_config``;
empty: the project's config/): from ``sim.yaml`` (node ``sim``) ``links.mass``,
``links.com_x``, ``links.com_y``, ``links.inertia`` [kg, m, kg*m^2],
``friction.viscous`` [N*m*s/rad], ``actuator_model.rotor_inertia`` [kg*m^2,
motor side], ``rotor_viscous``, ``speed_droop``, ``gear_damping``
[N*m*s/rad], ``time_constant`` [s], ``gear_stiffness`` [N*m/rad]; from
``hardware.yaml`` ``actuators.gear_ratio``. ``stability.without_droop``
replaces the droop by 0 (a plant whose motors have no speed droop).
The loop's rate is the controller's ``control_rate`` [Hz], its joint damping
and velocity filter those of the settings, the margin ``stability.min_decay_rate``
[1/s]. Pure: no rclpy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from finger_control.controller_settings import ControllerSettings, StiffnessCheck
from finger_control.errors import FingerKinematicsError, StiffnessInfeasibleError
from finger_control.kinematics import FiveBar
from finger_control.stability import (
    DEFAULT_MIN_DECAY_RATE,
    LoopModel,
    PlantModel,
    StabilityError,
    StabilityResult,
    SynthesisBounds,
    check_stiffness,
    nearest_stable_stiffness,
    worst,
)
from finger_control.stiffness_ramp import Stiffness2
from finger_control.three_actuators import ACTUATOR_JOINTS, remaining_actuators, synthesize_three

#: Task poses at which stability is checked (start, middle, end of the slide).
STABILITY_SAMPLES = 3


@dataclass(frozen=True)
class StiffnessGuard:
    """Rejects stiffnesses whose closed loop is unstable.

    Attributes:
        finger: the kinematics.
        plant: the plant model validated against.
        rate: control rate [Hz].
        min_decay_rate: every mode must decay at least this fast [1/s].
    """

    finger: FiveBar
    plant: PlantModel
    rate: float = 1000.0
    min_decay_rate: float = DEFAULT_MIN_DECAY_RATE

    @classmethod
    def from_config(
        cls,
        finger: FiveBar,
        config_dir: str | Path | None = None,
        *,
        without_droop: bool = False,
        rate: float = 1000.0,
        min_decay_rate: float = DEFAULT_MIN_DECAY_RATE,
    ) -> StiffnessGuard:
        """The guard for the plant of ``config_dir``'s sim.yaml and hardware.yaml (default: config/).

        Raises:
            StabilityError: a plant parameter is missing or invalid.
            ParamsFileError: a file is missing or malformed.
        """
        plant = PlantModel.from_config(config_dir or None)
        if without_droop:
            plant = plant.without_droop()
        return cls(finger, plant, rate, min_decay_rate)

    def loop(self, settings: ControllerSettings, out: int | None = None) -> LoopModel:
        """The loop model of ``settings`` (damping, velocity filter) on this plant.

        With an actuator ``out`` its joint is passive: no damping there (the
        three-actuator law commands nothing on it).
        """
        damping = settings.damping
        if out is not None:
            remaining_actuators(out)  # ValueError for a bad index
            damping = tuple(0.0 if i == out else d for i, d in enumerate(damping))  # type: ignore[assignment]
        return LoopModel(
            self.finger,
            self.plant,
            rate=self.rate,
            damping=damping,
            velocity_cutoff=settings.velocity_cutoff,
            min_decay_rate=self.min_decay_rate,
        )

    def poses(self, settings: ControllerSettings) -> list[np.ndarray]:
        """Joint angles (5,) [rad] of the task's rest points (start, middle, end of the slide).

        Raises:
            FingerKinematicsError: a point is unreachable or singular.
        """
        return [np.asarray(self.finger.inverse(p), dtype=float)
                for p in settings.task.contact_points(STABILITY_SAMPLES)]

    def worst(
        self, settings: ControllerSettings, K: np.ndarray, poses: Sequence[np.ndarray], out: int | None = None
    ) -> StabilityResult:
        """The least stable loop over ``poses`` for the tip stiffness ``K`` (2, 2) [N/m].

        With an actuator ``out``: the three-actuator law's loop (eq 34 on three,
        :func:`finger_control.three_actuators.synthesize_three`, its nearest
        realisable joint stiffnesses when K is not realisable; the joint out
        passive, no stiffness, no damping), whatever the scheme.

        Raises:
            StiffnessInfeasibleError: joint-based and K is not realisable at a pose
                (four actuators).
        """
        model = self.loop(settings, out)
        if out is not None:
            results = []
            for q in poses:
                G = self.finger.actuated_jacobian(q)
                H = self.finger.actuated_hessian(q)
                syn = synthesize_three(G, H, K, np.zeros(4), out, settings.k_min, settings.k_max)
                results.append(model.check_joint_stiffness(q, np.array(syn.k)))
            return worst(results)
        bounds = SynthesisBounds(settings.weights, settings.k_min, settings.k_max)
        scheme = settings.scheme.value
        return worst(check_stiffness(model, q, K, scheme, bounds=bounds) for q in poses)

    def check(
        self, settings: ControllerSettings, stiffness: Stiffness2 | None = None, out: int | None = None
    ) -> StiffnessCheck:
        """Is the closed loop with ``stiffness`` (default: the settings') stable along the task?

        Args:
            settings: the candidate settings.
            stiffness: the K to check [N/m], default ``settings.stiffness``.
            out: the actuator left out (0..3), or None: the loop of the three left (see :meth:`worst`).

        Returns:
            ``ok``; when not, the nearest stable K (the request scaled down) and the reason.
        """
        k = stiffness if stiffness is not None else settings.stiffness
        K = np.array([[k.xx, k.xy], [k.xy, k.yy]])
        try:
            poses = self.poses(settings)
            result = self.worst(settings, K, poses, out)
        except (FingerKinematicsError, StiffnessInfeasibleError) as err:
            return StiffnessCheck(False, k, f"stability not checkable: {err}")
        if result.stable:
            return StiffnessCheck(True, k, "")
        where = f"{settings.scheme.value} scheme at {self.rate:g} Hz"
        if out is not None:
            where = f"three actuators, joint {ACTUATOR_JOINTS[out]} out, at {self.rate:g} Hz"
        try:
            near = nearest_stable_stiffness(lambda Kc: self.worst(settings, Kc, poses, out), K)
        except (StabilityError, StiffnessInfeasibleError) as err:
            return StiffnessCheck(False, k, f"K {_fmt(k)} N/m: closed loop {result.reason} ({where}); {err}")
        n = near.stiffness
        nearest = Stiffness2(float(n[0, 0]), float(0.5 * (n[0, 1] + n[1, 0])), float(n[1, 1]))
        return StiffnessCheck(
            False,
            nearest,
            f"K {_fmt(k)} N/m: closed loop {result.reason} ({where}, plant {self.describe()}); "
            f"nearest stable {_fmt(nearest)} N/m ({near.scale:.3g} K)",
        )

    def describe(self) -> str:
        """The plant in a few words (for reasons and logs)."""
        droop = self.plant.speed_droop
        return f"speed_droop {list(droop)} N*m*s/rad"

    def with_rate(self, rate: float) -> StiffnessGuard:
        """The same guard at another control rate [Hz]."""
        return replace(self, rate=rate)


def _fmt(k: Stiffness2) -> str:
    return f"[[{k.xx:.6g}, {k.xy:.6g}], [{k.xy:.6g}, {k.yy:.6g}]]"
