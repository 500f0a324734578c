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
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time as RosTime
from std_msgs.msg import Float64MultiArray

from finger_control.ros_spin import take_waiting

PROBE_DEPTH = 100
"""Keep-last depth of the probe publisher (a whole schedule)."""
TRUTH_DEPTH = 50
"""Keep-last depth of the ground-truth subscription: 0.25 s of the 200 Hz truth, against
the 4 samples of one 20 ms paced turn."""
DRAIN_LIMIT = 200
"""Most messages one callback takes from its subscription's queue (a bound, not a rate)."""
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
        lockstep: the simulator runs in lock step: its clock (the ground truth's stamps)
            starts at the first enabled command, so task time is simulated time, and the
            probes go out as one schedule stamped ahead (the simulator applies each on
            its cycle: the same in every run, however late this node sees the stack).
        **kwargs: passed to :class:`rclpy.node.Node`.
    """

    def __init__(
        self,
        driver_name: str = "actuator_driver",
        probes: Sequence[tuple[float, float, float]] = (),
        lockstep: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__("finger_stack_monitor", **kwargs)
        self._driver_name = driver_name
        self._lockstep = lockstep
        self._schedule_sent = False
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
        # Latched: the recorder gets the schedule even when it matched this publisher late.
        probe_qos = QoSProfile(
            depth=PROBE_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self._probe_pub = self.create_publisher(WrenchStamped, "/sim/external_wrench", probe_qos)
        # Real time only, and only until the first command: a 1 kHz reliable stream costs
        # this process a tenth of a core, and only its first message is used.
        self._command_sub: Any = None
        if not lockstep:
            self._command_sub = self.create_subscription(
                Float64MultiArray, "/finger/effort_command", self._on_command_burst, depth10
            )
        # Every callback takes what is waiting on all three subscriptions (drain_all): with
        # finger-stack's paced spin, one executor turn per burst, whichever is ready first.
        # Best effort like sensor-data QoS, but deep enough for a paced turn gone late.
        truth = QoSProfile(depth=TRUTH_DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT)
        self._wrench_sub = self.create_subscription(
            WrenchStamped, "/sim/contact_wrench", self._on_wrench_burst, truth
        )
        self._diag_sub = self.create_subscription(
            DiagnosticArray, "/diagnostics", self._on_diagnostics_burst, reliable
        )

    def drain_all(self) -> None:
        """Handle every message already waiting on the monitor's subscriptions, ground
        truth first (so a command is dated with the newest simulated time)."""
        take_waiting(self._wrench_sub, self._on_wrench, DRAIN_LIMIT)
        take_waiting(self._diag_sub, self._on_diagnostics, DRAIN_LIMIT)
        if self._command_sub is not None:
            take_waiting(self._command_sub, self._on_command, 1)

    def _on_command_burst(self, msg: Float64MultiArray) -> None:
        # The newest simulated time before dating it.
        take_waiting(self._wrench_sub, self._on_wrench, DRAIN_LIMIT)
        self._on_command(msg)
        self.drain_all()

    def _on_command(self, msg: Float64MultiArray) -> None:
        if self.first_command is None and not math.isnan(self.sim_time):
            self.first_command = self.sim_time
        if self.first_command is not None and self._command_sub is not None:
            # Safe inside its own callback: nothing uses the subscription after this.
            self.destroy_subscription(self._command_sub)
            self._command_sub = None

    def task_time(self) -> float:
        """[s] simulated time since the first torque command (-inf before it); in lock
        step the simulated time itself (its clock starts at the first enabled command)."""
        if self._lockstep:
            return -math.inf if math.isnan(self.sim_time) else self.sim_time
        if self.first_command is None or math.isnan(self.sim_time):
            return -math.inf
        return self.sim_time - self.first_command

    def update_probes(self) -> None:
        """Real time: publish the probe force in force now (on a change, and again every
        0.2 s). Lock step: once the simulator's clock runs and it subscribes, publish the
        whole schedule at once, each change stamped with its simulated time."""
        if not self._probes:
            return
        if self._lockstep:
            self._send_schedule()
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

    def _send_schedule(self) -> None:
        if self._schedule_sent or math.isnan(self.sim_time) or self._probe_pub.get_subscription_count() == 0:
            return
        for start, fx, fy in self._probes:
            msg = WrenchStamped()
            msg.header.stamp = RosTime(nanoseconds=round(start * 1e9)).to_msg()
            msg.wrench.force.x, msg.wrench.force.y = fx, fy
            self._probe_pub.publish(msg)
        self._schedule_sent = True

    def _on_wrench_burst(self, msg: WrenchStamped) -> None:
        self._on_wrench(msg)
        self.drain_all()

    def _on_diagnostics_burst(self, msg: DiagnosticArray) -> None:
        self._on_diagnostics(msg)
        self.drain_all()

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
