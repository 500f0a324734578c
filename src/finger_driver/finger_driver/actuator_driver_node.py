"""``ros2 run finger_driver actuator_driver``: the managed (lifecycle) actuator driver.

Wires parameters, topics, services and the CAN bus to
:class:`~finger_driver.actuator_core.ActuatorDriverCore`; decides nothing itself.

Lifecycle (``rclpy.lifecycle``):

* ``configure``: read the parameters, open the bus (``interface``, ``channel``,
  ``bitrate``, ``bus_kwargs``), start the receive thread and wait up to
  ``configure_timeout`` [s] for the bridge heartbeat and feedback from all four
  actuators; fails (back to unconfigured, bus closed) if they do not answer.
* ``activate``: enable torque (one all-clear command, then the effort commands);
  refused while a fault or the estop is latched.
* ``deactivate``: torque off (all enable flags clear); the bus stays open and
  ``/joint_states`` keeps flowing.
* ``cleanup`` / ``shutdown``: torque off, stop the receive thread, close the bus.

While configured, one command frame answers every feedback cycle and ``/joint_states``
is published once per complete cycle, both from the receive thread (the 1 kHz path
does not go through the executor). Any fault latches the safe state at once (torque
off; the ultrasonic motors hold by friction), from the receive thread. A fault that
latches while ``active`` then also takes the lifecycle to ``inactive`` (the receive
thread restarts a stopped one-shot timer on the steady clock, whose callback on the
executor calls ``trigger_deactivate``: any executor, rclpy's ``EventsExecutor`` included,
which has no guard conditions), so ``ros2 lifecycle get`` shows it; ``~/reset`` clears the fault
when nothing is wrong any more and, when the fault had deactivated the node, activates
it again. Every change of the drive mode, of the lifecycle by a fault, and of the bus
connection is logged once, in one line.

Dead bus. When the connection ends (the simulator's hub died: python-can's socketcand
client returns "no message" at once, for ever; or ``recv`` keeps failing) the receive
thread detects it (:func:`~finger_driver.can_bus.stream_ended`), latches ``BUS_ERROR``
(drives off), and reopens the bus every ``reconnect_period`` [s] (doubling up to four
times that) instead of spinning. The fault stays latched across the reconnection:
``~/reset`` brings the driver back (no cleanup/configure by hand). The F/T reader of the
one-process stack follows (it shares this bus).

Second commander. Any ``0x100`` frame received that this node did not send (own frames,
``is_rx`` false, are dropped), or a rise of the bridge's counter-error count while this
node is the only sender, is :attr:`~finger_driver.actuator_core.SystemFault.FOREIGN_COMMANDER`
("another node commands the actuators").

Topics: ``/joint_states`` (sensor_msgs/JointState, sensor-data QoS, joint1..joint5),
``/finger/effort_command`` (std_msgs/Float64MultiArray, 4 torques [N*m] in actuator
order 1, 3, 4, 5, reliable depth 10), ``/diagnostics`` (1 Hz). Services: ``~/estop``,
``~/reset`` (std_srvs/Trigger).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from finger_control.cdr_wire import JointStateWire, stamp_parts
from finger_control.node_config import CheckedParameters, check_names
from finger_control.realtime import GC_PAUSES
from finger_control.ros_spin import run_node
from finger_driver.actuator_core import (
    JOINT_NAMES,
    ActuatorDriverConfig,
    ActuatorDriverCore,
    CycleController,
    CycleOutput,
    DriverConfigError,
    DriverMode,
    JointSample,
)
from finger_driver.can_bus import check_bus_params, describe_error, open_bus, send_frame, stream_ended
from finger_driver.diagnostics_msg import to_diagnostic_array
from finger_driver.driver_reports import FrameTiming, Report, actuator_reports
from finger_driver.errors import CanBusError, FingerDriverError
from finger_driver.frame_pump import FramePump
from finger_driver.node_params import BUS_PARAMS, ParamSpec, declare, install_callbacks, values
from finger_driver.protocol import TorqueCommand, encode

NODE_NAME = "actuator_driver"
FAULT_WAKE_DELAY = 0.001
"""[s] from a fault latched in the receive thread to the executor's lifecycle deactivation."""

STAMP_MAX_DRIFT_NS = 500_000_000
"""[ns] drift between the bridge's sample clock and the node's clock that re-anchors the stamps."""

CAN_ERR_BUSOFF = 0x40
"""SocketCAN error class bit of a bus-off error frame (``linux/can/error.h``)."""


HARDWARE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("can.cycle_rate", "double", None, "[Hz] bridge feedback / command cycle (hardware.yaml)",
              read_only=True),
    ParamSpec(
        "actuators.torque_limit", "double[]", None, "[N*m] per actuator, commands clamped (hardware.yaml)",
        0.0, 2.047, read_only=True,
    ),
    ParamSpec(
        "pots.offset", "double[]", None, "[counts] pot reading at theta = 0, actuator order (hardware.yaml)",
        read_only=True,
    ),
    ParamSpec("pots.gain", "double[]", None, "[counts/rad] pot gain, actuator order (hardware.yaml)",
              read_only=True),
    ParamSpec("pots.min_counts", "int[]", None, "[counts] lowest valid pot reading (hardware.yaml)",
              read_only=True),
    ParamSpec("pots.max_counts", "int[]", None, "[counts] highest valid pot reading (hardware.yaml)",
              read_only=True),
)
"""Shared hardware values (``config/hardware.yaml``, ``/**``): read-only, a live change of a
calibration or a limit while torque is on would move or overdrive the finger; the torque limit
is capped at the protocol's 2.047 N*m."""

_GEOMETRY_NOTE = "(finger.yaml; closure check only)"
GEOMETRY_PARAMS: tuple[ParamSpec, ...] = (
    *(
        ParamSpec(f"geometry.{name}", "double", None, f"[m] {name} {_GEOMETRY_NOTE}")
        for name in ("l1", "l2", "l3", "l4", "l5", "base3_x", "base3_y")
    ),
    ParamSpec("geometry.left_elbow", "int", None, f"left chain mode +-1 {_GEOMETRY_NOTE}"),
    ParamSpec("geometry.right_elbow", "int", None, f"right chain mode +-1 {_GEOMETRY_NOTE}"),
)
"""The finger geometry (``config/finger.yaml``); optional, for the closure residual only."""

DRIVER_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("autostart", "bool", False, "configure and activate at start-up (demo)", read_only=True),
    ParamSpec(
        "configure_timeout",
        "double",
        1.0,
        "[s] wait for heartbeat and all actuators on configure",
        0.01,
        60.0,
    ),
    ParamSpec(
        "command_timeout", "double", 0.05, "[s] a command older than this ramps to zero torque", 0.001, 10.0
    ),
    ParamSpec("ramp_time", "double", 0.05, "[s] duration of that ramp (0 = immediate zero)", 0.0, 10.0),
    ParamSpec(
        "velocity_cutoff", "double", 50.0, "[Hz] joint velocity low-pass cutoff (0 = none)", 0.0, 500.0
    ),
    ParamSpec(
        "max_joint_speed", "double", 10.0, "[rad/s] fastest plausible joint speed (jump check)", 0.01, 1000.0
    ),
    ParamSpec("jump_tolerance", "double", 0.02, "[rad] pot noise allowance of the jump check", 0.0, 1.0),
    ParamSpec("bad_frame_limit", "int", 3, "consecutive bad feedback frames that fault an actuator", 1, 100),
    ParamSpec(
        "missed_cycle_limit", "int", 3, "consecutive cycles without feedback that fault an actuator", 1, 100
    ),
    ParamSpec(
        "feedback_timeout",
        "double",
        0.05,
        "[s] total feedback silence that faults the actuators (over 1 s: for lock step)",
        0.001,
        10.0,
    ),
    ParamSpec(
        "host_stall_threshold",
        "double",
        0.02,
        "[s] a longer gap between two turns of the receive thread is the host's stall, left out of"
        " the feedback silence",
        0.002,
        1.0,
    ),
    ParamSpec(
        "enable_timeout", "double", 0.2, "[s] all drives must show on this soon after enabling", 0.001, 10.0
    ),
    ParamSpec("heartbeat_timeout", "double", 0.5, "[s] heartbeat age reported as lost (warning)", 0.01, 10.0),
    ParamSpec("diagnostics_period", "double", 1.0, "[s] /diagnostics period", 0.05, 60.0, read_only=True),
    ParamSpec(
        "closure_tolerance", "double", 0.002, "[m] loop-closure residual reported as a warning", 0.0, 1.0
    ),
    ParamSpec(
        "idle_period", "double", 0.001, "[s] receive timeout and period of the time checks", 0.0001, 0.1
    ),
    ParamSpec(
        "torque_slew_limit",
        "double",
        0.5,
        "[N*m per cycle] largest change of an applied torque from one command frame to the next",
        1e-4,
        4.1,
    ),
    ParamSpec(
        "reconnect_period",
        "double",
        0.5,
        "[s] wait before reopening a lost bus (doubled per failed attempt, up to 4x)",
        0.01,
        60.0,
        read_only=True,
    ),
)
"""The node's own parameters (``config/driver.yaml``, ``actuator_driver:``)."""

ALL_PARAMS = BUS_PARAMS + HARDWARE_PARAMS + GEOMETRY_PARAMS + DRIVER_PARAMS


def _residual_function(params: Mapping[str, Any]) -> Any:
    """``FiveBar.closure_residual`` for the configured geometry, or ``None`` without one."""
    if not all(spec.name in params for spec in GEOMETRY_PARAMS):
        return None
    from finger_control.kinematics import FiveBar, FiveBarGeometry

    try:
        return FiveBar(FiveBarGeometry.from_params(params)).closure_residual
    except (ValueError, TypeError):
        return None


STALL_THRESHOLD_IDLE_FACTOR = 5.0
"""``host_stall_threshold`` must be at least this many ``idle_period``: a receive wait
that ends on its timeout is listening, not a stall."""


def driver_config(params: Mapping[str, Any]) -> ActuatorDriverConfig:
    """The core's configuration from a full parameter set, with the node's own cross-check
    (``host_stall_threshold`` against ``idle_period``, which the core does not see).

    Raises:
        DriverConfigError: a value is missing or invalid.
    """
    config = ActuatorDriverConfig.from_params(params)
    idle = float(params.get("idle_period", 0.001))
    if config.host_stall_threshold < STALL_THRESHOLD_IDLE_FACTOR * idle:
        raise DriverConfigError(
            f"host_stall_threshold ({config.host_stall_threshold:g} s) must be at least "
            f"{STALL_THRESHOLD_IDLE_FACTOR:g} x idle_period ({idle:g} s): a wait for frames is "
            "listening, not a host stall"
        )
    return config


def validate_params(params: Mapping[str, Any]) -> str | None:
    """Why a full parameter set is unacceptable, or ``None`` (no side effects)."""
    try:
        driver_config(params)
    except DriverConfigError as err:
        return str(err)
    return None


class ActuatorDriverNode(CheckedParameters, LifecycleNode):  # type: ignore[misc]  # rclpy is untyped
    """The lifecycle node; see the module docstring.

    Args:
        raise_fatal: a bus that cannot be opened at autostart raises from the autostart
            timer's callback (the default: ``spin_once`` raises it); ``False``: it is kept
            in :attr:`fatal_error` for the caller's spin loop to end on (rclpy's
            ``EventsExecutor`` logs a callback's exception as FATAL, with its stack, before
            it raises it: too loud for a configuration error).
        **kwargs: passed to ``LifecycleNode`` (``context``, ``parameter_overrides``, ...).
    """

    def __init__(self, node_name: str = NODE_NAME, *, raise_fatal: bool = True, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        declare(self, ALL_PARAMS)
        install_callbacks(self, ALL_PARAMS, validate_params, self._apply_params)
        check_names([self], bare=False)
        startup = values(self, ALL_PARAMS)
        check_bus_params(str(startup["interface"]), str(startup["bus_kwargs"]))
        self._bus_error: CanBusError | None = None
        self._lock = threading.Lock()
        self._core: ActuatorDriverCore | None = None
        self._bus: Any = None
        self._bus_name = ""
        self._pump: FramePump | None = None
        self._ready = threading.Event()
        self._lifecycle = "unconfigured"
        self._frame_time_mean = 0.0
        self._frame_time_max = 0.0
        self._answer_time_mean = 0.0
        self._answer_time_max = 0.0
        self._publish_time_max = 0.0
        self._host_stalls_logged = 0
        """Host stalls already logged (:meth:`reports` logs the new ones)."""
        self._last_error_log = 0.0
        self._last_error_text = ""
        self._link = ""
        """Why the bus connection is lost ("" while connected)."""
        self._deactivate_pending = False
        self._deactivated_by_fault = False
        # A one-shot, stopped until the receive thread restarts it (Timer.reset is safe from
        # any thread and wakes any executor; guard conditions are not in the EventsExecutor);
        # the steady clock, so that it fires under simulated time too (lock step).
        self._fault_wake = self.create_timer(
            FAULT_WAKE_DELAY,
            self._on_fault_wake,
            clock=Clock(clock_type=ClockType.STEADY_TIME),
            autostart=False,
        )
        self._raise_fatal = raise_fatal
        self.fatal_error: CanBusError | None = None
        """Set instead of raised when ``raise_fatal`` is ``False`` (see Args)."""
        self._cycle_controller: CycleController | None = None
        self._listeners: list[
            tuple[Callable[[Any, float], None], Callable[[float], None], Callable[[], None]]
        ] = []
        self._link_listeners: list[Callable[[str], None]] = []
        self._unpublished: list[JointSample] = []
        self._stamp_anchor_ns: int | None = None
        # The last sample stamped and its stamp [ns]: the in-cycle law and /joint_states
        # stamp the same sample object in one cycle, and the clock is read once for both.
        self._stamped: tuple[JointSample | None, int] = (None, 0)
        self.stamp_reanchors = 0
        """Times the sample-time anchor of the ``/joint_states`` stamps was re-taken."""
        self.topic_commands_ignored = 0
        """``/finger/effort_command`` messages ignored because an in-cycle law commands."""
        self._joint_pub = self.create_publisher(JointState, "/joint_states", qos_profile_sensor_data)
        # Published serialized (finger_control.cdr_wire): the names and lengths never change,
        # and a message object would cost a conversion into C every cycle.
        self._joint_wire = JointStateWire(JOINT_NAMES)
        self._diag_pub = self.create_publisher(
            DiagnosticArray, "/diagnostics", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        )
        self._command_sub = self.create_subscription(
            Float64MultiArray,
            "/finger/effort_command",
            self._on_command,
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
        )
        self.create_service(Trigger, "~/estop", self._on_estop)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._diag_timer = self.create_timer(
            float(self.get_parameter("diagnostics_period").value), self._publish_diag
        )
        self._autostart_timer = None
        if self.get_parameter("autostart").value:
            self._autostart_timer = self.create_timer(0.0, self._autostart)

    def add_frame_listener(
        self,
        on_message: Callable[[Any, float], None],
        on_idle: Callable[[float], None],
        flush: Callable[[], None] = lambda: None,
        on_link: Callable[[str], None] | None = None,
    ) -> None:
        """Hand every received frame (``on_message(message, now)``) and the idle ticks
        (``on_idle(now)``) on to another node of this process, from the receive thread,
        after the driver's own handling (the F/T reader of the one-process stack);
        ``flush()`` after each batch of frames, once the cycle's command went out (the
        listener publishes then); ``on_link(reason)`` when the bus connection is lost
        (``reason``) or back (``""``)."""
        self._listeners.append((on_message, on_idle, flush))
        if on_link is not None:
            self._link_listeners.append(on_link)

    def attach_cycle_controller(self, controller: CycleController) -> None:
        """Run ``controller`` inside the feedback cycle (one process, one thread: sense,
        compute, command). From then on ``/finger/effort_command`` is not subscribed (the law
        publishes it, for the record). Call before configure, or it applies from the next one."""
        with self._lock:
            self._cycle_controller = controller
            if self._core is not None:
                self._core.controller = controller
        # Nor is it taken at all: each message would wake the shared executor, which then
        # holds the interpreter the receive thread needs, 1000 times a second.
        if self._command_sub is not None:
            self.destroy_subscription(self._command_sub)
            self._command_sub = None

    # ------------------------------------------------------------ lifecycle
    def _autostart(self) -> None:
        if self._autostart_timer is not None:
            self._autostart_timer.cancel()
            self.destroy_timer(self._autostart_timer)
            self._autostart_timer = None
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            if self._bus_error is not None:  # a bus that cannot open: exit, do not idle unconfigured
                error = CanBusError(f"the CAN bus cannot be opened: {self._bus_error}")
                error.__cause__ = self._bus_error
                if self._raise_fatal:
                    raise error
                self.fatal_error = error
                return
            self.get_logger().error("autostart: configure failed")
            return
        if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            self.get_logger().error("autostart: activate failed")

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the bus and wait for the bridge and all four actuators."""
        params = values(self, ALL_PARAMS)
        try:
            config = driver_config(params)
        except DriverConfigError as err:
            self.get_logger().error(f"configure: {err} (pass config/hardware.yaml as a params file)")
            return TransitionCallbackReturn.FAILURE
        interface = str(params["interface"])
        channel = str(params["channel"])
        bitrate = int(params["bitrate"]) or None
        bus_kwargs = str(params["bus_kwargs"])

        def connect() -> Any:
            return open_bus(interface, channel, bitrate, bus_kwargs)

        try:
            bus = connect()
        except CanBusError as err:
            self._bus_error = err
            self.get_logger().error(f"configure: {err}")
            return TransitionCallbackReturn.FAILURE
        self._bus_error = None
        core = ActuatorDriverCore(
            config, residual=_residual_function(params), controller=self._cycle_controller
        )
        with self._lock:
            self._bus, self._core, self._bus_name = bus, core, f"{interface}:{channel}"
            self._link = ""
            self._ready.clear()
            self._host_stalls_logged = 0  # a new core counts afresh
        self._pump = FramePump(
            bus,
            on_message=self._on_message,
            on_idle=self._on_idle,
            on_error=self._on_pump_error,
            on_batch_end=self._on_batch_end,
            idle_period=float(params["idle_period"]),
            name="actuator-driver-rx",
            boost=True,
            ended=stream_ended,
            reconnect=connect,
            on_lost=self._on_bus_lost,
            on_restored=self._on_bus_restored,
            reconnect_period=float(params["reconnect_period"]),
        ).start()
        timeout = float(params["configure_timeout"])
        if not self._ready.wait(timeout):
            with self._lock:
                reason = core.check_ready(time.monotonic()).reason
            self.get_logger().error(f"configure: bridge not ready within {timeout} s: {reason}")
            self._close()
            return TransitionCallbackReturn.FAILURE
        self._lifecycle = "inactive"
        self.get_logger().info(f"configured on {self._bus_name}: bridge and four actuators answer")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Enable torque (refused while a fault or the estop is latched)."""
        with self._lock:
            if self._core is None:
                return TransitionCallbackReturn.FAILURE
            result = self._core.enable()
        if not result.ok:
            self.get_logger().error(f"activate refused: {result.reason}")
            return TransitionCallbackReturn.FAILURE
        self._lifecycle = "active"
        self._deactivated_by_fault = False
        self.get_logger().info("active: torque enabled")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Torque off; the bus stays open."""
        self._safe_stop(disable=True)
        self._lifecycle = "inactive"
        self.get_logger().info("inactive: torque off")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Torque off and close the bus."""
        self._close()
        self._deactivated_by_fault = False
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Torque off and close the bus."""
        self._close()
        self._lifecycle = "finalized"
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Torque off and close the bus; back to unconfigured."""
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def _on_fault_wake(self) -> None:
        """Executor thread: a fault latched while active (the receive thread restarted this
        one-shot timer): deactivate through the lifecycle, so that the lifecycle state shows it."""
        self._fault_wake.cancel()  # one shot
        if not self._deactivate_pending:
            return
        self._deactivate_pending = False
        with self._lock:
            reason = "" if self._core is None or not self._core.faulted else self._core.fault_reason
        if self._lifecycle != "active" or not reason:
            return  # deactivated, cleaned up or reset meanwhile
        self._deactivated_by_fault = True
        if self.trigger_deactivate() == TransitionCallbackReturn.SUCCESS:
            self.get_logger().warning(
                f"lifecycle active -> inactive: fault latched ({reason}); ~/reset activates again"
            )
        else:
            self._deactivated_by_fault = False
            self.get_logger().error("lifecycle: deactivate on fault failed (drives are off)")

    def _safe_stop(self, disable: bool) -> None:
        with self._lock:
            if self._core is None:
                return
            if disable:
                self._core.disable()
            self._send(self._core.safe_command(), time.monotonic())

    def _close(self) -> None:
        """Torque off, stop the receive thread, close the bus (idempotent)."""
        self._safe_stop(disable=True)
        pump, self._pump = self._pump, None
        if pump is not None:
            pump.shutdown()
        with self._lock:
            bus, self._bus = self._bus, None
            core, self._core = self._core, None
            snap = None if core is None else core.snapshot(time.monotonic())
        if snap is not None:  # the stalls since the last report, which would be lost with the core
            self._log_host_stalls(snap.host_stalls, snap.longest_host_stall)
        if bus is not None:
            bus.shutdown()
        self._lifecycle = "unconfigured"

    def destroy_node(self) -> None:
        """Close the bus, then destroy the node."""
        self._close()
        super().destroy_node()

    # ----------------------------------------------------------- parameters
    def _apply_params(self, params: Mapping[str, Any]) -> None:
        """Post-set: the driver limits apply at once; bus parameters at the next configure."""
        config = driver_config(params)
        with self._lock:
            if self._core is not None:
                self._core.config = config

    # ----------------------------------------------------------- bus (rx thread)
    def _send(self, command: TorqueCommand, now: float) -> None:
        """Send a command frame; a failure latches the safe state. Lock held."""
        assert self._core is not None
        if self._bus is None:
            return
        can_id, data = encode(command)
        try:
            send_frame(self._bus, can_id, data, timeout=0.005)
        except CanBusError as err:
            self._core.on_send_failed(now, describe_error(err))
            return
        self._core.on_sent()

    def _after(self, before: DriverMode, now: float) -> None:
        """After the core was given something: when the mode changed, log it in one line;
        when it just fell into FAULT, send the all-clear frame at once and, while active,
        ask the executor to deactivate. Lock held."""
        core = self._core
        if core is None or core.mode is before:
            return
        mode = core.mode
        logger = self.get_logger()
        if mode is DriverMode.FAULT:
            self._send(core.safe_command(), now)
            if not self._ready.is_set():
                logger.warning(
                    f"while configuring: fault ({core.fault_reason}); cleared if it does not persist"
                )
                return
            logger.error(f"FAULT latched, drives off (was {before.value}): {core.fault_reason}")
            if self._lifecycle == "active":
                self._deactivate_pending = True
                self._fault_wake.reset()
        elif self._ready.is_set():
            logger.info(f"drives {before.value} -> {mode.value}")

    def _on_message(self, message: Any, now: float) -> None:
        start = time.perf_counter()
        sample: JointSample | None = None
        if not message.is_rx:
            return  # this node's own frame (a bus that hands a sender its frames back)
        with self._lock:
            core = self._core
            if core is None:
                return
            before = core.mode
            if message.is_error_frame:
                core.on_error_frame(now, bus_off=bool(message.arbitration_id & CAN_ERR_BUSOFF))
            elif message.is_extended_id or message.is_remote_frame:
                core.on_foreign_frame()
            else:
                out: CycleOutput | None = core.on_frame(
                    message.arbitration_id, message.data, now, defer=True
                )
                if out is not None:
                    if out.command is not None:
                        self._send(out.command, now)
                    sample = out.sample
                    if sample is not None and not self._ready.is_set():
                        self._check_ready(core, now)
            self._after(before, now)
        if sample is not None:
            self._unpublished.append(sample)  # after the command (batch end)
        for listener, _, _ in self._listeners:
            listener(message, now)
        elapsed = time.perf_counter() - start
        self._frame_time_mean += 0.001 * (elapsed - self._frame_time_mean)
        self._frame_time_max = max(self._frame_time_max, elapsed)

    def _on_batch_end(self, now: float) -> None:
        """Every waiting frame is read: answer the newest closed cycle (sense, compute,
        command), once."""
        with self._lock:
            core = self._core
            if core is None:
                return
            before = core.mode
            closed = core.pending_stamp
            command = core.answer(now)
            if command is not None:
                self._send(command, now)
                if closed is not None:
                    spent = time.monotonic() - closed
                    self._answer_time_mean += 0.001 * (spent - self._answer_time_mean)
                    self._answer_time_max = max(self._answer_time_max, spent)
            self._after(before, now)
        # The command is out: now what others read of this cycle.
        started = time.perf_counter()
        samples, self._unpublished = self._unpublished, []
        for sample in samples:
            self._publish_joints(sample)
        law = self._cycle_controller
        if law is not None and command is not None:
            law.publish()
        for _, _, flush in self._listeners:
            flush()
        self._publish_time_max = max(self._publish_time_max, time.perf_counter() - started)

    def _check_ready(self, core: ActuatorDriverCore, now: float) -> None:
        """While configuring: set the ready event once the bridge and all four
        actuators answer. A fault latched before that (a start-up transient: the
        first frames after opening the bus) is cleared if nothing is wrong any more;
        one that persists keeps configure waiting, and failing. Lock held."""
        if core.faulted:
            core.reset(now, enable=False)
        if core.check_ready(now).ok:
            self._ready.set()

    def _on_idle(self, now: float) -> None:
        with self._lock:
            core = self._core
            if core is None:
                return
            before = core.mode
            pump = self._pump
            core.on_tick(now, listening=pump is not None and pump.listening)
            self._after(before, now)
        for _, idle, _ in self._listeners:
            idle(now)

    def _on_pump_error(self, exc: BaseException, where: str) -> None:
        now = time.monotonic()
        text = describe_error(exc)
        if where == "recv":
            with self._lock:
                if self._core is not None:
                    before = self._core.mode
                    self._core.on_bus_error(now, f"receive failed: {text}")
                    self._after(before, now)
        if not self.context.ok():
            return  # rclpy shut down (SIGINT) under the thread: its publishes fail, the run ends
        if where == "reconnect":
            if text != self._last_error_text:  # one line per distinct reason while retrying
                self._last_error_text = text
                self.get_logger().warning(f"bus {self._bus_name}: reconnect failed ({text}); retrying")
            return
        if now - self._last_error_log > 1.0:
            self._last_error_log = now
            self.get_logger().error(f"receive thread: {where} raised {text}")

    def _on_bus_lost(self, reason: str) -> None:
        """Receive thread: the bus connection ended. Safe state; the pump reconnects."""
        now = time.monotonic()
        with self._lock:
            self._bus = None  # nothing can be sent on it any more
            self._link = reason
            core = self._core
            if core is not None:
                before = core.mode
                core.on_bus_lost(now, reason)
                self._after(before, now)
        period = float(self.get_parameter("reconnect_period").value)
        self.get_logger().error(
            f"bus {self._bus_name}: connection lost ({reason}); drives off, "
            f"reconnecting every {period:g} s or more"
        )
        for listener in self._link_listeners:
            listener(reason)

    def _on_bus_restored(self, bus: Any, now: float) -> None:
        """Receive thread: the pump opened the bus again."""
        with self._lock:
            self._bus = bus
            self._link = ""
            self._last_error_text = ""
            if self._core is not None:
                self._core.on_bus_restored(now)
        self.get_logger().info(f"bus {self._bus_name}: reconnected; the fault stays latched until ~/reset")
        for listener in self._link_listeners:
            listener("")

    def sample_stamp(self, sample: JointSample) -> Time:
        """The ROS time of a sample (:meth:`sample_stamp_ns`)."""
        return Time(nanoseconds=self.sample_stamp_ns(sample))

    def sample_stamp_ns(self, sample: JointSample) -> int:
        """The ROS time [ns] of a sample: the bridge's sample time on an anchor taken from
        the node's clock at the first cycle (re-taken, and counted, when the two clocks
        drift apart by more than ``STAMP_MAX_DRIFT``: a bridge reboot, a simulator that
        slipped)."""
        last, stamp_ns = self._stamped
        if sample is last:
            return stamp_ns
        now_ns = self.get_clock().now().nanoseconds
        sample_ns = round(sample.time * 1e9)
        anchor = self._stamp_anchor_ns
        if anchor is None or abs(anchor + sample_ns - now_ns) > STAMP_MAX_DRIFT_NS:
            if anchor is not None:
                self.stamp_reanchors += 1
            anchor = self._stamp_anchor_ns = now_ns - sample_ns
        self._stamped = (sample, anchor + sample_ns)
        return anchor + sample_ns

    def _publish_joints(self, sample: JointSample) -> None:
        sec, nanosec = stamp_parts(self.sample_stamp_ns(sample))
        self._joint_pub.publish(
            self._joint_wire.encode(sec, nanosec, sample.position, sample.velocity, sample.effort)
        )

    # ----------------------------------------------------------- executor side
    def _on_command(self, msg: Float64MultiArray) -> None:
        now = time.monotonic()
        with self._lock:
            if self._core is None:
                return
            if self._cycle_controller is not None:
                # The in-cycle law commands; the topic only carries what it applied.
                self.topic_commands_ignored += 1
                return
            result = self._core.set_command(list(msg.data), now)
        if not result.verdict.accepted:
            self.get_logger().warning(
                f"effort command rejected: {result.verdict.value}", throttle_duration_sec=1.0
            )

    def _on_estop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        now = time.monotonic()
        with self._lock:
            if self._core is None:
                response.success, response.message = False, "not configured (no bus)"
                return response
            response.message = self._core.estop()
            self._send(self._core.safe_command(), now)
        response.success = True
        self.get_logger().warning(response.message)
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        now = time.monotonic()
        with self._lock:
            if self._core is None:
                response.success, response.message = False, "not configured (no bus)"
                return response
            result = self._core.reset(now, enable=self._lifecycle == "active")
        response.success, response.message = result.ok, result.reason
        if not result.ok:
            self.get_logger().warning(f"~/reset refused: {result.reason}")
            return response
        if self._deactivated_by_fault and self._lifecycle == "inactive":
            # The fault had deactivated the node: the reset undoes that too.
            if self.trigger_activate() == TransitionCallbackReturn.SUCCESS:
                response.message = "reset; lifecycle inactive -> active, drives enabling"
            else:
                response.success, response.message = False, "reset, but activate failed"
        self.get_logger().info(f"~/reset: {response.message}")
        return response

    def snapshot(self) -> Any:
        """The core's snapshot now (``None`` when unconfigured); for tests and tools."""
        with self._lock:
            return None if self._core is None else self._core.snapshot(time.monotonic())

    @property
    def lifecycle_label(self) -> str:
        """``unconfigured``, ``inactive``, ``active`` or ``finalized``."""
        return self._lifecycle

    def reports(self) -> list[Report]:
        """The diagnostics content now."""
        now = time.monotonic()
        with self._lock:
            core = self._core
            snap = None if core is None else core.snapshot(now)
            residual = math.nan if core is None else core.closure_residual()
        pump = self._pump
        timing = FrameTiming(
            self._frame_time_mean,
            self._frame_time_max,
            0 if pump is None else pump.handler_errors,
            0 if pump is None else pump.recv_errors,
            GC_PAUSES.longest,
            self._answer_time_mean,
            self._answer_time_max,
            self._publish_time_max,
        )
        self._frame_time_max = 0.0
        self._answer_time_max = 0.0
        self._publish_time_max = 0.0
        if snap is not None:
            self._log_host_stalls(snap.host_stalls, snap.longest_host_stall)
        lifecycle = self._lifecycle + (" (deactivated by the fault)" if self._deactivated_by_fault else "")
        return actuator_reports(
            self.get_name(),
            lifecycle,
            snap,
            timing,
            self._bus_name,
            closure_residual=residual,
            closure_tolerance=float(self.get_parameter("closure_tolerance").value),
            heartbeat_timeout=float(self.get_parameter("heartbeat_timeout").value),
            link_lost=self._link,
        )

    def _log_host_stalls(self, stalls: int, longest: float) -> None:
        """One warning per report with new host stalls (``stalls`` counted by the core so
        far, ``longest`` [s] since its start): the run's log then says when this process
        stood still, which the last diagnostics before a fault may not show."""
        new = stalls - self._host_stalls_logged
        if new > 0:
            self._host_stalls_logged = stalls
            self.get_logger().warning(
                f"{new} host stall(s) since the last report (the longest so far {longest * 1e3:.1f} ms): "
                "the receive thread stood still; that time is not counted as the bridge's silence"
            )

    def _publish_diag(self) -> None:
        self._diag_pub.publish(
            to_diagnostic_array(self.reports(), self.get_clock().now().to_msg(), "finger_bridge")
        )


def main(args: list[str] | None = None) -> int:
    """Entry point: ``ros2 run finger_driver actuator_driver [--ros-args ...]``."""
    return run_node(ActuatorDriverNode, args, (FingerDriverError,), "actuator_driver")


if __name__ == "__main__":
    raise SystemExit(main())
