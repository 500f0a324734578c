"""The controller's ``dynamics`` scheme (seed 001 eqs 17, 18, 29, 30) without the plant: settings,
the task trajectory it differentiates, the free-space task, the other schemes left as they were,
and the stability check of its gains."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from finger_control.chain_dynamics import ChainModel
from finger_control.controller import ComplianceController, LawConfig
from finger_control.controller_settings import PARAMETERS, ControllerConfigError, ControllerSettings, Scheme
from finger_control.dynamics_laws import DynamicsLaw
from finger_control.dynamics_settings import DynamicsSettings
from finger_control.hybrid_task import HybridTask, TaskMode, TaskPhase
from finger_control.kinematics import FiveBar, FiveBarGeometry
from finger_control.params_file import load_params
from finger_control.stiffness_guard import StiffnessGuard

CONFIG = Path(__file__).resolve().parents[2] / "config"
SHARED = load_params(CONFIG / "finger.yaml")
GEOMETRY = FiveBarGeometry.from_params(SHARED)
FINGER = FiveBar(GEOMETRY)
MODEL = ChainModel.from_config(CONFIG)
FREE = {
    "task.mode": "free_slide",
    "task.hold_y": 0.080,
    "task.duration": 0.4,
    "task.dwell_time": 0.1,
    "task.approach_time": 0.3,
    "task.back_and_forth": True,
}


def settings(**changes: Any) -> ControllerSettings:
    params = {**SHARED, **load_params(CONFIG / "controller.yaml", "compliance_controller")}
    params.update(changes)
    return ControllerSettings.from_params(params)


def test_dynamics_parameters_round_trip_and_are_validated() -> None:
    names = {spec.name: spec for spec in PARAMETERS}
    for short in ("law", "kp", "kd", "bandwidth", "damping_ratio"):
        assert f"dynamics.{short}" in names and names[f"dynamics.{short}"].description
    assert set(names["dynamics.law"].choices or ()) == {v.value for v in DynamicsLaw}
    assert "dynamics" in (names["scheme"].choices or ())
    s = settings(scheme="dynamics", **{"dynamics.law": "computed_torque", "dynamics.kp": [3.0, 5.0]})
    assert s.scheme is Scheme.DYNAMICS and s.dynamics.law is DynamicsLaw.COMPUTED_TORQUE
    assert ControllerSettings.from_params(s.to_params(), base=ControllerSettings()) == s
    kp, kd = s.dynamics.gains()  # computed torque: from bandwidth and damping ratio
    w = 2 * np.pi * s.dynamics.bandwidth
    assert kp == pytest.approx((w * w, w * w))
    assert kd == pytest.approx((2 * s.dynamics.damping_ratio * w,) * 2)
    assert replace(s.dynamics, law=DynamicsLaw.AMENDED_PD).gains() == ((3.0, 5.0), s.dynamics.kd)
    for bad, why in (
        ({"dynamics.law": "eq17"}, "dynamics.law"),
        ({"dynamics.kp": [1.0, 0.0]}, "dynamics.kp"),
        ({"dynamics.kd": [1.0]}, "dynamics.kd"),
        ({"dynamics.bandwidth": 0.0}, "dynamics.bandwidth"),
    ):
        with pytest.raises(ControllerConfigError, match=why):
            settings(**bad)


def test_dynamics_scheme_designs_no_stiffness_to_check() -> None:
    s = settings(scheme="dynamics", **{"stiffness.k_yy": 60000.0, "stiffness.k_xx": 60000.0})
    assert s.check_stiffness(FINGER).ok
    assert not replace(s, scheme=Scheme.JOINT_BASED).check_stiffness(FINGER).ok


def test_free_slide_is_the_wall_slide_timeline_in_free_space() -> None:
    s = settings(**FREE)
    task = s.task
    assert task.mode is TaskMode.FREE_SLIDE and not task.presses()
    pts = task.contact_points(5)
    assert all(y == 0.080 for _, y in pts)
    assert pts[0][0] == task.x_start and pts[-1][0] == pytest.approx(task.x_end, abs=1e-15)
    ht = HybridTask(task, (-0.01, 0.085), 0.0)
    seen = set()
    for t in np.arange(0.0, 2.0, 0.01):
        p = ht.point(float(t), 0.006)
        assert not p.pressing
        if p.phase is not TaskPhase.APPROACH:
            assert p.y == 0.080  # the penetration is ignored
        seen.add(p.phase)
    assert seen == {TaskPhase.APPROACH, TaskPhase.DWELL, TaskPhase.SLIDE}


def test_trajectory_is_the_tasks_joint_motion() -> None:
    """The desired (theta1, theta3), rates and accelerations the law is given equal those of the task's
    tip path through the inverse kinematics (independent differences over 0.1 ms). Inside the
    slide: at a phase boundary the jerk steps, where the differences err by O(h)."""
    ctl = ComplianceController(GEOMETRY, settings(scheme="dynamics", **FREE), dynamics_model=MODEL)
    q0 = FINGER.inverse((-0.010, 0.085))
    pots = (q0[0], q0[2], q0[3], q0[4])
    h = 1e-4
    checked = 0
    for n in range(700):
        t = n * 1e-3
        ctl.update(pots, None, None, t)
        if n < 400 or n % 50 != 25:
            continue  # inside the slide (0.4-0.8 s, after the 0.3 s approach and the 0.1 s dwell)
        traj = ctl._ctx.traj
        task = ctl._task
        assert task is not None

        def q2(tt: float, task: HybridTask = task) -> np.ndarray:
            p = task.point(tt, 0.0)
            qq = FINGER.inverse((p.x, p.y))
            return np.array([qq[0], qq[2]])

        qm, q, qp = q2(t - h), q2(t), q2(t + h)
        np.testing.assert_allclose(traj[0:2], q, atol=1e-12)
        # The law's are exact (the task's own derivatives); these differences err by ~h^2/6 q'''.
        np.testing.assert_allclose(traj[2:4], (qp - qm) / (2 * h), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(traj[4:6], (qp - 2 * q + qm) / (h * h), rtol=1e-3, atol=2e-3)
        checked += 1
    assert checked == 6
    assert abs(ctl._ctx.traj[2]) > 0.1  # moving


def _torques(s: ControllerSettings, cycles: int = 300) -> np.ndarray:
    ctl = ComplianceController(GEOMETRY, s, dynamics_model=MODEL)
    q0 = FINGER.inverse((-0.012, 0.083))
    out = []
    for n in range(cycles):
        dq = 0.002 * np.sin(0.05 * n)
        pots = (q0[0] + dq, q0[2] - dq, q0[3], q0[4])
        out.append(ctl.update(pots, (0.1, -0.1, 0.0, 0.0), (0.0, 0.5), n * 1e-3))
    return np.array(out)


@pytest.mark.parametrize("scheme", ["joint_based", "operational"])
def test_other_schemes_ignore_the_dynamics_parameters(scheme: str) -> None:
    base = settings(scheme=scheme, **{"task.mode": "hold"})
    other = replace(base, dynamics=DynamicsSettings(DynamicsLaw.COMPUTED_TORQUE, (1.0, 2.0), (0.1, 0.1), 9.0))
    assert LawConfig.from_settings(base) == LawConfig.from_settings(other)
    assert LawConfig.from_settings(base).dynamics is None
    np.testing.assert_array_equal(_torques(base), _torques(other))


def test_dynamics_laws_command_differently_and_amended_spare_joints_4_5_feedback() -> None:
    """Holding a pose away from the target: the amended PD's feedback is on joints 1, 3 only, the
    augmented PD spreads the same generalised force over four drives (so the two differ)."""
    runs = {}
    for law in (DynamicsLaw.AUGMENTED_PD, DynamicsLaw.AMENDED_PD):
        s = settings(scheme="dynamics", prestress=0.0, **{"task.mode": "hold", "dynamics.law": law.value})
        ctl = ComplianceController(GEOMETRY, s, dynamics_model=MODEL)
        q = FINGER.inverse((s.task.hold_x + 0.002, s.task.hold_y))
        for n in range(3000):
            tau = ctl.update((q[0], q[2], q[3], q[4]), None, None, n * 1e-3)
        st = ctl.state
        assert st is not None and st.status.value == "running"
        runs[law] = (np.array(tau), np.array(st.tau_spring))
    amended, standard = runs[DynamicsLaw.AMENDED_PD], runs[DynamicsLaw.AUGMENTED_PD]
    assert np.all(amended[1][2:] == 0.0) and np.abs(amended[1][:2]).max() > 1e-3
    assert np.abs(standard[1][2:]).max() > 1e-3
    assert np.abs(amended[0] - standard[0]).max() > 1e-3


def test_guard_checks_the_dynamics_gains() -> None:
    guard = StiffnessGuard.from_config(FINGER, CONFIG)
    for law in DynamicsLaw:
        s = settings(scheme="dynamics", **FREE, **{"dynamics.law": law.value})
        assert guard.check(s).ok, (law, guard.check(s).reason)
    high = settings(scheme="dynamics", **FREE, **{"dynamics.kp": [80.0, 80.0]})
    verdict = guard.check(high)
    assert not verdict.ok and "lower the gains" in verdict.reason and "amended_pd" in verdict.reason
    fast = settings(
        scheme="dynamics", **FREE, **{"dynamics.law": "computed_torque", "dynamics.bandwidth": 150.0}
    )
    assert not guard.check(fast).ok


def test_a_pot_left_out_feeds_nothing_back() -> None:
    """Pot 1 reading 0.05 rad off (it does not fit the closure; the estimator leaves it out):
    the dynamics law takes theta1 from the other pots, not from the bad one, so its torques
    stay those of the clean readings (a PD on the bad pot would add kp * 0.05 = 0.8 N*m)."""
    s = settings(scheme="dynamics", prestress=0.0, **{"task.mode": "hold"})
    q = FINGER.inverse((s.task.hold_x + 0.002, s.task.hold_y))
    runs = []
    for offset in (0.0, 0.05):
        ctl = ComplianceController(GEOMETRY, s, dynamics_model=MODEL)
        for n in range(1500):
            tau = ctl.update((q[0] + offset, q[2], q[3], q[4]), None, None, n * 1e-3)
        st = ctl.state
        assert st is not None
        runs.append((np.array(tau), st.status.value, st.message))
    (clean, status, _), (bad, bad_status, message) = runs
    assert status == "running" and bad_status == "degraded" and "joint 1" in message
    assert np.abs(bad - clean).max() < 0.05, (clean, bad)


def test_with_a_drive_out_the_guard_checks_the_three_drive_loop() -> None:
    """A drive out runs the three-actuator joint-based law whatever the scheme: the guard then
    checks that loop (too-high PD gains of the unused dynamics law do not matter)."""
    guard = StiffnessGuard.from_config(FINGER, CONFIG)
    high = settings(scheme="dynamics", **FREE, **{"dynamics.kp": [80.0, 80.0]})
    assert not guard.check(high).ok
    on_three = guard.check(high, out=3)
    joint = guard.check(replace(high, scheme=Scheme.JOINT_BASED), out=3)
    assert (on_three.ok, on_three.reason) == (joint.ok, joint.reason)


def test_the_dynamics_law_plans_no_stiffness_pose() -> None:
    """The dynamics laws read no stiffness-pose plan, so none is made (``needs_stiffness_pose``):
    the joint-based law's plan is dropped once the blend into the dynamics law is over."""
    base = settings(**FREE)
    ctl = ComplianceController(GEOMETRY, base, dynamics_model=MODEL)
    q0 = FINGER.inverse((-0.010, 0.085))
    pots = (q0[0], q0[2], q0[3], q0[4])
    t = 0.0
    for n in range(100):
        t = n * 1e-3
        ctl.update(pots, None, None, t)
    assert ctl._plan is not None  # joint-based: planned
    ctl.apply_settings(replace(base, scheme=Scheme.DYNAMICS), t)
    ctl.update(pots, None, None, t + 1e-3)
    assert ctl._plan is not None  # the blend still runs the joint-based law
    for n in range(102, 800):  # past the blend (ramp_time 0.5 s) into the plain dynamics law
        t = n * 1e-3
        ctl.update(pots, None, None, t)
    assert not ctl._law.needs_stiffness_pose
    assert ctl._plan is None
