"""No actuator's total torque inside the drives' dead zone, the tip force unchanged (pure core).

The wall slide of config/controller.yaml (prestress 0.03 N*m, dead zone
0.02 N*m) is replayed on the controller alone: the measured tip follows the
desired one, stopped by the wall, so the springs carry the 3 N while
sliding and their torques cross zero along the way. The drive is modelled as
the simulator's (config/sim.yaml ``actuator_model.dead_band``): a command
``|c| <= db`` gives nothing, a larger one ``c - db sign(c)``.
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from controller_harness import controller_settings, shared_params

from finger_control.controller import ComplianceController, ControllerStatus
from finger_control.dead_zone import DeadZoneGuard, smallest_push
from finger_control.hybrid_task import TaskMode, TaskPhase
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.prestress import null_projector

GEOMETRY = FiveBarGeometry.from_params(shared_params())
FINGER = FiveBar(GEOMETRY)
DT = 0.001


def _drive(command: np.ndarray, db: np.ndarray) -> np.ndarray:
    """The torque a dead-zone drive delivers for ``command`` [N*m]."""
    return np.where(np.abs(command) > db, command - db * np.sign(command), 0.0)


def _slide(prestress: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(estimated pose, commanded torques, spring tip force, dead zone) of each cycle past the soft start."""
    base = controller_settings()
    task = replace(
        base.task,
        mode=TaskMode.WALL_SLIDE,
        speed=0.02,
        duration=0.0,
        approach_time=0.8,
        dwell_time=0.2,
        back_and_forth=False,
    )
    # No damping: the delivered torques then make exactly the spring force at the tip.
    settings = replace(base, task=task, prestress=prestress, damping=(0.0,) * 4)
    db = np.array(settings.deadband_compensation)
    assert np.all(db > 0.0) and prestress >= 0.0
    ctl = ComplianceController(GEOMETRY, settings)
    u = np.array([task.x_start, task.wall_y - 0.01])
    n = math.ceil((task.approach_time + task.dwell_time + task.slide_duration() + 0.2) / DT)
    out = []
    for i in range(n):
        q = FINGER.inverse(u)
        tau = ctl.update([float(v) for v in q[list(ACTUATED_JOINTS)]], [0.0] * 4, None, DT * i)
        st = ctl.state
        assert st is not None and st.status is ControllerStatus.RUNNING
        if DT * i > settings.ramp_time + 0.01:
            out.append((np.array(st.q), np.asarray(tau), np.array(st.tip_force), db))  # the estimated pose
        x, y = st.tip_desired
        u = np.array([x, min(y, task.wall_y)])
    assert st.phase is TaskPhase.HOLD  # the slide is over: holding at the far end
    return out


def test_wall_slide_keeps_every_total_torque_out_of_the_dead_zone() -> None:
    cycles = _slide(prestress=0.03)
    assert len(cycles) > 2000
    for q, command, tip_force, db in cycles:
        # Out of the zone: |total| >= db, so the compensated command is >= 2 db.
        assert np.all(np.abs(command) >= 2.0 * db * (1.0 - 1e-9)), command
        G = FINGER.actuated_jacobian(q)
        np.testing.assert_allclose(G.T @ _drive(command, db), tip_force, rtol=0.0, atol=1e-9)


def test_without_prestress_nothing_is_pushed() -> None:
    """prestress 0 adds no internal load at all (the user's choice): some torques stay near zero."""
    cycles = _slide(prestress=0.0)
    near_zero = sum(bool(np.any(np.abs(c) < 2.0 * db * (1.0 - 1e-6))) for _, c, _, db in cycles)
    assert near_zero > 0


def _random_case(rng: np.random.Generator) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    x = rng.uniform(-0.03, 0.01)
    y = rng.uniform(0.07, 0.095)
    q = FINGER.inverse((x, y))
    c = FINGER.closure_jacobian(q)[list(ACTUATED_JOINTS)]  # rows d(theta_i)/d(theta1, theta3)
    tau = rng.uniform(-0.05, 0.05, 4)
    zone = rng.uniform(0.005, 0.03, 4)
    return tuple(c.ravel().tolist()), tuple(tau.tolist()), tuple(zone.tolist())


def test_smallest_push_is_the_optimum_of_its_quadratic_programme() -> None:
    """Against random points of the null space: none admissible is smaller, the push adds no tip force."""
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(60):
        c8, tau, zone = _random_case(rng)
        C = np.array(c8).reshape(4, 2)
        sides = tuple(int(s) for s in rng.choice((-1, 1), 4))
        P = null_projector(C.tolist())
        assert P is not None
        d, _ = smallest_push(P, tau, zone, sides)  # type: ignore[arg-type]
        s, t, z = np.array(sides), np.array(tau), np.array(zone)
        N = np.linalg.svd(C.T)[2][2:].T  # orthonormal basis of the null space of C^T (4 x 2)
        w = rng.uniform(-0.3, 0.3, (20000, 2))
        cand = w @ N.T
        ok = np.all(s * (t + cand) >= z, axis=1)
        if d is None:
            assert not ok.any()
            continue
        dv = np.array(d)
        np.testing.assert_allclose(C.T @ dv, 0.0, atol=1e-12)  # no tip force (G = C J^-1)
        assert np.all(s * (t + dv) >= z - 1e-12)
        if ok.any():
            assert np.linalg.norm(cand[ok], axis=1).min() >= np.linalg.norm(dv) - 1e-12
        checked += 1
    assert checked > 20


def test_guard_tracks_the_enumeration_and_holds_a_side() -> None:
    rng = np.random.default_rng(9)
    c8, _, zone = _random_case(rng)
    C = np.array(c8).reshape(4, 2)
    P = null_projector(C.tolist())
    assert P is not None
    guard = DeadZoneGuard()
    base = np.array([0.004, -0.06, 0.07, 0.05])
    for k in range(200):  # joint 1 sits near zero, its sign flickering; the others drift slowly
        t = base + np.array([(-1) ** k * 1e-4, 1e-4 * k, -1e-4 * k, 0.0])
        tt = (float(t[0]), float(t[1]), float(t[2]), float(t[3]))
        pushed = guard.push(c8, tt, zone)  # type: ignore[arg-type]
        guard.remember(pushed)
        sides, _ = guard.sides(tt, zone, None)  # type: ignore[arg-type]
        assert sides[0] == 1  # held on the side it started on, not chattering
        d, _ = smallest_push(P, tt, zone, sides)  # type: ignore[arg-type]
        assert d is not None
        np.testing.assert_allclose(np.array(pushed) - t, d, rtol=0.0, atol=1e-12)
        assert np.all(np.abs(pushed) >= np.array(zone) * (1.0 - 1e-9))


def test_guard_push_equals_the_reference_enumeration() -> None:
    """The KKT search of the guard finds what the plain enumeration of the ten candidates finds."""
    rng = np.random.default_rng(11)
    pushed_some = flipped = 0
    for _ in range(400):
        c8, tau, zone = _random_case(rng)
        P = null_projector(np.array(c8).reshape(4, 2).tolist())
        assert P is not None
        preferred = tuple(int(s) for s in rng.choice((-1, 1), 4))
        guard = DeadZoneGuard()
        sides0, inside = guard.sides(tau, zone, preferred)  # type: ignore[arg-type]
        pushed = np.array(guard.push(c8, tau, zone, preferred))  # type: ignore[arg-type]
        if not inside:
            np.testing.assert_array_equal(pushed, tau)
            continue
        sides = tuple(int(v) for v in np.sign(pushed))
        d, _ = smallest_push(P, tau, zone, sides)  # type: ignore[arg-type]
        assert d is not None
        np.testing.assert_allclose(pushed, np.array(tau) + np.array(d), rtol=0.0, atol=1e-12)
        assert np.all(np.abs(pushed) >= np.array(zone) * (1.0 - 1e-9))
        outside = [i for i in range(4) if i not in inside]
        assert all(sides[i] == sides0[i] for i in outside)  # a torque outside keeps its sign
        if smallest_push(P, tau, zone, sides0)[0] is not None:  # type: ignore[arg-type]
            assert sides == sides0  # the preferred sides when they admit a push
        else:
            flipped += 1
        pushed_some += 1
    assert pushed_some > 200 and flipped > 0
