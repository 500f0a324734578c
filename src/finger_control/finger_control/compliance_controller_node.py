"""``ros2 run finger_control compliance_controller``: the compliance controller node.

Thin wiring around :class:`finger_control.controller.ComplianceController`:

* subscribes ``/joint_states`` (sensor_msgs/JointState, sensor-data QoS; the
  positions and velocities of ``joint1``, ``joint3``, ``joint4``, ``joint5``),
  ``/ft_sensor/wrench`` (geometry_msgs/WrenchStamped, sensor-data QoS; the
  force the tip applies to the wall, used only by the optional force
  correction) and ``/diagnostics`` (the driver's faults);
* publishes ``/finger/effort_command`` (std_msgs/Float64MultiArray, four
  torques [N*m], actuator order 1, 3, 4, 5; reliable, depth 10),
  ``~/tip`` (PointStamped, the estimated fingertip [m]), ``~/tip_force``
  (WrenchStamped, the force the stiffness makes the tip apply [N]) and
  ``~/stiffness`` (Float64MultiArray, :data:`STIFFNESS_LABELS`), the three
  state topics stamped with the joint-state sample they come from, every
  ``state_decimation``-th cycle, and its own ``/diagnostics`` at 1 Hz (with
  :data:`FAILURE_DIAGNOSTIC`: the actuators in use, ``actuators.disabled``
  and the optional failure detector ``detector.*``, see
  :mod:`finger_control.failure_params`).
* publishes what an exact replay needs (``finger-bag controller-replay``):
  ``~/cycle_input`` (one record per law update, after the command) and the
  latched ``~/settings`` (YAML, on start and on every accepted change); the
  format is :mod:`finger_control.cycle_record`'s.

Control runs on each ``/joint_states`` message (``control_mode:
on_message``, the default) or on a timer at ``control_rate`` (``control_mode:
timer``; a cycle without a new joint state is skipped).
``bench/bench_controller.py`` measures the sample-to-command latency of both,
alternating them: the medians agree within the run-to-run spread (1.4 ms each
on a lightly loaded 2-core machine, transport included; about 9 ms each when
other processes starve the node below 1 kHz) and the tails go either way. The
default follows what is left: on-message adds no timer-phase wait (up to one
period), no executor wake-ups without new data (CPU the loaded machine lacks),
and stops commanding by itself when the samples stop.

No joint state for ``joint_state_timeout``, a driver status at ERROR or
STALE on ``/diagnostics`` (name starting with ``driver_diagnostic_name``),
one whose ``mode`` says the drives are off (``estop``, ``fault``,
``disabled``) or an inconsistent pose stop commanding (nothing is published: the driver's own
command timeout ramps the torques to zero); commanding resumes with the
torques ramped in from zero.

Live tuning, e.g. ``ros2 param set /compliance_controller stiffness.k_yy 800.0``:
the on-set callback builds the candidate settings as a whole (no side effect)
and rejects, with a reason naming the nearest achievable value, a stiffness
that is not symmetric positive definite, not finite, or not realisable by the
bounded joint springs at the current pose and along the active task (with
a drive out, ``actuators.disabled`` or found by the detector: by the three left,
eq 34 on three), or whose closed loop is unstable (``stability.*``: the plant model of
``stability.plant_config``'s sim.yaml and hardware.yaml, see
:mod:`finger_control.stiffness_guard`; the reason names the nearest stable K;
a configured stiffness that fails is logged as an error at start-up); the
post-set callback applies it (ramped). ``set_parameters_atomically`` checks
a batch as one candidate: a rejected batch changes nothing. ``ros2 param set`` and
``ros2 param load`` set one parameter at a time; ``stiffness.matrix`` = [k_xx, k_xy,
k_yy] [N/m] carries the whole stiffness as one value (validated and applied as a
whole, mirrored with the three scalars both ways).

``~/stiffness`` is published also while not commanding (every
:data:`IDLE_STATE_PERIOD`): the desired K, NaN for the realised K and the joint k,
and the last entry ``commanding`` 0 (1 while commanding). The diagnostics'
``update_time_mean_us`` and ``update_time_max_us`` both cover every cycle since start.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, WrenchStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.time import Time as RosTime
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from finger_control.cdr_wire import Float64ArrayWire
from finger_control.controller import ComplianceController, ControllerStatus
from finger_control.controller_settings import (
    PARAMETERS,
    ControllerConfigError,
    ControllerSettings,
    ParamSpec,
    Scheme,
)
from finger_control.cycle_record_publisher import CycleRecordPublisher
from finger_control.errors import FingerControlError
from finger_control.failure_detector import FailureDetector
from finger_control.failure_params import (
    DISABLED,
    FAILURE_NAMES,
    FAILURE_PARAMETERS,
    READ_ONLY,
    FailureConfig,
    check_disabled,
    check_value,
)
from finger_control.failure_supervisor import FailureLevel, FailureSupervisor
from finger_control.kinematics import FiveBarGeometry
from finger_control.node_config import CheckedParameters, check_names
from finger_control.params_file import default_config_dir, load_params
from finger_control.ros_spin import run_node
from finger_control.stiffness_guard import StiffnessGuard

NODE_NAME = "compliance_controller"
#: Joint names of the actuated joints in /joint_states, actuator order.
JOINT_NAMES = ("joint1", "joint3", "joint4", "joint5")
COMMAND_LABEL = "joint1,joint3,joint4,joint5 [N*m]"
"""The dimension label of ``/finger/effort_command`` (actuator order)."""
#: Entries of ``~/stiffness``, in order.
STIFFNESS_LABELS = (
    "K_realised_xx",
    "K_realised_xy",
    "K_realised_yx",
    "K_realised_yy",  # [N/m], eq 34
    "K_desired_xx",
    "K_desired_xy",
    "K_desired_yx",
    "K_desired_yy",  # [N/m], ramped
    "k_joint1",
    "k_joint3",
    "k_joint4",
    "k_joint5",  # [N*m/rad]
    "commanding",  # 1 while commanding; 0: realised K and joint k are NaN, desired K as set
)
#: The three scalars ``stiffness.matrix`` holds, in its order.
STIFFNESS_NAMES = ("stiffness.k_xx", "stiffness.k_xy", "stiffness.k_yy")
MATRIX_NAME = "stiffness.matrix"
IDLE_STATE_PERIOD = 0.1
"""[s] ~/stiffness period while not commanding (while commanding: every ``state_decimation``-th cycle)."""
CONTROL_MODES = ("on_message", "timer")
#: Name of the controller's actuator-failure status on /diagnostics (issue 14).
FAILURE_DIAGNOSTIC = "actuator_health"
#: The driver's ``mode`` values (its /diagnostics ``driver`` status) with the drives off.
DRIVES_OFF_MODES = frozenset({"disabled", "estop", "fault"})
_CORE_NAMES = frozenset(spec.name for spec in PARAMETERS)
#: Changes of these may change what is realisable: they are checked against the kinematics.
_STIFFNESS_RELEVANT = (
    "stiffness",
    "scheme",
    "preload_correction",
    "weights",
    "k_min",
    "k_max",
    "task",
    "force",
    "check_samples",
)

#: Node-only parameters (name, kind, default, description, lo, hi, choices, read_only).
NODE_PARAMETERS: tuple[tuple[ParamSpec, Any], ...] = (
    (
        ParamSpec(
            "control_mode",
            "string",
            "run the control law on each /joint_states message or on a timer",
            choices=CONTROL_MODES,
            read_only=True,
        ),
        "on_message",
    ),
    (
        ParamSpec(
            "control_rate", "double", "timer rate of control_mode timer [Hz]", 1.0, 5000.0, read_only=True
        ),
        1000.0,
    ),
    (
        ParamSpec(
            "joint_state_timeout", "double", "joint states older than this stop commanding [s]", 1e-4, 10.0
        ),
        0.02,
    ),
    (
        ParamSpec(
            "wrench_timeout",
            "double",
            "F/T wrench older than this is ignored by the force correction [s]",
            1e-4,
            10.0,
        ),
        0.05,
    ),
    (
        ParamSpec(
            "driver_diagnostic_name",
            "string",
            "a /diagnostics status whose name starts with this at ERROR "
            "or STALE is a driver fault (stop commanding)",
        ),
        "actuator_driver",
    ),
    (
        ParamSpec(
            "ft_diagnostic_name",
            "string",
            "a /diagnostics status whose name starts with this reporting a latched F/T fault "
            "(saturation, sensor fault) turns the force correction off until it clears",
        ),
        "ft_sensor",
    ),
    (
        ParamSpec("frame_id", "string", "frame of ~/tip and ~/tip_force (the finger's base frame)"),
        "finger_base",
    ),
    (
        ParamSpec(
            "state_decimation",
            "integer",
            "publish ~/tip, ~/tip_force, ~/stiffness every n-th cycle [1]",
            1,
            10000,
        ),
        10,
    ),
)
#: Stability validation (finger_control.stiffness_guard): the plant model the loop is checked on.
NODE_PARAMETERS += (
    (
        ParamSpec(
            "stability.check",
            "bool",
            "reject a stiffness whose closed loop (plant, damping, one cycle of delay) is unstable",
            read_only=True,
        ),
        True,
    ),
    (
        ParamSpec(
            "stability.plant_config",
            "string",
            "folder with the sim.yaml and hardware.yaml of the plant validated against (empty: config/)",
            read_only=True,
        ),
        "",
    ),
    (
        ParamSpec(
            "stability.without_droop",
            "bool",
            "validate against that plant with the motors' speed_droop set to 0",
            read_only=True,
        ),
        False,
    ),
    (
        ParamSpec(
            "stability.min_decay_rate",
            "double",
            "margin: every closed-loop mode must decay at least this fast [1/s]",
            0.0,
            1000.0,
            read_only=True,
        ),
        1.0,
    ),
)
_NODE_NAMES = frozenset(spec.name for spec, _ in NODE_PARAMETERS)
#: Changes of these may change whether the loop is stable (besides _STIFFNESS_RELEVANT).
_STABILITY_RELEVANT = ("damping", "velocity_cutoff", "dynamics")
_ZERO_STAMP = RosTime().to_msg()


class _Sample(NamedTuple):
    positions: tuple[float, float, float, float]
    velocities: tuple[float, float, float, float] | None
    received: float  # time.monotonic() [s]
    stamp: Any  # builtin_interfaces/Time of the message
    time: float  # [s] the law's time: the stamp (the bridge's sample time), else ``received``


class InCycleLaw:
    """The controller node as a :class:`finger_driver.actuator_core.CycleController`
    (structurally: finger_control does not import finger_driver).

    Args:
        node: the controller node.
        wrench: latest F/T force (fx, fy) [N] or ``None``.
        period: [s] the bridge's feedback period (``1 / can.cycle_rate``).
    """

    def __init__(
        self,
        node: ComplianceControllerNode,
        wrench: Callable[[], tuple[float, float] | None] | None,
        period: float,
    ) -> None:
        self._node = node
        self.period = period
        """[s] the bridge's cycle period."""
        self._wrench = wrench
        self.stamp: Callable[[Any], Any] | None = None
        """Maps a driver sample to its ROS stamp (the driver's ``sample_stamp``), if set."""
        self._origin: int | None = None

    def on_cycle(self, sample: Any) -> tuple[float, ...] | None:
        """One control cycle on a driver ``JointSample`` (joint order 1..5).

        The law's time is the bridge's cycle count since the drives came on times the
        period: exact, so that the same cycles give the same torques bit for bit (the
        lock-step mode's determinism rests on it)."""
        if self._origin is None:
            self._origin = sample.cycle
        t = (sample.cycle - self._origin) * self.period
        p, v = sample.position, sample.velocity
        stamp = self.stamp(sample) if self.stamp is not None else _ZERO_STAMP
        s = _Sample((p[0], p[2], p[3], p[4]), (v[0], v[2], v[3], v[4]), sample.stamp, stamp, t)
        return self._node.step(s, self._wrench() if self._wrench is not None else None)

    def publish(self) -> None:
        """The command is on the bus: publish what the cycle produced."""
        self._node.publish_pending()

    def on_drives_off(self, reason: str) -> None:
        """The drives went off: stop commanding (the law ramps in afresh when they return)."""
        self._origin = None
        self._node.stop_commanding(f"drives off: {reason}")


def _descriptor(spec: ParamSpec, extra: str = "") -> ParameterDescriptor:
    d = ParameterDescriptor(name=spec.name, description=spec.description + extra, read_only=spec.read_only)
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.kind in ("double", "double_array") and spec.lo is not None and spec.hi is not None:
        if spec.kind == "double":
            d.floating_point_range = [
                FloatingPointRange(from_value=float(spec.lo), to_value=float(spec.hi), step=0.0)
            ]
        else:
            count = "four" if spec.size == 4 else str(spec.size)
            d.additional_constraints = f"{count} elements, each in [{spec.lo:g}, {spec.hi:g}]"
    if spec.kind == "integer" and spec.lo is not None and spec.hi is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=1)]
    return d


def _check_spec(spec: ParamSpec, value: Any) -> str | None:
    """Element ranges and choices rclpy does not check itself; the reason, or None."""
    if spec.choices and value not in spec.choices:
        return f"{spec.name} must be one of {list(spec.choices)}, got {value!r}"
    if spec.kind == "double_array":
        items = list(value)
        if len(items) != spec.size:
            if spec.size == 4:
                return f"{spec.name} must have four elements (joints 1, 3, 4, 5), got {len(items)}"
            return f"{spec.name} must have {spec.size} elements (theta1, theta3), got {len(items)}"
        for v in items:
            if (
                not math.isfinite(v)
                or (spec.lo is not None and v < spec.lo)
                or (spec.hi is not None and v > spec.hi)
            ):
                return f"{spec.name} elements must be finite and in [{spec.lo:g}, {spec.hi:g}], got {items}"
    if spec.kind == "double" and not math.isfinite(value):
        return f"{spec.name} must be finite, got {value!r}"
    return None


class ComplianceControllerNode(CheckedParameters, Node):  # type: ignore[misc]  # rclpy has no type stubs
    """The compliance controller node (see the module docstring).

    Args:
        **kwargs: passed to :class:`rclpy.node.Node` (``context``,
            ``parameter_overrides``, ``cli_args`` ...).

    Raises:
        ControllerConfigError: the parameters do not make valid settings.
        FingerKinematicsError: the geometry parameters are invalid.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        shared = self._declare_shared()
        geometry = FiveBarGeometry.from_params(shared)
        base = ControllerSettings.from_params(shared)
        base_values = base.to_params()
        self._specs = {spec.name: spec for spec in PARAMETERS}
        for spec in PARAMETERS:
            self.declare_parameter(spec.name, base_values[spec.name], _descriptor(spec))
        for spec, default in NODE_PARAMETERS:
            self._specs[spec.name] = spec
            self.declare_parameter(spec.name, default, _descriptor(spec))
        self._declare_matrix()
        self._declare_failure()
        check_names([self], bare=False)
        values = {name: self.get_parameter(name).value for name in _CORE_NAMES}
        for name in _CORE_NAMES | _NODE_NAMES:
            reason = _check_spec(self._specs[name], self.get_parameter(name).value)
            if reason:
                raise ControllerConfigError(reason)
        settings = ControllerSettings.from_params(values)
        #: the dynamics scheme's plant model is read from the folder the stability check uses.
        plant_config = str(self.get_parameter("stability.plant_config").value) or None
        self.controller = ComplianceController(geometry, settings, dynamics_model=plant_config)
        failure = FailureConfig.from_params(
            {n: self.get_parameter(n).value for n in FAILURE_NAMES}, settings.deadband_compensation
        )
        detector = FailureDetector(failure.detector) if failure.detector is not None else None
        #: actuator failure (issue 14): declared actuators out and the optional detector.
        self._failure = FailureSupervisor(self.controller, detector)
        self._failure.set_disabled(failure.disabled, 0.0)
        self._failure_cycle = 0
        self._last_torques: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

        p = self.get_parameter
        self._mode = str(p("control_mode").value)
        self._rate = float(p("control_rate").value)
        self._js_timeout = float(p("joint_state_timeout").value)
        self._wrench_timeout = float(p("wrench_timeout").value)
        self._diag_name = str(p("driver_diagnostic_name").value)
        self._ft_diag_name = str(p("ft_diagnostic_name").value)
        #: The F/T reader's latched fault ("" when none): no force correction meanwhile.
        self._ft_fault = ""
        self._frame_id = str(p("frame_id").value)
        self._decimation = int(p("state_decimation").value)
        self._guard: StiffnessGuard | None = None
        if bool(p("stability.check").value):
            self._guard = StiffnessGuard.from_config(
                self.controller.finger,
                str(p("stability.plant_config").value) or None,
                without_droop=bool(p("stability.without_droop").value),
                rate=self._rate,
                min_decay_rate=float(p("stability.min_decay_rate").value),
            )
            verdict = self._guard.check(settings)
            if not verdict.ok:
                self.get_logger().error(f"the configured stiffness: {verdict.reason}")

        self._sample: _Sample | None = None
        self._lock = threading.RLock()  # the law runs in the driver's thread in the one-process stack
        self._in_cycle = False
        self._t_last: float | None = None  # [s] the law's time at the last update
        self._pending_publication: tuple[tuple[float, ...], _Sample] | None = None
        self._used: _Sample | None = None
        self._wrench: tuple[float, float, float] | None = None  # fx, fy, received
        self._driver_faults: dict[str, str] = {}
        self._stopped: str | None = "no joint states yet"
        self._name_index: tuple[tuple[str, ...], tuple[int, int, int, int]] | None = None
        self._cycles = 0
        self._published = 0
        self._bad_messages = 0
        self._update_time_sum = 0.0
        self._update_time_max = 0.0  # [s] since start, as the mean
        self._update_count = 0
        self._mirroring = False
        #: sample-to-command delay of the last command [s] (time.monotonic()).
        self.last_latency = math.nan

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self._cmd_pub = self.create_publisher(Float64MultiArray, "/finger/effort_command", reliable)
        self._tip_pub = self.create_publisher(PointStamped, "~/tip", qos_profile_sensor_data)
        self._force_pub = self.create_publisher(WrenchStamped, "~/tip_force", qos_profile_sensor_data)
        self._k_pub = self.create_publisher(Float64MultiArray, "~/stiffness", qos_profile_sensor_data)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", reliable)
        #: ~/cycle_input and ~/settings: what a replay needs (finger_control.cycle_record).
        self._record = CycleRecordPublisher(self, shared, settings)
        sensor = qos_profile_sensor_data
        self._topic_inputs = [
            self.create_subscription(JointState, "/joint_states", self._on_joint_state, sensor),
            self.create_subscription(WrenchStamped, "/ft_sensor/wrench", self._on_wrench, sensor),
        ]
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, reliable)
        if self._mode == "timer":
            self.create_timer(1.0 / self._rate, self._control)
        self._watchdog = self.create_timer(max(self._js_timeout / 2.0, 1e-3), self._check_stale)
        self.create_timer(1.0, self._publish_diagnostics)
        self.create_timer(IDLE_STATE_PERIOD, self._publish_idle_stiffness)

        # The command goes out serialized (cdr_wire): no conversion into C each cycle.
        self._cmd_wire = Float64ArrayWire(4, COMMAND_LABEL)
        self._k_msg = Float64MultiArray()
        self._k_msg.layout.dim = [
            MultiArrayDimension(
                label=",".join(STIFFNESS_LABELS), size=len(STIFFNESS_LABELS), stride=len(STIFFNESS_LABELS)
            )
        ]
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        self.get_logger().info(
            f"compliance controller ready: scheme {settings.scheme.value}, "
            f"K = {tuple(settings.stiffness)} N/m, control {self._mode}"
            + (f" at {self._rate:g} Hz" if self._mode == "timer" else "")
        )

    # ------------------------------------------------------------ parameters
    def _declare_shared(self) -> dict[str, Any]:
        """Declare the shared geometry.* and experiment.* (read-only) with config/finger.yaml defaults."""
        try:
            defaults = load_params(default_config_dir() / "finger.yaml")
        except FingerControlError:
            defaults = {}
        shared: dict[str, Any] = {}
        for name, value in defaults.items():
            if not (name.startswith("geometry.") or name.startswith("experiment.")):
                continue
            desc = ParameterDescriptor(
                name=name,
                read_only=True,
                dynamic_typing=True,
                description="shared finger parameter (config/finger.yaml), read-only",
            )
            shared[name] = self.declare_parameter(name, value, desc).value
        return shared

    def _declare_matrix(self) -> None:
        """``stiffness.matrix`` = [k_xx, k_xy, k_yy] [N/m]: the desired stiffness as ONE
        value (``ros2 param set`` and ``ros2 param load`` set parameters one at a time:
        this one is validated and applied as a whole). A value given for it at start-up
        (params file, ``-p``) replaces the three scalars."""
        scalars = [float(self.get_parameter(name).value) for name in STIFFNESS_NAMES]
        descriptor = ParameterDescriptor(
            name=MATRIX_NAME,
            description="desired tip stiffness [k_xx, k_xy, k_yy] [N/m], base frame, validated and "
            "applied as one value; kept equal to stiffness.k_xx, stiffness.k_xy, stiffness.k_yy",
            additional_constraints="three finite numbers; symmetric positive definite and realisable",
        )
        given = list(self.declare_parameter(MATRIX_NAME, scalars, descriptor).value)
        if given != scalars:
            expanded = self._expand_matrix([Parameter(MATRIX_NAME, Parameter.Type.DOUBLE_ARRAY, given)])
            self.set_parameters(expanded)

    def _declare_failure(self) -> None:
        """Declare ``actuators.disabled`` and ``detector.*`` (finger_control.failure_params)."""
        for name, kind, default, description, lo, hi in FAILURE_PARAMETERS:
            d = ParameterDescriptor(name=name, description=description, read_only=name in READ_ONLY)
            if kind == "int_list":
                d.dynamic_typing = True  # an empty list has no element type in rclpy
                d.additional_constraints = f"at most one element, in [{lo}, {hi}]"
            elif kind == "integer" and lo is not None and hi is not None:
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
            elif kind == "double" and lo is not None and hi is not None:
                d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
            elif kind == "double4":
                d.additional_constraints = f"four elements, each in [{lo:g}, {hi:g}]"
            self.declare_parameter(name, default, d)
        for name in FAILURE_NAMES:
            reason = check_value(name, self.get_parameter(name).value)
            if reason:
                raise ControllerConfigError(reason)

    def _expand_matrix(self, params: Sequence[Parameter]) -> list[Parameter]:
        """``params`` with ``stiffness.matrix`` replaced by the three scalars it holds.

        Raises:
            ControllerConfigError: not three finite numbers, or a scalar of the same
                update disagrees with it.
        """
        given = {p.name: p for p in params}
        matrix = given.get(MATRIX_NAME)
        if matrix is None:
            return list(params)
        try:
            entries = [float(v) for v in matrix.value]
        except (TypeError, ValueError) as err:
            raise ControllerConfigError(
                f"{MATRIX_NAME} must be [k_xx, k_xy, k_yy] in N/m, got {matrix.value!r}"
            ) from err
        if len(entries) != 3 or not all(math.isfinite(v) for v in entries):
            raise ControllerConfigError(
                f"{MATRIX_NAME} must be three finite numbers [k_xx, k_xy, k_yy] in N/m, got {entries}"
            )
        out = [p for p in params if p.name != MATRIX_NAME]
        for name, value in zip(STIFFNESS_NAMES, entries, strict=True):
            if name in given:
                if float(given[name].value) != value:
                    raise ControllerConfigError(
                        f"{MATRIX_NAME} {entries} and {name} = {given[name].value} disagree in one update"
                    )
            else:
                out.append(Parameter(name, Parameter.Type.DOUBLE, value))
        return out

    def _mirror_stiffness(self) -> None:
        """Keep ``stiffness.matrix`` and the three scalars equal to the applied stiffness."""
        k = self.controller.settings.stiffness
        target = {"stiffness.k_xx": float(k.xx), "stiffness.k_xy": float(k.xy), "stiffness.k_yy": float(k.yy)}
        changes = [
            Parameter(name, Parameter.Type.DOUBLE, value)
            for name, value in target.items()
            if float(self.get_parameter(name).value) != value
        ]
        matrix = [target[name] for name in STIFFNESS_NAMES]
        if list(self.get_parameter(MATRIX_NAME).value) != matrix:
            changes.append(Parameter(MATRIX_NAME, Parameter.Type.DOUBLE_ARRAY, matrix))
        if changes:
            self._mirroring = True
            try:
                self.set_parameters_atomically(changes)
            finally:
                self._mirroring = False

    def _candidate(self, params: Sequence[Parameter]) -> tuple[ControllerSettings, dict[str, Any]]:
        params = self._expand_matrix(params)
        core: dict[str, Any] = {}
        node: dict[str, Any] = {}
        for param in params:
            spec = self._specs.get(param.name)
            if spec is None:
                continue
            reason = _check_spec(spec, param.value)
            if reason:
                raise ControllerConfigError(reason)
            (core if param.name in _CORE_NAMES else node)[param.name] = param.value
        current = self.controller.settings
        candidate = ControllerSettings.from_params(core, base=current) if core else current
        return candidate, node

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        """Validate a change as a whole; no side effect."""
        for param in params:
            reason = check_value(param.name, param.value) if param.name in FAILURE_NAMES else None
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        try:
            candidate, _ = self._candidate(params)
        except (ControllerConfigError, ValueError, TypeError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        if candidate.scheme is Scheme.DYNAMICS:
            try:
                self.controller.dynamics_model()
            except (FingerControlError, ValueError) as err:
                return SetParametersResult(successful=False, reason=f"dynamics scheme: no plant model: {err}")
        relevant = any(p.name.split(".")[0] in _STIFFNESS_RELEVANT for p in params)
        if relevant and candidate != self.controller.settings:
            check = self.controller.check_settings(candidate)
            if not check.ok:
                return SetParametersResult(successful=False, reason=check.reason)
        relevant = relevant or any(p.name.split(".")[0] in _STABILITY_RELEVANT for p in params)
        if self._guard is not None and relevant and candidate != self.controller.settings:
            # One actuator out: the loop of the three left (what the supervisor runs).
            out = self.controller.actuators_out
            stable = self._guard.check(candidate, out=out[0] if out else None)
            if not stable.ok:
                return SetParametersResult(successful=False, reason=stable.reason)
        return SetParametersResult(successful=True)

    def _post_set(self, params: list[Parameter]) -> None:
        """Apply a change the on-set callback accepted."""
        candidate, node = self._candidate(params)
        if candidate != self.controller.settings:
            with self._lock:
                t = self._t_last if self._t_last is not None else time.monotonic()
                self.controller.apply_settings(candidate, t)
                mark = self._record.mark_change(t)
            self._record.publish_settings(mark, candidate)
        touched = {p.name for p in params}
        if DISABLED in touched:
            value = next(p.value for p in params if p.name == DISABLED)
            with self._lock:
                t = self._t_last if self._t_last is not None else time.monotonic()
                self._failure.set_disabled(check_disabled(value), t)
        if not self._mirroring and (MATRIX_NAME in touched or touched & set(STIFFNESS_NAMES)):
            self._mirror_stiffness()
        if "joint_state_timeout" in node and not self._in_cycle:
            self._js_timeout = float(node["joint_state_timeout"])
            self._watchdog.cancel()
            self.destroy_timer(self._watchdog)
            self._watchdog = self.create_timer(max(self._js_timeout / 2.0, 1e-3), self._check_stale)
        if "wrench_timeout" in node:
            self._wrench_timeout = float(node["wrench_timeout"])
        if "driver_diagnostic_name" in node:
            self._diag_name = str(node["driver_diagnostic_name"])
            self._driver_faults.clear()
        if "ft_diagnostic_name" in node:
            self._ft_diag_name = str(node["ft_diagnostic_name"])
            self._set_ft_fault("")
        if "frame_id" in node:
            self._frame_id = str(node["frame_id"])
        if "state_decimation" in node:
            self._decimation = int(node["state_decimation"])

    # -------------------------------------------------------------- inputs
    def _on_joint_state(self, msg: JointState) -> None:
        if self._in_cycle:
            return
        names = tuple(msg.name)
        cache = self._name_index
        if cache is None or cache[0] != names:
            try:
                idx = tuple(names.index(n) for n in JOINT_NAMES)
            except ValueError:
                self._bad_messages += 1
                return
            cache = (names, (idx[0], idx[1], idx[2], idx[3]))
            self._name_index = cache
        i = cache[1]
        pos = msg.position
        if len(pos) != len(names):
            self._bad_messages += 1
            return
        vel = msg.velocity
        velocities = (vel[i[0]], vel[i[1]], vel[i[2]], vel[i[3]]) if len(vel) == len(names) else None
        stamp = msg.header.stamp
        received = time.monotonic()
        t = stamp.sec + 1e-9 * stamp.nanosec if (stamp.sec or stamp.nanosec) else received
        self._sample = _Sample((pos[i[0]], pos[i[1]], pos[i[2]], pos[i[3]]), velocities, received, stamp, t)
        if self._mode == "on_message":
            self._control()

    def _on_wrench(self, msg: WrenchStamped) -> None:
        f = msg.wrench.force
        self._wrench = (f.x, f.y, time.monotonic())

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.startswith(self._ft_diag_name) and status.name.endswith(": sensor"):
                faults = next((kv.value for kv in status.values if kv.key == "faults"), "")
                reason = next((kv.value for kv in status.values if kv.key == "fault_reason"), "")
                self._set_ft_fault((reason or faults) if faults not in ("", "none") else "")
                continue
            if not status.name.startswith(self._diag_name):
                continue
            level = status.level
            lvl = level[0] if isinstance(level, (bytes, bytearray)) else int(level)
            mode = next((kv.value for kv in status.values if kv.key == "mode"), None)
            if lvl >= DiagnosticStatus.ERROR[0]:
                self._driver_faults[status.name] = status.message
            elif mode in DRIVES_OFF_MODES:  # the estop is only a WARN
                self._driver_faults[status.name] = f"drives off ({mode}): {status.message}"
            else:
                self._driver_faults.pop(status.name, None)

    def _set_ft_fault(self, reason: str) -> None:
        """The F/T reader's latched fault (``""``: none), logged when it changes: while one
        is latched the force correction gets no wrench (its samples may sit at the rails)."""
        if reason == self._ft_fault:
            return
        self._ft_fault = reason
        if reason:
            self.get_logger().warning(f"F/T fault latched ({reason}): force correction off until it clears")
        else:
            self.get_logger().info("F/T fault cleared: force correction uses the wrench again")

    # ------------------------------------------------------------- control
    def _stop(self, reason: str) -> None:
        if self._stopped is None:
            self.get_logger().warning(f"stopped commanding: {reason}")
            with self._lock:
                self.controller.reset()
                self._record.on_reset()
            if self._published:
                # One zero command, so the driver does not hold the last torque on a
                # state nobody trusts until its command_timeout ramps it down.
                self._cmd_pub.publish(self._cmd_wire.encode((0.0, 0.0, 0.0, 0.0)))
        self._stopped = reason

    def stop_commanding(self, reason: str) -> None:
        """Stop commanding (reset the law); it resumes, ramped in, on the next good cycle."""
        self._stop(reason)

    def _check_stale(self) -> None:
        if self._in_cycle:
            return  # the driver calls the law on every cycle and says when the drives go off
        sample = self._sample
        if sample is None:
            self._stop("no joint states yet")
        elif time.monotonic() - sample.received > self._js_timeout:
            self._stop(f"joint states older than {self._js_timeout:g} s")
        elif self._driver_faults:
            self._stop("driver fault: " + "; ".join(f"{k}: {v}" for k, v in self._driver_faults.items()))

    def _control(self) -> None:
        """One cycle on the last ``/joint_states`` message (the topic path)."""
        sample = self._sample
        now = time.monotonic()
        if sample is None:
            self._stop("no joint states yet")
            return
        if now - sample.received > self._js_timeout:
            self._stop(f"joint states older than {self._js_timeout:g} s")
            return
        if self._driver_faults:
            self._stop("driver fault: " + "; ".join(f"{k}: {v}" for k, v in self._driver_faults.items()))
            return
        if sample is self._used and self._stopped is None:
            return  # timer mode: no new joint state since the last cycle, nothing new to command
        self._used = sample
        w = self._wrench
        wrench: tuple[float, float] | None = None
        if w is not None and now - w[2] <= self._wrench_timeout and not self._ft_fault:
            wrench = (w[0], w[1])
        self.step(sample, wrench)
        self.publish_pending()

    def step(self, sample: _Sample, wrench: tuple[float, float] | None) -> tuple[float, ...] | None:
        """Run the law on one sample, publish the command (and every ``state_decimation``-th
        cycle the state); return the torques [N*m, actuator order], or ``None`` when the law
        does not command (no consistent pose). The law's time is the sample's stamp: the
        bridge's sample time, so ramps, the task and the damping follow the hardware's
        clock, not the host's scheduling.

        Called from the executor for ``/joint_states`` messages, or from the actuator
        driver's receive thread in the one-process stack (:meth:`in_cycle_law`).
        """
        t = sample.time
        t0 = time.perf_counter()
        with self._lock:
            if self._failure.detector is not None:
                self._failure_cycle += 1
                rates = sample.velocities if sample.velocities is not None else (0.0, 0.0, 0.0, 0.0)
                self._failure.on_cycle(
                    self._failure_cycle, sample.positions, rates, self._last_torques, t, wrench
                )
            tau = self.controller.update(sample.positions, sample.velocities, wrench, t)
            self._t_last = t
            commanded = self.controller.status is not ControllerStatus.FAULT
            self._record.on_update(t, sample.positions, sample.velocities, wrench, tau, commanded=commanded)
        spent = time.perf_counter() - t0
        self._update_count += 1
        self._update_time_sum += spent
        self._update_time_max = max(self._update_time_max, spent)
        if self.controller.status is ControllerStatus.FAULT:  # the state is built only when read
            self._last_torques = (0.0, 0.0, 0.0, 0.0)
            self._stop(self.controller.message or "no state")
            return None
        if self._stopped is not None:
            self.get_logger().info(f"commanding again (was: {self._stopped})")
            self._stopped = None
        torques = (float(tau[0]), float(tau[1]), float(tau[2]), float(tau[3]))
        self._last_torques = torques
        self._pending_publication = (torques, sample)
        return torques

    def publish_pending(self) -> None:
        """Publish what the last :meth:`step` commanded (``/finger/effort_command``) and,
        every ``state_decimation``-th cycle, the state; in the one-process stack the driver
        calls it once the command frame is on the bus, so publishing never delays it."""
        pending, self._pending_publication = self._pending_publication, None
        if pending is None:
            self._record.publish()  # an update that did not command: its record still goes out
            return
        torques, sample = pending
        self._cmd_pub.publish(self._cmd_wire.encode(torques))
        self._record.publish()
        self._published += 1
        self.last_latency = time.monotonic() - sample.received
        self._cycles += 1
        if self._cycles >= self._decimation:
            self._cycles = 0
            self._publish_state(sample)

    def in_cycle_law(
        self, period: float, wrench: Callable[[], tuple[float, float] | None] | None = None
    ) -> InCycleLaw:
        """This controller as the actuator driver's in-cycle law (the one-process stack):
        from then on ``/joint_states`` is not used (the driver calls :meth:`step` on every
        cycle), nor the stale-state watchdog.

        Args:
            period: [s] the bridge's feedback period (``1 / can.cycle_rate``).
            wrench: returns the latest F/T force (fx, fy) [N] or ``None`` (the F/T reader
                of the same process); ``None``: no force correction input.
        """
        self._in_cycle = True
        # The samples come from the driver now: no topic input, no stale-state watchdog, so
        # the executor of the shared process wakes only for parameters, services and
        # diagnostics (every wake-up holds the interpreter the loop thread needs).
        for subscription in self._topic_inputs:
            self.destroy_subscription(subscription)
        self._topic_inputs = []
        self._watchdog.cancel()
        self.destroy_timer(self._watchdog)
        return InCycleLaw(self, wrench, period)

    def _publish_state(self, sample: _Sample) -> None:
        st = self.controller.state
        if st is None:
            return
        stamp = (
            sample.stamp if (sample.stamp.sec or sample.stamp.nanosec) else self.get_clock().now().to_msg()
        )
        tip = PointStamped()
        tip.header.stamp = stamp
        tip.header.frame_id = self._frame_id
        tip.point.x, tip.point.y = st.tip
        self._tip_pub.publish(tip)
        force = WrenchStamped()
        force.header = tip.header
        force.wrench.force.x, force.wrench.force.y = st.tip_force
        self._force_pub.publish(force)
        (rxx, rxy), (ryx, ryy) = st.stiffness_realised
        kd = st.stiffness_desired
        self._k_msg.data = [rxx, rxy, ryx, ryy, kd.xx, kd.xy, kd.xy, kd.yy, *st.joint_stiffness, 1.0]
        self._k_pub.publish(self._k_msg)

    def _publish_idle_stiffness(self) -> None:
        """``~/stiffness`` while not commanding: the desired K as set, the realised K and
        the joint k as NaN, ``commanding`` 0 (while commanding, :meth:`_publish_state`)."""
        if self._stopped is None:
            return
        k = self.controller.settings.stiffness
        nan = math.nan
        msg = Float64MultiArray()
        msg.layout = self._k_msg.layout
        desired = [float(k.xx), float(k.xy), float(k.xy), float(k.yy)]
        msg.data = [nan, nan, nan, nan, *desired, nan, nan, nan, nan, 0.0]
        self._k_pub.publish(msg)

    def _publish_diagnostics(self) -> None:
        st = self.controller.state
        status = DiagnosticStatus()
        status.name = f"{NODE_NAME}: control"
        status.hardware_id = "five-bar finger"
        if self._stopped is not None:
            status.level, status.message = DiagnosticStatus.ERROR, f"not commanding: {self._stopped}"
        elif st is not None and st.status is ControllerStatus.DEGRADED:
            status.level, status.message = DiagnosticStatus.WARN, st.message
        else:
            status.level, status.message = DiagnosticStatus.OK, "commanding"
        mean = self._update_time_sum / self._update_count if self._update_count else 0.0
        values = {
            "scheme": self.controller.settings.scheme.value,
            "preload_correction": str(self.controller.settings.preload_correction),
            "control_mode": self._mode,
            "commands_published": str(self._published),
            "bad_joint_state_messages": str(self._bad_messages),
            "update_time_mean_us": f"{mean * 1e6:.1f}",
            "update_time_max_us": f"{self._update_time_max * 1e6:.1f}",
            "last_sample_to_command_us": f"{self.last_latency * 1e6:.1f}",
        }
        if st is not None:
            values["phase"] = st.phase.value
            values["tip_force_y_N"] = f"{st.tip_force[1]:.4f}"
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status, self._failure_diagnostic()]
        self._diag_pub.publish(array)

    def _failure_diagnostic(self) -> DiagnosticStatus:
        """The :data:`FAILURE_DIAGNOSTIC` status: which actuators are in use, and why not."""
        fs = self._failure.status
        status = DiagnosticStatus()
        status.name = FAILURE_DIAGNOSTIC  # not prefixed by the node name (that is the control status)
        status.hardware_id = "five-bar finger"
        status.level = {
            FailureLevel.OK: DiagnosticStatus.OK,
            FailureLevel.WARN: DiagnosticStatus.WARN,
            FailureLevel.ERROR: DiagnosticStatus.ERROR,
        }[fs.level]
        status.message = fs.message
        st = self.controller.state
        values = {
            "out": ",".join(str((1, 3, 4, 5)[i]) for i in fs.out) or "none",
            "detector": "on" if self._failure.detector is not None else "off",
            "halted": str(fs.halted),
        }
        if st is not None and fs.out:
            values["stiffness_realised"] = "no" if "nearest" in st.message else "yes"
        if fs.report is not None:
            for v in fs.report.verdicts:
                values[f"joint{v.joint}"] = v.health.value
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return status

    @property
    def commanding(self) -> bool:
        """True while commands are being published."""
        return self._stopped is None

    @property
    def stop_reason(self) -> str | None:
        """Why the node is not commanding, or None."""
        return self._stopped


def main(args: list[str] | None = None) -> int:
    """Run the node until interrupted. Returns the process exit code."""
    return run_node(
        ComplianceControllerNode, args, (FingerControlError,), "compliance_controller", error_code=2
    )


if __name__ == "__main__":
    sys.exit(main())
