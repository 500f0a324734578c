"""The sampled closed-loop stability check (finger_control.stability, issue 10)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.params_file import load_params
from finger_control.stability import (
    ContinuousPlant,
    FeedbackScheme,
    LoopModel,
    PlantModel,
    StabilityError,
    SynthesisBounds,
    assess,
    check_stiffness,
    closed_loop_matrix,
    continuous_plant,
    joint_based_feedback,
    nearest_stable_stiffness,
    operational_feedback,
    reduced_inertia,
    worst,
)
from finger_control.stiffness import synthesize_joint_stiffness
from finger_control.wall_experiment import WallExperiment

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config"
FINGER = FiveBar(FiveBarGeometry.from_params_file(CONFIG / "finger.yaml"))
EXPERIMENT = WallExperiment.from_params_file(CONFIG / "finger.yaml")
#: The operational-scheme stiffness of issue 10's defect [N/m].
K_ISSUE = np.array([[1500.0, -200.0], [-200.0, 2500.0]])
ACT = list(ACTUATED_JOINTS)


def controller_params() -> dict[str, Any]:
    return load_params([CONFIG / "finger.yaml", CONFIG / "controller.yaml"], "compliance_controller")


def loop_model(plant: PlantModel, rate: float, **changes: Any) -> LoopModel:
    """The loop of the configured controller (damping, velocity_cutoff) around ``plant`` at ``rate``."""
    ctrl = controller_params()
    d = [float(v) for v in ctrl["damping"]]
    model = LoopModel(
        finger=FINGER,
        plant=plant,
        rate=rate,
        damping=(d[0], d[1], d[2], d[3]),
        velocity_cutoff=float(ctrl["velocity_cutoff"]),
    )
    return replace(model, **changes) if changes else model


def slide_poses() -> list[np.ndarray]:
    return [FINGER.inverse((float(x), EXPERIMENT.wall_y)) for x in EXPERIMENT.xs()]


BOUNDS = SynthesisBounds(weights=EXPERIMENT.weights, k_min=EXPERIMENT.k_min, k_max=EXPERIMENT.k_max)
WALL = load_params(CONFIG / "sim.yaml", "sim")


def test_reduced_inertia_matches_the_simulator_dynamics() -> None:
    from finger_sim.dynamics import FiveBarDynamics, FiveBarTerms, RigidBodyParams

    params = load_params([CONFIG / "finger.yaml", CONFIG / "hardware.yaml", CONFIG / "sim.yaml"], "sim")
    g = FINGER.geometry
    modes = (g.left_elbow, g.right_elbow, g.coupler)
    dyn = FiveBarDynamics(FINGER, RigidBodyParams.from_params(params, modes))
    plant = PlantModel.from_params(params)
    checked = 0
    for x in np.linspace(-0.04, 0.01, 6):
        for y in np.linspace(0.07, 0.1, 4):
            q = FINGER.inverse((x, y))
            terms = dyn.evaluate(float(q[0]), float(q[2]), 0.0, 0.0, FiveBarTerms())
            M = reduced_inertia(FINGER, plant.links, q)
            expected = np.array([[terms.g11, terms.g13], [terms.g13, terms.g33]])
            np.testing.assert_allclose(M, expected, rtol=1e-9, atol=1e-15)
            assert np.all(np.linalg.eigvalsh(M) > 0.0)
            checked += 1
    assert checked == 24


def test_plant_from_config_reads_the_simulator_parameters() -> None:
    plant = PlantModel.from_config(CONFIG)
    assert plant.speed_droop == (0.05, 0.05, 0.05, 0.05)
    assert plant.rotor_inertia == pytest.approx((1e-7 * 15.0**2,) * 4)  # motor side x ratio^2
    assert plant.gear_stiffness == (60.0, 60.0, 60.0, 60.0)
    assert plant.without_droop().speed_droop == (0.0, 0.0, 0.0, 0.0)
    with pytest.raises(StabilityError, match=r"links\.mass"):
        PlantModel.from_params({})


def test_rigid_undelayed_plant_has_the_spring_mass_modes() -> None:
    """No lag, rigid gears, no friction: the plant with the springs in A has eig(M^-1 K) as its modes."""
    plant = replace(
        PlantModel.from_config(CONFIG, rigid_gears=True),
        time_constant=(0.0,) * 4,
        joint_viscous=(0.0,) * 5,
        rotor_viscous=(0.0,) * 4,
        speed_droop=(0.0,) * 4,
    )
    q = slide_poses()[3]
    A = FINGER.closure_jacobian(q)[ACT]
    k = np.array([3.0, 1.0, 2.0, 0.5])
    M = reduced_inertia(FINGER, plant.links, q) + A.T @ np.diag(plant.rotor_inertia) @ A
    cp = continuous_plant(reduced_inertia(FINGER, plant.links, q), FINGER.closure_jacobian(q), plant)
    assert cp.a.shape == (4, 4)
    closed = cp.a - cp.b @ np.hstack([np.diag(k) @ A, np.zeros((4, 2))])
    omega = np.sort(np.abs(np.linalg.eigvals(closed).imag))[::2]
    expected = np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(M, A.T @ np.diag(k) @ A)).real))
    np.testing.assert_allclose(omega, expected, rtol=1e-9)


@pytest.mark.parametrize("rate", [1000.0, 500.0])
@pytest.mark.parametrize("wall", [False, True])
def test_default_stiffness_joint_based_is_stable_at_the_slide_poses(rate: float, wall: bool) -> None:
    env: dict[str, Any] = {}
    if wall:
        env = {
            "environment_stiffness": ((0.0, 0.0), (0.0, float(WALL["wall.stiffness"]))),
            "environment_damping": ((0.0, 0.0), (0.0, float(WALL["wall.damping"]))),
        }
    model = loop_model(PlantModel.from_config(CONFIG), rate, **env)
    K = EXPERIMENT.k_matrix
    results = [check_stiffness(model, q, K, "joint_based", bounds=BOUNDS) for q in slide_poses()]
    for r in results:
        assert r.stable, r.reason
        assert r.spectral_radius <= math.exp(-model.min_decay_rate / rate)
        assert r.reason.startswith("stable")


def test_issue_stiffness_needs_base_joint_gains_of_14_to_24() -> None:
    gains = []
    for q in slide_poses():
        J = FINGER.forward_jacobian(q)
        gains.append((J.T @ K_ISSUE @ J)[0, 0])
    assert min(gains) <= 14.5 and max(gains) >= 23.5
    assert min(gains) > 10.0 and max(gains) < 30.0


def test_issue_stiffness_operational_unstable_without_droop_stable_with_it() -> None:
    """What the model finds for issue 10's case at 1 kHz: the droop is what keeps it stable."""
    plant = PlantModel.from_config(CONFIG)
    without = loop_model(plant.without_droop(), 1000.0)
    bad = [check_stiffness(without, q, K_ISSUE, FeedbackScheme.OPERATIONAL) for q in slide_poses()]
    assert all(not r.stable and r.spectral_radius > 1.0 for r in bad)
    assert all(r.reason.startswith("unstable") for r in bad)
    # an oscillation of tens of Hz (the tip mode) grows at tens of 1/s
    w = worst(bad)
    assert 10.0 < w.frequency < 200.0 and w.decay_rate < -10.0
    with_droop = loop_model(plant, 1000.0)
    good = [check_stiffness(with_droop, q, K_ISSUE, FeedbackScheme.OPERATIONAL) for q in slide_poses()]
    assert all(r.stable for r in good)


def test_nearest_stable_stiffness_is_on_the_boundary_along_the_ray() -> None:
    model = loop_model(PlantModel.from_config(CONFIG).without_droop(), 1000.0)
    poses = slide_poses()[::4]

    def check(K: np.ndarray) -> Any:
        return worst(check_stiffness(model, q, K, "operational") for q in poses)

    found = nearest_stable_stiffness(check, K_ISSUE, tolerance=1e-3)
    assert not found.requested.stable
    assert 0.0 < found.scale < 1.0
    np.testing.assert_allclose(found.stiffness, found.scale * K_ISSUE)
    assert found.result.stable and check(found.stiffness).stable
    assert not check(found.scale * 1.002 * K_ISSUE).stable  # just above: unstable
    # a stable request comes back unchanged
    same = nearest_stable_stiffness(check, found.stiffness)
    assert same.scale == 1.0 and same.result.stable


def test_nearest_stable_stiffness_reports_when_the_ray_leaves_the_realisable_set() -> None:
    model = loop_model(PlantModel.from_config(CONFIG).without_droop(), 1000.0)
    q = slide_poses()[4]

    def check(K: np.ndarray) -> Any:
        return check_stiffness(model, q, K, "joint_based", bounds=BOUNDS)

    with pytest.raises(StabilityError, match="not realisable"):
        nearest_stable_stiffness(check, EXPERIMENT.k_matrix)


def _simulate(cp: ContinuousPlant, Kq: np.ndarray, Dq: np.ndarray, rate: float, steps: int) -> np.ndarray:
    """Direct time simulation: RK4 (40 substeps) of x' = a x + b c, c computed from the sample,
    applied one period later and held; damping on the measured rates. Returns |x_k|."""
    T = 1.0 / rate
    h = T / 40
    rng = np.random.default_rng(3)
    x = rng.normal(size=cp.a.shape[0]) * 1e-3
    pending = np.zeros(4)
    norms = []
    for _ in range(steps):
        command = -(Kq @ x[0:2] + Dq @ x[2:4])
        held = cp.b @ pending
        for _ in range(40):
            k1 = cp.a @ x + held
            k2 = cp.a @ (x + 0.5 * h * k1) + held
            k3 = cp.a @ (x + 0.5 * h * k2) + held
            k4 = cp.a @ (x + h * k3) + held
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        pending = command
        norms.append(float(np.linalg.norm(x)))
    return np.array(norms)


@pytest.mark.parametrize(
    ("droop", "expect_stable"),
    [(True, True), (False, False)],
)
def test_eigenvalues_agree_with_a_direct_time_simulation(droop: bool, expect_stable: bool) -> None:
    plant = PlantModel.from_config(CONFIG)
    if not droop:
        plant = plant.without_droop()
    rate = 1000.0
    q = slide_poses()[4]
    cp = continuous_plant(reduced_inertia(FINGER, plant.links, q), FINGER.closure_jacobian(q), plant)
    fb = operational_feedback(FINGER.forward_jacobian(q), K_ISSUE, (0.03,) * 4)
    result = assess(closed_loop_matrix(cp, fb, rate, delay_cycles=1), rate)
    assert result.stable is expect_stable
    norms = _simulate(cp, fb.position_gain, fb.rate_gain, rate, 500)
    # growth per period over periods 200-500 (a least-squares line through log |x|, which averages
    # over the oscillation), against the spectral radius
    assert bool(norms[450:500].max() < norms[200:250].max()) == expect_stable
    slope = np.polyfit(np.arange(200, 500), np.log(norms[200:500]), 1)[0]
    assert math.exp(slope) == pytest.approx(result.spectral_radius, abs=5e-4)


def test_delay_lag_and_rate_matter() -> None:
    """Issue 10's loop without droop: the drives' 3 ms lag alone destabilises it; without that lag it
    is stable undelayed and unstable with one cycle of delay; at 500 Hz it grows faster."""
    plant = replace(PlantModel.from_config(CONFIG).without_droop(), time_constant=(0.0,) * 4)
    q = slide_poses()[4]
    cp = continuous_plant(reduced_inertia(FINGER, plant.links, q), FINGER.closure_jacobian(q), plant)
    fb = operational_feedback(FINGER.forward_jacobian(q), K_ISSUE, (0.03,) * 4)
    no_delay = assess(closed_loop_matrix(cp, fb, 1000.0, delay_cycles=0), 1000.0)
    delayed = assess(closed_loop_matrix(cp, fb, 1000.0, delay_cycles=1), 1000.0)
    slow = assess(closed_loop_matrix(cp, fb, 500.0, delay_cycles=1), 500.0)
    assert no_delay.stable
    assert not delayed.stable and not slow.stable
    assert slow.decay_rate < delayed.decay_rate < 0.0
    lagged = replace(plant, time_constant=(0.003,) * 4)
    cp_lag = continuous_plant(reduced_inertia(FINGER, plant.links, q), FINGER.closure_jacobian(q), lagged)
    assert not assess(closed_loop_matrix(cp_lag, fb, 1000.0, delay_cycles=0), 1000.0).stable


def test_margin_and_malformed_input() -> None:
    phi = np.diag([0.998, 0.5])  # slowest decay -ln(0.998) * 1000 = 2.0 1/s
    r = assess(phi, 1000.0, min_decay_rate=1.0)
    assert r.stable and r.decay_rate == pytest.approx(-math.log(0.998) * 1000.0)
    strict = assess(phi, 1000.0, min_decay_rate=3.0)
    assert not strict.stable and strict.reason.startswith("too little margin")
    grow = assess(np.array([[0.0, -1.02], [1.02, 0.0]]), 1000.0)
    assert not grow.stable and grow.frequency == pytest.approx(250.0)
    plant = PlantModel.from_config(CONFIG)
    q = slide_poses()[0]
    cp = continuous_plant(reduced_inertia(FINGER, plant.links, q), FINGER.closure_jacobian(q), plant)
    A = FINGER.closure_jacobian(q)[ACT]
    fb = joint_based_feedback(A, np.ones(4), np.full(4, 0.03))
    with pytest.raises(StabilityError):
        closed_loop_matrix(cp, fb, 0.0)
    with pytest.raises(StabilityError):
        closed_loop_matrix(cp, fb, 1000.0, delay_cycles=-1)
    with pytest.raises(StabilityError):
        joint_based_feedback(A[:3], np.ones(3), np.ones(3))
    with pytest.raises(StabilityError):
        continuous_plant(np.eye(3), FINGER.closure_jacobian(q), plant)
    with pytest.raises(StabilityError):
        worst([])


def test_velocity_difference_filter_and_longer_delay_are_modelled() -> None:
    """The backward-difference rate (velocity_cutoff) and a second cycle of delay cost stability."""
    plant = PlantModel.from_config(CONFIG)
    q = slide_poses()[4]
    cp = continuous_plant(reduced_inertia(FINGER, plant.links, q), FINGER.closure_jacobian(q), plant)
    G = FINGER.actuated_jacobian(q)
    k = synthesize_joint_stiffness(G, FINGER.actuated_hessian(q), 5 * EXPERIMENT.k_matrix, np.zeros(4))
    fb = joint_based_feedback(FINGER.closure_jacobian(q)[ACT], k, (0.03,) * 4)
    size_rate = closed_loop_matrix(cp, fb, 1000.0).shape[0]
    size_diff = closed_loop_matrix(cp, fb, 1000.0, velocity_cutoff=1000.0).shape[0]
    assert size_diff == size_rate + 4
    one = assess(closed_loop_matrix(cp, fb, 1000.0, delay_cycles=1), 1000.0)
    two = assess(closed_loop_matrix(cp, fb, 1000.0, delay_cycles=2), 1000.0)
    assert two.spectral_radius > one.spectral_radius


def _nonlinear_run(droop: bool, K: np.ndarray, scheme: str, rate: float = 1000.0) -> tuple[float, Any]:
    """The simulator plant (finger_sim, nonlinear, wall out of reach) under a joint spring-damper law
    applied one cycle late; returns (measured growth rate [1/s], the model's verdict).

    Coulomb friction, dead zone, gear efficiency and backlash are switched off (the model's
    linearisation leaves them out; backlash 1e-7 rad rather than 0, which the plant's massless-rotor
    mesh treats as no contact)."""
    from finger_sim.plant import FingerPlant

    params = load_params([CONFIG / "finger.yaml", CONFIG / "hardware.yaml", CONFIG / "sim.yaml"], "sim")
    tip = (float(np.mean(EXPERIMENT.xs())), EXPERIMENT.wall_y - 0.010)
    params.update(
        {
            "experiment.wall_y": 10.0,
            "initial.tip": list(tip),
            "friction.coulomb": [0.0] * 5,
            "actuator_model.efficiency": [1.0] * 4,
            "actuator_model.dead_band": [0.0] * 4,
            "actuator_model.backlash": [1e-7] * 4,
        }
    )
    if not droop:
        params["actuator_model.speed_droop"] = [0.0] * 4
    plant = FingerPlant(params)
    q_eq = FINGER.inverse(tip)
    model = LoopModel(FINGER, PlantModel.from_params(params), rate=rate)
    d = 0.03
    if scheme == "joint_based":
        k = synthesize_joint_stiffness(
            FINGER.actuated_jacobian(q_eq), FINGER.actuated_hessian(q_eq), K, np.zeros(4), k_min=0.1
        )
        verdict = model.check_joint_stiffness(q_eq, k)
    else:
        J = FINGER.forward_jacobian(q_eq)
        Kp = J.T @ K @ J
        verdict = model.check_operational(q_eq, K)
    plant.set_state((q_eq[0] + 1e-5, q_eq[2] - 1e-5), (0.0, 0.0))
    pending = [0.0] * 4
    errors = []
    for _ in range(160):
        q, qd = plant.joint_angles(), plant.joint_velocities()
        plant.set_motor_commands(pending, [True] * 4)
        if scheme == "joint_based":
            pending = [k[i] * (q_eq[j] - q[j]) - d * qd[j] for i, j in enumerate(ACT)]
        else:
            s = Kp @ np.array([q_eq[0] - q[0], q_eq[2] - q[2]])
            pending = [s[0] - d * qd[0], s[1] - d * qd[2], 0.0, 0.0]
        plant.step(1.0 / rate)
        errors.append(max(abs(q[0] - q_eq[0]), abs(q[2] - q_eq[2])))
    e = np.array(errors)
    early, late = e[40:80].max(), e[120:160].max()
    return math.log(late / early) / 0.080, verdict


@pytest.mark.parametrize(
    ("droop", "scheme", "K"),
    [
        (True, "operational", K_ISSUE),
        (False, "operational", K_ISSUE),
        (True, "joint_based", EXPERIMENT.k_matrix),
        (False, "joint_based", EXPERIMENT.k_matrix),
    ],
)
def test_verdict_matches_the_nonlinear_simulator(droop: bool, scheme: str, K: np.ndarray) -> None:
    growth, verdict = _nonlinear_run(droop, K, scheme)
    assert bool(growth < 0.0) == verdict.stable, (growth, verdict.reason)
    if verdict.stable or scheme == "operational":
        # one dominant mode: the measured rate is the model's within 20 %
        assert growth == pytest.approx(-verdict.decay_rate, rel=0.2)
