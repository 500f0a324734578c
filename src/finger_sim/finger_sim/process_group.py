"""Start and stop a group of ROS processes the way a launch file would.

The bringup (``finger-stack``) starts every node as its own process. A shell
leaves SIGINT ignored in background jobs and children inherit that: the group
stops ignoring SIGINT before it starts a child (a Python handler in the parent
is the default action in the child), and the project's executables restore it
themselves too (:func:`finger_control.ros_env.ensure_local_ros_env`), so the
group can stop them with SIGINT. Every child gets the loopback-only discovery setting and
the group's ROS domain.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

from finger_sim.errors import FingerSimError

ABORT_WAIT = 2.0
"""[s] a hung child gets this long to write its stacks after SIGABRT before SIGKILL."""


class ProcessExitedError(FingerSimError, RuntimeError):
    """A process of the group exited while the group was running."""


def _stop_ignoring_sigint() -> None:
    """A child inherits an ignored SIGINT (a shell's background job) and would not stop
    on it; a Python handler in this process becomes the default action in the child.
    Only the main thread may change handlers; elsewhere this does nothing."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        with contextlib.suppress(ValueError):
            signal.signal(signal.SIGINT, signal.default_int_handler)


@dataclass(frozen=True)
class ProcessSpec:
    """One process of the group: a name for the logs, its command line, its CPUs."""

    name: str
    argv: tuple[str, ...]
    cpus: frozenset[int] | None = None
    """CPUs the process may run on (set right after it starts, before it makes its
    threads, which inherit it); ``None``: any."""
    nice: int = 0
    """Nice value set the same way (negative: ahead of ordinary programs; refused
    without the privilege, which leaves it at 0)."""


@dataclass
class ProcessGroup:
    """Processes started in order and stopped in reverse order with SIGINT.

    Args:
        env: extra environment for every child (on top of this process's).
        log_dir: each child's stdout and stderr go to ``<log_dir>/<name>.log``.
        stop_timeout: [s] how long a child may take to exit after SIGINT before
            it gets SIGTERM, then SIGABRT after as long again (its stacks into its
            log), then SIGKILL after ``ABORT_WAIT``.
    """

    env: Mapping[str, str]
    log_dir: Path
    stop_timeout: float = 5.0
    _running: list[tuple[ProcessSpec, subprocess.Popen[bytes]]] = field(default_factory=list)

    def start(self, spec: ProcessSpec) -> subprocess.Popen[bytes]:
        """Start ``spec`` with the group's environment and signal defaults."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        _stop_ignoring_sigint()
        env = dict(os.environ)
        env.update(self.env)
        if not env.get("ROS_AUTOMATIC_DISCOVERY_RANGE"):
            env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        with (self.log_dir / f"{spec.name}.log").open("wb") as log:
            proc = subprocess.Popen(
                list(spec.argv), env=env, stdout=log, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
            )
        if spec.cpus:
            with contextlib.suppress(OSError):  # fewer CPUs than asked for, or not allowed: anywhere
                os.sched_setaffinity(proc.pid, spec.cpus)
        if spec.nice:
            with contextlib.suppress(OSError):  # not allowed: ordinary priority
                os.setpriority(os.PRIO_PROCESS, proc.pid, spec.nice)
        self._running.append((spec, proc))
        return proc

    def check_alive(self) -> None:
        """Raise :class:`ProcessExitedError` naming any child that has exited."""
        for spec, proc in self._running:
            code = proc.poll()
            if code is not None:
                log = self.log_dir / f"{spec.name}.log"
                tail = log.read_text(encoding="utf-8", errors="replace")[-2000:] if log.exists() else ""
                raise ProcessExitedError(f"{spec.name} exited with code {code}; last output:\n{tail}")

    def stop(self, names: Sequence[str] | None = None) -> dict[str, int]:
        """Stop the named children (all when ``None``) in reverse start order.

        Returns:
            Each stopped child's exit code.
        """
        codes: dict[str, int] = {}
        for spec, proc in reversed(list(self._running)):
            if names is not None and spec.name not in names:
                continue
            codes[spec.name] = self._stop_one(proc)
            self._running.remove((spec, proc))
        return codes

    def _stop_one(self, proc: subprocess.Popen[bytes]) -> int:
        """SIGINT, then SIGTERM after ``stop_timeout``, then SIGABRT (a Python child with
        ``PYTHONFAULTHANDLER`` set writes every thread's stack to its log: where it hung),
        then SIGKILL."""
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            for sig, wait in ((signal.SIGTERM, self.stop_timeout), (signal.SIGABRT, self.stop_timeout),
                              (signal.SIGKILL, ABORT_WAIT)):
                try:
                    return proc.wait(timeout=wait)
                except subprocess.TimeoutExpired:
                    proc.send_signal(sig)
        return proc.wait()

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()


def wait_for(
    predicate: Callable[[], bool], timeout: float, what: str, group: ProcessGroup | None = None
) -> None:
    """Poll ``predicate()`` every 20 ms until it is true; raise after ``timeout`` [s].

    Raises:
        TimeoutError: the condition did not hold in time (the message says ``what``).
        ProcessExitedError: a child of ``group`` died while waiting.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        if group is not None:
            group.check_alive()
        time.sleep(0.02)
    raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what}")
