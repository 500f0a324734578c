"""``ros2 run finger_sim sim`` (``finger-sim``): the simulated finger behind its
emulated CAN/VME bridge, in real time.

Thin wiring around :class:`finger_sim.sim_runner.SimBridgeRunner`, which steps
the plant and the bridge in its own thread on a monotonic schedule (one bridge
cycle per tick); this node only publishes, subscribes and reports, at lower
rates, from the executor's thread.

Transport (parameter ``transport``, read-only):

* ``hub`` (default): start the CAN hub (socketcand protocol) on
  ``hub.host``:``hub.port`` (0 = OS-chosen; the bound port is logged, reported
  on ``/diagnostics`` and written to ``hub.port_file`` if set); drivers connect
  with python-can's ``socketcand`` interface, channel ``channel``.
* ``virtual``: python-can virtual bus ``channel`` (a one-process stack).
* any other python-can interface name (e.g. ``socketcan`` with a ``vcan0``),
  extra arguments in ``bus_kwargs``.

Topics: publishes ``/sim/joint_states`` (sensor_msgs/JointState, joint1..joint5:
true angles [rad], rates [rad/s], gear torques [N*m] at the actuated joints, 0
at the passive joint 2), ``/sim/tip`` (geometry_msgs/PointStamped, the true
fingertip [m], frame ``base_frame``), ``/sim/contact_wrench``
(geometry_msgs/WrenchStamped, the wrench the tip applies to the wall [N, N*m],
frame ``ft_frame``), all at ``publish_rate``, sensor-data QoS in real time and
reliable, transient-local (latched) with depth ``TRUTH_DEPTH_LOCKSTEP`` in lock
step (a late subscriber gets the run from its start); ``/diagnostics``
(reliable, depth 10) at ``diagnostics_rate``: real-time factor, overruns,
bridge state and counters, faults, transport. Subscribes
``/sim/external_wrench`` (geometry_msgs/WrenchStamped, reliable depth 100): its
force x, y [N] (base frame; ``frame_id`` empty or ``base_frame``) is applied at
the fingertip until the next message: at once, or, in lock step when the header
stamp is set, from that simulated time on (the plant's clock, which starts at the
first enabled command; a whole probe schedule can be sent ahead and acts on the
same cycles in every run; a stamp already past acts at once and is counted).

Fault injection:

* parameter ``faults`` (string array, one fault per entry, see
  :mod:`finger_sim.faults`): the set of faults in force. Setting it clears what
  left the list and injects what joined it (``reboot`` acts when it joins)::

      ros2 param set /sim faults "['weak_actuator actuator=1 factor=0.3', 'drop_frames rate=0.1']"

  (the ``/sim/set_parameters`` service, rcl_interfaces/srv/SetParameters). An
  invalid entry rejects the whole set with a reason.
* ``~/clear_faults`` (std_srvs/Trigger): clear every fault (``faults`` becomes []).
* ``~/reboot_bridge`` (std_srvs/Trigger): reboot the bridge now.
* ``~/reset_plant`` (std_srvs/Trigger): the links back to the start pose at rest,
  every fault cleared, a jam (the plant reached a singular pose) released.

Threads: the simulation thread (plant + bridge, one cycle per tick, and while it
runs the CAN hub's socket I/O and parsing: ``CanHub.serve_here``) and the
executor's thread share the GIL. The simulation thread waits for its next deadline
inside the hub's ``select`` (transport ``hub``; on other transports in ``bus.recv``; the
GIL released either way) and holds the runner's lock only while stepping; the ROS callbacks
take that lock briefly to read the ground truth or change a fault. ``main()``
lowers Python's switch interval to 0.2 ms so that the simulation thread, when
it wakes, gets the GIL back within a fraction of its period (the default 5 ms
would cost several 1 kHz cycles). ``bench/bench_sim.py`` gives the figures.

Node parameters (defaults): ``config_dir`` (''), ``transport`` (hub),
``channel`` (can0), ``bus_kwargs`` (''), ``hub.host`` (127.0.0.1), ``hub.port``
(29536), ``hub.port_file`` (''), ``publish_rate`` (200 Hz), ``diagnostics_rate``
(1 Hz), ``base_frame`` (finger_base), ``ft_frame`` (ft_sensor), ``faults``
(unset: none). Bridge timing comes from ``can.*`` of hardware.yaml, the
torque limits from ``actuators.torque_limit``; ``bridge.boot_time`` [s] and
``bridge.overtemp_c`` [degC] may be added (defaults 0.05, 80).

Plant and bridge parameters: every parameter of ``finger.yaml``,
``hardware.yaml`` and the ``sim`` section of ``sim.yaml`` in ``config_dir``
(default :func:`finger_control.params_file.default_config_dir`) is declared
(read-only, read at start), so ``--params-file`` overrides apply to them.
"""

from __future__ import annotations

import array
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, WrenchStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from finger_control.cdr_wire import JointStateWire, WrenchStampedWire
from finger_control.errors import FingerControlError
from finger_control.node_config import CheckedParameters, check_names
from finger_control.params_file import default_config_dir, load_params
from finger_control.realtime import GC_PAUSES, quiet_gc, raise_priority
from finger_control.ros_spin import run_node, shutting_down
from finger_driver.errors import FingerDriverError
from finger_sim.errors import FingerSimError
from finger_sim.faults import Fault, FaultKind, FaultSpecError, parse_faults
from finger_sim.sim_report import diagnostic_reports
from finger_sim.sim_runner import CONFIG_FILES, Lockstep, SimBridgeRunner, open_transport

NODE_NAME = "sim"
EXTERNAL_WRENCH_DEPTH = 100
"""Keep-last depth of the ``/sim/external_wrench`` subscription (a whole probe schedule
sent at once fits in it)."""
TRUTH_DEPTH_LOCKSTEP = 4000
"""Keep-last depth of the ground-truth publishers in lock step (20 s at 200 Hz): a recorder
that falls behind for a while still gets every sample."""
JOINT_NAMES = ("joint1", "joint2", "joint3", "joint4", "joint5")
TRANSPORTS_HELP = "hub (start the CAN hub), virtual (python-can virtual bus) or a python-can interface name"


class FingerSimConfigError(FingerSimError, ValueError):
    """The sim node's configuration is unusable (config files, fault list)."""


def _descriptor(
    name: str,
    kind: Parameter.Type,
    description: str,
    *,
    low: float | None = None,
    high: float | None = None,
    read_only: bool = False,
) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(name=name, type=kind.value, description=description, read_only=read_only)
    if low is not None and high is not None:
        if kind == Parameter.Type.DOUBLE:
            descriptor.floating_point_range = [FloatingPointRange(from_value=low, to_value=high, step=0.0)]
        elif kind == Parameter.Type.INTEGER:
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
    return descriptor


#: The node's own parameters: name -> (default, descriptor).
NODE_PARAMETERS: dict[str, tuple[Any, ParameterDescriptor]] = {
    "config_dir": (
        "",
        _descriptor(
            "config_dir",
            Parameter.Type.STRING,
            "folder of finger.yaml, hardware.yaml, sim.yaml ('' = the project's config/)",
            read_only=True,
        ),
    ),
    "transport": ("hub", _descriptor("transport", Parameter.Type.STRING, TRANSPORTS_HELP, read_only=True)),
    "channel": (
        "can0",
        _descriptor(
            "channel", Parameter.Type.STRING, "CAN channel (hub channel, virtual bus name)", read_only=True
        ),
    ),
    "bus_kwargs": (
        "",
        _descriptor(
            "bus_kwargs",
            Parameter.Type.STRING,
            "extra python-can arguments for other interfaces (JSON or key=value,...)",
            read_only=True,
        ),
    ),
    "hub.host": (
        "127.0.0.1",
        _descriptor("hub.host", Parameter.Type.STRING, "address the CAN hub binds", read_only=True),
    ),
    "hub.port": (
        29536,
        _descriptor(
            "hub.port",
            Parameter.Type.INTEGER,
            "TCP port of the CAN hub (0 = OS-chosen)",
            low=0,
            high=65535,
            read_only=True,
        ),
    ),
    "hub.port_file": (
        "",
        _descriptor(
            "hub.port_file",
            Parameter.Type.STRING,
            "file to write the hub's bound port to ('' = none)",
            read_only=True,
        ),
    ),
    "publish_rate": (
        200.0,
        _descriptor("publish_rate", Parameter.Type.DOUBLE, "[Hz] ground-truth topics", low=1.0, high=1000.0),
    ),
    "diagnostics_rate": (
        1.0,
        _descriptor("diagnostics_rate", Parameter.Type.DOUBLE, "[Hz] /diagnostics", low=0.1, high=50.0),
    ),
    "base_frame": (
        "finger_base",
        _descriptor("base_frame", Parameter.Type.STRING, "frame_id of /sim/tip and /sim/external_wrench"),
    ),
    "ft_frame": (
        "ft_sensor",
        _descriptor("ft_frame", Parameter.Type.STRING, "frame_id of /sim/contact_wrench"),
    ),
    "lockstep.enabled": (
        False,
        _descriptor(
            "lockstep.enabled",
            Parameter.Type.BOOL,
            "lock-step mode: one bridge cycle per answered feedback (deterministic), /clock published",
            read_only=True,
        ),
    ),
    "lockstep.timeout": (
        0.1,
        _descriptor(
            "lockstep.timeout",
            Parameter.Type.DOUBLE,
            "[s] wall time a cycle waits for the host's command before running on (counted)",
            low=0.001,
            high=10.0,
            read_only=True,
        ),
    ),
    "lockstep.settle": (
        0.1,
        _descriptor(
            "lockstep.settle",
            Parameter.Type.DOUBLE,
            "[s] while the finger is frozen, the host's quiet time after which a doubtful pairing"
            " of feedback and answer counts as settled (capped at lockstep.timeout; 0 = never)",
            low=0.0,
            high=10.0,
            read_only=True,
        ),
    ),
    "lockstep.max_rtf": (
        1.0,
        _descriptor(
            "lockstep.max_rtf",
            Parameter.Type.DOUBLE,
            "highest real-time factor in lock step (0 = as fast as the host answers)",
            low=0.0,
            high=1000.0,
            read_only=True,
        ),
    ),
    "max_lag": (
        0.0,
        _descriptor(
            "max_lag",
            Parameter.Type.DOUBLE,
            "[s] real time: how late a cycle may start and still keep its place on the schedule "
            "(later: the schedule restarts from now, so the next feedback comes a full period "
            "later); 0 = one period",
            low=0.0,
            high=1.0,
            read_only=True,
        ),
    ),
    "min_gap": (
        0.0,
        _descriptor(
            "min_gap",
            Parameter.Type.DOUBLE,
            "[s] real time: the shortest time from a cycle's feedback to the next cycle (a late "
            "cycle is then caught up over the following ones, never by one short cycle); 0 = none",
            low=0.0,
            high=1.0,
            read_only=True,
        ),
    ),
    "realtime_priority": (
        0,
        _descriptor(
            "realtime_priority",
            Parameter.Type.INTEGER,
            "SCHED_FIFO priority of the simulation threads (0 = normal scheduling)",
            low=0,
            high=99,
            read_only=True,
        ),
    ),
    "faults": (
        Parameter.Type.STRING_ARRAY,
        _descriptor(
            "faults",
            Parameter.Type.STRING_ARRAY,
            "faults in force, one per entry ('kind key=value ...', see finger_sim.faults); "
            "unset or [] = none",
        ),
    ),
}


class SimNode(CheckedParameters, Node):  # type: ignore[misc]  # rclpy is untyped here
    """The ``sim`` node.

    Args:
        **kwargs: passed to :class:`rclpy.node.Node` (``context``,
            ``parameter_overrides``, ...).

    Raises:
        FingerSimError: the plant or bridge parameters are invalid, or the transport
            cannot open.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        for name, (default, descriptor) in NODE_PARAMETERS.items():
            self.declare_parameter(name, default, descriptor)
        if self.get_parameter_or("faults").type_ == Parameter.Type.NOT_SET:
            # Declared by type (rclpy cannot infer a type from []), then set to "none", so
            # that `ros2 param get /sim faults` answers [] rather than "Parameter not set".
            self.set_parameters([Parameter("faults", Parameter.Type.STRING_ARRAY, [])])
        params = self._declare_plant_parameters()
        check_names([self], bare=False)  # before the hub opens its port
        self._faults = self._parse_fault_param(self.get_parameter_or("faults").value)
        # Before the hub's and the simulation's threads start, so that they inherit it.
        priority = raise_priority(int(self.get_parameter("realtime_priority").value))
        lockstep = None
        if self.get_parameter("lockstep.enabled").value:
            timeout = float(self.get_parameter("lockstep.timeout").value)
            lockstep = Lockstep(
                timeout,
                float(self.get_parameter("lockstep.max_rtf").value),
                min(float(self.get_parameter("lockstep.settle").value), timeout),
            )
        self._transport = open_transport(
            str(self.get_parameter("transport").value),
            str(self.get_parameter("channel").value),
            str(self.get_parameter("hub.host").value),
            int(self.get_parameter("hub.port").value),
            str(self.get_parameter("bus_kwargs").value),
        )
        try:
            seed = int(params.get("seed", 0))
            max_lag = float(self.get_parameter("max_lag").value)
            self.runner = SimBridgeRunner.from_params(
                params,
                self._transport.bus,
                seed=seed,
                lockstep=lockstep,
                max_lag=max_lag or None,
                min_gap=float(self.get_parameter("min_gap").value),
            )
        except BaseException:
            self._transport.shutdown()
            raise
        self._write_port_file()
        for fault in self._faults:
            self.runner.inject(fault)

        self._base_frame = str(self.get_parameter("base_frame").value)
        self._ft_frame = str(self.get_parameter("ft_frame").value)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # Lock step is for results: the ground truth then goes out reliably and latched
        # (a recorder that subscribes late, on a loaded machine, still gets the run from
        # its first sample); in real time it is sensor data like any other state.
        truth_qos = (
            QoSProfile(
                depth=TRUTH_DEPTH_LOCKSTEP,
                reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL,
            )
            if lockstep is not None
            else qos_profile_sensor_data
        )
        self._lockstep = lockstep is not None
        self._joint_pub = self.create_publisher(JointState, "/sim/joint_states", truth_qos)
        self._tip_pub = self.create_publisher(PointStamped, "/sim/tip", truth_qos)
        self._wrench_pub = self.create_publisher(WrenchStamped, "/sim/contact_wrench", truth_qos)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", reliable)
        self.create_subscription(
            WrenchStamped,
            "/sim/external_wrench",
            self._on_external_wrench,
            QoSProfile(depth=EXTERNAL_WRENCH_DEPTH, reliability=ReliabilityPolicy.RELIABLE),
        )
        self.create_service(Trigger, "~/clear_faults", self._on_clear_faults)
        self.create_service(Trigger, "~/reboot_bridge", self._on_reboot)
        self.create_service(Trigger, "~/reset_plant", self._on_reset_plant)
        self._clock_pub = (
            self.create_publisher(Clock, "/clock", reliable)
            if lockstep is not None
            else None
        )
        self._truth_every = self._decimation(float(self.get_parameter("publish_rate").value))
        self._last_truth_cycle = -1
        self.runner.add_cycle_hook(self._on_cycle)
        self._diag_timer = self.create_timer(
            1.0 / float(self.get_parameter("diagnostics_rate").value), self._publish_diagnostics
        )
        self.external_force = (0.0, 0.0)
        self.rejected_wrenches = 0
        self.late_wrenches = 0
        """Lock step: stamped external wrenches that arrived after their time."""
        # The ground truth's JointState and WrenchStamped go out serialized (cdr_wire): their
        # layouts never change, and a message object costs a conversion into C each time.
        self._joint_wire = JointStateWire(JOINT_NAMES)
        self._wrench_wire = WrenchStampedWire(self._ft_frame)
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        self.runner.start()
        self.get_logger().info(
            f"simulated finger on {self._transport.description}, bridge at "
            f"{self.runner.bridge.config.cycle_rate:g} Hz"
            + (
                f", lock step (timeout {lockstep.timeout:g} s, max RTF {lockstep.max_rtf:g},"
                f" settle {lockstep.settle:g} s)"
                if lockstep is not None
                else ""
            )
            + f", {priority.message}"
        )

    # ------------------------------------------------------------------ parameters

    def _declare_plant_parameters(self) -> dict[str, Any]:
        """Declare every parameter of the config files (read-only; overrides apply) and
        return them as the flat mapping the plant and bridge take."""
        config_dir = str(self.get_parameter("config_dir").value) or str(default_config_dir())
        try:
            defaults = load_params([Path(config_dir) / name for name in CONFIG_FILES], node_name=NODE_NAME)
        except FingerControlError as err:
            raise FingerSimConfigError(f"cannot read the sim config in {config_dir}: {err}") from err
        params: dict[str, Any] = {}
        for name, value in defaults.items():
            if name in NODE_PARAMETERS:
                continue
            descriptor = ParameterDescriptor(
                name=name,
                read_only=True,
                dynamic_typing=True,
                description=f"plant / bridge parameter from {config_dir} (read at start)",
            )
            declared = self.declare_parameter(name, value, descriptor).value
            params[name] = list(declared) if isinstance(declared, (list, tuple, array.array)) else declared
        return params

    @staticmethod
    def _parse_fault_param(value: Sequence[str] | None) -> tuple[Fault, ...]:
        try:
            return parse_faults(list(value or ()))
        except FaultSpecError as err:
            raise FingerSimConfigError(f"parameter faults: {err}") from err

    def _on_set(self, parameters: list[Parameter]) -> SetParametersResult:
        """Validate without side effects."""
        for parameter in parameters:
            if parameter.name == "faults":
                try:
                    parse_faults(list(parameter.value or ()))
                except (FaultSpecError, TypeError) as err:
                    return SetParametersResult(successful=False, reason=str(err))
            elif parameter.name in ("publish_rate", "diagnostics_rate") and not (
                math.isfinite(parameter.value) and parameter.value > 0.0
            ):
                return SetParametersResult(successful=False, reason=f"{parameter.name} must be > 0")
        return SetParametersResult(successful=True)

    def _post_set(self, parameters: list[Parameter]) -> None:
        """Apply what changed."""
        for parameter in parameters:
            if parameter.name == "faults":
                self._apply_faults(parse_faults(list(parameter.value or ())))
            elif parameter.name == "publish_rate":
                self._truth_every = self._decimation(float(parameter.value))
            elif parameter.name == "diagnostics_rate":
                self._diag_timer.cancel()
                self.destroy_timer(self._diag_timer)
                self._diag_timer = self.create_timer(1.0 / parameter.value, self._publish_diagnostics)

    def _apply_faults(self, wanted: tuple[Fault, ...]) -> None:
        old = set(self._faults)
        new = set(wanted)
        for fault in old - new:
            if fault.kind is not FaultKind.REBOOT:
                self.runner.clear_faults(fault)
        for fault in wanted:
            if fault not in old:
                self.runner.inject(fault)
                self.get_logger().warning(f"fault injected: {fault.spec}")
        self._faults = wanted

    # ------------------------------------------------------------------ services

    def _on_clear_faults(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.runner.clear_faults()
        self._faults = ()
        self.set_parameters([Parameter("faults", Parameter.Type.STRING_ARRAY, [])])
        response.success = True
        response.message = "every fault cleared"
        return response

    def _on_reboot(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.runner.inject(Fault(FaultKind.REBOOT))
        response.success = True
        response.message = f"bridge rebooting (boot count {self.runner.bridge.boot_count})"
        return response

    def _on_reset_plant(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.runner.reset_plant()
        self._faults = ()
        self.set_parameters([Parameter("faults", Parameter.Type.STRING_ARRAY, [])])
        if self.runner.error is not None:
            response.success = False
            response.message = f"the simulation loop had stopped: {self.runner.error}"
            return response
        response.success = True
        response.message = "plant back at its start pose, faults cleared"
        return response

    # ------------------------------------------------------------------ topics

    def _on_external_wrench(self, message: WrenchStamped) -> None:
        frame = message.header.frame_id
        fx, fy = float(message.wrench.force.x), float(message.wrench.force.y)
        if frame not in ("", self._base_frame) or not (math.isfinite(fx) and math.isfinite(fy)):
            self.rejected_wrenches += 1
            self.get_logger().warning(
                f"/sim/external_wrench rejected: frame {frame!r} (want {self._base_frame!r}) or not finite",
                throttle_duration_sec=5.0,
            )
            return
        stamp = message.header.stamp
        at = float(stamp.sec) + 1e-9 * float(stamp.nanosec)
        if self._lockstep and at > 0.0:
            # Stamped on the simulated clock (lock step): it acts from that cycle on,
            # whenever it arrives before it (the same cycle in every run).
            if at < self.runner.plant.time:
                self.late_wrenches += 1
                self.get_logger().warning(
                    f"/sim/external_wrench for t = {at:.4f} s arrived at simulated time "
                    f"{self.runner.plant.time:.4f} s: applied at once",
                    throttle_duration_sec=5.0,
                )
            self.runner.schedule_external_force(at, fx, fy)
        else:
            self.runner.set_external_force(fx, fy)
        self.external_force = (fx, fy)

    def _decimation(self, rate: float) -> int:
        """Bridge cycles between two ground-truth publications at ``rate`` [Hz]."""
        return max(1, round(self.runner.bridge.config.cycle_rate / rate))

    def _on_cycle(self, runner: SimBridgeRunner) -> None:
        """After every bridge cycle, in the simulation thread: the ground truth every
        ``publish_rate`` (whole cycles, so the same samples in every lock-step run) and,
        in lock step, ``/clock``."""
        # Whole cycles of the plant's own clock pick the samples: the same ones in every
        # lock-step run (its clock starts when the lock step does).
        cycle = round(runner.plant.time * runner.bridge.config.cycle_rate)
        if cycle == self._last_truth_cycle or cycle % self._truth_every:
            return
        self._last_truth_cycle = cycle
        try:
            sim_stamp = None
            if self._clock_pub is not None:
                sim_stamp = Time(nanoseconds=round(runner.plant.time * 1e9)).to_msg()
                clock = Clock()
                clock.clock = sim_stamp
                self._clock_pub.publish(clock)
                if runner.frozen:
                    return  # nothing moves before the lock step starts
            self._publish_truth(sim_stamp)
        except RuntimeError:  # rclpy's RCLError: the context is invalid
            # SIGINT shut rclpy down before the node stopped this thread (destroy_node
            # does, next): the publication is dropped, the loop goes on until then. The
            # context can still say ok for a moment while rcl shuts down, hence the grace;
            # an error with a context that stays up is real and stops the loop.
            if not shutting_down(self.context):
                raise

    def _publish_truth(self, sim_stamp: Any = None) -> None:
        truth = self.runner.ground_truth()
        stamp = sim_stamp if sim_stamp is not None else self.get_clock().now().to_msg()
        t1, t3, t4, t5 = truth.joint_torques
        self._joint_pub.publish(
            self._joint_wire.encode(
                stamp.sec, stamp.nanosec, truth.joint_angles, truth.joint_velocities, (t1, 0.0, t3, t4, t5)
            )
        )
        tip = PointStamped()
        tip.header.stamp = stamp
        tip.header.frame_id = self._base_frame
        tip.point.x, tip.point.y = truth.tip
        self._tip_pub.publish(tip)
        self._wrench_pub.publish(self._wrench_wire.encode(stamp.sec, stamp.nanosec, truth.contact_wrench))

    def _publish_diagnostics(self) -> None:
        hub = self._transport.hub
        reports = diagnostic_reports(
            self.runner.stats(),
            self.runner.bridge_stats(),
            state=self.runner.bridge.state,
            boot_count=self.runner.bridge.boot_count,
            faults=self.runner.faults(),
            transport=self._transport.description,
            hub_stats=hub.stats() if hub is not None else None,
            hub_port=hub.port if hub is not None else None,
            loop_error=self.runner.error,
            plant_error=self.runner.plant_error,
            external_force=self.runner.plant.external_force,
            gc_pause_max=GC_PAUSES.longest,
            answers=self.runner.answer_latency(),
        )
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        for report in reports:
            status = DiagnosticStatus()
            status.level = bytes((report.level,))
            status.name = f"{self.get_name()}: {report.name}"
            status.message = report.message
            status.hardware_id = "finger_sim"
            status.values = [KeyValue(key=key, value=value) for key, value in report.values]
            array.status.append(status)
        self._diag_pub.publish(array)

    # ------------------------------------------------------------------ lifecycle

    @property
    def hub_port(self) -> int | None:
        """The CAN hub's bound TCP port (transport ``hub``), else ``None``."""
        return self._transport.hub.port if self._transport.hub is not None else None

    def _write_port_file(self) -> None:
        path = str(self.get_parameter("hub.port_file").value)
        if path and self.hub_port is not None:
            Path(path).write_text(f"{self.hub_port}\n", encoding="utf-8")

    def destroy_node(self) -> None:
        """Stop the simulation, close the transport, then destroy the node (idempotent)."""
        runner = getattr(self, "runner", None)
        if runner is not None:
            runner.shutdown()
        transport = getattr(self, "_transport", None)
        if transport is not None:
            transport.shutdown()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the node until interrupted. Returns the process exit code."""
    # The simulation thread must get the GIL back within a fraction of its period when
    # it wakes (the default switch interval is 5 ms).
    sys.setswitchinterval(0.0002)
    errors = (FingerSimError, FingerDriverError, FingerControlError)

    def make() -> SimNode:
        node = SimNode()
        quiet_gc()  # the set-up is never walked again by a full collection (this process only)
        return node

    return run_node(make, args, errors, "sim", error_code=2)


if __name__ == "__main__":
    sys.exit(main())
