"""What the controller does about a failed actuator (issue 14): the reaction to the detector's verdicts.

Pure (no rclpy): :class:`FailureSupervisor` runs before each controller update.
It feeds the optional :class:`~finger_control.failure_detector.FailureDetector`
with the cycle's pose, the torques applied over the last period, the measured
tip force and the bridge's status bits, and acts on the actuators out, those
declared (``actuators.disabled``) and those the detector found WEAK or OFF:

* none: four actuators, nothing changes (level OK);
* one: the controller runs on the three left
  (:meth:`ComplianceController.set_actuators_out`): it keeps the task and
  realises K when it can, else the nearest realisable K (level WARN either way,
  the message says which);
* a LOCKED actuator (its joint cannot move: the five-bar loses its mobility)
  or two out (no redundancy left): the controller halts (zero torques, status
  FAULT; the node stops commanding through its stop path and the driver's
  command timeout ramps the torques to zero) (level ERROR).

Units: rad, rad/s, N*m, N; actuator order joints 1, 3, 4, 5.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

from finger_control.controller import ComplianceController
from finger_control.failure_detector import ActuatorHealth, FailureDetector, FailureReport
from finger_control.fivebar_scalar import ScalarFiveBar

JOINTS = (1, 3, 4, 5)


class FailureLevel(IntEnum):
    """The diagnostic level of the failure handling (diagnostic_msgs' OK, WARN, ERROR)."""

    OK = 0
    WARN = 1
    ERROR = 2


@dataclass(frozen=True)
class FailureStatus:
    """The failure handling after a cycle.

    Attributes:
        level: OK, WARN or ERROR.
        message: in words.
        out: the actuators left out (indices 0..3).
        halted: the controller is halted.
        report: the detector's last report, None without a detector.
    """

    level: FailureLevel
    message: str
    out: tuple[int, ...]
    halted: bool
    report: FailureReport | None


class FailureSupervisor:
    """Detector plus reaction, around one :class:`ComplianceController`.

    Args:
        controller: the controller it reconfigures or halts.
        detector: the failure detector, or None (only declared actuators are left out).
        disabled: actuators declared out (indices 0..3).
    """

    def __init__(
        self,
        controller: ComplianceController,
        detector: FailureDetector | None = None,
        disabled: Sequence[int] = (),
    ) -> None:
        self.controller = controller
        self.detector = detector
        self._kin = ScalarFiveBar(controller.finger.geometry)
        self._disabled = tuple(sorted(set(disabled)))
        self._report: FailureReport | None = None
        self._status = FailureStatus(FailureLevel.OK, "all four actuators in use", (), False, None)
        self._applied_out: tuple[int, ...] | None = None

    @property
    def status(self) -> FailureStatus:
        """The state after the last cycle."""
        return self._status

    def set_disabled(self, disabled: Sequence[int], t: float) -> None:
        """Declare the actuators out (replacing the previous declaration), effective now; clears
        the detector's verdicts and a halt.

        Raises:
            ValueError: as :meth:`ComplianceController.set_actuators_out` for the whole set out.
        """
        self._disabled = tuple(sorted(set(disabled)))
        # The operator's word: the detector's verdicts and a halt are cleared (a drive that is
        # still failed is found again).
        if self.detector is not None:
            self.detector.reset()
        self._report = None
        self.controller.resume()
        self._apply(t)

    def on_cycle(  # noqa: PLR0917 (one cycle's inputs)
        self,
        cycle: int,
        q: Sequence[float],
        rates: Sequence[float],
        applied: Sequence[float],
        t: float,
        force: tuple[float, float] | None = None,
        status: Sequence[int] | None = None,
    ) -> FailureStatus:
        """One cycle, before the controller's update.

        Args:
            cycle: the bridge cycle.
            q: the five joint angles theta1..theta5 [rad], or the four actuated ones
                (joints 1, 3, 4, 5; the pose then follows from theta1, theta3) (NaN: no
                detection this cycle).
            rates: the actuated joint rates, joints 1, 3, 4, 5 [rad/s].
            applied: the torques applied over the last period, actuator order [N*m].
            t: the controller's time [s].
            force: the measured force the tip applies (F/T) [N], or None.
            status: the bridge's status bits per actuator, or None.
        """
        det = self.detector
        if det is not None:
            if all(math.isfinite(v) for v in q):
                g = None
                try:
                    if len(q) == 4:
                        q5 = self._kin.forward(float(q[0]), float(q[1]))[0]
                    else:
                        q5 = (float(q[0]), float(q[1]), float(q[2]), float(q[3]), float(q[4]))
                    g = self._kin.jacobian(q5)
                except ValueError:
                    g = None
                if g is not None:
                    tip = self._kin.tip(q5[0], q5[1])
                    drives_on = self.controller.halted is None
                    self._report = det.update(cycle, applied, g, tip, rates, force, status, drives_on)
            elif status is not None:
                zeros = (0.0, 0.0, 0.0, 0.0)
                g8 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                self._report = det.update(cycle, zeros, g8, (math.nan, math.nan), zeros, None, status, False)
        self._apply(t)
        return self._status

    def on_status(self, cycle: int, status: Sequence[int], t: float) -> FailureStatus:
        """A cycle without a controller update (the drives are off): the status bits alone."""
        if self.detector is not None:
            self._report = self.detector.update_status(cycle, status, drives_on=False)
        self._apply(t)
        return self._status

    def _apply(self, t: float) -> None:
        report = self._report
        out = set(self._disabled)
        locked: list[int] = []
        notes: list[str] = []
        if report is not None:
            for i in report.failed:
                v = report.verdicts[i]
                if v.health is ActuatorHealth.LOCKED:
                    locked.append(i)
                else:
                    out.add(i)
                notes.append(f"joint {JOINTS[i]} {v.health.value}: {v.reason}")
        ctl = self.controller
        if locked or len(out) > 1:
            names = ", ".join(str(JOINTS[i]) for i in sorted(out))
            why = (
                f"actuator of joint {JOINTS[locked[0]]} locked: the finger lost its mobility"
                if locked
                else f"actuators of joints {names} out: no redundancy left"
            )
            reason = f"{why}; stopped ({'; '.join(notes) or 'declared out'})"
            if ctl.halted is None:
                ctl.halt(reason)
            self._status = FailureStatus(FailureLevel.ERROR, reason, tuple(sorted(out)), True, report)
            return
        wanted = tuple(sorted(out))
        if wanted != self._applied_out:
            ctl.set_actuators_out(wanted, t)
            self._applied_out = wanted
            if self.detector is not None:
                self.detector.restart_window()
        if not wanted:
            self._status = FailureStatus(FailureLevel.OK, "all four actuators in use", (), False, report)
            return
        source = "; ".join(notes) if notes else "declared out (actuators.disabled)"
        self._status = FailureStatus(
            FailureLevel.WARN,
            f"actuator of joint {JOINTS[wanted[0]]} out ({source}): running on three",
            wanted,
            False,
            report,
        )
