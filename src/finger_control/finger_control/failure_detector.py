"""Which actuator failed, and how: from commanded against achieved torque and the bridge's status (issue 14).

Two sources, per actuator (actuator order, joints 1, 3, 4, 5):

* **The bridge's status bits** (``finger_driver.protocol.ActuatorStatus``, passed
  here as plain ints so that finger_control does not import finger_driver):
  ``FAULT`` (0x4, the bridge sees a stalled drive; the simulator's
  ``locked_actuator``) for ``status_cycles`` cycles in a row is **LOCKED**;
  ``NO_RESPONSE`` (0x8), or ``ENABLED`` (0x1) clear while the drives are
  commanded on after the feedback had shown this drive on, is **OFF**.
  Detection time: ``status_cycles`` cycles.

* **Commanded against achieved tip force** (statics, seed 000 eq 28, seed 001
  section 7.2): at a quasi-static pose the torques the drives apply make the
  fingertip push with ``F = G^T tau`` on its surroundings, which the F/T sensor
  measures (0 in free space). The drive of actuator i applies
  ``f_i e_i`` with ``e_i = dz(c_i) - droop_i w_i`` what a healthy drive applies
  for the command ``c_i`` (``dz``: the drive's dead zone, the controller
  pre-compensates it; ``droop_i w_i``: the ultrasonic motor's torque-speed
  droop) and ``f_i`` its health factor (1 healthy, the simulator's
  ``weak_actuator factor``). The residual

      r = sum_i e_i g_i - F_measured = sum_i (1 - f_i) e_i g_i          [N]

  (``g_i`` row i of the actuated Jacobian G, eq 30, [rad/m]) is zero for
  healthy drives and, with one failed drive, lies along its *signature*
  ``p_i = e_i g_i``. Over a window of ``window`` quasi-static cycles (tip speed
  below ``max_speed``, low-passed) the detector fits ``mean r = beta_i mean p_i`` for each
  actuator whose signature is observable (``|mean p_i| >= 2 min_residual``:
  a dead drive would show), takes the one whose signature is best aligned with the mean
  residual (``cos^2 >= min_alignment``, the isolation) and estimates its
  factor ``f_i = 1 - beta_i``. With ``|mean r| >= min_residual`` it is **WEAK**
  below ``weak_below`` and **OFF** below ``off_below``. The prestress keeps
  every ``|c_i|`` above the drives' dead zone, so every drive is always
  observable. Detection time: at most ``window`` quasi-static cycles after the
  failure (the window then holds failed samples only); sooner for a clear
  failure, as the window mean crosses both thresholds once a share
  ``max(min_residual / |(1 - f) p_i|, (1 - weak_below) / (1 - f))`` of it is
  failed. Moving cycles do not count: on the simulator 137-399 cycles in hold,
  and a failure during the 10 mm/s slide is found in the next dwell
  (``bench/bench_actuator_failure.py``).

Verdicts latch (a failed drive does not heal by itself) until :meth:`reset`. A cycle in
which a drive already found failed is still commanded (the controller is blending over to
three) does not enter the window: what that drive applies is unknown.

Units: N*m, rad/s, m/s, N, rad/m; time in cycles of the bridge (1 ms at 1 kHz).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

from finger_control.errors import FingerControlError

Quad = tuple[float, float, float, float]
G8 = tuple[float, float, float, float, float, float, float, float]

#: Status bits of finger_driver.protocol.ActuatorStatus.
STATUS_ENABLED = 0x1
STATUS_FAULT = 0x4
STATUS_NO_RESPONSE = 0x8
#: Joint numbers in actuator order.
ACTUATOR_JOINTS = (1, 3, 4, 5)


class FailureDetectorError(FingerControlError, ValueError):
    """The detector's settings or inputs are unusable."""


class ActuatorHealth(StrEnum):
    """What the detector thinks of one actuator (ordered by severity)."""

    HEALTHY = "healthy"
    WEAK = "weak"  # applies a fraction of its command: can be left out, three keep the task
    OFF = "off"  # applies nothing (drive off, link lost, factor ~ 0): left out
    LOCKED = "locked"  # its joint cannot move: the finger loses mobility, stop

    @property
    def severity(self) -> int:
        """0 healthy .. 3 locked."""
        return _SEVERITY[self]


_SEVERITY = {
    ActuatorHealth.HEALTHY: 0,
    ActuatorHealth.WEAK: 1,
    ActuatorHealth.OFF: 2,
    ActuatorHealth.LOCKED: 3,
}


@dataclass(frozen=True)
class DetectorSettings:
    """How the failure detector decides (see the module docstring).

    Attributes:
        window: quasi-static cycles the force fit averages (>= 10).
        max_speed: tip speed [m/s] below which a cycle counts as quasi-static (> 0).
        speed_filter: cycles of the first-order low-pass of the tip position, and
            the baseline [cycles] its speed is differentiated over (>= 1).
        min_residual: least |mean r| [N] that can be a failure (> 0).
        min_alignment: least cos^2 between the mean residual and the failed
            actuator's signature, in (0, 1].
        weak_below: factor below which a drive is WEAK, in (0, 1).
        off_below: factor below which it is OFF, in [0, weak_below).
        status_cycles: cycles a status bit must persist (>= 1).
        dead_band: the drives' dead zone [N*m], actuator order, each >= 0.
        speed_droop: the drives' torque-speed droop [N*m*s/rad], each >= 0.

    Raises:
        FailureDetectorError: a value is out of its range.
    """

    window: int = 250
    max_speed: float = 0.003
    speed_filter: int = 30
    min_residual: float = 0.2
    min_alignment: float = 0.8
    weak_below: float = 0.6
    off_below: float = 0.15
    status_cycles: int = 2
    dead_band: Quad = (0.0, 0.0, 0.0, 0.0)
    speed_droop: Quad = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        def bad(name: str, allowed: str) -> FailureDetectorError:
            return FailureDetectorError(f"detector.{name} must be {allowed}, got {getattr(self, name)!r}")

        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 10:
            raise bad("window", "an integer >= 10 [cycles]")
        if (
            isinstance(self.speed_filter, bool)
            or not isinstance(self.speed_filter, int)
            or self.speed_filter < 1
        ):
            raise bad("speed_filter", "an integer >= 1 [cycles]")
        if (
            isinstance(self.status_cycles, bool)
            or not isinstance(self.status_cycles, int)
            or self.status_cycles < 1
        ):
            raise bad("status_cycles", "an integer >= 1 [cycles]")
        for name in ("max_speed", "min_residual"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise bad(name, "positive and finite")
        if not (0.0 < self.min_alignment <= 1.0):
            raise bad("min_alignment", "in (0, 1]")
        if not (0.0 < self.weak_below < 1.0):
            raise bad("weak_below", "in (0, 1)")
        if not (0.0 <= self.off_below < self.weak_below):
            raise bad("off_below", "in [0, weak_below)")
        for name in ("dead_band", "speed_droop"):
            v = getattr(self, name)
            if len(v) != 4 or not all(math.isfinite(x) and x >= 0.0 for x in v):
                raise bad(name, "four finite numbers >= 0")
            object.__setattr__(self, name, (float(v[0]), float(v[1]), float(v[2]), float(v[3])))


@dataclass(frozen=True)
class ActuatorVerdict:
    """The detector's view of one actuator.

    Attributes:
        index: actuator index 0..3.
        joint: its joint number (1, 3, 4, 5).
        health: the (latched) verdict.
        factor: estimated share of its command it applies (1 healthy), NaN when
            not estimated; at the verdict, from the newest quarter of the window.
        since: the cycle of the first verdict (-1 when healthy; an upgrade, WEAK
            to OFF, keeps it).
        reason: why, in words ("" when healthy).
    """

    index: int
    joint: int
    health: ActuatorHealth
    factor: float
    since: int
    reason: str


@dataclass(frozen=True)
class FailureReport:
    """The detector after one cycle.

    Attributes:
        cycle: the cycle of this report.
        verdicts: the four verdicts, actuator order.
        failed: indices of the actuators not healthy, by severity (worst first).
        candidate: the actuator the force fit points at now (-1: none), and
        candidate_factor: its estimated factor (NaN: none).
        residual: the window's mean residual (x, y) [N] (NaN before the window is full).
        quasi_static: cycles in the window (``window`` when full).
    """

    cycle: int
    verdicts: tuple[ActuatorVerdict, ActuatorVerdict, ActuatorVerdict, ActuatorVerdict]
    failed: tuple[int, ...]
    candidate: int
    candidate_factor: float
    residual: tuple[float, float]
    quasi_static: int

    @property
    def worst(self) -> ActuatorHealth:
        """The most severe health among the four."""
        if not self.failed:
            return ActuatorHealth.HEALTHY
        return self.verdicts[self.failed[0]].health


def _recent_factor(buf: deque[tuple[float, ...]], i: int, count: int) -> float:
    """1 - beta_i over the newest ``count`` rows of the window."""
    n = min(count, len(buf))
    rx = ry = px = py = 0.0
    for k in range(len(buf) - n, len(buf)):
        row = buf[k]
        rx += row[0]
        ry += row[1]
        px += row[2 + 2 * i]
        py += row[3 + 2 * i]
    p2 = px * px + py * py
    return 1.0 - (rx * px + ry * py) / p2 if p2 > 0.0 else math.nan


def _dz(c: float, db: float) -> float:
    if c > db:
        return c - db
    if c < -db:
        return c + db
    return 0.0


class FailureDetector:
    """Per-cycle failure detection of the four actuators (see the module docstring).

    Args:
        settings: how it decides.
    """

    def __init__(self, settings: DetectorSettings | None = None) -> None:
        self.settings = settings or DetectorSettings()
        self.reset()

    def reset(self) -> None:
        """Forget every verdict and the window."""
        n = self.settings.window
        self._buf: deque[tuple[float, ...]] = deque(maxlen=n)
        self._sums = [0.0] * 10  # rx, ry, p0x, p0y, .., p3x, p3y
        self._status_run = [0, 0, 0, 0]
        self._seen_on = [False, False, False, False]
        self._health = [ActuatorHealth.HEALTHY] * 4
        self._factor = [math.nan] * 4
        self._since = [-1] * 4
        self._reason = [""] * 4
        self._tip_f: tuple[float, float] | None = None
        self._tip_hist: deque[tuple[float, float]] = deque(maxlen=self.settings.speed_filter)
        self._speed = math.inf
        self._candidate = -1
        self._candidate_factor = math.nan
        self._residual = (math.nan, math.nan)

    def restart_window(self) -> None:
        """Empty the force window (the verdicts stay): after the actuators in use changed."""
        self._buf.clear()
        self._sums = [0.0] * 10
        self._candidate, self._candidate_factor = -1, math.nan
        self._residual = (math.nan, math.nan)

    # ------------------------------------------------------------------ verdicts
    def _latch(self, i: int, health: ActuatorHealth, cycle: int, factor: float, reason: str) -> None:
        if health.severity > self._health[i].severity:
            if self._health[i] is ActuatorHealth.HEALTHY:
                self._since[i] = cycle  # the first verdict's cycle: an upgrade keeps it
            self._health[i] = health
            self._factor[i] = factor
            self._reason[i] = reason

    def declare(self, index: int, health: ActuatorHealth, cycle: int, reason: str) -> None:
        """Latch a verdict from outside (an actuator declared out by the operator)."""
        if not 0 <= index <= 3:
            raise FailureDetectorError(f"actuator index must be 0..3, got {index!r}")
        self._latch(index, health, cycle, math.nan, reason)

    def report(self, cycle: int) -> FailureReport:
        """The verdicts now."""
        verdicts = tuple(
            ActuatorVerdict(
                i, ACTUATOR_JOINTS[i], self._health[i], self._factor[i], self._since[i], self._reason[i]
            )
            for i in range(4)
        )
        failed = tuple(
            sorted(
                (i for i in range(4) if self._health[i] is not ActuatorHealth.HEALTHY),
                key=lambda i: (-self._health[i].severity, self._since[i], i),
            )
        )
        return FailureReport(
            cycle=cycle,
            verdicts=(verdicts[0], verdicts[1], verdicts[2], verdicts[3]),
            failed=failed,
            candidate=self._candidate,
            candidate_factor=self._candidate_factor,
            residual=self._residual,
            quasi_static=len(self._buf),
        )

    # --------------------------------------------------------------------- cycle
    def update_status(self, cycle: int, status: Sequence[int], drives_on: bool) -> FailureReport:
        """The status-bit part of a cycle alone (also while the drives are off).

        Args:
            cycle: the bridge cycle.
            status: the bridge's status bits per actuator (``ActuatorStatus`` values).
            drives_on: the drives are commanded on.
        """
        s = self.settings
        for i in range(4):
            bits = int(status[i])
            if not drives_on:
                self._seen_on[i] = False
            elif bits & STATUS_ENABLED:
                self._seen_on[i] = True
            bad = ""
            health = ActuatorHealth.HEALTHY
            if bits & STATUS_FAULT:
                health, bad = ActuatorHealth.LOCKED, "the bridge reports a motor fault (stalled drive)"
            elif bits & STATUS_NO_RESPONSE:
                health, bad = ActuatorHealth.OFF, "the bridge lost the actuator's link"
            elif drives_on and self._seen_on[i] and not bits & STATUS_ENABLED:
                health, bad = ActuatorHealth.OFF, "the bridge reports the drive off"
            self._status_run[i] = self._status_run[i] + 1 if bad else 0
            if bad and self._status_run[i] >= s.status_cycles:
                self._latch(i, health, cycle, 0.0 if health is ActuatorHealth.OFF else math.nan, bad)
        return self.report(cycle)

    def update(  # noqa: PLR0917 (one cycle's inputs)
        self,
        cycle: int,
        command: Sequence[float],
        g: G8,
        tip: tuple[float, float],
        rates: Sequence[float],
        force: tuple[float, float] | None = None,
        status: Sequence[int] | None = None,
        drives_on: bool = True,
        period: float = 0.001,
    ) -> FailureReport:
        """One cycle.

        Args:
            cycle: the bridge cycle (increasing).
            command: the torques the drives applied over the last period
                (the command answering the previous cycle) [N*m], actuator order.
            g: the actuated Jacobian at the measured pose, flat ``G8`` (rows
                (a_i, b_i) of eq 30) [rad/m].
            tip: the measured fingertip (x, y) [m].
            rates: actuated joint rates [rad/s] (for the droop).
            force: the force the tip applies, measured (F/T) [N]; None: free space (0).
            status: the bridge's status bits per actuator, or None (not available).
            drives_on: the drives are commanded on (ENABLED is expected).
            period: the cycle period [s].

        Returns:
            The report after this cycle.
        """
        s = self.settings
        if status is not None:
            self.update_status(cycle, status, drives_on)
        # quasi-static gate: the tip speed from the low-passed tip over speed_filter cycles
        tx, ty = tip
        a = 1.0 / s.speed_filter
        tf = self._tip_f
        if tf is None or not (math.isfinite(tx) and math.isfinite(ty)):
            tf = (tx, ty)
        else:
            tf = (tf[0] + a * (tx - tf[0]), tf[1] + a * (ty - tf[1]))
        self._tip_f = tf
        hist = self._tip_hist
        if len(hist) == hist.maxlen:
            old = hist[0]
            self._speed = math.hypot(tf[0] - old[0], tf[1] - old[1]) / (len(hist) * period)
        hist.append(tf)
        if not drives_on or not self._speed < s.max_speed:
            return self.report(cycle)
        for i in range(4):
            if self._health[i] is not ActuatorHealth.HEALTHY and command[i] != 0.0:
                # a drive already found failed is still commanded (the switch to three is being
                # blended in): what it applies is unknown, so the cycle says nothing of the others
                return self.report(cycle)
        fx, fy = force if force is not None else (0.0, 0.0)
        row = [0.0] * 10
        rx, ry = -fx, -fy
        for i in range(4):
            e = _dz(float(command[i]), s.dead_band[i]) - s.speed_droop[i] * float(rates[i])
            px, py = e * g[2 * i], e * g[2 * i + 1]
            row[2 + 2 * i], row[3 + 2 * i] = px, py
            rx += px
            ry += py
        row[0], row[1] = rx, ry
        buf = self._buf
        sums = self._sums
        if len(buf) == buf.maxlen:
            oldest = buf[0]
            for k in range(10):
                sums[k] -= oldest[k]
        buf.append(tuple(row))
        for k in range(10):
            sums[k] += row[k]
        if len(buf) < s.window:
            return self.report(cycle)
        n = float(len(buf))
        mx, my = sums[0] / n, sums[1] / n
        self._residual = (mx, my)
        r2 = mx * mx + my * my
        best, best_cos2, best_beta = -1, 0.0, 0.0
        for i in range(4):
            if self._health[i] is not ActuatorHealth.HEALTHY:
                continue  # already found failed (and out: its command is 0), nothing to fit
            px, py = sums[2 + 2 * i] / n, sums[3 + 2 * i] / n
            p2 = px * px + py * py
            if p2 < 4.0 * s.min_residual * s.min_residual or r2 <= 0.0:
                continue  # not observable: even a dead drive would leave less than 2 min_residual
            dot = mx * px + my * py
            cos2 = dot * dot / (r2 * p2)
            if dot > 0.0 and cos2 > best_cos2:
                best, best_cos2, best_beta = i, cos2, dot / p2
        if best < 0 or best_cos2 < s.min_alignment:
            self._candidate, self._candidate_factor = -1, math.nan
            return self.report(cycle)
        factor = 1.0 - best_beta
        self._candidate, self._candidate_factor = best, factor
        if math.sqrt(r2) >= s.min_residual and factor < s.weak_below:
            # The window still holds samples from before the failure: the factor of its newest
            # quarter is the better estimate (and decides WEAK against OFF): at the verdict the
            # window mean is past weak_below, so at least 40 % of the window is after the failure.
            recent = _recent_factor(buf, best, max(10, s.window // 4))
            health = ActuatorHealth.OFF if recent < s.off_below else ActuatorHealth.WEAK
            self._latch(
                best,
                health,
                cycle,
                recent,
                f"applies about {max(recent, 0.0) * 100:.0f} % of its command (tip-force residual "
                f"{math.sqrt(r2):.3f} N along its signature, cos^2 {best_cos2:.2f})",
            )
        return self.report(cycle)
