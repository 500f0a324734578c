"""Whether one run of the wall experiment did its job, judged from what it recorded (pure).

The verdict ``finger-stack`` gives after a run, from the bag: the simulator's ground
truth ``/sim/contact_wrench`` (the force the tip really put on the wall), the
``/joint_states`` efforts and the actuator driver's ``/diagnostics``. A run passes when

* the finger pressed: Fy reached ``press_threshold`` [N];
* while pressing, |Fy - target| stayed within ``force_band`` [N]: the pressing window
  runs from ``settle_time`` [s] after Fy first reached ``press_threshold`` to
  ``settle_time`` before Fy last exceeded ``release_threshold`` (the end of contact or
  of the recording), and lasts at least ``min_window`` [s];
* no ``/joint_states`` sample in that window has every effort exactly zero (drives on
  but the torque dropped);
* the actuator driver reported no fault (a status of its node at ERROR or STALE).

Times are receive times [s] on one clock (the bag's). Forces in N, in the F/T sensor's
frame (pressing is Fy > 0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class RunCheckConfig:
    """The bounds of a good run (``config/stack.yaml``, ``check.*``).

    Attributes:
        target: [N] the force target.
        force_band: [N] largest |Fy - target| in the pressing window.
        press_threshold: [N] Fy that counts as pressing.
        release_threshold: [N] Fy below which the contact counts as released.
        settle_time: [s] margin after the first press and before the release.
        min_window: [s] shortest pressing window that counts as a run.
    """

    target: float = 3.0
    force_band: float = 1.5
    press_threshold: float = 2.5
    release_threshold: float = 1.0
    settle_time: float = 0.5
    min_window: float = 1.0

    def __post_init__(self) -> None:
        for name in ("force_band", "press_threshold", "settle_time", "min_window"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"check.{name} must be positive and finite, got {value!r}")
        if not 0.0 < self.release_threshold < self.press_threshold:
            raise ValueError(
                f"check.release_threshold must be in (0, press_threshold = {self.press_threshold}), "
                f"got {self.release_threshold!r}"
            )


@dataclass(frozen=True)
class RunVerdict:
    """The outcome of :func:`check_run`.

    Attributes:
        ok: every bound held.
        reasons: why not (empty when ok).
        pressed: Fy reached the press threshold.
        max_fy: [N] largest Fy recorded.
        window: [s] (start, end) of the pressing window, or None.
        fy_mean: [N] mean Fy in the window (NaN without one).
        fy_rms_error: [N] RMS of Fy - target there.
        fy_max_error: [N] largest |Fy - target| there.
        zero_effort_samples: joint states with every effort 0 in the window.
        faults: the driver's fault messages, first first.
    """

    ok: bool
    reasons: tuple[str, ...]
    pressed: bool
    max_fy: float
    window: tuple[float, float] | None
    fy_mean: float
    fy_rms_error: float
    fy_max_error: float
    zero_effort_samples: int
    faults: tuple[str, ...]

    def summary(self) -> str:
        """One line: the verdict and the figures."""
        head = "ok" if self.ok else "FAIL: " + "; ".join(self.reasons)
        if self.window is None:
            return f"{head} (max Fy {self.max_fy:.2f} N)"
        span = self.window[1] - self.window[0]
        return (
            f"{head} | pressing {span:.1f} s: Fy mean {self.fy_mean:.3f} N, RMS error "
            f"{self.fy_rms_error:.3f} N, max error {self.fy_max_error:.3f} N, "
            f"{self.zero_effort_samples} zero-effort samples, {len(self.faults)} driver faults"
        )


def check_run(
    force: Sequence[tuple[float, float]],
    joint_efforts: Sequence[tuple[float, Sequence[float]]],
    faults: Sequence[tuple[float, str]],
    config: RunCheckConfig,
) -> RunVerdict:
    """Judge a run.

    Args:
        force: (time [s], Fy [N]) of the ground-truth contact force, in time order.
        joint_efforts: (time [s], efforts [N*m]) of ``/joint_states``, in time order.
        faults: (time [s], message) of the driver's fault reports.
        config: the bounds.

    Returns:
        The verdict.

    Example:
        >>> v = check_run([(0.1 * i, 3.0) for i in range(40)], [], [], RunCheckConfig())
        >>> v.ok, round(v.fy_max_error, 3)
        (True, 0.0)
    """
    reasons: list[str] = []
    fault_messages = tuple(message for _, message in faults)
    if fault_messages:
        reasons.append(f"driver fault: {fault_messages[0]}")
    max_fy = max((fy for _, fy in force), default=0.0)
    first = next((t for t, fy in force if fy >= config.press_threshold), None)
    if first is None:
        reasons.append(f"the finger never pressed (max Fy {max_fy:.2f} N < {config.press_threshold:g} N)")
        return RunVerdict(False, tuple(reasons), False, max_fy, None, math.nan, math.nan, math.nan, 0,
                          fault_messages)
    last = next(t for t, fy in reversed(force) if fy > config.release_threshold)
    start, end = first + config.settle_time, last - config.settle_time
    inside = [fy for t, fy in force if start <= t <= end]
    if end - start < config.min_window or not inside:
        span = max(0.0, end - start)
        reasons.append(f"pressed for too short a time ({span:.2f} s < {config.min_window:g} s)")
        return RunVerdict(False, tuple(reasons), True, max_fy, None, math.nan, math.nan, math.nan, 0,
                          fault_messages)
    errors = [fy - config.target for fy in inside]
    mean = sum(inside) / len(inside)
    rms = math.sqrt(sum(e * e for e in errors) / len(errors))
    worst = max(abs(e) for e in errors)
    if worst > config.force_band:
        reasons.append(f"max |Fy - {config.target:g}| {worst:.3f} N > {config.force_band:g} N")
    zero = sum(1 for t, e in joint_efforts if start <= t <= end and e and all(v == 0.0 for v in e))
    if zero:
        reasons.append(f"{zero} joint states with every effort 0 while pressing")
    return RunVerdict(not reasons, tuple(reasons), True, max_fy, (start, end), mean, rms, worst, zero,
                      fault_messages)
