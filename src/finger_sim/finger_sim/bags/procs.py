"""Run the recorder as a child process (for tests and the benchmark; no rclpy import).

:class:`RecorderProcess` starts ``python -m finger_sim.bags.recorder_node --ros-args ...``
with DDS discovery kept on localhost, captures its output to a file, stops it with a
signal and parses the per-topic counts it prints at close.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from finger_sim.errors import BagError

_COUNT_LINE = re.compile(
    r"finger-record:\s+(\S+) received=(\d+) written=(\d+) flushed=(\d+) dropped=(\d+) paused=(\d+)"
)


def parse_counts(text: str) -> dict[str, dict[str, int]]:
    """Topic -> {received, written, flushed, dropped, paused} from the recorder's close report."""
    out: dict[str, dict[str, int]] = {}
    for m in _COUNT_LINE.finditer(text):
        keys = ("received", "written", "flushed", "dropped", "paused")
        out[m.group(1)] = dict(zip(keys, (int(g) for g in m.groups()[1:]), strict=True))
    return out


def _ros_arg(name: str, value: Any) -> str:
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, (list, tuple)):
        text = "[" + ",".join(f'"{v}"' for v in value) + "]"
    else:
        text = str(value)
    return f"{name}:={text}"


class RecorderProcess:
    """The recorder node in a child process.

    Args:
        params: node parameters (``output``, ``storage``, ...).
        log_path: file receiving the child's stdout and stderr.
        env: extra environment (the test's ``ROS_DOMAIN_ID`` is inherited).
        params_file: an optional ``--params-file``.
    """

    def __init__(
        self,
        params: Mapping[str, Any],
        log_path: Path,
        env: Mapping[str, str] | None = None,
        params_file: Path | None = None,
    ) -> None:
        self.log_path = Path(log_path)
        args = [sys.executable, "-m", "finger_sim.bags.recorder_node", "--ros-args"]
        if params_file is not None:
            args += ["--params-file", str(params_file)]
        for name, value in params.items():
            args += ["-p", _ros_arg(name, value)]
        self.args = args
        self.env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", **(env or {})}
        self._proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    def start(self) -> RecorderProcess:
        """Start the child; returns self."""
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        self._proc = subprocess.Popen(self.args, stdout=self._log, stderr=subprocess.STDOUT, env=self.env)
        return self

    @property
    def pid(self) -> int:
        """The child's process id."""
        if self._proc is None:
            raise BagError("recorder not started")
        return self._proc.pid

    def alive(self) -> bool:
        """True while the child runs."""
        return self._proc is not None and self._proc.poll() is None

    def wait(self, timeout: float) -> int | None:
        """Wait up to ``timeout`` s for the child to exit by itself; its exit status, or None."""
        if self._proc is None:
            raise BagError("recorder not started")
        try:
            return int(self._proc.wait(timeout))
        except subprocess.TimeoutExpired:
            return None

    def output(self) -> str:
        """What the child printed so far."""
        return self.log_path.read_text(encoding="utf-8", errors="replace") if self.log_path.exists() else ""

    def stop(self, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        """Send ``sig`` and wait; returns the exit status (SIGKILL after ``timeout`` s). Idempotent."""
        proc = self._proc
        if proc is None:
            return 0
        if proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5.0)
        if self._log is not None:
            self._log.close()
            self._log = None
        return int(proc.returncode)

    def counts(self) -> dict[str, dict[str, int]]:
        """The per-topic counts of the close report (empty before it)."""
        return parse_counts(self.output())

    def wait_for_output(self, pattern: str, timeout: float = 15.0) -> bool:
        """Wait until the child printed ``pattern`` (regex); False at the deadline or if it died."""
        deadline = time.monotonic() + timeout
        rx = re.compile(pattern)
        while time.monotonic() < deadline:
            if rx.search(self.output()):
                return True
            if not self.alive():
                return bool(rx.search(self.output()))
            time.sleep(0.05)
        return False

    def __enter__(self) -> RecorderProcess:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop(signal.SIGKILL if exc_type is not None else signal.SIGINT)
