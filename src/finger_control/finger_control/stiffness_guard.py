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
For the ``dynamics`` scheme (no stiffness) :meth:`StiffnessGuard.check` checks
the law's joint-space PD gains instead (:func:`dynamics_feedback`): the
feed-forward of the model does not enter the loop linearised at rest.
The loop's rate is the controller's ``control_rate`` [Hz], its joint damping
and velocity filter those of the settings, the margin ``stability.min_decay_rate``
[1/s]. Pure: no rclpy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from finger_control.chain_dynamics import ChainModel, ClosedChainDynamics
from finger_control.controller_settings import ControllerSettings, Scheme, StiffnessCheck
from finger_control.dynamics_settings import DynamicsSettings
from finger_control.errors import FingerKinematicsError, StiffnessInfeasibleError
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar
from finger_control.redundancy import weighted_right_pseudo_inverse
from finger_control.stability import (
    DEFAULT_MIN_DECAY_RATE,
    Feedback,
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


def dynamics_feedback(
    dynamics: DynamicsSettings, A: np.ndarray, G: np.ndarray, load_weights: Sequence[float] | None = None
) -> Feedback:
    """The linear feedback of a ``dynamics`` law about a rest pose (seed 001 eqs 17, 18, 29, 30).

    ``c = -B K (q2 - q2_eq) - B D q2'`` with ``B = (A^T)^+_M`` (eqs 17, 18) or ``(I; 0)``
    (eqs 29, 30), ``K = K_P``, ``D = K_D`` (PD laws) or ``Gb K_P``, ``Gb K_D`` (computed torque).

    Args:
        dynamics: the law and its gains.
        A: d(theta1, theta3, theta4, theta5)/d(theta1, theta3) (4, 2) at the pose.
        G: the reduced mass matrix there (2, 2) [kg*m^2].
        load_weights: M of eq 12 (4); ``None`` is I.
    """
    kp, kd = dynamics.gains()
    K, D = np.diag(kp), np.diag(kd)
    if dynamics.law.computed_torque:
        K, D = G @ K, G @ D
    if dynamics.law.amended:
        B = np.vstack([np.eye(2), np.zeros((2, 2))])
    else:
        B = weighted_right_pseudo_inverse(A, None if load_weights is None else np.asarray(load_weights))
    return Feedback(B @ K, B @ D)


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
        if settings.scheme is Scheme.DYNAMICS and out is None:
            # With a drive out the three-actuator joint-based law runs whatever the scheme.
            return self.check_dynamics(settings, k)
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

    def check_dynamics(self, settings: ControllerSettings, stiffness: Stiffness2) -> StiffnessCheck:
        """Is the ``dynamics`` law's linearised loop stable at the task's rest poses?

        Returns:
            ``ok`` with ``stiffness`` unchanged (the scheme has none); when not ok, the reason.
        """
        model = self.loop(settings)
        dyn = ClosedChainDynamics(self.finger, ChainModel(self.plant.links))
        weights = settings.load_weights
        w = None if weights[0] == weights[1] == weights[2] == weights[3] else weights
        try:
            results = []
            for q in self.poses(settings):
                G = dyn.terms_at(q, np.zeros(2)).G
                A = self.finger.closure_jacobian(q)[list(ACTUATED_JOINTS)]
                results.append(model.check(q, dynamics_feedback(settings.dynamics, A, G, w)))
            result = worst(results)
        except FingerKinematicsError as err:
            return StiffnessCheck(False, stiffness, f"stability not checkable: {err}")
        if result.stable:
            return StiffnessCheck(True, stiffness, "")
        d = settings.dynamics
        return StiffnessCheck(
            False,
            stiffness,
            f"dynamics law {d.law.value} (eq {d.law.equation}) with gains {d.gains()}: closed loop "
            f"{result.reason} (at {self.rate:g} Hz, plant {self.describe()}); lower the gains",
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
