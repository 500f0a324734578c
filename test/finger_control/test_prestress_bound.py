"""The prestress as a bound on the total torques (seed 001 eq 14; ``DeadZoneGuard.hold``), pure core.

* the held torques are the optimum of ``min ||delta|| s.t. C^T delta = 0,
  s_i (tau_i + delta_i) >= bound_i`` (against scipy's SLSQP and a grid of the
  null space), add no tip force (``G^T delta = 0`` with ``G`` of the kinematics,
  which is checked against finite differences of the inverse kinematics);
* the sides follow the load, with hysteresis inside the band (no chattering);
* zero load gives the pure prestress of :func:`finger_control.prestress.prestress`;
* in the controller: prestress 0 is the plain spring-damper law (no term at all),
  and with the prestress on the wall slide every total is at least the prestress
  from zero on the load's side, each joint changing side at most once;
* the same on three actuators (one drive out): ``hold_three`` on the prestress line.
"""

from __future__ import annotations

import itertools
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

sys.path.insert(0, str(Path(__file__).resolve().parent))

from controller_harness import controller_settings, shared_params

from finger_control.controller import ComplianceController, ControllerStatus, JointBasedLaw, LawConfig, _Cycle
from finger_control.dead_zone import DeadZoneGuard, smallest_push
from finger_control.fivebar_scalar import ScalarFiveBar, jacobian_rows
from finger_control.hybrid_task import TaskMode
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.prestress import choose_signs, null_projector, prestress
from finger_control.stiffness_ramp import Stiffness2
from finger_control.three_actuators import hold_three, prestress_direction

GEOMETRY = FiveBarGeometry.from_params(shared_params())
FINGER = FiveBar(GEOMETRY)
ACT = list(ACTUATED_JOINTS)
DT = 0.001

Quad = tuple[float, float, float, float]


def _q4(v: np.ndarray) -> Quad:
    return float(v[0]), float(v[1]), float(v[2]), float(v[3])


def _pose(rng: np.random.Generator) -> tuple[np.ndarray, tuple[float, ...]]:
    """A random reachable pose (5,) [rad] and the flat closure rows C (8) [rad/rad]."""
    q = FINGER.inverse((rng.uniform(-0.03, 0.01), rng.uniform(0.07, 0.095)))
    c = FINGER.closure_jacobian(q)[ACT]
    return q, tuple(c.ravel().tolist())


def _qp(C: np.ndarray, tau: np.ndarray, bound: np.ndarray, sides: np.ndarray) -> np.ndarray | None:
    """The reference optimum by SLSQP on the null space of C^T (None: infeasible)."""
    N = np.linalg.svd(C.T)[2][2:].T  # orthonormal basis of the null space (4 x 2)
    cons = {
        "type": "ineq",
        "fun": lambda w: sides * (tau + N @ w) - bound,
        "jac": lambda w: sides[:, None] * N,
    }
    best = None
    for w0 in (np.zeros(2), np.array([0.3, 0.0]), np.array([0.0, 0.3]), np.array([-0.3, -0.3])):
        res = minimize(
            lambda w: float(w @ w), w0, jac=lambda w: 2.0 * w, constraints=[cons], method="SLSQP",
            options={"ftol": 1e-14, "maxiter": 500},
        )
        feasible = res.success and np.all(sides * (tau + N @ res.x) >= bound - 1e-9)
        if feasible and (best is None or res.x @ res.x < best @ best):
            best = res.x
    return None if best is None else N @ best


def test_actuated_jacobian_matches_finite_differences() -> None:
    """G = d(phi)/du of the four actuated joints, the map whose null space carries the push."""
    rng = np.random.default_rng(3)
    for _ in range(5):
        u = np.array([rng.uniform(-0.03, 0.01), rng.uniform(0.07, 0.095)])
        G = FINGER.actuated_jacobian(FINGER.inverse(u))
        h = 1e-6
        fd = np.column_stack(
            [
                (FINGER.inverse(u + h * e)[ACT] - FINGER.inverse(u - h * e)[ACT]) / (2.0 * h)
                for e in (np.array([1.0, 0.0]), np.array([0.0, 1.0]))
            ]
        )
        np.testing.assert_allclose(G, fd, rtol=1e-6, atol=1e-6)


def test_hold_is_the_optimum_of_its_quadratic_programme_and_adds_no_tip_force() -> None:
    rng = np.random.default_rng(21)
    pushed = 0
    for _ in range(120):
        q, c8 = _pose(rng)
        C = np.array(c8).reshape(4, 2)
        G = FINGER.actuated_jacobian(q)
        load = rng.uniform(-0.15, 0.15, 4)
        tau = load + rng.normal(0.0, 0.03, 4)  # a damping part on top of the load
        bound = np.maximum(rng.uniform(0.0, 0.03, 4), rng.uniform(0.0, 0.05))
        guard = DeadZoneGuard()
        sides = np.array(guard.load_sides(_q4(load), _q4(bound), (1, 1, 1, 1)))
        held = np.array(guard.hold(c8, _q4(tau), _q4(load), _q4(bound), (1, 1, 1, 1)))  # type: ignore[arg-type]
        if np.all(sides * tau >= bound):
            np.testing.assert_array_equal(held, tau)  # nothing to do: nothing touched
            continue
        delta = held - tau
        if not delta.any():
            assert _qp(C, tau, bound, sides) is None  # none of the patterns admits a push
            continue
        np.testing.assert_allclose(G.T @ delta, 0.0, atol=1e-12)  # no tip force
        used = np.sign(held)
        assert np.all(used * held >= bound * (1.0 - 1e-9))
        ref = _qp(C, tau, bound, used)
        assert ref is not None
        np.testing.assert_allclose(delta, ref, atol=2e-7)
        if np.array_equal(used, sides):
            pushed += 1
        else:
            assert _qp(C, tau, bound, sides) is None  # other sides only when the load's admit none
        # a grid of the null space finds nothing smaller that is admissible
        N = np.linalg.svd(C.T)[2][2:].T
        w = rng.uniform(-0.4, 0.4, (20000, 2))
        cand = w @ N.T
        ok = np.all(used * (tau + cand) >= bound, axis=1)
        if ok.any():
            assert np.linalg.norm(cand[ok], axis=1).min() >= np.linalg.norm(delta) - 1e-12
    assert pushed > 40


def test_hold_falls_back_to_the_smallest_push_over_the_open_sides() -> None:
    """When the load's sides admit no push: the other sides of the joints short of their bound whose load
    is inside the band, the pattern with the smallest push (the reference: the plain enumeration of the
    ten candidates per pattern, zero when a pattern already holds); a load outside keeps its sign."""
    rng = np.random.default_rng(17)
    fallbacks = zero = 0
    for _ in range(1500):
        _, c8 = _pose(rng)
        P = null_projector(np.array(c8).reshape(4, 2).tolist())
        assert P is not None
        load = rng.uniform(-0.06, 0.06, 4)
        tau = load + rng.normal(0.0, 0.06, 4)
        bound = (0.03, 0.03, 0.03, 0.03)
        guard = DeadZoneGuard()
        sides = guard.load_sides(_q4(load), bound, (1, 1, 1, 1))
        held = np.array(guard.hold(c8, _q4(tau), _q4(load), bound, (1, 1, 1, 1)))  # type: ignore[arg-type]
        primary, _ = smallest_push(P, _q4(tau), bound, sides)
        if primary is not None:
            np.testing.assert_allclose(held, tau + np.array(primary), rtol=0.0, atol=1e-12)
            continue
        short = [i for i in range(4) if sides[i] * tau[i] < 0.03]
        open_ = [i for i in short if abs(load[i]) < 0.03]
        best = None
        for flips in itertools.product((1, -1), repeat=len(open_)):
            s = list(sides)
            for i, f in zip(open_, flips, strict=True):
                s[i] *= f
            d, _ = smallest_push(P, _q4(tau), bound, (s[0], s[1], s[2], s[3]))
            if d is not None and (best is None or np.linalg.norm(d) < np.linalg.norm(best)):
                best = np.array(d)
        if best is None:
            np.testing.assert_array_equal(held, tau)  # nothing admits a push: nothing pushed
            continue
        fallbacks += 1
        zero += not best.any()
        np.testing.assert_allclose(held, tau + best, rtol=0.0, atol=1e-12)
        for i in range(4):
            if abs(load[i]) >= 0.03:
                assert np.sign(held[i]) == np.sign(load[i])  # a load outside the band keeps its sign
    assert fallbacks > 100 and zero > 10  # 300 and 36 of the 1500 cases here


def test_zero_load_is_the_pure_prestress() -> None:
    """With no load the bound max(db, m) = m gives the smallest prestress of the chosen pattern."""
    rng = np.random.default_rng(4)
    for _ in range(20):
        q, c8 = _pose(rng)
        rows = jacobian_rows(c8)  # type: ignore[arg-type]
        signs = choose_signs(rows, 0.03)
        assert signs is not None
        ref = prestress(rows, signs, 0.03)
        assert ref is not None
        held = DeadZoneGuard().hold(c8, (0.0,) * 4, (0.0,) * 4, (0.03,) * 4, signs)  # type: ignore[arg-type]
        np.testing.assert_allclose(held, ref, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(FINGER.actuated_jacobian(q).T @ np.array(held), 0.0, atol=1e-12)


def test_sides_follow_the_load_with_hysteresis() -> None:
    """A load swept through zero and back, with noise of half the band: each joint's side changes once per
    sweep, when the load leaves the band on the other side; the totals never sit inside it."""
    rng = np.random.default_rng(8)
    _, c8 = _pose(rng)
    bound = (0.03, 0.03, 0.03, 0.03)
    guard = DeadZoneGuard()
    base = np.array([0.1, -0.12, 0.09, 0.2])
    ramp = np.concatenate([np.linspace(0.1, -0.1, 400), np.linspace(-0.1, 0.1, 400)])
    side_changes = 0
    prev_side = None
    for k, r in enumerate(ramp):
        load = base.copy()
        load[0] = r + rng.uniform(-0.015, 0.015)  # joint 1 crosses zero twice, with noise
        tau = load + rng.normal(0.0, 0.005, 4)
        held = np.array(guard.hold(c8, _q4(tau), _q4(load), bound, None))  # type: ignore[arg-type]
        side = guard.load_sides(_q4(load), bound, None)
        assert np.all(np.abs(held) >= 0.03 * (1.0 - 1e-9)), (k, held)
        assert np.sign(held[0]) == side[0]
        if -0.03 < load[0] < 0.03 and prev_side is not None:
            assert side[0] == prev_side  # inside the band: the side of the cycle before
        if prev_side is not None and side[0] != prev_side:
            side_changes += 1
            assert abs(load[0]) >= 0.03  # it changes only outside the band
        prev_side = side[0]
    assert side_changes == 2


def _cycle(rng: np.random.Generator, zone: Quad) -> _Cycle:
    kin = ScalarFiveBar(GEOMETRY)
    q = FINGER.inverse((rng.uniform(-0.03, 0.01), rng.uniform(0.07, 0.095)))
    ctx = _Cycle()
    ctx.err = _q4(rng.normal(0.0, 0.02, 4))
    ctx.rates = _q4(rng.normal(0.0, 0.3, 4))
    ctx.K = Stiffness2(400.0, 0.0, 500.0)
    ctx.gp = kin.jacobian(tuple(float(v) for v in q))  # type: ignore[arg-type]
    ctx.errp = ctx.err
    ctx.c = tuple(FINGER.closure_jacobian(q)[ACT].ravel().tolist())  # type: ignore[assignment]
    ctx.zone = zone
    return ctx


def test_prestress_zero_is_the_plain_spring_damper_law() -> None:
    """prestress 0: tau = clip(k e - d r) exactly (the law of before the change: no term added)."""
    rng = np.random.default_rng(12)
    settings = controller_settings(prestress=0.0)
    law = JointBasedLaw(LawConfig.from_settings(settings), settings)
    assert not law.needs_closure_rows
    lim, d = settings.torque_limit, settings.damping
    for _ in range(200):
        ctx = _cycle(rng, settings.deadband_compensation)
        out = law.compute(ctx)
        k = out.k
        for i in range(4):
            s = min(lim[i], max(-lim[i], k[i] * ctx.err[i]))
            assert out.tau_spring[i] == s
            assert out.tau[i] == min(lim[i], max(-lim[i], s - d[i] * ctx.rates[i]))


def test_prestress_law_is_the_spring_damper_law_held() -> None:
    """prestress m: tau = clip(hold(clip(k e - d r))), the bound max(db, m), the sides from the springs."""
    rng = np.random.default_rng(13)
    settings = controller_settings(prestress=0.04)
    law = JointBasedLaw(LawConfig.from_settings(settings), settings)
    plain = JointBasedLaw(LawConfig.from_settings(replace(settings, prestress=0.0)), settings)
    guard = DeadZoneGuard()
    bound = tuple(max(z, 0.04) for z in settings.deadband_compensation)
    preferred = None
    for i in range(100):
        ctx = _cycle(rng, settings.deadband_compensation)
        ref = plain.compute(ctx)
        if i == 0:
            preferred = choose_signs(jacobian_rows(ctx.c), 0.04)  # type: ignore[arg-type]
        held = guard.hold(ctx.c, ref.tau, ref.tau_spring, bound, preferred)  # type: ignore[arg-type]
        lim = settings.torque_limit
        expected = [min(lim[j], max(-lim[j], held[j])) for j in range(4)]
        assert np.all(np.abs(np.array(expected)) >= np.array(bound) * (1.0 - 1e-9))
        out = law.compute(ctx)
        assert out.tau_spring == ref.tau_spring
        np.testing.assert_allclose(out.tau, expected, rtol=0.0, atol=1e-15)


def _slide(prestress_value: float, damping: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(commanded torques, their damping part, spring torques) past the soft start of a wall slide, the
    measured tip following the desired one stopped by the wall, with noisy rates through the damping."""
    base = controller_settings()
    task = replace(
        base.task, mode=TaskMode.WALL_SLIDE, speed=0.02, duration=0.0, approach_time=0.8, dwell_time=0.2,
        back_and_forth=False,
    )
    # velocity_cutoff 0: the damping uses the rates given (noisy), not the differentiated pose.
    settings = replace(base, task=task, prestress=prestress_value, damping=(damping,) * 4,
                       deadband_compensation=(0.0,) * 4, velocity_cutoff=0.0)
    ctl = ComplianceController(GEOMETRY, settings)
    rng = np.random.default_rng(2)
    u = np.array([task.x_start, task.wall_y - 0.01])
    n = math.ceil((task.approach_time + task.dwell_time + task.slide_duration() + 0.2) / DT)
    out = []
    for i in range(n):
        q = FINGER.inverse(u)
        # noisy rates consistent with the closure (the estimator keeps those as they are)
        rates = [float(v) for v in FINGER.closure_jacobian(q)[ACT] @ rng.normal(0.0, 0.2, 2)]
        tau = ctl.update([float(v) for v in q[ACT]], rates, None, DT * i)
        st = ctl.state
        assert st is not None and st.status is ControllerStatus.RUNNING
        if DT * i > settings.ramp_time + 0.01:
            out.append((np.asarray(tau).copy(), -damping * np.array(rates), np.array(st.tau_spring)))
        x, y = st.tip_desired
        u = np.array([x, min(y, task.wall_y)])
    return out


@pytest.mark.parametrize("damping", [0.0, 0.05])
def test_wall_slide_holds_every_total_on_its_loads_side(damping: float) -> None:
    """No commanded total (damping of noisy rates included) inside the band, each on its load's side
    while the load is outside it, and few side changes (no chattering)."""
    cycles = _slide(0.03, damping)
    assert len(cycles) > 2000
    cmd = np.array([c for c, _, _ in cycles])
    load = np.array([s for _, _, s in cycles])
    inside = float(np.mean(np.any(np.abs(cmd) < 0.03 * (1.0 - 1e-9), axis=1)))
    if damping == 0.0:
        assert inside == 0.0
    else:
        assert inside < 0.01  # a cycle whose sides admit no push keeps its torques (2 of 2289 here)
    changes = []
    for j in range(4):
        signs = np.sign(cmd[:, j])
        outside = np.abs(load[:, j]) >= 0.03
        # A load outside the band: the total on its side (but in a cycle whose sides admit no push,
        # where the damping noise may carry it across). Inside it the side is held (hysteresis), or
        # moved when the load's sides admit no push.
        wrong = int(np.count_nonzero(signs[outside] != np.sign(load[outside, j])))
        assert wrong <= (0 if damping == 0.0 else 0.01 * max(1, int(outside.sum()))), (j, wrong)
        changes.append(int(np.count_nonzero(np.diff(signs))))
    without = np.array([c for c, _, _ in _slide(0.0, damping)])
    without_changes = [int(np.count_nonzero(np.diff(np.sign(without[:, j])))) for j in range(4)]
    if damping == 0.0:
        assert max(changes) <= 1  # the loads rise from zero once: one side change per joint at most
    else:
        # the noise on the damping makes the unheld torques cross zero many times, the held ones hardly
        assert sum(changes) <= 20 < sum(without_changes), (changes, without_changes)
    assert np.mean(np.any(np.abs(without) < 0.03, axis=1)) > 0.3  # what the bound changes


# ------------------------------------------------------------------ one actuator out: the bound on three


@pytest.mark.parametrize("out", [0, 1, 2, 3])
def test_hold_three_is_the_smallest_push_along_the_prestress_line(out: int) -> None:
    rng = np.random.default_rng(30 + out)
    keep = [j for j in range(4) if j != out]
    checked = 0
    for _ in range(60):
        q, c8 = _pose(rng)
        rows = np.array(c8).reshape(4, 2)
        G = FINGER.actuated_jacobian(q)
        tau = rng.uniform(-0.1, 0.1, 4)
        tau[out] = 0.0
        bound = np.full(4, rng.uniform(0.01, 0.05))
        sides = rng.choice((-1, 1), 4)
        res = hold_three(rows.tolist(), out, tau.tolist(), sides.tolist(), bound.tolist())
        n = np.array(prestress_direction(rows.tolist(), out))
        ts = np.linspace(-3.0, 3.0, 60001)
        line = tau[keep][None, :] + ts[:, None] * n[None, :]
        ok = np.all(sides[keep][None, :] * line >= bound[keep], axis=1)
        if res is None:
            assert not ok.any()
            continue
        held, used = res
        assert tuple(used) == tuple(int(v) for v in sides)  # no flippable actuators given
        delta = np.array(held) - tau
        assert delta[out] == 0.0
        np.testing.assert_allclose(G.T @ delta, 0.0, atol=1e-12)  # no tip force
        assert np.all(sides[keep] * np.array(held)[keep] >= bound[keep] * (1.0 - 1e-9))
        t = float(np.dot(delta[keep], n) / np.dot(n, n))
        if ok.any():
            assert abs(t) <= np.abs(ts[ok]).min() + 1e-4  # nothing admissible is smaller (grid step 1e-4)
        checked += 1
    assert checked > 10


def test_three_actuator_law_holds_the_totals_of_the_three() -> None:
    """Joint 5's drive out, the wall slide: the three totals at least the prestress from zero, on their
    loads' sides, few side changes; the drive out gets nothing; prestress 0: the plain law."""
    base = controller_settings()
    task = replace(
        base.task, mode=TaskMode.WALL_SLIDE, speed=0.02, duration=0.0, approach_time=0.8, dwell_time=0.2,
        back_and_forth=False,
    )
    runs = {}
    for pre in (0.0, 0.03):
        settings = replace(
            base, task=task, prestress=pre, damping=(0.0,) * 4, deadband_compensation=(0.0,) * 4
        )
        ctl = ComplianceController(GEOMETRY, settings)
        ctl.set_actuators_out((3,), 0.0)
        u = np.array([task.x_start, task.wall_y - 0.01])
        n = math.ceil((task.approach_time + task.dwell_time + task.slide_duration() + 0.2) / DT)
        rec = []
        for i in range(n):
            q = FINGER.inverse(u)
            tau = ctl.update([float(v) for v in q[ACT]], [0.0] * 4, None, DT * i)
            st = ctl.state
            assert st is not None and st.status is not ControllerStatus.FAULT
            if DT * i > settings.ramp_time + 0.01:
                G = FINGER.actuated_jacobian(np.array(st.q))
                rec.append((np.asarray(tau).copy(), np.array(st.tau_spring), G))
            x, y = st.tip_desired
            u = np.array([x, min(y, task.wall_y)])
        runs[pre] = rec
    held = np.array([c for c, _, _ in runs[0.03]])
    plain = np.array([c for c, _, _ in runs[0.0]])
    load = np.array([s for _, s, _ in runs[0.03]])
    assert np.all(held[:, 3] == 0.0) and np.all(plain[:, 3] == 0.0)
    np.testing.assert_array_equal(plain[:, :3], np.array([s for _, s, _ in runs[0.0]])[:, :3])  # no push
    assert np.any(np.abs(plain[:, :3]) < 0.03)
    assert np.all(np.abs(held[:, :3]) >= 0.03 * (1.0 - 1e-9))
    for j in range(3):
        outside = np.abs(load[:, j]) >= 0.03
        np.testing.assert_array_equal(np.sign(held[outside, j]), np.sign(load[outside, j]))
        assert int(np.count_nonzero(np.diff(np.sign(held[:, j])))) <= 1
    # the push adds no tip force: G^T (held - springs) = 0 at the estimated pose
    for (c, s, G) in runs[0.03][::50]:
        np.testing.assert_allclose(G.T @ (c - s), 0.0, atol=1e-9)
