"""Settings of the compliance controller, validated as a whole.

One frozen dataclass holds everything the controller core needs; the ROS
node's parameters map one to one onto its fields (:data:`PARAMETERS` names
them, with units and ranges, so the node's descriptors and this module never
disagree). A candidate is built from the current settings plus the changed
parameters and either constructs (it is valid as a whole) or raises
:class:`ControllerConfigError` with the reason; building one has no side
effect, which is what the node's on-set callback needs.

Whether a stiffness is *realisable* depends on the pose, so it is checked by
:meth:`ControllerSettings.check_stiffness` against the kinematics, at the
current pose and along the active trajectory (the paper's wall slide,
seed 000 section 5). The tip stiffnesses bounded joint springs realise at one
pose form a convex set (see :mod:`finger_control.stiffness_ramp`), so the
nearest value realisable at *every* checked pose is found by alternating
projections: project on the set of the first pose that fails, re-check,
repeat.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from enum import Enum, StrEnum
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from finger_control.dynamics_laws import DynamicsLaw
from finger_control.dynamics_settings import DynamicsConfigError, DynamicsSettings
from finger_control.errors import FingerControlError, FingerKinematicsError, StiffnessInfeasibleError
from finger_control.estimation import EstimationSettings
from finger_control.hybrid_task import ForceSettings, TaskConfigError, TaskMode, TaskSettings
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar
from finger_control.stiffness import synthesize_joint_stiffness
from finger_control.stiffness_ramp import Stiffness2
from finger_control.three_actuators import ACTUATOR_JOINTS, remaining_actuators, synthesize_three

Quad = tuple[float, float, float, float]
#: The paper's wall-experiment stiffness, diag(5000, 500) N/m (seed 000 section 5).
DEFAULT_STIFFNESS = Stiffness2(5000.0, 0.0, 500.0)
#: Choices of ControllerSettings.stiffness_pose.
STIFFNESS_POSES = ("planned", "measured")


class ControllerConfigError(FingerControlError, ValueError):
    """A controller setting, or the settings as a whole, are invalid."""


class Scheme(StrEnum):
    """How the tip stiffness is produced.

    ``joint_based``: the paper's proposal, four independent joint springs
    (eqs 34-40). ``operational``: the former scheme of section 2, the tip
    stiffness mapped to the two base joints through the Jacobian (eqs 1-3),
    joints 4 and 5 idle. ``dynamics``: no stiffness design; model-based
    tracking of the task's tip trajectory for free space, the closed-chain
    inverse dynamics (seed 001 eq 12) with the law of ``dynamics.law`` (eqs
    17, 18, 29, 30; :mod:`finger_control.dynamics_laws`).
    """

    JOINT_BASED = "joint_based"
    OPERATIONAL = "operational"
    DYNAMICS = "dynamics"


def _quad(value: Any, name: str) -> Quad:
    try:
        items = [float(v) for v in value]
    except (TypeError, ValueError) as err:
        raise ControllerConfigError(f"{name} must be four numbers, got {value!r}") from err
    if len(items) != 4 or not all(math.isfinite(v) for v in items):
        raise ControllerConfigError(f"{name} must be four finite numbers, got {value!r}")
    return (items[0], items[1], items[2], items[3])


def _num(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise ControllerConfigError(f"{name} must be a finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class ControllerSettings:
    """Everything the compliance controller core is configured with.

    Attributes:
        stiffness: desired tip stiffness (k_xx, k_xy, k_yy) [N/m], base frame;
            symmetric positive definite (eq 32).
        ramp_time: time over which stiffness, force target, scheme and gain
            changes are blended [s], > 0.
        scheme: ``joint_based`` or ``operational``.
        preload_correction: include the ``T_phi . H`` term of eq 34 with the
            torques actually applied (joint_based only; Figs 6/7).
        weights: diagonal of W in eq 40, joints 1, 3, 4, 5, > 0.
        k_min: lower bound of each joint stiffness [N*m/rad], >= 0.
        k_max: upper bound of each joint stiffness [N*m/rad], > k_min.
        damping: joint damping, joints 1, 3, 4, 5 [N*m*s/rad], >= 0.
        torque_limit: torque bound per actuator, joints 1, 3, 4, 5 [N*m], > 0.
        deadband_compensation: the drives' command dead zone to pre-compensate,
            joints 1, 3, 4, 5 [N*m], >= 0 (an ultrasonic motor ignores commands
            below it and subtracts it from larger ones).
        prestress: least magnitude of every actuator's total torque (spring,
            damping and an internal, tip-force-free torque added to hold it),
            in the joint_based scheme; the dynamics scheme uses it as eq 18's
            null-space ``c0`` instead (the smallest prestress of that size with
            a sign pattern fixed when the law starts, not a bound on its total
            torques); seed 001 eq 14 on the total, bound
            ``max(deadband_compensation_i, prestress)``, on the side of each
            joint's load (its spring torque), hysteresis inside the band
            (:meth:`finger_control.dead_zone.DeadZoneGuard.hold`) [N*m], >= 0;
            keeps each gear on the flank its load presses and each drive out of
            its dead zone; 0: no internal torque at all.
        load_weights: ``load_distribution.weights``, the weighting M of the
            drives' load, joints 1, 3, 4, 5, > 0 (seed 001 section 7.2, eq 12;
            joint_based only; :mod:`finger_control.load_distribution`): a
            heavier drive carries less of the tip load; all equal (default)
            keeps the springs' own torques.
        velocity_cutoff: 0 uses the joint velocities given to ``update``; > 0
            differentiates the fused pose instead, through a first-order
            low-pass at this cutoff [Hz] (a 50 Hz filter lags the 5000 N/m
            tip mode at ~110 Hz by 65 degrees and turns the damping into an
            instability; >= 300 Hz keeps it).
        stiffness_pose: where the joint stiffnesses are synthesised:
            ``planned`` (the equilibrium the task plans: the desired tip, on
            the wall surface while pressing) or ``measured`` (the estimated
            pose; under load its pose dependence adds ``G^T diag(e) dk/du`` to
            the realised stiffness).
        task: the fingertip trajectory.
        force: the force along y and its optional correction.
        estimation: tolerances of the pot fusion.
        check_samples: poses along the slide at which a stiffness is checked
            for realisability, >= 2.
        dynamics: law and gains of the ``dynamics`` scheme
            (:class:`finger_control.dynamics_settings.DynamicsSettings`).

    Raises:
        ControllerConfigError: a value is out of range or the stiffness is not
            finite, symmetric positive definite.
    """

    stiffness: Stiffness2 = DEFAULT_STIFFNESS
    ramp_time: float = 0.5
    scheme: Scheme = Scheme.JOINT_BASED
    preload_correction: bool = True
    weights: Quad = (1.0, 1.0, 1.0, 1.0)
    k_min: float = 0.1
    k_max: float = 100.0
    damping: Quad = (0.03, 0.03, 0.03, 0.03)
    torque_limit: Quad = (1.4, 1.4, 0.9, 0.9)
    deadband_compensation: Quad = (0.0, 0.0, 0.0, 0.0)
    prestress: float = 0.0
    load_weights: Quad = (1.0, 1.0, 1.0, 1.0)
    velocity_cutoff: float = 0.0
    stiffness_pose: str = "planned"
    task: TaskSettings = field(default_factory=TaskSettings)
    force: ForceSettings = field(default_factory=ForceSettings)
    estimation: EstimationSettings = field(default_factory=EstimationSettings)
    check_samples: int = 7
    dynamics: DynamicsSettings = field(default_factory=DynamicsSettings)

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "scheme", Scheme(self.scheme))
        except ValueError as err:
            raise ControllerConfigError(
                f"scheme must be one of {[s.value for s in Scheme]}, got {self.scheme!r}"
            ) from err
        k = Stiffness2(
            *(
                _num(v, f"stiffness.{n}")
                for v, n in zip(self.stiffness, ("k_xx", "k_xy", "k_yy"), strict=True)
            )
        )
        object.__setattr__(self, "stiffness", k)
        if not k.is_positive_definite():
            raise ControllerConfigError(
                f"stiffness K = [[{k.xx:g}, {k.xy:g}], [{k.xy:g}, {k.yy:g}]] N/m is not positive definite "
                f"(smallest eigenvalue {k.min_eigenvalue():.6g} N/m); nearest positive definite: "
                f"{_fmt(_nearest_pd(k))} N/m"
            )
        ramp = _num(self.ramp_time, "stiffness.ramp_time")
        if ramp <= 0.0:
            raise ControllerConfigError(
                f"stiffness.ramp_time must be > 0 s (a change is never a step), got {ramp}"
            )
        object.__setattr__(self, "ramp_time", ramp)
        if not isinstance(self.preload_correction, bool):
            raise ControllerConfigError(f"preload_correction must be a bool, got {self.preload_correction!r}")
        w = _quad(self.weights, "weights")
        if min(w) <= 0.0:
            raise ControllerConfigError(f"weights must be positive, got {list(w)}")
        object.__setattr__(self, "weights", w)
        lo, hi = _num(self.k_min, "k_min"), _num(self.k_max, "k_max")
        if lo < 0.0 or hi <= lo:
            raise ControllerConfigError(f"need 0 <= k_min < k_max [N*m/rad], got k_min={lo}, k_max={hi}")
        object.__setattr__(self, "k_min", lo)
        object.__setattr__(self, "k_max", hi)
        d = _quad(self.damping, "damping")
        if min(d) < 0.0:
            raise ControllerConfigError(f"damping must be >= 0 N*m*s/rad, got {list(d)}")
        object.__setattr__(self, "damping", d)
        lim = _quad(self.torque_limit, "torque_limit")
        if min(lim) <= 0.0:
            raise ControllerConfigError(f"torque_limit must be > 0 N*m, got {list(lim)}")
        object.__setattr__(self, "torque_limit", lim)
        db = _quad(self.deadband_compensation, "deadband_compensation")
        if min(db) < 0.0:
            raise ControllerConfigError(f"deadband_compensation must be >= 0 N*m, got {list(db)}")
        object.__setattr__(self, "deadband_compensation", db)
        pre = _num(self.prestress, "prestress")
        if pre < 0.0 or pre >= min(lim):
            raise ControllerConfigError(f"prestress must be in [0, min(torque_limit)) N*m, got {pre}")
        object.__setattr__(self, "prestress", pre)
        lw = _quad(self.load_weights, "load_distribution.weights")
        if min(lw) <= 0.0:
            raise ControllerConfigError(f"load_distribution.weights must be positive, got {list(lw)}")
        object.__setattr__(self, "load_weights", lw)
        cut = _num(self.velocity_cutoff, "velocity_cutoff")
        if cut < 0.0:
            raise ControllerConfigError(
                f"velocity_cutoff must be >= 0 Hz (0: use the given velocities), got {cut}"
            )
        object.__setattr__(self, "velocity_cutoff", cut)
        if self.stiffness_pose not in STIFFNESS_POSES:
            raise ControllerConfigError(
                f"stiffness_pose must be one of {list(STIFFNESS_POSES)}, got {self.stiffness_pose!r}"
            )
        for name, kind in (
            ("task", TaskSettings),
            ("force", ForceSettings),
            ("estimation", EstimationSettings),
            ("dynamics", DynamicsSettings),
        ):
            if not isinstance(getattr(self, name), kind):
                raise ControllerConfigError(f"{name} must be a {kind.__name__}, got {getattr(self, name)!r}")
        if (
            isinstance(self.check_samples, bool)
            or int(self.check_samples) != self.check_samples
            or self.check_samples < 2
        ):
            raise ControllerConfigError(f"check_samples must be an integer >= 2, got {self.check_samples!r}")
        object.__setattr__(self, "check_samples", int(self.check_samples))

    # ------------------------------------------------------------ conversion
    def stiffness_matrix(self) -> np.ndarray:
        """The desired K as a (2, 2) array [N/m]."""
        k = self.stiffness
        return np.array([[k.xx, k.xy], [k.xy, k.yy]])

    def to_params(self) -> dict[str, Any]:
        """The flat parameter names of :data:`PARAMETERS` and their values."""
        out: dict[str, Any] = {
            "scheme": self.scheme.value,
            "preload_correction": self.preload_correction,
            "stiffness.k_xx": self.stiffness.xx,
            "stiffness.k_xy": self.stiffness.xy,
            "stiffness.k_yy": self.stiffness.yy,
            "stiffness.ramp_time": self.ramp_time,
            "weights": list(self.weights),
            "k_min": self.k_min,
            "k_max": self.k_max,
            "damping": list(self.damping),
            "torque_limit": list(self.torque_limit),
            "deadband_compensation": list(self.deadband_compensation),
            "prestress": self.prestress,
            "load_distribution.weights": list(self.load_weights),
            "velocity_cutoff": self.velocity_cutoff,
            "stiffness_pose": self.stiffness_pose,
            "check_samples": self.check_samples,
            "estimation.residual_threshold": self.estimation.residual_threshold,
            **self.dynamics.to_params(),
        }
        for f in fields(TaskSettings):
            value = getattr(self.task, f.name)
            out[f"task.{f.name}"] = value.value if isinstance(value, Enum) else value
        for f in fields(ForceSettings):
            out[f"force.{f.name}"] = getattr(self.force, f.name)
        return out

    @classmethod
    def from_params(
        cls, params: Mapping[str, Any], base: ControllerSettings | None = None
    ) -> ControllerSettings:
        """Settings from flat parameter names (those of :data:`PARAMETERS`).

        Names missing from ``params`` keep their value in ``base``; without a
        ``base`` they default to the shared ``experiment.*`` values when
        ``params`` has them (``config/finger.yaml``), else to the dataclass
        defaults. Other names are ignored.

        Raises:
            ControllerConfigError: a value is invalid or the whole is.
        """
        if base is None:
            base = cls()
            merged = {**base.to_params(), **_from_experiment(params)}
        else:
            merged = base.to_params()
        merged.update({k: v for k, v in params.items() if k in merged})
        try:
            task = TaskSettings(**{f.name: merged[f"task.{f.name}"] for f in fields(TaskSettings)})
            force = ForceSettings(**{f.name: merged[f"force.{f.name}"] for f in fields(ForceSettings)})
            estimation = replace(
                base.estimation,
                residual_threshold=_num(
                    merged["estimation.residual_threshold"], "estimation.residual_threshold"
                ),
            )
            dynamics = DynamicsSettings.from_merged(merged)
        except (TaskConfigError, DynamicsConfigError, ValueError, TypeError) as err:
            raise ControllerConfigError(str(err)) from err
        return cls(
            stiffness=Stiffness2(
                _num(merged["stiffness.k_xx"], "stiffness.k_xx"),
                _num(merged["stiffness.k_xy"], "stiffness.k_xy"),
                _num(merged["stiffness.k_yy"], "stiffness.k_yy"),
            ),
            ramp_time=merged["stiffness.ramp_time"],
            scheme=merged["scheme"],
            preload_correction=merged["preload_correction"],
            weights=merged["weights"],
            k_min=merged["k_min"],
            k_max=merged["k_max"],
            damping=merged["damping"],
            torque_limit=merged["torque_limit"],
            deadband_compensation=merged["deadband_compensation"],
            prestress=merged["prestress"],
            load_weights=merged["load_distribution.weights"],
            velocity_cutoff=merged["velocity_cutoff"],
            stiffness_pose=merged["stiffness_pose"],
            task=task,
            force=force,
            estimation=estimation,
            check_samples=merged["check_samples"],
            dynamics=dynamics,
        )

    # -------------------------------------------------------- realisability
    def check_stiffness(
        self,
        finger: FiveBar,
        stiffness: Stiffness2 | None = None,
        *,
        q_current: ArrayLike | None = None,
        tau_current: ArrayLike | None = None,
        q_target: ArrayLike | None = None,
        anchor: Stiffness2 | None = None,
        out: int | None = None,
    ) -> StiffnessCheck:
        """Is ``stiffness`` realisable at the current pose and along the active task?

        For the ``operational`` scheme every symmetric positive definite K
        maps through the Jacobian (eq 1), so only the matrix itself is
        checked (``dynamics`` designs no stiffness: likewise). For ``joint_based``
        the joint stiffnesses of eq 34 must lie
        in ``[k_min, k_max]``: at the current pose with the torques applied
        now (when given), and at every pose the task rests at (the wall
        slide's contact points from ``x_start`` to ``x_end``, the desired tip
        ``F_target / K_yy`` inside the wall, with the torques the springs
        then apply; or the hold point, unloaded).

        With an actuator ``out`` (whatever the scheme: the controller then runs
        :mod:`finger_control.three_actuator_law`) the three left must realise K
        exactly, eq 34 on three (:func:`finger_control.three_actuators.synthesize_three`:
        the unique joint stiffnesses, each in ``[k_min, k_max]``); when they do
        not, the nearest achievable K is the one the bounded fit on three
        realises (what the three-actuator law would command), moved along the
        poses like the four-actuator one.

        Args:
            finger: the kinematics.
            stiffness: the candidate K [N/m]; ``None`` checks ``self.stiffness``.
            q_current: the present pose (5,) [rad], if known.
            tau_current: the torques applied at it (4,) [N*m], if known.
            q_target: the present joint targets (5,) [rad], if known (with
                ``tau_current`` unknown, the spring torques at ``q_current``
                follow from it).
            anchor: a K known to be realisable (the one in force); the
                nearest value is moved towards it until it passes this check.
            out: the actuator left out (0..3, actuator order), or None (all four).

        Returns:
            ``ok`` and, when not ok, the nearest achievable K and the reason.
        """
        k = stiffness if stiffness is not None else self.stiffness
        if not k.is_finite():
            return StiffnessCheck(
                False, self.stiffness, f"K {_fmt(k)} N/m is not finite; keeping {_fmt(self.stiffness)}"
            )
        if not k.is_positive_definite():
            near = _nearest_pd(k)
            return StiffnessCheck(
                False,
                near,
                f"K {_fmt(k)} N/m is not positive definite "
                f"(smallest eigenvalue {k.min_eigenvalue():.6g} N/m); nearest achievable {_fmt(near)} N/m",
            )
        if out is not None:
            remaining_actuators(out)  # ValueError for a bad index
        if self.scheme is not Scheme.JOINT_BASED and out is None:
            return StiffnessCheck(True, k, "")
        poses = self._check_poses(finger, q_current, tau_current, q_target)
        if isinstance(poses, str):
            return StiffnessCheck(False, k, poses)
        failure = self._first_failure(poses, k, out)
        if failure is None:
            return StiffnessCheck(True, k, "")
        on_three = (
            "" if out is None else f" with the actuator of joint {ACTUATOR_JOINTS[out]} out (three left)"
        )
        reason = (
            f"K {_fmt(k)} N/m needs a joint stiffness outside [{self.k_min:g}, {self.k_max:g}] N*m/rad"
            f"{on_three} at {failure[0]}"
        )
        candidate = failure[1]
        for _ in range(8):  # alternating projections on the (convex) realisable sets of the poses
            failure = self._first_failure(poses, candidate, out)
            if failure is None:
                break
            candidate = failure[1]
        if failure is not None and anchor is not None:
            # Projections land on the boundary; step towards a realisable anchor until inside.
            for eps in (0.01, 0.03, 0.1, 0.3, 1.0):
                trial = candidate.lerp(anchor, eps)
                if trial.is_positive_definite() and self._first_failure(poses, trial, out) is None:
                    candidate, failure = trial, None
                    break
        word = "nearest achievable" if failure is None else "nearest achievable (approximately)"
        return StiffnessCheck(False, candidate, f"{reason}; {word} {_fmt(candidate)} N/m")

    def _check_poses(
        self,
        finger: FiveBar,
        q_current: ArrayLike | None,
        tau_current: ArrayLike | None,
        q_target: ArrayLike | None,
    ) -> list[_CheckPose] | str:
        poses: list[_CheckPose] = []
        if q_current is not None:
            q = np.asarray(q_current, dtype=float)
            tau = None if tau_current is None else np.asarray(tau_current, dtype=float)
            err = None
            if tau is None and q_target is not None:
                qt = np.asarray(q_target, dtype=float)
                err = np.array([_wrap(float(qt[j] - q[j])) for j in ACTUATED_JOINTS])
            try:
                poses.append(
                    _CheckPose(
                        "the current pose", finger.actuated_jacobian(q), finger.actuated_hessian(q), tau, err
                    )
                )
            except FingerKinematicsError as exc:
                return f"the current pose is singular: {exc}"
        task = self.task
        dy = self.force.target / self.stiffness.yy if task.presses() else 0.0
        for x, y in task.contact_points(self.check_samples):
            try:
                q = finger.inverse((x, y))
                err = None
                if task.presses():
                    qd = finger.inverse((x, y + dy))
                    err = np.array([_wrap(float(qd[j] - q[j])) for j in ACTUATED_JOINTS])
                poses.append(
                    _CheckPose(
                        f"the task pose ({x * 1e3:.1f}, {y * 1e3:.1f}) mm",
                        finger.actuated_jacobian(q),
                        finger.actuated_hessian(q),
                        None,
                        err,
                    )
                )
            except FingerKinematicsError as exc:
                return f"the task passes through an unreachable or singular pose ({x:.4g}, {y:.4g}) m: {exc}"
        return poses

    def _first_failure(
        self, poses: Sequence[_CheckPose], k: Stiffness2, out: int | None = None
    ) -> tuple[str, Stiffness2] | None:
        K = np.array([[k.xx, k.xy], [k.xy, k.yy]])
        for pose in poses:
            if out is not None:
                realised = self._three_failure(pose, K, out)
                if realised is not None:
                    return pose.where, realised
                continue
            try:
                self.joint_stiffness(pose.G, pose.H, K, tau=pose.tau, err=pose.err)
            except StiffnessInfeasibleError as exc:
                n = np.asarray(exc.nearest, dtype=float)
                return pose.where, Stiffness2(float(n[0, 0]), 0.5 * float(n[0, 1] + n[1, 0]), float(n[1, 1]))
        return None

    def _three_failure(self, pose: _CheckPose, K: np.ndarray, out: int) -> Stiffness2 | None:
        """None when the three actuators left realise K at ``pose``, else the K they realise nearest.

        The torques at the pose as :meth:`joint_stiffness` takes them (applied, or
        the springs' own by fixed-point iteration, or none without the preload
        correction); the actuator out applies none.
        """
        kept = list(remaining_actuators(out))
        use_tau = self.preload_correction
        tau = np.zeros(4)
        if use_tau and pose.tau is not None:
            tau = np.asarray(pose.tau, dtype=float).copy()
        syn = synthesize_three(pose.G, pose.H, K, tau, out, self.k_min, self.k_max)
        if use_tau and pose.tau is None and pose.err is not None:
            for _ in range(3):
                tau = np.zeros(4)
                tau[kept] = np.asarray(syn.k)[kept] * pose.err[kept]
                syn = synthesize_three(pose.G, pose.H, K, tau, out, self.k_min, self.k_max)
        if syn.realisable:
            return None
        r = syn.realised
        return Stiffness2(float(r[0][0]), 0.5 * float(r[0][1] + r[1][0]), float(r[1][1]))

    def joint_stiffness(
        self,
        G: np.ndarray,
        H: np.ndarray,
        K: np.ndarray,
        *,
        tau: np.ndarray | None = None,
        err: np.ndarray | None = None,
        iterations: int = 3,
    ) -> np.ndarray:
        """Joint stiffnesses realising K at one pose, with these settings' bounds and weights.

        Args:
            G: actuated Jacobian (4, 2) [rad/m].
            H: actuated Hessian (4, 2, 2) [rad/m^2].
            K: desired tip stiffness (2, 2) [N/m].
            tau: torques applied at the pose (4,) [N*m]; ``None`` derives them.
            err: joint-target minus joint angle (4,) [rad] when the torques are
                those of the springs themselves (``tau = k * err``, solved by
                fixed-point iteration); ``None`` with ``tau`` None is unloaded.
            iterations: fixed-point iterations for ``err``.

        Returns:
            k (4,) [N*m/rad].

        Raises:
            StiffnessInfeasibleError: not realisable within the bounds.
        """
        use_tau = self.preload_correction
        if tau is not None or err is None or not use_tau:
            t = tau if (tau is not None and use_tau) else np.zeros(4)
            return synthesize_joint_stiffness(G, H, K, t, self.weights, self.k_min, self.k_max)
        k = synthesize_joint_stiffness(G, H, K, np.zeros(4), self.weights, self.k_min, self.k_max)
        for _ in range(iterations):
            k = synthesize_joint_stiffness(G, H, K, k * err, self.weights, self.k_min, self.k_max)
        return k


class StiffnessCheck(NamedTuple):
    """Outcome of a realisability check.

    Attributes:
        ok: the candidate is realisable everywhere checked.
        nearest: the nearest achievable K [N/m] (the candidate itself when ok).
        reason: why not, naming the nearest achievable value; empty when ok.
    """

    ok: bool
    nearest: Stiffness2
    reason: str


class _CheckPose(NamedTuple):
    where: str
    G: np.ndarray
    H: np.ndarray
    tau: np.ndarray | None
    err: np.ndarray | None


def _wrap(a: float) -> float:
    return math.remainder(a, 2.0 * math.pi)


def _fmt(k: Stiffness2) -> str:
    return f"[[{k.xx:.6g}, {k.xy:.6g}], [{k.xy:.6g}, {k.yy:.6g}]]"


def _nearest_pd(k: Stiffness2) -> Stiffness2:
    """Eigenvalues clipped to a small positive floor (Frobenius-nearest PD up to the floor)."""
    m = np.array([[k.xx, k.xy], [k.xy, k.yy]]) if k.is_finite() else np.eye(2)
    eig, vec = np.linalg.eigh(m)
    floor = max(1e-3 * float(np.abs(eig).max()), 1.0)
    n = (vec * np.maximum(eig, floor)) @ vec.T
    return Stiffness2(float(n[0, 0]), float(n[0, 1]), float(n[1, 1]))


_EXPERIMENT_KEYS = {
    "stiffness.k_xx": "experiment.k_xx",
    "stiffness.k_xy": "experiment.k_xy",
    "stiffness.k_yy": "experiment.k_yy",
    "task.wall_y": "experiment.wall_y",
    "task.x_start": "experiment.x_start",
    "task.x_end": "experiment.x_end",
    "force.target": "experiment.force",
    "k_min": "experiment.k_min",
    "k_max": "experiment.k_max",
}


def _from_experiment(params: Mapping[str, Any]) -> dict[str, Any]:
    return {ours: params[theirs] for ours, theirs in _EXPERIMENT_KEYS.items() if theirs in params}


class ParamSpec(NamedTuple):
    """One parameter of the controller node.

    Attributes:
        name: dotted ROS parameter name.
        kind: ``double``, ``double_array``, ``integer``, ``bool`` or ``string``.
        description: what it is, with its unit.
        lo: lower bound (numbers; per element for arrays), or None.
        hi: upper bound, or None.
        choices: allowed strings, or None.
        read_only: set only at start-up.
        size: number of elements of a ``double_array`` (4: joints 1, 3, 4, 5; 2: theta1, theta3).
    """

    name: str
    kind: str
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False
    size: int = 4


#: The core's parameters (the node adds its own: rates, timeouts, topics).
PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "scheme",
        "string",
        "stiffness scheme: joint_based (seed 000 eqs 34-40, four joint springs), "
        "operational (the former scheme, eqs 1-3, two base joints) or dynamics "
        "(free-space tracking by the closed-chain inverse dynamics, seed 001 eqs 12, 17-18, 29-30)",
        choices=tuple(s.value for s in Scheme),
    ),
    ParamSpec("preload_correction", "bool", "include the T_phi . H term of eq 34 with the applied torques"),
    ParamSpec(
        "stiffness.k_xx",
        "double",
        "desired tip stiffness K_xx [N/m] (base frame, x along the wall)",
        1.0,
        1e5,
    ),
    ParamSpec("stiffness.k_xy", "double", "desired tip stiffness K_xy = K_yx [N/m]", -1e5, 1e5),
    ParamSpec("stiffness.k_yy", "double", "desired tip stiffness K_yy [N/m] (y into the wall)", 1.0, 1e5),
    ParamSpec(
        "stiffness.ramp_time",
        "double",
        "time over which a change of K, force target, scheme or gains is blended [s]",
        0.01,
        60.0,
    ),
    ParamSpec("weights", "double_array", "diagonal of W in eq 40 for joints 1, 3, 4, 5 [1] (> 0)", 1e-6, 1e6),
    ParamSpec("k_min", "double", "lower bound of each joint stiffness [N*m/rad]", 0.0, 1e4),
    ParamSpec("k_max", "double", "upper bound of each joint stiffness [N*m/rad]", 0.0, 1e4),
    ParamSpec("damping", "double_array", "joint damping of joints 1, 3, 4, 5 [N*m*s/rad]", 0.0, 10.0),
    ParamSpec("torque_limit", "double_array", "torque bound of actuators 1, 3, 4, 5 [N*m]", 1e-3, 2.0),
    ParamSpec(
        "deadband_compensation",
        "double_array",
        "command dead zone of the drives, added to every torque command, joints 1, 3, 4, 5 [N*m]",
        0.0,
        0.5,
    ),
    ParamSpec(
        "prestress",
        "double",
        "least magnitude of every actuator's total torque, on its load's side, held by a "
        "tip-force-free internal torque; joint_based only (seed 001 eq 14) [N*m]; 0: none",
        0.0,
        1.0,
    ),
    ParamSpec(
        "load_distribution.weights",
        "double_array",
        "weighting M of the drives' share of the tip load, joints 1, 3, 4, 5 (seed 001 "
        "section 7.2, eq 12; a heavier drive carries less; all equal: the springs' own torques) [1]",
        1e-3,
        1e3,
    ),
    ParamSpec(
        "velocity_cutoff",
        "double",
        "0: damp with the /joint_states velocities; > 0: differentiate the "
        "fused pose through a low-pass at this cutoff [Hz]",
        0.0,
        5000.0,
    ),
    ParamSpec(
        "stiffness_pose",
        "string",
        "pose the joint stiffnesses are synthesised at: planned (the task's "
        "equilibrium, on the wall while pressing) or measured",
        choices=("planned", "measured"),
        read_only=True,
    ),
    ParamSpec("check_samples", "integer", "poses along the slide where a stiffness is checked [1]", 2, 200),
    ParamSpec(
        "estimation.residual_threshold",
        "double",
        "largest pot deviation from the closure fit before a pot is flagged [rad]",
        1e-4,
        0.5,
    ),
    ParamSpec(
        "task.mode",
        "string",
        "task: wall_slide (seed 000 section 5), hold, or free_slide (the slide at y = hold_y "
        "in free space)",
        choices=tuple(m.value for m in TaskMode),
    ),
    ParamSpec("task.wall_y", "double", "wall surface y [m] (the wall occupies y >= wall_y)", -1.0, 1.0),
    ParamSpec("task.x_start", "double", "slide start x [m]", -1.0, 1.0),
    ParamSpec("task.x_end", "double", "slide end x [m]", -1.0, 1.0),
    ParamSpec("task.speed", "double", "mean slide speed [m/s] (used when task.duration is 0)", 1e-5, 1.0),
    ParamSpec("task.duration", "double", "slide time [s]; 0 derives it from task.speed", 0.0, 3600.0),
    ParamSpec("task.approach_time", "double", "time to reach the start point [s]", 1e-3, 600.0),
    ParamSpec("task.dwell_time", "double", "time at each end before sliding [s]", 0.0, 600.0),
    ParamSpec("task.back_and_forth", "bool", "slide back and forth between the ends for ever"),
    ParamSpec("task.hold_x", "double", "hold mode target x [m]", -1.0, 1.0),
    ParamSpec("task.hold_y", "double", "hold mode target y [m]", -1.0, 1.0),
    ParamSpec("force.target", "double", "force the tip applies to the wall along +y [N] (eq 41)", 0.0, 30.0),
    ParamSpec(
        "force.feedback_gain",
        "double",
        "integral gain of the closed-loop force correction of the "
        "penetration [m/(N*s)]; 0 is the paper's open-loop force",
        0.0,
        1.0,
    ),
    ParamSpec(
        "force.correction_limit", "double", "bound on the force correction of the penetration [m]", 0.0, 0.05
    ),
    ParamSpec(
        "dynamics.law",
        "string",
        "dynamics scheme's law (seed 001): augmented_pd (eq 17), computed_torque (eq 18), "
        "amended_pd (eq 29) or amended_computed_torque (eq 30; 29, 30 feed back only through "
        "the independent joints 1, 3)",
        choices=tuple(v.value for v in DynamicsLaw),
    ),
    ParamSpec(
        "dynamics.kp",
        "double_array",
        "K_P of the PD laws (eqs 17, 29) on theta1, theta3 [N*m/rad]",
        1e-3,
        100.0,
        size=2,
    ),
    ParamSpec(
        "dynamics.kd",
        "double_array",
        "K_D of the PD laws (eqs 17, 29) on theta1, theta3 [N*m*s/rad]",
        0.0,
        10.0,
        size=2,
    ),
    ParamSpec(
        "dynamics.bandwidth",
        "double",
        "natural frequency of the computed-torque laws' error dynamics (eqs 18, 30), "
        "K_P = (2 pi f)^2, K_D = 2 z (2 pi f) [Hz]",
        0.1,
        200.0,
    ),
    ParamSpec(
        "dynamics.damping_ratio", "double", "damping ratio z of the computed-torque laws [1]", 0.05, 10.0
    ),
)
