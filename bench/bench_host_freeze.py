"""A whole-machine freeze, emulated: the real-time stack with both processes stopped at once.

Run: ``.venv/bin/python bench/bench_host_freeze.py [--freeze 0.15] [--count 5]
[--threshold 0.02]`` (after ``make install``; ``finger-stack`` claims its own ROS domain and
keeps discovery on localhost).

It runs ``finger-stack --real-time`` (1 kHz, one process for the inner loop) and, from
``--start`` seconds on, every ``--every`` seconds stops the simulator and the control stack
together with ``SIGSTOP`` for ``--freeze`` seconds, then resumes them (``SIGCONT``): what a
hypervisor that holds off the whole guest does. The simulator slips (its plant waits too),
so the finger does not move meanwhile. It prints the run's verdict and the driver's
``host_stalls`` / ``longest_host_stall_ms`` (``/diagnostics`` in the bag).

``--threshold`` sets the driver's ``host_stall_threshold``; 1.0 (its maximum) turns the
credit off for freezes under a second: then a freeze longer than ``feedback_timeout`` (50
ms) latches ``NO_FEEDBACK``.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import describe_machine

REPO = Path(__file__).resolve().parent.parent


def _pids(pattern: str) -> list[int]:
    found = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True, check=False)
    return [int(pid) for pid in found.stdout.split()]


def _stalls(bag: Path) -> tuple[str, str]:
    """The driver's last ``host_stalls`` and ``longest_host_stall_ms`` in the bag."""
    from finger_sim.bags.series import iter_decoded

    stalls, longest = "-", "-"
    for item in iter_decoded(bag, ["/diagnostics"]):
        for status in item[-1].status:
            if status.name.startswith("actuator_driver") and status.name.endswith("cycle"):
                values = {kv.key: kv.value for kv in status.values}
                stalls = values.get("host_stalls", stalls)
                longest = values.get("longest_host_stall_ms", longest)
    return stalls, longest


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--freeze", type=float, default=0.15, help="[s] each freeze (default 0.15)")
    parser.add_argument("--count", type=int, default=5, help="freezes (default 5)")
    parser.add_argument("--start", type=float, default=6.0, help="[s] the first freeze (default 6, pressing)")
    parser.add_argument("--every", type=float, default=2.0, help="[s] between freezes (default 2)")
    parser.add_argument("--duration", type=float, default=18.0, help="[s] the run (default 18)")
    parser.add_argument("--threshold", type=float, default=None, help="[s] host_stall_threshold")
    options = parser.parse_args()
    print(f"machine: {describe_machine()}; load average before: {os.getloadavg()[0]:.2f}")
    print("command: bench/bench_host_freeze.py " + " ".join(sys.argv[1:]))
    out = Path(tempfile.mkdtemp(prefix="bench_host_freeze_")) / "run"
    argv = [str(REPO / ".venv" / "bin" / "finger-stack"), "--real-time", "--duration", str(options.duration),
            "--output", str(out)]
    if options.threshold is not None:
        argv += ["--set", f"actuator_driver:host_stall_threshold={options.threshold}"]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    log = out.parent / "stack.log"
    with log.open("w") as sink:
        stack = subprocess.Popen(argv, stdout=sink, stderr=subprocess.STDOUT, env=env)
        try:
            time.sleep(options.start)
            frozen = 0
            for _ in range(options.count):
                pids = _pids(f"finger_sim.sim_node.*{out}") + _pids(f"finger_driver.control_stack.*{out}")
                if len(pids) != 2:
                    print(f"expected the simulator and the control stack, found {pids}")
                    break
                for pid in pids:
                    os.kill(pid, signal.SIGSTOP)
                time.sleep(options.freeze)
                for pid in pids:
                    os.kill(pid, signal.SIGCONT)
                frozen += 1
                time.sleep(options.every)
            code = stack.wait(timeout=options.duration * 4 + 60)
        finally:
            if stack.poll() is None:
                stack.send_signal(signal.SIGINT)
                stack.wait(timeout=30)
    verdict = next((line for line in log.read_text().splitlines() if line.startswith("finger-stack: ok")
                    or "FAILED" in line), "(no verdict)")
    stalls, longest = _stalls(out / "bag")
    print(f"freezes: {frozen} of {options.freeze * 1e3:.0f} ms, both processes at once")
    print(f"finger-stack exit {code}: {verdict}")
    print(f"driver: host_stalls {stalls}, longest_host_stall_ms {longest}")
    print(f"run kept in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
