"""``ComplianceController.reset()`` (the drives went off: estop, fault, disabled): nothing carries over.

The one-process stack calls it through ``InCycleLaw.on_drives_off`` ->
``ComplianceControllerNode.stop_commanding``; the separate-process node when
the driver's /diagnostics report the drives off. While the drives are off
the core is not updated at all; what it integrated or ramped before must not
come back when they return.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from controller_harness import controller_settings, shared_params

from finger_control.controller import ComplianceController
from finger_control.hybrid_task import TaskMode, TaskPhase
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry
from finger_control.stiffness_ramp import Stiffness2

GEOMETRY = FiveBarGeometry.from_params(shared_params())
FINGER = FiveBar(GEOMETRY)
DT = 0.001


def test_reset_clears_the_force_correction_ramps_and_blend() -> None:
    base = controller_settings()
    task = replace(base.task, mode=TaskMode.WALL_SLIDE, approach_time=0.05, dwell_time=5.0)
    force = replace(base.force, feedback_gain=0.01)
    settings = replace(base, task=task, force=force)
    ctl = ComplianceController(GEOMETRY, settings)
    q = FINGER.inverse((task.x_start, task.wall_y))  # on the wall, where the task presses
    pots = [float(v) for v in q[list(ACTUATED_JOINTS)]]
    t = 0.0
    for _ in range(1500):  # the F/T says 1 N against the 3 N target: the correction integrates
        ctl.update(pots, None, (0.0, 1.0), t)
        t += DT
    st = ctl.state
    assert st is not None and st.phase is TaskPhase.DWELL
    assert st.force_correction > 1e-3
    k_new = Stiffness2(4000.0, 0.0, 700.0)
    ctl.apply_settings(replace(settings, stiffness=k_new, preload_correction=False), t)
    for _ in range(50):  # inside the K ramp and the law blend
        tau_before = ctl.update(pots, None, (0.0, 1.0), t)
        t += DT
    st = ctl.state
    assert st is not None and st.blending and st.stiffness_desired != k_new
    assert np.abs(tau_before).max() > 0.05

    ctl.reset()  # the drives went off
    t += 0.1  # off for 0.1 s (less than ramp_time): the core is not updated meanwhile
    tau = ctl.update(pots, None, (0.0, 1.0), t)
    st = ctl.state
    assert st is not None
    assert st.force_correction == 0.0
    assert not st.blending and st.preload_correction is False
    assert st.stiffness_desired == k_new  # the ramp settled at its target
    assert st.penetration == settings.force.target / k_new.yy  # eq 41, nothing integrated
    np.testing.assert_array_equal(tau, np.zeros(4))  # the torque scale starts again from 0
    for _ in range(int(settings.ramp_time / DT) // 2):
        tau = ctl.update(pots, None, (0.0, 1.0), t)
        t += DT
    # Halfway through the soft start: the torques are coming back, below what they were.
    assert 0.0 < np.abs(tau).max() < np.abs(tau_before).max()
