"""The compliance controller node with real rclpy nodes.

A test-side node publishes /joint_states (a fixed pose 2 mm from the hold
target, so the springs command steady, non-zero torques), listens to
/finger/effort_command, and sets parameters through the node's parameter
services (rclpy's AsyncParameterClient), singly and atomically. Checked: what
is accepted, what is rejected and why, that a rejected value leaves the
parameters and the commanded torques unchanged, and that stale joint states
or a driver fault on /diagnostics stop commanding.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from finger_control.compliance_controller_node import NODE_NAME, STIFFNESS_LABELS, ComplianceControllerNode  # noqa: E402
from finger_control.kinematics import FiveBar, FiveBarGeometry  # noqa: E402
from finger_control.params_file import load_params  # noqa: E402

pytestmark = pytest.mark.ros

CONFIG = Path(__file__).resolve().parents[2] / "config"
SHARED = load_params(CONFIG / "finger.yaml")
FINGER = FiveBar(FiveBarGeometry.from_params(SHARED))
WALL_Y = float(SHARED["experiment.wall_y"])
POSE = FINGER.inverse((-0.010, WALL_Y - 0.010))
HOLD = (-0.010, WALL_Y - 0.008)


class Rig:
    """Controller node + test node (joint-state publisher, command listener, parameter client)."""

    def __init__(self, context: Any, extra: dict[str, Any] | None = None) -> None:
        values = load_params([CONFIG / "finger.yaml", CONFIG / "controller.yaml"], NODE_NAME)
        values.update(
            {
                "task.mode": "hold",
                "task.hold_x": HOLD[0],
                "task.hold_y": HOLD[1],
                "task.approach_time": 0.05,
                "stiffness.ramp_time": 0.05,
                "joint_state_timeout": 0.2,
            }
        )
        values.update(extra or {})
        overrides = [Parameter(k, value=v) for k, v in values.items()]
        self.controller = ComplianceControllerNode(context=context, parameter_overrides=overrides)
        self.node = Node("controller_test_client", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.controller)
        self.executor.add_node(self.node)
        self.commands: list[list[float]] = []
        self.stiffness: list[list[float]] = []
        self.publishing = True
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(
            Float64MultiArray,
            "/finger/effort_command",
            lambda m: self.commands.append(list(m.data)),
            reliable,
        )
        self.node.create_subscription(
            Float64MultiArray,
            f"/{NODE_NAME}/stiffness",
            lambda m: self.stiffness.append(list(m.data)),
            qos_profile_sensor_data,
        )
        self._js_pub = self.node.create_publisher(JointState, "/joint_states", qos_profile_sensor_data)
        self.diag_pub = self.node.create_publisher(DiagnosticArray, "/diagnostics", reliable)
        self.node.create_timer(0.005, self._publish)
        self.client = AsyncParameterClient(self.node, NODE_NAME)

    def _publish(self) -> None:
        if not self.publishing:
            return
        msg = JointState()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.name = ["joint1", "joint2", "joint3", "joint4", "joint5"]
        msg.position = [float(v) for v in POSE]
        msg.velocity = [0.0] * 5
        self._js_pub.publish(msg)

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 5.0) -> bool:
        import time

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.005)
        return bool(predicate())

    def call(self, future: Any) -> Any:
        assert self.spin_until(future.done, 5.0), "parameter service did not answer"
        return future.result()

    def set(self, **values: float | str) -> list[Any]:
        params = [Parameter(k.replace("__", "."), value=v) for k, v in values.items()]
        return list(self.call(self.client.set_parameters(params)).results)

    def set_atomically(self, **values: float | str) -> Any:
        params = [Parameter(k.replace("__", "."), value=v) for k, v in values.items()]
        return self.call(self.client.set_parameters_atomically(params)).result

    def get(self, *names: str) -> list[Any]:
        resp = self.call(self.client.get_parameters(list(names)))
        return [_value(v) for v in resp.values]

    def steady_command(self, window: int = 20) -> np.ndarray:
        """Wait for ``window`` fresh commands that agree, return them."""

        def steady() -> bool:
            if len(self.commands) < window:
                return False
            tail = np.array(self.commands[-window:])
            return bool(np.ptp(tail, axis=0).max() < 1e-9)

        assert self.spin_until(steady, 5.0), f"commands not steady: {self.commands[-3:]}"
        return np.array(self.commands[-1])

    def close(self) -> None:
        self.executor.remove_node(self.controller)
        self.executor.remove_node(self.node)
        self.controller.destroy_node()
        self.node.destroy_node()
        self.executor.shutdown()


def _value(v: Any) -> Any:
    from rclpy.parameter import parameter_value_to_python

    return parameter_value_to_python(v)


@pytest.fixture
def rig(ros_context: Any) -> Iterator[Rig]:
    r = Rig(ros_context)
    try:
        yield r
    finally:
        r.close()


def test_commands_and_labelled_stiffness(rig: Rig) -> None:
    tau = rig.steady_command()
    assert tau.shape == (4,) and np.all(np.isfinite(tau)) and np.abs(tau).max() > 0.0
    assert rig.spin_until(lambda: len(rig.stiffness) > 0)
    k = rig.stiffness[-1]
    assert len(k) == len(STIFFNESS_LABELS)
    np.testing.assert_allclose(k[4:8], [5000.0, 0.0, 0.0, 500.0])  # desired K
    # realised (eq 34 at the measured pose, 2 mm from the target: the spring torques' T.H term shows)
    realised = np.array(k[0:4]).reshape(2, 2)
    assert np.linalg.norm(realised - np.diag([5000.0, 500.0])) < 0.03 * np.linalg.norm([5000.0, 500.0])


def test_valid_single_change_is_applied(rig: Rig) -> None:
    before = rig.steady_command()
    (res,) = rig.set(stiffness__k_yy=800.0)
    assert res.successful, res.reason
    assert rig.get("stiffness.k_yy") == [800.0]
    rig.commands.clear()
    after = rig.steady_command()
    assert np.abs(after - before).max() > 1e-4  # the new stiffness acts (ramped in)
    assert rig.spin_until(lambda: rig.stiffness and abs(rig.stiffness[-1][7] - 800.0) < 1e-9)


def test_load_distribution_weights_are_applied(ros_context: Any) -> None:
    """A heavier joint 5 (seed 001 section 7.2) changes the torques: joint 5 carries less.

    Without prestress and dead-zone push: with two dead-zone bounds active the push fixes the
    torques whatever the weights (see docs/REDUNDANCY.md).
    """
    rig = Rig(ros_context, {"prestress": 0.0, "deadband_compensation": [0.0] * 4})
    try:
        before = rig.steady_command()
        (res,) = rig.set(load_distribution__weights=[1.0, 1.0, 1.0, 5.0])
        assert res.successful, res.reason
        assert rig.get("load_distribution.weights") == [[1.0, 1.0, 1.0, 5.0]]
        rig.commands.clear()
        after = rig.steady_command()
        assert np.abs(after - before).max() > 1e-4
        assert abs(after[3]) < abs(before[3])
    finally:
        rig.close()


@pytest.mark.parametrize(
    ("values", "why"),
    [
        ({"stiffness__k_xy": 3000.0}, "positive definite"),  # det < 0
        ({"stiffness__k_yy": 60000.0}, "nearest achievable"),  # beyond the joint bounds
        ({"stiffness__k_yy": math.nan}, ""),  # non-finite (range check)
        ({"scheme": "impedance"}, "scheme"),
        ({"damping": [0.01, 0.01, 0.01]}, "four"),
        ({"load_distribution__weights": [1.0, 1.0, 1.0, 0.0]}, "load_distribution.weights"),
    ],
)
def test_invalid_single_change_is_rejected_and_changes_nothing(
    rig: Rig, values: dict[str, Any], why: str
) -> None:
    before = rig.steady_command()
    names = [k.replace("__", ".") for k in values]
    old = rig.get(*names)
    (res,) = rig.set(**values)
    assert not res.successful
    assert why in res.reason
    assert rig.get(*names) == old
    rig.commands.clear()
    np.testing.assert_allclose(rig.steady_command(), before, atol=1e-12)  # torques unchanged


def test_atomic_batch_accepted_as_a_whole(rig: Rig) -> None:
    # K = [[5000, 2000], [2000, 9000]] N/m is beyond the joint springs' bounds, so in the joint-based
    # scheme it is rejected; the former operational scheme maps any positive definite K (and this one's
    # loop is stable on the simulated plant), so together with it the batch is valid.
    alone = rig.set_atomically(stiffness__k_yy=9000.0, stiffness__k_xy=2000.0)
    assert not alone.successful and "nearest achievable" in alone.reason
    res = rig.set_atomically(scheme="operational", stiffness__k_yy=9000.0, stiffness__k_xy=2000.0)
    assert res.successful, res.reason
    assert rig.get("scheme", "stiffness.k_yy", "stiffness.k_xy") == ["operational", 9000.0, 2000.0]
    # ... and going back to joint_based alone is now the unrealisable change.
    (back,) = rig.set(scheme="joint_based")
    assert not back.successful and "nearest achievable" in back.reason
    assert rig.get("scheme") == ["operational"]


@pytest.mark.parametrize("without_droop", [True, False])
def test_unstable_stiffness_is_rejected_with_the_nearest_stable(
    ros_context: Any, without_droop: bool
) -> None:
    """Issue 10: K = [[1500, -200], [-200, 2500]] N/m in the operational scheme is realisable,
    but its loop is unstable on a plant without motor speed droop (stability.without_droop):
    rejected with the reason and the nearest stable K; on the configured plant (droop) accepted."""
    rig = Rig(ros_context, {"stability.without_droop": without_droop})
    try:
        res = rig.set_atomically(
            scheme="operational", stiffness__k_xx=1500.0, stiffness__k_xy=-200.0, stiffness__k_yy=2500.0
        )
        if without_droop:
            assert not res.successful
            assert "unstable" in res.reason and "nearest stable" in res.reason, res.reason
            assert rig.get("scheme", "stiffness.k_xx") == ["joint_based", 5000.0]
        else:
            assert res.successful, res.reason
            assert rig.get("scheme", "stiffness.k_xx") == ["operational", 1500.0]
    finally:
        rig.close()


def test_rejected_atomic_batch_changes_nothing(rig: Rig) -> None:
    before = rig.steady_command()
    res = rig.set_atomically(stiffness__k_xx=4500.0, stiffness__k_yy=700.0, stiffness__k_xy=3000.0)
    assert not res.successful and "positive definite" in res.reason
    assert rig.get("stiffness.k_xx", "stiffness.k_yy", "stiffness.k_xy") == [5000.0, 500.0, 0.0]
    rig.commands.clear()
    np.testing.assert_allclose(rig.steady_command(), before, atol=1e-12)


def test_stale_joint_states_and_driver_fault_stop_commanding(rig: Rig) -> None:
    rig.steady_command()
    rig.publishing = False
    assert rig.spin_until(lambda: not rig.controller.commanding, 2.0)
    assert "older" in (rig.controller.stop_reason or "")
    # On stopping it sends one zero command (the driver must not hold the last torque).
    assert rig.spin_until(lambda: bool(rig.commands) and list(rig.commands[-1]) == [0.0] * 4, 2.0)
    n = len(rig.commands)
    rig.spin_until(lambda: False, 0.1)
    assert len(rig.commands) == n  # nothing more published while stale
    rig.publishing = True
    assert rig.spin_until(lambda: rig.controller.commanding and len(rig.commands) > n + 5, 3.0)
    fault = DiagnosticArray()
    status = DiagnosticStatus(name="actuator_driver: actuators", message="actuator 2 fault")
    status.level = DiagnosticStatus.ERROR
    fault.status = [status]
    assert rig.spin_until(lambda: rig.diag_pub.get_subscription_count() > 0, 3.0)
    rig.diag_pub.publish(fault)
    assert rig.spin_until(lambda: not rig.controller.commanding, 2.0)
    assert "driver fault" in (rig.controller.stop_reason or "")
    status.level = DiagnosticStatus.OK
    rig.diag_pub.publish(fault)
    assert rig.spin_until(lambda: rig.controller.commanding, 2.0)


# ---------------------------------------------------------------- stiffness.matrix (issue 13)
def test_stiffness_matrix_is_one_value_kept_equal_to_the_scalars(rig: Rig) -> None:
    assert rig.get("stiffness.matrix") == [[5000.0, 0.0, 500.0]]
    (res,) = rig.set(stiffness__matrix=[4500.0, 50.0, 700.0])
    assert res.successful, res.reason
    assert rig.get("stiffness.k_xx", "stiffness.k_xy", "stiffness.k_yy") == [4500.0, 50.0, 700.0]
    assert rig.spin_until(lambda: rig.stiffness and abs(rig.stiffness[-1][7] - 700.0) < 1e-9)
    # ... and the other way round: a scalar moves the matrix.
    (res,) = rig.set(stiffness__k_yy=650.0)
    assert res.successful, res.reason
    assert rig.get("stiffness.matrix") == [[4500.0, 50.0, 650.0]]


@pytest.mark.parametrize(
    ("matrix", "why"),
    [
        ([4500.0, 3000.0, 700.0], "positive definite"),  # k_xx ok, k_yy ok, together not PD
        ([4500.0, 0.0], "three"),
        ([4500.0, 0.0, math.inf], "three finite"),
    ],
)
def test_a_bad_stiffness_matrix_changes_nothing(rig: Rig, matrix: list[float], why: str) -> None:
    before = rig.steady_command()
    (res,) = rig.set(stiffness__matrix=matrix)
    assert not res.successful and why in res.reason, res.reason
    res = rig.set_atomically(stiffness__matrix=matrix)
    assert not res.successful and why in res.reason, res.reason
    assert rig.get("stiffness.matrix", "stiffness.k_xx", "stiffness.k_xy", "stiffness.k_yy") == [
        [5000.0, 0.0, 500.0], 5000.0, 0.0, 500.0
    ]
    rig.commands.clear()
    np.testing.assert_allclose(rig.steady_command(), before, atol=1e-12)


def test_matrix_and_a_disagreeing_scalar_in_one_batch_are_refused(rig: Rig) -> None:
    res = rig.set_atomically(stiffness__matrix=[4500.0, 0.0, 700.0], stiffness__k_yy=800.0)
    assert not res.successful and "disagree" in res.reason
    assert rig.get("stiffness.k_yy") == [500.0]


def test_an_integer_is_accepted_for_a_double_parameter(rig: Rig) -> None:
    (res,) = rig.set(stiffness__k_yy=800)
    assert res.successful, res.reason
    (value,) = rig.get("stiffness.k_yy")
    assert value == 800.0 and isinstance(value, float)
    res = rig.set_atomically(stiffness__matrix=[4000, 0, 700])
    assert res.successful, res.reason
    assert rig.get("stiffness.matrix") == [[4000.0, 0.0, 700.0]]


def test_stiffness_is_published_while_not_commanding(rig: Rig) -> None:
    rig.steady_command()
    assert STIFFNESS_LABELS[-1] == "commanding" and STIFFNESS_LABELS[:4][0] == "K_realised_xx"
    assert rig.spin_until(lambda: bool(rig.stiffness) and rig.stiffness[-1][12] == 1.0)
    rig.publishing = False  # joint states stop: the controller stops commanding
    assert rig.spin_until(lambda: not rig.controller.commanding, 5.0)
    rig.stiffness.clear()
    assert rig.spin_until(lambda: len(rig.stiffness) >= 2, 3.0)
    k = rig.stiffness[-1]
    assert k[12] == 0.0 and all(math.isnan(v) for v in k[0:4] + k[8:12])
    np.testing.assert_allclose(k[4:8], [5000.0, 0.0, 0.0, 500.0])


def test_update_time_max_is_the_true_maximum(rig: Rig) -> None:
    seen: list[dict[str, str]] = []

    def on_diag(msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.startswith(NODE_NAME):
                seen.append({kv.key: kv.value for kv in status.values})

    rig.node.create_subscription(
        DiagnosticArray, "/diagnostics", on_diag, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    )
    rig.steady_command()
    rig.publishing = False
    assert rig.spin_until(lambda: not rig.controller.commanding, 5.0)
    seen.clear()
    assert rig.spin_until(lambda: len(seen) >= 2, 5.0)  # a second diagnostics period without cycles
    last = seen[-1]
    mean, peak = float(last["update_time_mean_us"]), float(last["update_time_max_us"])
    assert mean > 0.0 and peak >= mean
def test_drives_off_in_the_driver_diagnostics_stop_commanding_and_reset(rig: Rig) -> None:
    """The driver's estop is only a WARN on /diagnostics; its ``mode`` says the drives are off."""
    from diagnostic_msgs.msg import KeyValue

    steady = rig.steady_command()
    assert np.abs(steady).max() > 0.0
    array = DiagnosticArray()
    status = DiagnosticStatus(name="actuator_driver: driver", message="estop latched (torque off)")
    status.level = DiagnosticStatus.WARN
    status.values = [KeyValue(key="lifecycle", value="active"), KeyValue(key="mode", value="estop")]
    array.status = [status]
    assert rig.spin_until(lambda: rig.diag_pub.get_subscription_count() > 0, 3.0)
    rig.diag_pub.publish(array)
    assert rig.spin_until(lambda: not rig.controller.commanding, 2.0)
    assert "drives off (estop)" in (rig.controller.stop_reason or "")
    assert rig.spin_until(lambda: bool(rig.commands) and list(rig.commands[-1]) == [0.0] * 4, 2.0)
    n = len(rig.commands)
    rig.spin_until(lambda: False, 0.1)
    assert len(rig.commands) == n  # nothing commanded while the drives are off
    status.level = DiagnosticStatus.OK
    status.message = "enabled"
    status.values = [KeyValue(key="lifecycle", value="active"), KeyValue(key="mode", value="enabled")]
    rig.diag_pub.publish(array)
    assert rig.spin_until(lambda: rig.controller.commanding and len(rig.commands) > n, 2.0)
    # Afresh: the first torques after the drives return are ramped in from zero.
    assert np.abs(np.array(rig.commands[n])).max() < 0.5 * np.abs(steady).max()
    np.testing.assert_allclose(rig.steady_command(), steady, atol=1e-9)


def test_drives_off_modes_are_the_drivers() -> None:
    """The node's list of drives-off modes matches finger_driver's DriverMode (its /diagnostics ``mode``)."""
    from finger_control.compliance_controller_node import DRIVES_OFF_MODES
    from finger_driver.actuator_core import DriverMode

    on = {DriverMode.ENABLED, DriverMode.ENABLING}
    assert {m.value for m in DriverMode if m not in on} == DRIVES_OFF_MODES


def test_in_cycle_law_stops_and_resets_when_the_drives_go_off(rig: Rig) -> None:
    """One-process stack: the driver tells the law; the next cycle with the drives on starts afresh."""
    from types import SimpleNamespace

    law = rig.controller.in_cycle_law(0.001)
    pose = [float(v) for v in POSE]

    def sample(cycle: int) -> SimpleNamespace:
        return SimpleNamespace(position=pose, velocity=[0.0] * 5, stamp=0.0, time=0.0, cycle=cycle)

    torques = None
    for k in range(400):  # past the approach and the soft start
        torques = law.on_cycle(sample(k))
    assert torques is not None and max(abs(v) for v in torques) > 0.0
    law.on_drives_off("drives estop")
    assert not rig.controller.commanding
    assert "drives off: drives estop" in (rig.controller.stop_reason or "")
    first = law.on_cycle(sample(5000))  # the drives are back
    assert rig.controller.commanding
    assert first == (0.0, 0.0, 0.0, 0.0)  # ramped in afresh from zero


def test_dynamics_scheme_runs_and_its_gains_are_checked(ros_context: Any) -> None:
    """scheme: dynamics (seed 001 eqs 17, 18, 29, 30) in the node: it commands about the hold target
    (amended PD: the feedback on joints 1, 3), an unstable gain is rejected with the reason, a change
    of law is applied (augmented PD spreads the feedback over four drives)."""
    rig = Rig(ros_context, {"scheme": "dynamics", "prestress": 0.0, "deadband_compensation": [0.0] * 4})
    try:
        amended = rig.steady_command()
        assert np.abs(amended[:2]).max() > 1e-3
        (res,) = rig.set(dynamics__kp=[80.0, 80.0])
        assert not res.successful and "lower the gains" in res.reason, res.reason
        assert rig.get("dynamics.kp") == [[16.0, 16.0]]
        (res,) = rig.set(dynamics__law="eq17")
        assert not res.successful
        (res,) = rig.set(dynamics__law="augmented_pd")
        assert res.successful, res.reason
        rig.commands.clear()
        standard = rig.steady_command()
        assert np.abs(standard[2:]).max() > 1e-4 and np.abs(standard - amended).max() > 1e-4
    finally:
        rig.close()


def test_a_latched_ft_fault_turns_the_force_correction_off_until_it_clears(rig: Rig) -> None:
    """The F/T reader keeps publishing a saturated sensor's samples (for the record); while
    its /diagnostics report a latched fault the law gets no wrench (``~/cycle_input`` flags)."""
    from diagnostic_msgs.msg import KeyValue
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import DurabilityPolicy

    from finger_control.cycle_record import FLAG_WRENCH, I_FLAGS

    flags: list[int] = []
    history = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    rig.node.create_subscription(
        Float64MultiArray, f"/{NODE_NAME}/cycle_input", lambda m: flags.append(int(m.data[I_FLAGS])), history
    )
    wrench_pub = rig.node.create_publisher(WrenchStamped, "/ft_sensor/wrench", qos_profile_sensor_data)
    rig.node.create_timer(0.005, lambda: wrench_pub.publish(WrenchStamped()))

    def with_wrench(expected: bool) -> bool:
        n = len(flags)
        ok = rig.spin_until(lambda: len(flags) > n + 10, 3.0)
        return ok and all(bool(f & FLAG_WRENCH) is expected for f in flags[n + 5:])

    assert rig.spin_until(lambda: bool(flags) and bool(flags[-1] & FLAG_WRENCH), 5.0)
    array = DiagnosticArray()
    status = DiagnosticStatus(name="ft_sensor: sensor", message="fault latched: saturated (fy) at seq 3")
    status.level = DiagnosticStatus.ERROR
    status.values = [KeyValue(key="faults", value="SATURATED"),
                     KeyValue(key="fault_reason", value="saturated (fy) at seq 3")]
    array.status = [status]
    assert rig.spin_until(lambda: rig.diag_pub.get_subscription_count() > 0, 3.0)
    rig.diag_pub.publish(array)
    assert rig.spin_until(lambda: rig.controller._ft_fault != "", 2.0)
    assert with_wrench(False)
    assert rig.controller.commanding  # still commanding: open loop, not stopped
    status.level = DiagnosticStatus.OK
    status.values = [KeyValue(key="faults", value="none"), KeyValue(key="fault_reason", value="")]
    rig.diag_pub.publish(array)
    assert rig.spin_until(lambda: rig.controller._ft_fault == "", 2.0)
    assert with_wrench(True)
