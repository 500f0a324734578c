"""What ``finger-stack`` watches while the stack runs: progress, and faults as they happen.

A small rclpy node in ``finger-stack``'s own process (the stack's domain, local
discovery): it takes the simulator's ground-truth contact force
(``/sim/contact_wrench``) and ``/diagnostics`` (the controller's task phase, the
actuator driver's faults) and makes one progress line at a time. The verdict of the
run comes from the bag afterwards (:mod:`finger_sim.run_check`); this is what a user
watches meanwhile, and what lets the stack stop early on a fault.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from std_msgs.msg import Float64MultiArray

ERROR_LEVEL = 2
"""``diagnostic_msgs/DiagnosticStatus`` ERROR; STALE (3) counts as a fault too."""


def _level(status: Any) -> int:
    level = status.level
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)


class StackMonitor(Node):  # type: ignore[misc]  # rclpy has no type stubs
    """Progress of a running stack.

    Args:
        driver_name: a ``/diagnostics`` status whose name starts with this at ERROR or
            STALE is a driver fault.
        probes: ``(t, fx, fy)``: from ``t`` [s of task time, :meth:`task_time`] on, push the
            tip with ``(fx, fy)`` [N, base frame] through ``/sim/external_wrench``.
        **kwargs: passed to :class:`rclpy.node.Node`.
    """

    def __init__(
        self,
        driver_name: str = "actuator_driver",
        probes: Sequence[tuple[float, float, float]] = (),
        **kwargs: Any,
    ) -> None:
        super().__init__("finger_stack_monitor", **kwargs)
        self._driver_name = driver_name
        self.fy = math.nan
        """[N] the last ground-truth normal force."""
        self.fy_max = 0.0
        """[N] the largest so far."""
        self.phase = "-"
        """The controller's task phase (from its diagnostics), or '-'."""
        self.commanding = False
        """Whether the controller reports commanding."""
        self.faults: list[str] = []
        """Driver fault messages seen, in order (each once)."""
        self._start = time.monotonic()
        self.sim_time = math.nan
        """[s] the stamp of the last ground-truth wrench (simulated time in lock step)."""
        self.first_command: float | None = None
        """[s] ``sim_time`` when the first torque command was seen."""
        self._probes = sorted((float(t), float(fx), float(fy)) for t, fx, fy in probes)
        self._probe_sent: tuple[float, float] | None = None
        self._probe_wall = 0.0
        self._stamp: Any = None
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        depth10 = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self._probe_pub = self.create_publisher(WrenchStamped, "/sim/external_wrench", depth10)
        self.create_subscription(Float64MultiArray, "/finger/effort_command", self._on_command, depth10)
        self.create_subscription(
            WrenchStamped, "/sim/contact_wrench", self._on_wrench, qos_profile_sensor_data
        )
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, reliable)

    def _on_command(self, msg: Float64MultiArray) -> None:
        if self.first_command is None and not math.isnan(self.sim_time):
            self.first_command = self.sim_time

    def task_time(self) -> float:
        """[s] simulated time since the first torque command (-inf before it)."""
        if self.first_command is None or math.isnan(self.sim_time):
            return -math.inf
        return self.sim_time - self.first_command

    def update_probes(self) -> None:
        """Publish the probe force in force now (on a change, and again every 0.2 s)."""
        if not self._probes:
            return
        t = self.task_time()
        force = (0.0, 0.0)
        for start, fx, fy in self._probes:
            if t >= start:
                force = (fx, fy)
        now = time.monotonic()
        if force == self._probe_sent and now - self._probe_wall < 0.2:
            return
        msg = WrenchStamped()
        if self._stamp is not None:
            msg.header.stamp = self._stamp  # the simulated time it is for (recorded: the analysis's clock)
        msg.wrench.force.x, msg.wrench.force.y = force
        self._probe_pub.publish(msg)
        self._probe_sent, self._probe_wall = force, now

    def _on_wrench(self, msg: WrenchStamped) -> None:
        stamp = msg.header.stamp
        self._stamp = stamp
        self.sim_time = float(stamp.sec) + 1e-9 * float(stamp.nanosec)
        self.fy = float(msg.wrench.force.y)
        self.fy_max = max(self.fy_max, self.fy)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            name = str(status.name)
            if name.startswith("compliance_controller"):
                values = {kv.key: kv.value for kv in status.values}
                self.phase = values.get("phase", self.phase)
                self.commanding = _level(status) < ERROR_LEVEL
            elif name.startswith(self._driver_name) and _level(status) >= ERROR_LEVEL:
                text = f"{name}: {status.message}"
                if text not in self.faults:
                    self.faults.append(text)

    def line(self) -> str:
        """The progress line now."""
        fy = "-" if math.isnan(self.fy) else f"{self.fy:.2f} N"
        state = "commanding" if self.commanding else "not commanding"
        return f"t {time.monotonic() - self._start:5.1f} s | phase {self.phase:8s} | Fy {fy} | {state}"
