"""The per-cycle scalar path against the array references and finite differences.

* :class:`ScalarFiveBar` against :class:`FiveBar` over the workspace (inverse,
  forward, closure rates, G, H, tip, condition, the errors), and G, H against
  central differences of its own inverse kinematics;
* :func:`synthesize_flat` against ``synthesize_joint_stiffness``;
* :class:`PrestressTracker` against the ten-candidate :func:`prestress` along
  a path on which the active set changes;
* the estimator's float path against :meth:`JointStateEstimator.estimate`,
  and its joint rates against :meth:`JointStateEstimator.velocities`;
* the lazily built controller state against eq 34 recomputed with the
  arrays, and the cheap ``status`` / ``message`` against it.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from finger_control.controller import ComplianceController, ControllerStatus
from finger_control.controller_settings import ControllerSettings
from finger_control.errors import FingerKinematicsError, StiffnessInfeasibleError
from finger_control.estimation import JointStateEstimator
from finger_control.fivebar_scalar import ScalarFiveBar, hessian_planes, jacobian_rows
from finger_control.hybrid_task import TaskMode, TaskSettings
from finger_control.joint_synthesis import synthesize_flat
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.prestress import PrestressTracker, choose_signs, prestress
from finger_control.stiffness import operational_stiffness, synthesize_joint_stiffness

REPO = Path(__file__).resolve().parents[2]
ACT = list(ACTUATED_JOINTS)


@pytest.fixture(scope="module")
def geometry() -> FiveBarGeometry:
    return FiveBarGeometry.from_params_file(REPO / "config" / "finger.yaml")


@pytest.fixture(scope="module")
def finger(geometry: FiveBarGeometry) -> FiveBar:
    return FiveBar(geometry)


@pytest.fixture(scope="module")
def kin(geometry: FiveBarGeometry) -> ScalarFiveBar:
    return ScalarFiveBar(geometry)


def _tips(finger: FiveBar, n: int, seed: int = 4) -> list[tuple[float, float]]:
    """``n`` reachable tips of the working mode [m], uniform over a box around the task."""
    rng = np.random.default_rng(seed)
    out: list[tuple[float, float]] = []
    while len(out) < n:
        x, y = float(rng.uniform(-0.045, 0.025)), float(rng.uniform(0.055, 0.115))
        try:
            finger.inverse((x, y))
        except FingerKinematicsError:
            continue
        out.append((x, y))
    return out


def test_inverse_and_forward_match_the_reference(finger: FiveBar, kin: ScalarFiveBar) -> None:
    for x, y in _tips(finger, 300):
        q_ref = finger.inverse((x, y))
        q = kin.inverse(x, y)
        np.testing.assert_allclose(q, q_ref, rtol=0.0, atol=1e-14)
        qf, rates = kin.forward(q[0], q[2])
        np.testing.assert_allclose(qf, finger.forward((q[0], q[2])), rtol=0.0, atol=1e-14)
        jc = finger.closure_jacobian(q_ref)
        # Rows: theta2 = Phi - theta1, theta4 = psi - theta3.
        expected = (jc[1, 0] + 1.0, jc[1, 1], jc[3, 0], jc[3, 1] + 1.0)
        np.testing.assert_allclose(rates, expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(kin.closure_rates(q), expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(kin.tip(q[0], q[1]), (x, y), atol=1e-12)
        assert kin.condition(q) == pytest.approx(finger.condition_number(q_ref), rel=1e-12)


def test_jacobian_and_hessian_match_the_reference(finger: FiveBar, kin: ScalarFiveBar) -> None:
    for x, y in _tips(finger, 300, seed=5):
        q = kin.inverse(x, y)
        g, h = kin.derivatives(q)
        np.testing.assert_allclose(jacobian_rows(g), finger.actuated_jacobian(q), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(hessian_planes(h), finger.actuated_hessian(q), rtol=1e-12, atol=1e-9)
        assert kin.jacobian(q) == g
        q2, g2, h2 = kin.inverse_derivatives(x, y)
        assert q2 == q and g2 == g and h2 == h
        assert kin.inverse_derivatives(x, y, hessian=False)[2] is None


def test_jacobian_and_hessian_against_finite_differences(finger: FiveBar, kin: ScalarFiveBar) -> None:
    """G = d phi / du and H = d G / du by central differences of the scalar inverse itself."""
    step = 1e-6  # [m]
    for x, y in _tips(finger, 60, seed=6):
        g, h = kin.derivatives(kin.inverse(x, y))
        G = np.array(jacobian_rows(g))
        H = np.array(hessian_planes(h))
        for axis in range(2):
            du = (step, 0.0) if axis == 0 else (0.0, step)
            qp = np.array(kin.inverse(x + du[0], y + du[1]))[ACT]
            qm = np.array(kin.inverse(x - du[0], y - du[1]))[ACT]
            dphi = np.array([math.remainder(a - b, 2 * math.pi) for a, b in zip(qp, qm, strict=True)])
            np.testing.assert_allclose(dphi / (2 * step), G[:, axis], rtol=1e-5, atol=1e-4)
            gp = np.array(jacobian_rows(kin.jacobian(kin.inverse(x + du[0], y + du[1]))))
            gm = np.array(jacobian_rows(kin.jacobian(kin.inverse(x - du[0], y - du[1]))))
            np.testing.assert_allclose((gp - gm) / (2 * step), H[:, :, axis], rtol=1e-4, atol=1e-2)


def test_condition_check_at_the_bound_is_the_condition_numbers(geometry: FiveBarGeometry) -> None:
    """On poses bisected onto cond = max_condition (to a few ulps), forward and inverse accept exactly
    those whose condition number (:meth:`ScalarFiveBar.condition`, the former check) is within the bound."""
    bound = 4.0
    geo = replace(geometry, max_condition=bound)
    kin, wide = ScalarFiveBar(geo), ScalarFiveBar(replace(geometry, max_condition=1e9))
    rng = np.random.default_rng(14)
    pairs = 0
    accepted = rejected = 0
    inv_seen = {True: 0, False: 0}
    while pairs < 40:
        t1, t3 = (float(v) for v in rng.uniform(-math.pi, math.pi, 2))
        t3b = t3 + float(rng.uniform(-0.5, 0.5))
        try:
            ca = wide.condition(wide.forward(t1, t3)[0]) - bound
            cb = wide.condition(wide.forward(t1, t3b)[0]) - bound
        except FingerKinematicsError:
            continue
        if ca * cb >= 0.0:
            continue
        lo, hi = (t3, t3b) if ca < 0.0 else (t3b, t3)
        try:
            for _ in range(80):  # onto the bound
                mid = 0.5 * (lo + hi)
                if wide.condition(wide.forward(t1, mid)[0]) <= bound:
                    lo = mid
                else:
                    hi = mid
        except FingerKinematicsError:
            continue
        pairs += 1
        for t in (lo, hi, math.nextafter(lo, hi), math.nextafter(hi, lo)):
            q = wide.forward(t1, t)[0]
            if kin.condition(q) <= bound:
                assert kin.forward(t1, t)[0] == q
                accepted += 1
            else:
                with pytest.raises(FingerKinematicsError, match="singular"):
                    kin.forward(t1, t)
                rejected += 1
            # inverse decides on its own pose of the same tip, by the same rule
            x, y = wide.tip(q[0], q[1])
            qi = wide.inverse(x, y)
            if kin.condition(qi) <= bound:
                assert kin.inverse(x, y) == qi
                inv_seen[True] += 1
            else:
                with pytest.raises(FingerKinematicsError, match="singular"):
                    kin.inverse(x, y)
                inv_seen[False] += 1
    assert accepted > 20 and rejected > 20
    assert inv_seen[True] > 20 and inv_seen[False] > 20


def test_inverse_motion_is_g_and_h_along_the_path(finger: FiveBar, kin: ScalarFiveBar) -> None:
    """theta1', theta3' = rows 1, 3 of G u' and theta1'', theta3'' of G u'' + u'^T H u' (eqs 30, 35),
    and both equal differences of the inverse kinematics along u(t) = u0 + u' t + u'' t^2 / 2."""
    rng = np.random.default_rng(12)
    h = 1e-5  # [s]
    for x, y in _tips(finger, 80, seed=13):
        vx, vy, ax, ay = (float(v) for v in rng.normal(0.0, 0.05, 4))
        q, w1, w3, a1, a3 = kin.inverse_motion(x, y, vx, vy, ax, ay)
        assert q == kin.inverse(x, y)
        g, hh = kin.derivatives(q)
        G, H = np.array(jacobian_rows(g)), np.array(hessian_planes(hh))
        v, a = np.array([vx, vy]), np.array([ax, ay])
        np.testing.assert_allclose([w1, w3], (G @ v)[:2], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose([a1, a3], (G @ a + H @ v @ v)[:2], rtol=1e-10, atol=1e-10)

        def joints(t: float, x: float = x, y: float = y, v: np.ndarray = v, a: np.ndarray = a) -> np.ndarray:
            u = np.array([x, y]) + v * t + 0.5 * a * t * t
            qq = kin.inverse(float(u[0]), float(u[1]))
            return np.array([qq[0], qq[2]])

        qm, q0, qp = joints(-h), joints(0.0), joints(h)
        np.testing.assert_allclose([w1, w3], (qp - qm) / (2 * h), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose([a1, a3], (qp - 2 * q0 + qm) / (h * h), rtol=1e-3, atol=1e-3)


def test_errors_match_the_reference(finger: FiveBar, kin: ScalarFiveBar) -> None:
    g = finger.geometry
    far = (g.l1 + g.l2 + 0.01, 0.0)
    with pytest.raises(FingerKinematicsError, match="out of reach") as ref:
        finger.inverse(far)
    with pytest.raises(FingerKinematicsError, match="out of reach") as got:
        kin.inverse(*far)
    assert str(got.value) == str(ref.value)
    with pytest.raises(FingerKinematicsError, match="cannot close"):
        kin.forward(math.pi, 0.0)
    # Every failing forward solution of the reference fails here too, with the same message.
    rng = np.random.default_rng(9)
    failures = 0
    for _ in range(400):
        t1, t3 = (float(v) for v in rng.uniform(-math.pi, math.pi, 2))
        try:
            finger.forward((t1, t3))
        except FingerKinematicsError as err:
            failures += 1
            with pytest.raises(FingerKinematicsError) as mine:
                kin.forward(t1, t3)
            assert str(mine.value) == str(err)
            continue
        np.testing.assert_allclose(kin.forward(t1, t3)[0], finger.forward((t1, t3)), atol=1e-14)
    assert failures > 20


@pytest.mark.parametrize("bound", [2.5, 4.0, 10.0])
def test_condition_check_matches_the_condition_number(geometry: FiveBarGeometry, bound: float) -> None:
    """forward and inverse refuse a pose exactly when the reference's cond exceeds max_condition
    (the scalar test compares |s5 J|_F^2 with (c + 1/c) |det|, no condition number; bounds that cut
    through the workspace, so both sides are seen)."""
    geo = replace(geometry, max_condition=bound)
    ref, kin = FiveBar(geo), ScalarFiveBar(geo)
    wide = FiveBar(replace(geometry, max_condition=1e9))
    rng = np.random.default_rng(11)
    seen = {True: 0, False: 0}
    for _ in range(1500):
        t1, t3 = (float(v) for v in rng.uniform(-math.pi, math.pi, 2))
        try:
            q = wide.forward((t1, t3))
        except FingerKinematicsError:
            continue  # cannot close, or another mode: not the condition
        ok = ref.condition_number(q) <= bound
        if abs(ref.condition_number(q) - bound) < 1e-9 * bound:
            continue  # on the bound itself the two sides of the rounding may differ
        seen[ok] += 1
        if ok:
            assert kin.forward(t1, t3)[0] == pytest.approx(tuple(ref.forward((t1, t3))), abs=1e-14)
            tip = wide.tip(q)
            assert kin.inverse(float(tip[0]), float(tip[1])) == pytest.approx(tuple(q), abs=1e-9)
        else:
            with pytest.raises(FingerKinematicsError, match="singular") as mine:
                kin.forward(t1, t3)
            with pytest.raises(FingerKinematicsError) as theirs:
                ref.forward((t1, t3))
            assert str(mine.value) == str(theirs.value)
            tip = wide.tip(q)
            with pytest.raises(FingerKinematicsError, match="singular"):
                kin.inverse(float(tip[0]), float(tip[1]))
    assert seen[True] > 20 and seen[False] > 20


def test_flat_synthesis_matches_the_reference(finger: FiveBar, kin: ScalarFiveBar) -> None:
    rng = np.random.default_rng(3)
    checked = infeasible = 0
    equal = 0
    for n, (x, y) in enumerate(_tips(finger, 200, seed=7)):
        g, h = kin.derivatives(kin.inverse(x, y))
        K = (float(rng.uniform(2000, 6000)), float(rng.uniform(-200, 200)), float(rng.uniform(300, 900)))
        tau = tuple(float(v) for v in rng.uniform(-0.2, 0.2, 4))
        w = tuple(float(v) for v in rng.uniform(0.5, 2.0, 4))
        if n % 3 == 1:
            w = (w[0],) * 4  # equal weights: the path without W (k40 does not depend on w)
            equal += 1
        Km = np.array([[K[0], K[1]], [K[1], K[2]]])
        G, H = np.array(jacobian_rows(g)), np.array(hessian_planes(h))
        try:
            ref = synthesize_joint_stiffness(G, H, Km, np.array(tau), np.array(w), 0.1, 100.0)
        except StiffnessInfeasibleError:
            with pytest.raises(StiffnessInfeasibleError):
                synthesize_flat(g, h, K, tau, w, 0.1, 100.0)  # type: ignore[arg-type]
            infeasible += 1
            continue
        k = synthesize_flat(g, h, K, tau, w, 0.1, 100.0)  # type: ignore[arg-type]
        np.testing.assert_allclose(k, ref, rtol=1e-7, atol=1e-9)
        # eq 34 with these k and tau gives K back.
        np.testing.assert_allclose(operational_stiffness(G, H, k, tau), Km, rtol=1e-7, atol=1e-6)
        checked += 1
    assert checked > 50 and equal > 20


def test_prestress_tracker_follows_the_enumeration(kin: ScalarFiveBar) -> None:
    """Along a random walk of G (the active set changes on it) the tracker gives the enumerated optimum."""
    rng = np.random.default_rng(12)
    g0 = np.array(kin.jacobian(kin.inverse(-0.01, 0.09)))
    signs = choose_signs(jacobian_rows(tuple(g0)), 0.03)  # type: ignore[arg-type]
    assert signs is not None
    tracker = PrestressTracker(signs, 0.03)
    actives = set()
    compared = none = 0
    g = g0.copy()
    for _ in range(600):
        g = g + rng.normal(0.0, 0.03, 8) * np.abs(g0).mean()
        gt = tuple(float(v) for v in g)
        ref = prestress(jacobian_rows(gt), signs, 0.03)  # type: ignore[arg-type]
        got = tracker.solve(gt)  # type: ignore[arg-type]
        if ref is None:
            assert got is None
            none += 1
            continue
        actives.add(tracker._active)
        assert got is not None
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.array(jacobian_rows(gt)).T @ np.array(got), 0.0, atol=1e-10)  # type: ignore[arg-type]
        compared += 1
    assert compared > 100
    assert len(actives) > 1, f"the walk should change the active set, saw {actives}"


def test_fused_pose_matches_estimate_and_rates_match_velocities(finger: FiveBar) -> None:
    rng = np.random.default_rng(2)
    fast, ref = JointStateEstimator(finger), JointStateEstimator(finger)
    for x, y in _tips(finger, 60, seed=8):
        q = finger.inverse((x, y))
        m = q[ACT] + rng.normal(0.0, 2e-3, 4)
        m[int(rng.integers(4))] += 0.3 if rng.random() < 0.3 else 0.0  # sometimes a pot off
        fused = fast.fuse((float(m[0]), float(m[1]), float(m[2]), float(m[3])), (float(q[0]), float(q[2])))
        est = ref.estimate(m, initial=(q[0], q[2]))
        assert fused.suspect == est.suspect and fused.consistent == est.consistent
        np.testing.assert_allclose(fused.q, est.q, rtol=0.0, atol=1e-15)
        e2 = fused.to_estimate()
        assert e2.rms == est.rms and e2.residual == est.residual and e2.iterations == est.iterations
        v = rng.normal(0.0, 0.5, 4)
        rates = fast.actuated_rates(
            fused.rates, (float(v[0]), float(v[1]), float(v[2]), float(v[3])), fused.suspect
        )
        np.testing.assert_allclose(rates, ref.velocities(est.q, v, est.suspect)[ACT], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("scheme", ["joint_based", "operational"])
def test_lazy_state_is_eq34_at_the_measured_pose(
    finger: FiveBar, geometry: FiveBarGeometry, scheme: str
) -> None:
    """The reported realised K and tip force, computed when ``state`` is read, are eq 34 / eq 28."""
    task = TaskSettings(mode=TaskMode.HOLD, hold_x=-0.01, hold_y=0.085, approach_time=0.05)
    settings = ControllerSettings(scheme=scheme, task=task, velocity_cutoff=1000.0, prestress=0.03)
    ctl = ComplianceController(geometry, settings)
    assert ctl.state is None and ctl.status is ControllerStatus.IDLE
    q = finger.inverse((-0.012, 0.083))
    for i in range(200):
        ctl.update(tuple(float(v) for v in q[ACT]), None, None, 0.001 * i)
    assert ctl.status is ControllerStatus.RUNNING and ctl.message == ""
    st = ctl.state
    assert st is not None and st is ctl.state  # built once per update
    assert st.status is ctl.status
    G, H = finger.actuated_jacobian(st.estimate.q), finger.actuated_hessian(st.estimate.q)
    if scheme == "joint_based":
        expected = operational_stiffness(G, H, st.joint_stiffness, st.tau_spring)
    else:
        # K_phiphi = J^T K J at the hold target (the scheduling pose), mapped at the measured pose.
        Kd = np.array(st.stiffness_desired.as_rows())
        J = finger.forward_jacobian(finger.inverse((task.hold_x, task.hold_y)))
        kphi = J.T @ Kd @ J
        expected = G[:2].T @ kphi @ G[:2] - np.einsum("i,iab->ab", np.array(st.tau_spring), H)
    np.testing.assert_allclose(np.array(st.stiffness_realised), expected, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(st.tip_force, G.T @ np.array(st.tau_spring), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(st.tip, finger.tip(q), atol=1e-9)
    # A failing pot is visible through the cheap properties without building the state.
    bad = q[ACT].copy()
    bad[2] += 0.3
    ctl.update(tuple(float(v) for v in bad), None, None, 0.3)
    assert ctl.status is ControllerStatus.DEGRADED and "joint 4" in ctl.message
    assert ctl.state is not None and ctl.state.message == ctl.message


def test_moving_plan_lags_the_synthesis_by_at_most_two_cycles(
    finger: FiveBar, geometry: FiveBarGeometry
) -> None:
    """While the planned pose moves, plan and synthesis cycles alternate: k is eq 40 at the plan of
    this cycle or of one of the two before, and it stays within 0.2 % of this cycle's."""
    task = TaskSettings(back_and_forth=True, dwell_time=0.0, approach_time=0.2, speed=0.02)
    settings = ControllerSettings(preload_correction=False, prestress=0.0, velocity_cutoff=1000.0, task=task)
    ctl = ComplianceController(geometry, settings)
    wall_y = task.wall_y
    Km = np.array(settings.stiffness.as_rows())
    w = np.array(settings.weights)

    def k_at(uc: tuple[float, float]) -> np.ndarray:
        q = finger.inverse(uc)
        G, H = finger.actuated_jacobian(q), finger.actuated_hessian(q)
        return synthesize_joint_stiffness(G, H, Km, np.zeros(4), w, settings.k_min, settings.k_max)

    history: list[np.ndarray] = []
    worst = 0.0
    lags = set()
    q = finger.inverse((task.x_start, wall_y - 0.005))
    for i in range(1500):
        st = ctl.state
        if st is not None and st.phase.value != "approach":
            q = finger.inverse((st.tip_desired[0], wall_y))  # the tip rests on the wall
        ctl.update(tuple(float(v) for v in q[ACT]), None, None, 0.001 * i)
        st = ctl.state
        assert st is not None
        history.append(k_at((st.tip_desired[0], min(st.tip_desired[1], wall_y))))
        if i < 300:  # past the approach and its first slide cycles only
            continue
        k = np.array(st.joint_stiffness)
        errs = [float(np.max(np.abs(k - h))) for h in history[-3:]]
        lag = int(np.argmin(errs[::-1]))
        assert min(errs) < 1e-9 * float(np.max(np.abs(k))), f"cycle {i}: k is none of the last three plans'"
        lags.add(lag)
        worst = max(worst, errs[-1] / float(np.max(np.abs(k))))
    assert lags <= {0, 1, 2} and len(lags) > 1
    assert worst < 2e-3
