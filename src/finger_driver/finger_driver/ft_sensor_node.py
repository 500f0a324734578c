"""``ros2 run finger_driver ft_sensor``: the 6-axis F/T sensor reader.

Wires parameters, the bus, topics and services to :class:`~finger_driver.ft_core.FtCore`.
It has its own bus connection (a second client of the simulator's hub, another
``virtual`` bus client, or ``socketcan``); the bus opens at start-up and, when that
fails, again every ``reconnect_period`` [s], the status reporting ERROR meanwhile. A
connection that ends later (the hub died: end of stream, or ``recv`` failing) is
detected by the receive thread, reported as lost (ERROR, with the reason, not merely
"stale") and reopened every ``reconnect_period`` (doubling up to four times that). In the
one-process stack the reader shares the actuator driver's bus and follows its
reconnection (the driver tells it when the bus is lost and back). Each change (bus lost,
back, data stale, data back) is logged once.

Topics: ``/ft_sensor/wrench`` (geometry_msgs/WrenchStamped, sensor-data QoS, frame
``frame_id``), published from the receive thread for every complete sample (the sensor
rate); ``/diagnostics`` (1 Hz). Services: ``~/tare`` and ``~/reset`` (clear the
latched saturation / sensor fault), std_srvs/Trigger.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from std_srvs.srv import Trigger

from finger_control.cdr_wire import WrenchStampedWire, stamp_parts
from finger_control.node_config import CheckedParameters, check_names
from finger_control.ros_spin import run_node
from finger_driver.can_bus import check_bus_params, describe_error, open_bus, stream_ended
from finger_driver.diagnostics_msg import to_diagnostic_array
from finger_driver.driver_reports import Report, ft_reports
from finger_driver.errors import CanBusError, FingerDriverError
from finger_driver.frame_pump import FramePump
from finger_driver.ft_core import FtConfig, FtConfigError, FtCore, WrenchSample
from finger_driver.node_params import BUS_PARAMS, ParamSpec, declare, install_callbacks, values

NODE_NAME = "ft_sensor"


class FrameSource(Protocol):
    """Another node's bus that hands its received frames on (the actuator driver in the
    one-process stack): ``on_message(message, now)`` for every frame, ``on_idle(now)``
    between frames, both from its receive thread."""

    def add_frame_listener(
        self,
        on_message: Callable[[Any, float], None],
        on_idle: Callable[[float], None],
        flush: Callable[[], None] = ...,
        on_link: Callable[[str], None] | None = ...,
    ) -> None: ...
    def get_name(self) -> str: ...


HARDWARE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("can.ft_rate", "double", None, "[Hz] F/T sample rate of the bridge (hardware.yaml)"),
    ParamSpec("ft.calibration", "double[]", None, "6x6 calibration matrix, row-major (hardware.yaml)"),
    ParamSpec("ft.counts_per_force", "double", None, "[counts/N] (hardware.yaml)"),
    ParamSpec("ft.counts_per_torque", "double", None, "[counts/(N*m)] (hardware.yaml)"),
    ParamSpec("ft.rated_force", "double", None, "[N] per axis, beyond it: saturated (hardware.yaml)"),
    ParamSpec("ft.rated_torque", "double", None, "[N*m] per axis, beyond it: saturated (hardware.yaml)"),
)
"""Shared hardware values (``config/hardware.yaml``, ``/**``)."""

FT_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("frame_id", "string", "ft_sensor", "frame of the published wrench"),
    ParamSpec("cutoff", "double", 0.0, "[Hz] first-order low-pass cutoff, 0 = none", 0.0, 1000.0),
    ParamSpec(
        "stale_timeout", "double", 0.05, "[s] no sample for this long: stop and report ERROR", 0.001, 10.0
    ),
    ParamSpec("tare_window", "double", 0.1, "[s] window a tare averages", 0.004, 10.0),
    ParamSpec("tare_max_std_force", "double", 0.05, "[N] largest force std for a tare (steady)", 1e-6, 100.0),
    ParamSpec("tare_max_std_torque", "double", 0.005, "[N*m] largest torque std for a tare", 1e-7, 10.0),
    ParamSpec("diagnostics_period", "double", 1.0, "[s] /diagnostics period", 0.05, 60.0, read_only=True),
    ParamSpec(
        "reconnect_period",
        "double",
        1.0,
        "[s] retry period when the bus cannot be opened or was lost",
        0.05,
        60.0,
        read_only=True,
    ),
    ParamSpec(
        "idle_period",
        "double",
        0.005,
        "[s] receive timeout and period of the stale check",
        0.0001,
        0.1,
        read_only=True,
    ),
)
"""The node's own parameters (``config/driver.yaml``, ``ft_sensor:``)."""

ALL_PARAMS = BUS_PARAMS + HARDWARE_PARAMS + FT_PARAMS


def validate_params(params: Mapping[str, Any]) -> str | None:
    """Why a full parameter set is unacceptable, or ``None`` (no side effects)."""
    try:
        FtConfig.from_params(params)
    except FtConfigError as err:
        return str(err)
    return None


class FtSensorNode(CheckedParameters, Node):  # type: ignore[misc]  # rclpy is untyped
    """The F/T reader node; see the module docstring.

    Args:
        node_name: the node's name.
        **kwargs: passed to ``Node`` (``context``, ``parameter_overrides``, ...).

    Raises:
        FtConfigError: the calibration parameters are missing or invalid.
    """

    def __init__(
        self, node_name: str = NODE_NAME, frame_source: FrameSource | None = None, **kwargs: Any
    ) -> None:
        super().__init__(node_name, **kwargs)
        self._source = frame_source
        declare(self, ALL_PARAMS)
        params = values(self, ALL_PARAMS)
        check_names([self], bare=False)
        if frame_source is None:
            check_bus_params(str(params["interface"]), str(params["bus_kwargs"]))
        self._core = FtCore(FtConfig.from_params(params))
        install_callbacks(self, ALL_PARAMS, validate_params, self._apply_params)
        self._lock = threading.Lock()
        self._frame_id = str(params["frame_id"])
        self._bus: Any = None
        self._pump: FramePump | None = None
        self._bus_name = f"{params['interface']}:{params['channel']}"
        self._last_error = ""
        self._link = ""
        """Why the bus connection is lost ("" while it is up or not yet open)."""
        self._stale_logged = False
        self._latest: WrenchSample | None = None
        self._unpublished: list[tuple[WrenchSample, str]] = []
        self._pub = self.create_publisher(WrenchStamped, "/ft_sensor/wrench", qos_profile_sensor_data)
        # Published serialized (finger_control.cdr_wire), one layout per frame id in use.
        self._wire_frame = self._frame_id
        self._wire = WrenchStampedWire(self._wire_frame)
        self._diag_pub = self.create_publisher(
            DiagnosticArray, "/diagnostics", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        )
        self.create_service(Trigger, "~/tare", self._on_tare)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_timer(float(params["diagnostics_period"]), self._publish_diag)
        self._reconnect_timer = self.create_timer(float(params["reconnect_period"]), self._connect)
        self._connect()

    # ------------------------------------------------------------------ bus
    def _connect(self) -> None:
        if self._bus is not None:
            self._reconnect_timer.cancel()
            return
        if self._source is not None:
            # One process, one bus: the frames come from the actuator driver's receive
            # thread, in the order they were on the wire.
            self._source.add_frame_listener(self._on_message, self._on_idle, self._flush, self._on_link)
            self._bus = self._source
            self._bus_name = f"shared with {self._source.get_name()}"
            self._reconnect_timer.cancel()
            self.get_logger().info(f"reading F/T frames on the bus {self._bus_name}")
            return
        params = values(self, ALL_PARAMS)
        interface, channel = str(params["interface"]), str(params["channel"])
        bitrate, bus_kwargs = int(params["bitrate"]) or None, str(params["bus_kwargs"])

        def connect() -> Any:
            return open_bus(interface, channel, bitrate, bus_kwargs)

        try:
            bus = connect()
        except CanBusError as err:
            if str(err) != self._last_error:
                self.get_logger().error(f"cannot open the bus (retrying): {err}")
            self._last_error = str(err)
            return
        self._bus = bus
        self._pump = FramePump(
            bus,
            on_message=self._on_message,
            on_idle=self._on_idle,
            on_error=self._on_pump_error,
            idle_period=float(params["idle_period"]),
            name="ft-sensor-rx",
            ended=stream_ended,
            reconnect=connect,
            on_lost=self._on_bus_lost,
            on_restored=self._on_bus_restored,
            reconnect_period=float(params["reconnect_period"]),
        ).start()
        self._reconnect_timer.cancel()
        self.get_logger().info(f"reading F/T frames on {self._bus_name}")

    def shutdown(self) -> None:
        """Stop the receive thread and close the bus (idempotent)."""
        pump, self._pump = self._pump, None
        if pump is not None:
            pump.shutdown()
        bus, self._bus = self._bus, None
        if bus is not None and bus is not self._source:
            bus.shutdown()

    def destroy_node(self) -> None:
        """Close the bus, then destroy the node."""
        self.shutdown()
        super().destroy_node()

    def _apply_params(self, params: Mapping[str, Any]) -> None:
        config = FtConfig.from_params(params)
        with self._lock:
            self._core.reconfigure(config)
            self._frame_id = str(params["frame_id"])

    # ------------------------------------------------------------ rx thread
    def _on_message(self, message: Any, now: float) -> None:
        if message.is_error_frame or message.is_extended_id or message.is_remote_frame:
            return
        with self._lock:
            sample = self._core.on_frame(message.arbitration_id, message.data, now)
            frame_id = self._frame_id
        if sample is not None:
            if self._stale_logged:
                self._stale_logged = False
                self.get_logger().info("F/T data back: publishing again")
            if self._source is not None:
                self._latest = sample
                self._unpublished.append((sample, frame_id))  # after the cycle's command
            else:
                self._publish(sample, frame_id)

    def _flush(self) -> None:
        """Publish the samples of the last batch (shared bus: the command went out)."""
        pending, self._unpublished = self._unpublished, []
        for sample, frame_id in pending:
            self._publish(sample, frame_id)

    def _on_idle(self, now: float) -> None:
        with self._lock:
            went_stale = self._core.on_tick(now)
        if went_stale and not self._stale_logged:
            self._stale_logged = True
            cause = f" (bus lost: {self._link})" if self._link else ""
            self.get_logger().error(f"F/T data stale: publishing stopped{cause}")

    def _on_pump_error(self, exc: BaseException, where: str) -> None:
        if not self.context.ok():
            return  # rclpy shut down (SIGINT) under the thread: its publishes fail, the run ends
        text = describe_error(exc)
        if where == "reconnect":
            if text != self._last_error:
                self._last_error = text
                self.get_logger().warning(f"bus {self._bus_name}: reconnect failed ({text}); retrying")
            return
        self.get_logger().error(f"receive thread: {where} raised {text}", throttle_duration_sec=1.0)

    def _on_link(self, reason: str) -> None:
        """The bus connection was lost (``reason``) or is back (``""``); shared bus: from the
        driver's receive thread."""
        self._link = reason
        if self._source is None:
            return  # own bus: _on_bus_lost / _on_bus_restored log
        if reason:
            self.get_logger().error(f"bus {self._bus_name} lost ({reason}): no F/T data until it is back")
        else:
            self.get_logger().info(f"bus {self._bus_name} back")

    def _on_bus_lost(self, reason: str) -> None:
        """Own bus, receive thread: the connection ended; the pump reconnects."""
        self._link = reason
        self.get_logger().error(f"bus {self._bus_name}: connection lost ({reason}); reconnecting")

    def _on_bus_restored(self, bus: Any, now: float) -> None:
        """Own bus, receive thread: the pump opened the bus again."""
        self._bus = bus
        self._link = ""
        self._last_error = ""
        self.get_logger().info(f"bus {self._bus_name}: reconnected")

    @property
    def latest(self) -> WrenchSample | None:
        """The last published sample (``None`` before the first or while stale)."""
        return self._latest

    @property
    def fault_latched(self) -> bool:
        """Whether a saturation or sensor fault is latched (until ``~/reset``): the samples
        still go out, for the record, but are no measurement to control on."""
        return bool(self._core.faults)

    def _publish(self, sample: WrenchSample, frame_id: str) -> None:
        self._latest = sample
        if frame_id != self._wire_frame:  # the frame_id parameter changed
            self._wire, self._wire_frame = WrenchStampedWire(frame_id), frame_id
        sec, nanosec = stamp_parts(self.get_clock().now().nanoseconds)
        self._pub.publish(self._wire.encode(sec, nanosec, sample.wrench))

    # ------------------------------------------------------------- services
    def _on_tare(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            result = self._core.tare()
        response.success, response.message = result.ok, result.message
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            result = self._core.reset()
        response.success, response.message = result.ok, result.message
        return response

    def snapshot(self) -> Any:
        """The core's snapshot now; for tests and tools."""
        with self._lock:
            return self._core.snapshot(time.monotonic())

    def reports(self) -> list[Report]:
        """The diagnostics content now."""
        return ft_reports(self.get_name(), self.snapshot(), self._bus_name, self._bus is not None, self._link)

    def _publish_diag(self) -> None:
        self._diag_pub.publish(
            to_diagnostic_array(self.reports(), self.get_clock().now().to_msg(), "ft_sensor")
        )


def main(args: list[str] | None = None) -> int:
    """Entry point: ``ros2 run finger_driver ft_sensor [--ros-args ...]``."""
    return run_node(FtSensorNode, args, (FingerDriverError,), "ft_sensor")


if __name__ == "__main__":
    raise SystemExit(main())
