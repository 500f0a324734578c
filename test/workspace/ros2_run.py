"""What ``ros2 run`` does, for the packaging tests, and a node run that waits for a condition.

``ros2 run <pkg> <exe>`` (ros2cli's ros2pkg.api.get_executable_paths) finds the
package prefix through the ament index, i.e. ``AMENT_PREFIX_PATH`` alone, lists
the executable files under ``<prefix>/lib/<pkg>/`` and executes the one named,
with no interpreter of its own: the file's first line decides which Python runs.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

# Run as `python -c ROS2_RUN_CODE <command> ...` in the environment to inspect:
#   executables <pkg>...     JSON {pkg: {"prefix": ..., "executables": [names]}}
#   resolve <pkg> <exe>      the path `ros2 run <pkg> <exe>` would execute
#   share <pkg>              the package's share directory
ROS2_RUN_CODE = """
import json, os, sys
from ament_index_python.packages import get_package_prefix, get_package_share_directory

def executables(pkg):
    base = os.path.join(get_package_prefix(pkg), 'lib', pkg)
    found = []
    for dirpath, dirnames, filenames in os.walk(base):
        dirnames[:] = [d for d in dirnames if not d.startswith('.')]
        found += [os.path.join(dirpath, f) for f in filenames if os.access(os.path.join(dirpath, f), os.X_OK)]
    return sorted(found)

command, names = sys.argv[1], sys.argv[2:]
if command == 'executables':
    print(json.dumps({p: {'prefix': get_package_prefix(p),
                          'executables': [os.path.basename(e) for e in executables(p)]} for p in names}))
elif command == 'resolve':
    pkg, exe = names
    (path,) = [e for e in executables(pkg) if os.path.basename(e) == exe]
    print(path)
elif command == 'share':
    print(get_package_share_directory(names[0]))
else:
    raise SystemExit('unknown command ' + command)
"""

# Not the venv: a Python without this project's packages comes first (checked by the tests).
FOREIGN_PATH = "/usr/bin:/bin"


def clean_env(**extra: str) -> dict[str, str]:
    """A fresh process environment: PATH without any venv, no PYTHONPATH, no
    AMENT_PREFIX_PATH, this test session's ROS domain and discovery on localhost."""
    env = {
        "PATH": FOREIGN_PATH,
        "HOME": os.environ.get("HOME", "/tmp"),
        "LANG": "C.UTF-8",
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_DOMAIN_ID": os.environ["ROS_DOMAIN_ID"],
    }
    env.update(extra)
    return env


class NodeRun(NamedTuple):
    """Outcome of :func:`run_until_ready_then_interrupt`."""

    ready: bool  # the ready text appeared before the deadline
    returncode: int
    output: str  # stdout and stderr, interleaved


def run_until_ready_then_interrupt(
    cmd: Sequence[str],
    env: Mapping[str, str],
    ready_text: str,
    timeout: float = 90.0,
    cwd: Path | None = None,
) -> NodeRun:
    """Start ``cmd``, wait (up to ``timeout`` [s]) for a line containing ``ready_text``,
    then send SIGINT and wait for the exit. A process that never gets ready is
    interrupted at the deadline (and killed if it then does not exit)."""
    proc = subprocess.Popen(
        list(cmd), env=dict(env), cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True, start_new_session=True,
    )
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    output: list[str] = []
    ready = False
    deadline = time.monotonic() + timeout
    while not ready:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        try:
            line = lines.get(timeout=remaining)
        except queue.Empty:
            break
        if line is None:  # exited before getting ready
            break
        output.append(line)
        ready = ready_text in line
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        returncode = proc.wait(timeout=30.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        returncode = proc.wait()
    reader.join(timeout=10.0)
    while not lines.empty():
        line = lines.get()
        if line is not None:
            output.append(line)
    return NodeRun(ready, returncode, "".join(output))
