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
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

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
        **kwargs: passed to :class:`rclpy.node.Node`.
    """

    def __init__(self, driver_name: str = "actuator_driver", **kwargs: Any) -> None:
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
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(
            WrenchStamped, "/sim/contact_wrench", self._on_wrench, qos_profile_sensor_data
        )
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, reliable)

    def _on_wrench(self, msg: WrenchStamped) -> None:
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
