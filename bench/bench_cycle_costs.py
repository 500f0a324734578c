"""Where a real-time cycle of the whole stack goes: CPU per process, time per method, bag completeness.

Run: ``.venv/bin/python bench/bench_cycle_costs.py [--duration 22] [--rate 1000] [--from 10 --window 8]``
(after ``make install``; ROS traffic on loopback only, ``finger-stack`` claims its own domain).

Runs ``finger-stack --real-time`` for ``--duration`` seconds with both watchdogs at 150 ms
(``sim:can.watchdog_timeout``, ``actuator_driver:feedback_timeout``: at the defaults a run
on this machine faults within seconds, README *Measured*), and meanwhile:

1. **CPU per process**: user + system time of each process (``/proc/PID/stat``) over
   ``--window`` seconds starting ``--from`` seconds after the start (the pressing phase),
   as a share of one core.
2. **Time per method**: a ``sitecustomize`` module put on the children's ``PYTHONPATH``
   wraps the methods of :data:`TIMED` with ``time.perf_counter`` as the process starts its
   threads (each once its module is imported), and writes count, mean, p50 and p99 of each
   at exit. The wrapper itself costs about a microsecond per call; methods that the nodes
   hold as bound methods from before (the frame handlers) are not seen.
3. **Bag completeness**: ``/joint_states`` samples in the bag against the span of their
   stamps (the bridge's sample time: one per cycle).

The machine, its load average, the command and the run's verdict are printed with the figures.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import describe_machine

REPO = Path(__file__).resolve().parent.parent
TIMING_ENV = "BENCH_CYCLE_TIMING"

TIMED = (
    "finger_driver.actuator_core:ActuatorDriverCore:answer",
    "finger_control.compliance_controller_node:InCycleLaw:on_cycle",
    "finger_control.controller:ComplianceController:update",
    "finger_driver.actuator_driver_node:ActuatorDriverNode:_send",
    "finger_driver.actuator_driver_node:ActuatorDriverNode:_publish_joints",
    "finger_control.compliance_controller_node:InCycleLaw:publish",
    "finger_sim.plant:FingerPlant:step",
    "finger_sim.bridge:Bridge:tick",
    "finger_sim.plant:FingerPlant:ft_sample",
    "finger_sim.plant:FingerPlant:pot_counts",
    "finger_sim.sim_runner:SimBridgeRunner:_send",
    "finger_sim.sim_runner:SimBridgeRunner:_handle",
    "finger_sim.can_hub:CanHub:_serve",
)
"""``module:class:method`` timed in whichever process imports the module."""

SITECUSTOMIZE = textwrap.dedent(
    """
    import atexit, importlib, os, sys, threading, time

    OUT = os.environ.get("{env}")
    if OUT:
        timings = {{}}

        def _wrap(spec):
            module, cls_name, name = spec.split(":")
            cls = getattr(importlib.import_module(module), cls_name)
            original = getattr(cls, name)
            calls = timings.setdefault(spec, [])
            clock = time.perf_counter

            def timed(*args, **kwargs):
                start = clock()
                try:
                    return original(*args, **kwargs)
                finally:
                    calls.append(clock() - start)

            setattr(cls, name, timed)

        _start = threading.Thread.start
        _pending = list({timed!r})

        def start(self, *args, **kwargs):
            # Each thread start wraps what is imported by then (the loop's threads start
            # once their nodes and plant exist).
            for spec in [s for s in _pending if s.split(":")[0] in sys.modules]:
                _pending.remove(spec)
                _wrap(spec)
            return _start(self, *args, **kwargs)

        threading.Thread.start = start

        def _dump():
            with open(os.path.join(OUT, f"timing_{{os.getpid()}}.txt"), "w") as out:
                for spec, calls in timings.items():
                    if calls:
                        calls.sort()
                        n = len(calls)
                        mean, p50, p99 = sum(calls) / n, calls[n // 2], calls[int(0.99 * n)]
                        out.write(f"{{spec}} {{n}} {{mean}} {{p50}} {{p99}}\\n")

        atexit.register(_dump)
    """
)

PROCESSES = {
    "finger-stack": "finger-stack --real-time",
    "simulator": "finger_sim.sim_node",
    "control stack": "finger_driver.control_stack",
    "recorder": "finger_sim.bags.recorder_node",
}
"""Process label -> a piece of its command line."""


def _pids() -> dict[str, int]:
    found: dict[str, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        for label, piece in PROCESSES.items():
            if piece in cmdline and int(entry.name) != os.getpid() and label not in found:
                found[label] = int(entry.name)
    return found


def _cpu(pid: int) -> float | None:
    """User + system CPU [s] of a live process."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _joint_state_completeness(bag: Path) -> str:
    from finger_sim.bags.series import iter_decoded

    stamps = [
        item.msg.header.stamp.sec + 1e-9 * item.msg.header.stamp.nanosec
        for item in iter_decoded(bag, ["/joint_states"])
    ]
    if len(stamps) < 2:
        return "fewer than two /joint_states samples in the bag"
    return f"/joint_states: {len(stamps)} samples over {stamps[-1] - stamps[0]:.3f} s of sample time"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=22.0, help="[s] finger-stack --duration")
    parser.add_argument("--rate", type=float, default=1000.0, help="[Hz] CAN cycle rate")
    parser.add_argument("--from", dest="start", type=float, default=10.0, help="[s] CPU window start")
    parser.add_argument("--window", type=float, default=8.0, help="[s] CPU window length")
    args = parser.parse_args()
    print(f"machine: {describe_machine()}; load average before: {os.getloadavg()[0]:.2f}")
    print(f"command: {' '.join(sys.argv)}")
    with tempfile.TemporaryDirectory(prefix="bench_cycle_costs_") as tmp:
        work = Path(tmp)
        (work / "site").mkdir()
        (work / "site" / "sitecustomize.py").write_text(SITECUSTOMIZE.format(env=TIMING_ENV, timed=TIMED))
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(work / "site"), env.get("PYTHONPATH", "")) if p)
        env[TIMING_ENV] = str(work)
        run = work / "run"
        command = [
            str(Path(sys.executable).with_name("finger-stack")),
            "--real-time", "--duration", f"{args.duration:g}", "--cycle-rate", f"{args.rate:g}",
            "--output", str(run),
            "--set", "sim:can.watchdog_timeout=0.15", "--set", "actuator_driver:feedback_timeout=0.15",
        ]  # fmt: skip
        started = time.monotonic()
        stack = subprocess.Popen(
            command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        time.sleep(max(0.0, started + args.start - time.monotonic()))
        pids = _pids()
        before = {label: _cpu(pid) for label, pid in pids.items()}
        time.sleep(args.window)
        after = {label: _cpu(pid) for label, pid in pids.items()}
        output, _ = stack.communicate(timeout=args.duration + 120.0)
        ends = ("finger-stack: ok", "finger-stack: FAILED")
        verdict = [line for line in output.splitlines() if line.startswith(ends)]
        print(f"run: exit {stack.returncode}; {verdict[-1] if verdict else 'no verdict line'}")
        print(f"CPU over {args.window:g} s from {args.start:g} s (share of one core):")
        for label in PROCESSES:
            b, a = before.get(label), after.get(label)
            shown = "not found" if b is None or a is None else f"{100 * (a - b) / args.window:5.1f} %"
            print(f"  {label:14s} {shown}")
        print("time per call (perf_counter around the method; us):")
        print(f"  {'method':40s} {'calls':>7s} {'mean':>7s} {'p50':>7s} {'p99':>7s}")
        for path in sorted(work.glob("timing_*.txt")):
            for line in path.read_text().splitlines():
                spec, n, *seconds = line.split()
                name = ".".join(spec.split(":")[1:])
                us = " ".join(f"{float(v) * 1e6:7.1f}" for v in seconds)
                print(f"  {name:40s} {int(n):7d} {us}")
        bag = run / "bag"
        print(_joint_state_completeness(bag) if bag.is_dir() else "no bag")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
