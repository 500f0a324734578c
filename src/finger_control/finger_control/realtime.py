"""Scheduling priority of the processes that carry the inner loop.

The inner loop (driver + controller in one process, and the simulator that stands
where the hardware is) must not wait behind whatever else runs on the host. As
ros2_control's controller manager does, :func:`raise_priority` asks for the
``SCHED_FIFO`` real-time policy and, when that is refused (no ``CAP_SYS_NICE``,
no ``rtprio`` limit), falls back to a lower nice value, then to nothing; it never
fails, it says what it got.

Call it from the main thread *before* starting threads (rclpy's and Fast DDS's
included): Linux threads inherit the policy of the thread that creates them, so
the whole process then runs at that priority. A whole process, not one thread:
with one GIL, a real-time thread that waits for the GIL held by an ordinary
thread, which another program has pre-empted, would wait as long as that thread
(priority inversion).

The kernel's real-time throttling (``/proc/sys/kernel/sched_rt_runtime_us``,
95 % by default) keeps a runaway real-time process from locking the machine.
"""

from __future__ import annotations

import faulthandler
import math
import os
import sys
import time
from dataclasses import dataclass

DEFAULT_FIFO_PRIORITY = 50
"""SCHED_FIFO priority of the inner loop (ros2_control's default is 50)."""
FALLBACK_NICE = -10
"""Nice value tried when SCHED_FIFO is refused."""


@dataclass(frozen=True)
class PriorityResult:
    """What :func:`raise_priority` obtained.

    Attributes:
        policy: ``"fifo"``, ``"nice"`` or ``"normal"``.
        value: the FIFO priority, the nice value, or 0.
        message: one line for the log.
    """

    policy: str
    value: int
    message: str


def raise_priority(
    priority: int = DEFAULT_FIFO_PRIORITY, fallback_nice: int = FALLBACK_NICE
) -> PriorityResult:
    """Give the calling process (its threads created from now on) real-time priority.

    Args:
        priority: SCHED_FIFO priority, 1..99; 0 asks for nothing (normal scheduling).
        fallback_nice: nice value to try when SCHED_FIFO is refused (0: none).

    Returns:
        What was obtained; never raises for a refusal.

    Raises:
        ValueError: ``priority`` outside 0..99.
    """
    if not 0 <= priority <= 99:
        raise ValueError(f"real-time priority must be in 0..99 (0 = off), got {priority}")
    if priority == 0:
        return PriorityResult("normal", 0, "normal scheduling (real-time priority off)")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return PriorityResult("fifo", priority, f"SCHED_FIFO priority {priority}")
    except (OSError, AttributeError) as err:
        refused = f"SCHED_FIFO {priority} refused ({err})"
    if fallback_nice < 0:
        try:
            current = os.nice(0)
            os.nice(fallback_nice - current)
            return PriorityResult("nice", fallback_nice, f"{refused}; nice {fallback_nice} instead")
        except OSError as err:
            refused += f"; nice {fallback_nice} refused ({err})"
    return PriorityResult("normal", 0, f"{refused}: normal scheduling")


LOOP_THREAD_BOOST = 10
"""How much higher than the rest of its process a loop thread runs (receive, simulation)."""


def boost_current_thread(offset: int = LOOP_THREAD_BOOST) -> bool:
    """Raise the calling thread ``offset`` FIFO levels above its process, if it runs SCHED_FIFO.

    The thread that carries the loop (the driver's receive thread, the simulation thread)
    then pre-empts the executor and middleware threads of its own process, which run at
    the same FIFO level as each other and would not yield to it (FIFO threads of equal
    priority are not time-sliced).

    Returns:
        Whether the priority was raised (False under normal scheduling or when refused).
    """
    try:
        if os.sched_getscheduler(0) != os.SCHED_FIFO:
            return False
        current = os.sched_getparam(0).sched_priority
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(min(99, current + offset)))
    except (OSError, AttributeError):
        return False
    return True


@dataclass
class GcPauses:
    """Garbage-collector pauses of this process since :func:`quiet_gc` (a collection holds
    the interpreter, and so every thread of the loop, for its whole duration).

    Attributes:
        count: collections.
        longest: [s] the longest.
        total: [s] all of them.
    """

    count: int = 0
    longest: float = 0.0
    total: float = 0.0


GC_PAUSES = GcPauses()
"""This process's collector pauses (filled once :func:`quiet_gc` ran)."""


def quiet_gc() -> GcPauses:
    """Keep the garbage collector's pauses short in a loop process: collect once, then
    freeze everything alive now (the modules, nodes, parameters, messages types made at
    start-up) so that later full collections no longer walk it, and time every
    collection into :data:`GC_PAUSES`. Call it once the process is set up.

    Returns:
        The pause record.
    """
    import gc

    gc.collect()
    gc.freeze()
    if not getattr(quiet_gc, "_installed", False):
        started: list[float] = []

        def timer(phase: str, info: dict[str, int]) -> None:
            if phase == "start":
                started.append(time.perf_counter())
            elif started:
                pause = time.perf_counter() - started.pop()
                GC_PAUSES.count += 1
                GC_PAUSES.total += pause
                GC_PAUSES.longest = max(GC_PAUSES.longest, pause)

        gc.callbacks.append(timer)
        quiet_gc._installed = True  # type: ignore[attr-defined]
    return GC_PAUSES


STALL_DUMP_ENV = "FINGER_STALL_DUMP"
"""Environment variable: [s] a loop turn longer than this writes every thread's stack to
stderr (``finger-stack`` sets it for its children); unset or 0: off."""


class StallDump:
    """Where a loop thread hung: armed at the loop's turns, it writes the stacks of all
    threads to stderr (:func:`faulthandler.dump_traceback_later`) when the loop stops
    turning for about ``seconds`` (from ``STALL_DUMP_ENV`` when not given). One per
    process: the timer is the interpreter's only one.

    Arming costs a new OS thread (CPython starts a watchdog thread for every
    ``dump_traceback_later`` and waits for the last one to end: about 50 us here, more
    on a loaded machine), far too much for every turn of a 1 kHz loop. So :meth:`arm`
    re-arms only when the last arming is ``seconds / REARM_FRACTION`` old and costs one
    clock read otherwise: the stacks are written once the loop has not turned for
    between ``seconds * (1 - 1 / REARM_FRACTION)`` and ``seconds``.

    Args:
        seconds: [s] the stall that dumps; ``None``: read ``STALL_DUMP_ENV``; 0: off.
    """

    REARM_FRACTION = 8.0

    def __init__(self, seconds: float | None = None) -> None:
        if seconds is None:
            try:
                seconds = float(os.environ.get(STALL_DUMP_ENV, "0") or 0.0)
            except ValueError:
                seconds = 0.0
        self.seconds = seconds if seconds > 0.0 else 0.0
        self._rearm = self.seconds / self.REARM_FRACTION
        self._armed_at = -math.inf
        self.armings = 0
        """Times the watchdog was (re)started (a figure for tests and benchmarks)."""

    def arm(self) -> None:
        """A turn of the loop: restart the countdown when the last start is old enough."""
        if self.seconds:
            now = time.monotonic()
            if now - self._armed_at >= self._rearm:
                faulthandler.dump_traceback_later(self.seconds, file=sys.stderr)
                self._armed_at = now
                self.armings += 1

    def disarm(self) -> None:
        """Stop the countdown (the loop ended)."""
        if self.seconds:
            faulthandler.cancel_dump_traceback_later()
            self._armed_at = -math.inf
