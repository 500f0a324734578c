"""The compliance controller core, alone and against the simulator plant (no ROS).

The realised tip stiffness is *measured*: small external tip forces (2 N
along x, 0.5 N along y, both signs) and the equilibrium displacements they
cause give the compliance by central differences. It must match the desired
K within 5 % (Frobenius norm of the error over that of K) for the joint-based
scheme with the preload correction, unloaded and while pressing the wall at
3 N. The same figure is printed for the two comparison cases (no
correction; the former operational scheme), whatever it is.

"Pressing the wall at 3 N" is reproduced without the wall: the wall's 3 N
reaction is applied as an external force, so the finger sits where it would
press and carries the same torques, while its y compliance stays measurable
(the wall's own 20 kN/m would hide it). The plant is the default one with
the smoothed Coulomb friction and the gear loss removed: both vanish at rest,
so the equilibria are the default plant's, only reached without seconds of
creep. Backlash, dead band, gear compliance and drive lag stay. The joint
angles and rates are the plant's own (the law is measured, not the pots; the
wall experiment uses the pots).
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import itertools

from controller_harness import (
    CASES,
    Loop,
    controller_settings,
    hold_settings,
    make_plant,
    measure_stiffness,
    shared_params,
    stiffness_error,
)

from finger_control.controller import ComplianceController, ControllerStatus
from finger_control.controller_settings import ControllerConfigError, ControllerSettings, Scheme
from finger_control.hybrid_task import TaskMode, TaskPhase
from finger_control.joint_synthesis import fast_synthesize
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.prestress import choose_signs, prestress
from finger_control.stiffness import operational_stiffness, synthesize_joint_stiffness
from finger_control.stiffness_ramp import Stiffness2

GEOMETRY = FiveBarGeometry.from_params(shared_params())
FINGER = FiveBar(GEOMETRY)
EXP = shared_params()
WALL_Y = float(EXP["experiment.wall_y"])
K_DESIRED = np.diag([float(EXP["experiment.k_xx"]), float(EXP["experiment.k_yy"])])
FORCE = float(EXP["experiment.force"])
X_MID = 0.5 * (float(EXP["experiment.x_start"]) + float(EXP["experiment.x_end"]))


def _act(q: np.ndarray) -> np.ndarray:
    return np.asarray(q)[list(ACTUATED_JOINTS)]


# ------------------------------------------------------------ pure core checks
def test_fast_synthesis_matches_reference() -> None:
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(200):
        x = rng.uniform(-0.03, 0.01)
        y = rng.uniform(0.07, 0.1)
        try:
            q = FINGER.inverse((x, y))
        except ValueError:
            continue
        G, H = FINGER.actuated_jacobian(q), FINGER.actuated_hessian(q)
        K = np.array([[rng.uniform(2000, 6000), rng.uniform(-200, 200)], [0, rng.uniform(300, 900)]])
        K[1, 0] = K[0, 1]
        tau = rng.uniform(-0.2, 0.2, 4)
        w = rng.uniform(0.5, 2.0, 4)
        try:
            ref = synthesize_joint_stiffness(G, H, K, tau, w, 0.1, 100.0)
        except ValueError:
            with pytest.raises(ValueError):
                fast_synthesize(
                    G.tolist(),
                    H.tolist(),
                    (K[0, 0], K[0, 1], K[1, 1]),
                    tau,
                    weights=w,
                    k_min=0.1,
                    k_max=100.0,
                )
            continue
        fast = fast_synthesize(
            G.tolist(), H.tolist(), (K[0, 0], K[0, 1], K[1, 1]), tau, weights=w, k_min=0.1, k_max=100.0
        )
        np.testing.assert_allclose(fast, ref, rtol=1e-7, atol=1e-9)
        checked += 1
    assert checked > 50


def test_prestress_is_tip_force_free_and_bounded() -> None:
    q = FINGER.inverse((X_MID, WALL_Y))
    G = FINGER.actuated_jacobian(q)
    signs = choose_signs(G.tolist(), 0.03)
    assert signs is not None
    tau0 = np.array(prestress(G.tolist(), signs, 0.03))
    np.testing.assert_allclose(G.T @ tau0, 0.0, atol=1e-12)
    assert np.all(np.asarray(signs) * tau0 >= 0.03 - 1e-9)
    # A nearby pose keeps the pattern and moves the prestress only a little (continuity).
    G2 = FINGER.actuated_jacobian(FINGER.inverse((X_MID + 1e-4, WALL_Y)))
    tau1 = np.array(prestress(G2.tolist(), signs, 0.03))
    assert np.linalg.norm(tau1 - tau0) < 1e-2 * np.linalg.norm(tau0) + 1e-4


def test_update_holds_still_at_target_and_reports_state() -> None:
    settings = hold_settings("joint_based+correction", (X_MID, WALL_Y - 0.01), prestress=0.0)
    ctl = ComplianceController(GEOMETRY, settings)
    q = FINGER.inverse((X_MID, WALL_Y - 0.01))
    for i in range(5):
        tau = ctl.update(_act(q), np.zeros(4), None, 0.001 * i)
    st = ctl.state
    assert st is not None and st.status is ControllerStatus.RUNNING
    np.testing.assert_allclose(tau, 0.0, atol=1e-9)
    np.testing.assert_allclose(st.tip, (X_MID, WALL_Y - 0.01), atol=1e-9)
    np.testing.assert_allclose(np.array(st.stiffness_realised), K_DESIRED, rtol=1e-6, atol=1e-6)
    assert all(settings.k_min - 1e-9 <= k <= settings.k_max + 1e-9 for k in st.joint_stiffness)


def test_joint_based_torques_realise_eq34_with_correction() -> None:
    """Displaced from the target, tau_i = k_i e_i and eq 34 with those tau gives the desired K."""
    settings = hold_settings(
        "joint_based+correction",
        (X_MID, WALL_Y + 0.006),
        prestress=0.0,
        deadband_compensation=(0.0,) * 4,
        stiffness_pose="measured",
    )
    settings = replace(settings, task=replace(settings.task, approach_time=1e-3))
    ctl = ComplianceController(GEOMETRY, settings)
    q = FINGER.inverse((X_MID, WALL_Y))
    for i in range(1000):  # the fixed point tau <-> k converges over cycles
        ctl.update(_act(q), np.zeros(4), None, 1.0 + 0.001 * i)
    st = ctl.state
    assert st is not None
    G, H = FINGER.actuated_jacobian(q), FINGER.actuated_hessian(q)
    realised = operational_stiffness(G, H, st.joint_stiffness, st.tau_spring)
    np.testing.assert_allclose(realised, K_DESIRED, rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(st.tau, st.tau_spring, atol=1e-12)  # no damping at rest, no prestress
    assert st.tip_force[1] > 0.0  # pushes into the wall (+y)


def test_planned_pose_scheduling_realises_eq34_on_the_wall() -> None:
    """Pressing the wall where the task plans it, k comes from the plan and eq 34 holds there."""
    base = controller_settings()
    task = replace(
        base.task, mode=TaskMode.WALL_SLIDE, x_start=X_MID, x_end=X_MID, approach_time=1e-3, dwell_time=0.0
    )
    ctl = ComplianceController(
        GEOMETRY, replace(base, task=task, prestress=0.0, deadband_compensation=(0.0,) * 4)
    )
    q = FINGER.inverse((X_MID, WALL_Y))
    for i in range(1000):
        ctl.update(_act(q), np.zeros(4), None, 0.001 * i)
    st = ctl.state
    G, H = FINGER.actuated_jacobian(q), FINGER.actuated_hessian(q)
    np.testing.assert_allclose(
        operational_stiffness(G, H, st.joint_stiffness, st.tau_spring), K_DESIRED, rtol=1e-6, atol=1e-3
    )
    # The same k at a pose 0.5 mm off: k does not follow the measured pose.
    q2 = FINGER.inverse((X_MID + 5e-4, WALL_Y - 5e-4))
    k_before = st.joint_stiffness
    ctl.update(_act(q2), np.zeros(4), None, 1.0)
    np.testing.assert_allclose(ctl.state.joint_stiffness, k_before, rtol=1e-6)


def test_operational_scheme_idles_joints_4_and_5() -> None:
    settings = hold_settings(
        "operational (former)", (X_MID, WALL_Y - 0.008), deadband_compensation=(0.0,) * 4
    )
    ctl = ComplianceController(GEOMETRY, settings)
    q = FINGER.inverse((X_MID, WALL_Y - 0.01))
    for i in range(700):  # past the soft start (ramp_time)
        tau = ctl.update(_act(q), np.zeros(4), None, 0.001 * i)
    assert tau[2] == 0.0 and tau[3] == 0.0
    assert abs(tau[0]) + abs(tau[1]) > 0.0
    J = FINGER.forward_jacobian(q)
    force = np.linalg.solve(J.T, tau[:2])  # tip force of the base torques
    np.testing.assert_allclose(force, ctl.state.tip_force, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(force, K_DESIRED @ np.array([0.0, 0.002]), atol=0.1)  # eq 3, to first order


def test_stiffness_change_is_ramped_along_positive_definite_path() -> None:
    settings = hold_settings("joint_based+correction", (X_MID, WALL_Y - 0.01))
    ctl = ComplianceController(GEOMETRY, settings)
    q = FINGER.inverse((X_MID, WALL_Y - 0.01))
    ctl.update(_act(q), None, None, 0.0)
    new = replace(settings, stiffness=Stiffness2(3000.0, 400.0, 800.0))
    ctl.apply_settings(new, 0.0)
    seen = []
    for i in range(1, 700):
        ctl.update(_act(q), None, None, 0.001 * i)
        k = ctl.state.stiffness_desired
        assert k.is_positive_definite()
        seen.append(k)
    diffs = [abs(b.yy - a.yy) for a, b in itertools.pairwise(seen)]
    assert max(diffs) < 0.01 * abs(800.0 - 500.0)  # no step
    assert seen[-1] == Stiffness2(3000.0, 400.0, 800.0)  # arrives after ramp_time
    assert seen[100] != seen[-1]


def test_scheme_switch_blends_torques_without_a_step() -> None:
    settings = hold_settings("joint_based+correction", (X_MID, WALL_Y - 0.008))
    ctl = ComplianceController(GEOMETRY, settings)
    q = FINGER.inverse((X_MID, WALL_Y - 0.01))
    taus = [ctl.update(_act(q), None, None, 0.001 * i) for i in range(600)]
    ctl.apply_settings(replace(settings, scheme=Scheme.OPERATIONAL), 0.6)
    for i in range(600, 1300):
        taus.append(ctl.update(_act(q), None, None, 0.001 * i))
    steps = np.abs(np.diff(np.array(taus[590:]), axis=0)).max()
    assert steps < 0.01
    assert taus[-1][2] == 0.0 and taus[-1][3] == 0.0 and ctl.state.scheme is Scheme.OPERATIONAL


def test_task_starts_from_measured_tip_and_presses_by_eq41() -> None:
    settings = controller_settings()
    ctl = ComplianceController(GEOMETRY, settings)
    start = (float(EXP["experiment.x_start"]), WALL_Y - 0.01)
    q = FINGER.inverse(start)
    ctl.update(_act(q), None, None, 10.0)
    np.testing.assert_allclose(ctl.state.tip_desired, start, atol=1e-12)  # no jump
    ctl.update(_act(q), None, None, 10.0 + settings.task.approach_time + 0.01)
    st = ctl.state
    assert st.phase is TaskPhase.DWELL
    assert st.penetration == pytest.approx(FORCE / K_DESIRED[1, 1])  # 6 mm (eq 41)
    assert st.tip_desired[1] == pytest.approx(WALL_Y + FORCE / K_DESIRED[1, 1])


def test_task_and_force_changes_move_the_target_without_a_jump() -> None:
    settings = controller_settings()
    ctl = ComplianceController(GEOMETRY, settings)
    q = FINGER.inverse((float(EXP["experiment.x_start"]), WALL_Y))
    t = 0.0
    desired = []
    for _ in range(3500):  # into the dwell, pressing
        ctl.update(_act(q), None, None, t)
        t += 0.001
    ctl.apply_settings(replace(settings, task=replace(settings.task, x_start=X_MID, x_end=X_MID)), t)
    for _ in range(300):
        ctl.update(_act(q), None, None, t)
        desired.append(ctl.state.tip_desired)
        t += 0.001
    ctl.apply_settings(replace(settings, force=replace(settings.force, target=1.0)), t)
    for _ in range(1000):
        ctl.update(_act(q), None, None, t)
        desired.append(ctl.state.tip_desired)
        t += 0.001
    steps = np.abs(np.diff(np.array(desired), axis=0)).max(axis=0)
    assert steps.max() < 5e-5  # < 0.05 mm per 1 ms cycle
    assert ctl.state.penetration == pytest.approx(1.0 / K_DESIRED[1, 1])


def test_bad_pots_stop_commanding_and_a_failing_pot_is_left_out() -> None:
    settings = hold_settings("joint_based+correction", (X_MID, WALL_Y - 0.01))
    ctl = ComplianceController(GEOMETRY, settings)
    q = FINGER.inverse((X_MID, WALL_Y - 0.01))
    m = _act(q)
    ctl.update(m, None, None, 0.0)
    bad = m.copy()
    bad[2] += 0.3  # joint 4's pot off by 0.3 rad
    ctl.update(bad, None, None, 0.001)
    st = ctl.state
    assert st.status is ControllerStatus.DEGRADED and st.estimate.suspect == 2
    np.testing.assert_allclose(st.q, q, atol=1e-6)  # the estimate ignores it
    tau = ctl.update(np.array([m[0], np.nan, m[2], m[3]]), None, None, 0.002)
    assert ctl.state.status is ControllerStatus.FAULT and np.all(tau == 0.0)


def test_settings_validation() -> None:
    with pytest.raises(ControllerConfigError, match="positive definite"):
        ControllerSettings(stiffness=Stiffness2(100.0, 500.0, 100.0))
    with pytest.raises(ControllerConfigError, match="k_min"):
        ControllerSettings(k_min=5.0, k_max=1.0)
    with pytest.raises(ControllerConfigError):
        ControllerSettings.from_params({"stiffness.k_yy": math.nan})
    with pytest.raises(ControllerConfigError, match=r"task\.speed"):
        ControllerSettings.from_params({"task.speed": -1.0})
    s = controller_settings()
    assert ControllerSettings.from_params(s.to_params()) == s


def test_check_stiffness_names_nearest_achievable() -> None:
    s = controller_settings()
    ok = s.check_stiffness(FINGER)
    assert ok.ok, ok.reason
    bad = s.check_stiffness(FINGER, Stiffness2(5000.0, 0.0, 50000.0), anchor=s.stiffness)
    assert not bad.ok and "nearest achievable" in bad.reason
    assert bad.nearest.is_positive_definite()
    assert s.check_stiffness(FINGER, bad.nearest).ok  # the nearest value is realisable
    notpd = s.check_stiffness(FINGER, Stiffness2(100.0, 500.0, 100.0))
    assert not notpd.ok and notpd.nearest.is_positive_definite()


# ------------------------------------------------------------- against the plant
def _measure(case: str, loaded: bool, **changes: object) -> tuple[np.ndarray, float]:
    point = (X_MID, WALL_Y)
    changes.setdefault("velocity_cutoff", 0.0)  # damp with the plant's joint rates (the law, not the sensing)
    if loaded:
        # The wall task pressing at X_MID (no slide), the wall's 3 N reaction applied as a force.
        base = controller_settings()
        task = replace(
            base.task,
            mode=TaskMode.WALL_SLIDE,
            x_start=X_MID,
            x_end=X_MID,
            approach_time=0.2,
            dwell_time=0.0,
            back_and_forth=False,
        )
        settings = replace(base, task=task, **CASES[case], **changes)
    else:
        settings = hold_settings(case, point, **changes)
    base_force = (0.0, 0.0)
    if loaded:
        # The wall's reaction: the y force the springs push with at the contact pose (about 3 N;
        # eq 41 is first order in the 6 mm penetration), from the same law driven at that pose.
        probe = ComplianceController(GEOMETRY, settings)
        qc = FINGER.inverse(point)
        for i in range(1500):
            probe.update(_act(qc), np.zeros(4), None, 0.001 * i)
        base_force = (0.0, -probe.state.tip_force[1])
    ctl = ComplianceController(GEOMETRY, settings)
    plant = make_plant(frictionless=True, wall=False, start=point)
    loop = Loop(plant, ctl, "true")
    K = measure_stiffness(loop, base_force=base_force, settle=0.4)
    if loaded and case == "joint_based+correction":
        tip = loop.settle(0.3)
        assert abs(tip[1] - WALL_Y) < 2e-4  # it sits where it would press the wall
    return K, stiffness_error(K, K_DESIRED)


@pytest.mark.slow
@pytest.mark.parametrize("loaded", [False, True], ids=["unloaded", "pressing 3 N"])
def test_realised_stiffness_on_plant(loaded: bool) -> None:
    label = "pressing 3 N" if loaded else "unloaded"
    results = {}
    for case in CASES:
        K, err = _measure(case, loaded)
        results[case] = err
        print(
            f"\n[{label}] {case}: measured K = {np.array2string(K, precision=1)} N/m, error {100 * err:.2f} %"
        )
        assert np.all(np.isfinite(K))
    K, err = _measure("joint_based+correction", loaded, stiffness_pose="measured")
    print(
        f"\n[{label}] joint_based+correction, k scheduled on the measured pose: measured K = "
        f"{np.array2string(K, precision=1)} N/m, error {100 * err:.2f} %"
    )
    assert results["joint_based+correction"] < 0.05
