"""The wall experiment of seed 000, section 5, as a pure computation.

A smooth wall parallel to x occupies ``y >= wall_y`` [m, base frame]; the
fingertip slides along it from ``x_start`` to ``x_end`` while the joint-space
compliance controller realises the operational stiffness
``K = [[k_xx, k_xy], [k_xy, k_yy]]`` [N/m] (stiff along the wall, compliant
into it). The normal force comes from the stiffness alone (eq 41): the
commanded tip is ``penetration = force / k_yy`` [m] inside the wall
(3 N / 500 N/m = 6 mm), the actual tip stays on the wall surface.

Spring model and fixed point. Each actuator behaves as a joint spring about
the joint angle of the commanded pose:
``tau_i = k_i (phi_cmd_i - phi_i)`` [N*m] (the torque the actuator applies;
to first order ``tau = diag(k) G (u_cmd - u)``). The tip then pushes on the
wall with ``F = G^T tau`` [N]. Since eq 34 needs ``tau`` and ``tau`` needs
``k``, each sample solves the fixed point

    tau_0 = 0,  k_n = synthesize(G, H, K, tau_n),  tau_{n+1} = k_n * (phi_cmd - phi)

until ``max |tau_{n+1} - tau_n| <= fixed_point_tol``; at the fixed point eq 34
with the final (k, tau) reproduces K exactly. The map is a contraction here
because the preload term ``tau . H`` is a small correction to ``G^T diag(k) G``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from finger_control.errors import (
    ExperimentConfigError,
    FingerKinematicsError,
    FixedPointError,
    StiffnessInfeasibleError,
)
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar
from finger_control.manipulability import manipulability
from finger_control.params_file import load_params
from finger_control.stiffness import operational_stiffness, synthesize_joint_stiffness

FloatArray = NDArray[np.float64]

#: Shortest slide along the wall the experiment must cover [m].
MIN_SLIDE = 0.030

_ACTUATED = list(ACTUATED_JOINTS)


def _number(params: Mapping[str, Any], name: str, default: float | None = None) -> float:
    key = f"experiment.{name}"
    if key not in params:
        if default is None:
            raise ExperimentConfigError(f"experiment parameter {key!r} is missing")
        return default
    value = params[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ExperimentConfigError(f"{key} must be a finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class WallExperiment:
    """Parameters of the wall experiment (``experiment.*`` in config/finger.yaml).

    Attributes:
        wall_y: wall surface; the wall occupies y >= wall_y [m].
        x_start: fingertip x where the slide starts [m].
        x_end: fingertip x where it ends [m]; at least 30 mm from ``x_start``.
        samples: number of evenly spaced samples along the slide (>= 2).
        k_desired: desired operational stiffness (2, 2) [N/m], symmetric.
        force: desired normal force into the wall [N] (> 0).
        k_min: lowest admissible joint stiffness [N*m/rad] (> 0).
        k_max: highest admissible joint stiffness [N*m/rad] (> k_min).
        weights: diagonal of W of eq 40 for joints 1, 3, 4, 5 (positive).
        fixed_point_tol: torque change that ends the k/tau iteration [N*m].
        fixed_point_max_iter: iteration limit of that fixed point.

    Raises:
        ExperimentConfigError: a value is out of range.
    """

    wall_y: float
    x_start: float
    x_end: float
    samples: int
    k_desired: tuple[tuple[float, float], tuple[float, float]]
    force: float
    k_min: float
    k_max: float
    weights: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    fixed_point_tol: float = 1e-9
    fixed_point_max_iter: int = 100
    _k: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if abs(self.x_end - self.x_start) < MIN_SLIDE - 1e-12:
            raise ExperimentConfigError(
                f"the slide from x_start={self.x_start} m to x_end={self.x_end} m is shorter than "
                f"{MIN_SLIDE * 1e3:.0f} mm"
            )
        if int(self.samples) != self.samples or self.samples < 2:
            raise ExperimentConfigError(f"samples must be an integer >= 2, got {self.samples!r}")
        k = np.asarray(self.k_desired, dtype=float)
        if k.shape != (2, 2) or not np.all(np.isfinite(k)) or k[0, 1] != k[1, 0]:
            raise ExperimentConfigError(
                f"k_desired must be a finite symmetric 2x2 matrix, got {self.k_desired!r}"
            )
        if k[1, 1] <= 0.0:
            raise ExperimentConfigError(f"k_yy must be positive to set a penetration, got {k[1, 1]} N/m")
        if not self.force > 0.0:
            raise ExperimentConfigError(f"force must be positive [N], got {self.force}")
        if not 0.0 < self.k_min < self.k_max:
            raise ExperimentConfigError(f"need 0 < k_min < k_max [N*m/rad], got {self.k_min}, {self.k_max}")
        if len(self.weights) != 4 or not all(math.isfinite(w) and w > 0.0 for w in self.weights):
            raise ExperimentConfigError(f"weights must be four positive numbers, got {self.weights!r}")
        if not self.fixed_point_tol > 0.0 or self.fixed_point_max_iter < 1:
            raise ExperimentConfigError("fixed_point_tol must be > 0 and fixed_point_max_iter >= 1")
        object.__setattr__(self, "_k", k)

    @property
    def k_matrix(self) -> FloatArray:
        """The desired stiffness as a (2, 2) array [N/m] (a copy)."""
        return self._k.copy()

    @property
    def penetration(self) -> float:
        """Commanded depth of the tip inside the wall, ``force / k_yy`` [m]."""
        return self.force / float(self._k[1, 1])

    def xs(self) -> FloatArray:
        """Sample positions along the slide [m]."""
        return np.linspace(self.x_start, self.x_end, int(self.samples))

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> WallExperiment:
        """From flat dotted names (``experiment.wall_y`` ...), as in config/finger.yaml.

        Raises:
            ExperimentConfigError: a required name is missing or a value is invalid.
        """
        kxy = _number(params, "k_xy", 0.0)
        raw_weights = params.get("experiment.weights", [1.0, 1.0, 1.0, 1.0])
        try:
            weights = tuple(float(w) for w in raw_weights)
        except (TypeError, ValueError) as err:
            raise ExperimentConfigError(
                f"experiment.weights must be four numbers, got {raw_weights!r}"
            ) from err
        if len(weights) != 4:
            raise ExperimentConfigError(f"experiment.weights must be four numbers, got {raw_weights!r}")
        return cls(
            wall_y=_number(params, "wall_y"),
            x_start=_number(params, "x_start"),
            x_end=_number(params, "x_end"),
            samples=int(_number(params, "samples", 7.0)),
            k_desired=((_number(params, "k_xx"), kxy), (kxy, _number(params, "k_yy"))),
            force=_number(params, "force"),
            k_min=_number(params, "k_min"),
            k_max=_number(params, "k_max"),
            weights=(weights[0], weights[1], weights[2], weights[3]),
            fixed_point_tol=_number(params, "fixed_point_tol", 1e-9),
            fixed_point_max_iter=int(_number(params, "fixed_point_max_iter", 100.0)),
        )

    @classmethod
    def from_params_file(cls, path: str | Path) -> WallExperiment:
        """From the ``/**`` section of a params file.

        Raises:
            ExperimentConfigError: as :meth:`from_params`.
            ParamsFileError: the file is missing or not a params file.
        """
        try:
            return cls.from_params(load_params(path))
        except ExperimentConfigError as err:
            raise ExperimentConfigError(f"{path}: {err}") from err


@dataclass(frozen=True)
class WallSample:
    """One sample of the slide.

    Attributes:
        tip: fingertip on the wall (x, y) [m, base frame].
        q: joint angles at the contact (theta1 .. theta5) [rad].
        q_command: joint angles of the commanded tip, ``penetration`` inside the wall [rad].
        k: bounded joint stiffnesses of joints 1, 3, 4, 5 [N*m/rad].
        k_eq40: eq 40 alone (no bounds) at the same torques [N*m/rad].
        tau: equilibrium torques the actuators apply, ``k * (phi_cmd - phi)`` [N*m].
        force: force the tip applies to the wall, ``G^T tau`` [N, base frame].
        k_realised: eq 34 recomputed with (k, tau) (2, 2) [N/m].
        k_desired: the request (2, 2) [N/m].
        mu_prime: mu' of seed 001 section 3 [rad^4/m^4].
        mu_double_prime: mu'' (dimensionless).
        condition: cond(d(x, y)/d(theta1, theta3)) at the contact (dimensionless).
        iterations: fixed-point iterations used.
    """

    tip: FloatArray
    q: FloatArray
    q_command: FloatArray
    k: FloatArray
    k_eq40: FloatArray
    tau: FloatArray
    force: FloatArray
    k_realised: FloatArray
    k_desired: FloatArray
    mu_prime: float
    mu_double_prime: float
    condition: float
    iterations: int

    @property
    def stiffness_error(self) -> float:
        """Frobenius norm of ``k_realised - k_desired`` [N/m]."""
        return float(np.linalg.norm(self.k_realised - self.k_desired))


def solve_sample(finger: FiveBar, experiment: WallExperiment, x: float) -> WallSample:
    """Joint stiffnesses and equilibrium of the tip on the wall at ``x``.

    Args:
        finger: the kinematics.
        experiment: the wall and the request.
        x: fingertip position along the wall [m].

    Returns:
        The converged sample.

    Raises:
        FingerKinematicsError: the contact or the commanded pose is unreachable or singular.
        StiffnessInfeasibleError: no admissible joint stiffness realises the request.
        FixedPointError: the k/tau iteration does not converge.
    """
    tip = np.array([x, experiment.wall_y])
    q = finger.inverse(tip)
    q_cmd = finger.inverse(tip + np.array([0.0, experiment.penetration]))
    G = finger.actuated_jacobian(q)
    H = finger.actuated_hessian(q)
    dphi = np.array(
        [math.remainder(c - a, 2.0 * math.pi) for c, a in zip(q_cmd[_ACTUATED], q[_ACTUATED], strict=True)]
    )
    K = experiment.k_matrix
    weights = np.array(experiment.weights)
    tau = np.zeros(4)
    change = math.inf
    iterations = 0
    while change > experiment.fixed_point_tol:
        if iterations == experiment.fixed_point_max_iter:
            raise FixedPointError(
                f"stiffness/torque fixed point at x={x:.6g} m did not converge in "
                f"{experiment.fixed_point_max_iter} iterations (last change {change:.3g} N*m)"
            )
        k = synthesize_joint_stiffness(
            G, H, K, tau, weights=weights, k_min=experiment.k_min, k_max=experiment.k_max
        )
        tau_next = k * dphi
        change = float(np.max(np.abs(tau_next - tau)))
        tau = tau_next
        iterations += 1
    # k belongs to the final tau (re-synthesise once so that eq 34 holds with this exact pair)
    k = synthesize_joint_stiffness(
        G, H, K, tau, weights=weights, k_min=experiment.k_min, k_max=experiment.k_max
    )
    k_eq40 = synthesize_joint_stiffness(G, H, K, tau, weights=weights)
    measures = manipulability(G)
    return WallSample(
        tip=tip,
        q=q,
        q_command=q_cmd,
        k=k,
        k_eq40=k_eq40,
        tau=tau,
        force=G.T @ tau,
        k_realised=operational_stiffness(G, H, k, tau),
        k_desired=K,
        mu_prime=measures.mu_prime,
        mu_double_prime=measures.mu_double_prime,
        condition=finger.condition_number(q),
        iterations=iterations,
    )


def run_wall_experiment(finger: FiveBar, experiment: WallExperiment) -> list[WallSample]:
    """All samples of the slide, from ``x_start`` to ``x_end``.

    Raises:
        FingerKinematicsError, StiffnessInfeasibleError, FixedPointError: as :func:`solve_sample`,
            with the failing x in the message.
    """
    samples = []
    for x in experiment.xs():
        try:
            samples.append(solve_sample(finger, experiment, float(x)))
        except FingerKinematicsError as err:
            raise FingerKinematicsError(f"wall experiment at x={x:.6g} m: {err}") from err
        except StiffnessInfeasibleError as err:
            raise StiffnessInfeasibleError(
                f"wall experiment at x={x:.6g} m: {err.reason}", err.nearest, err.residual
            ) from err
    return samples
