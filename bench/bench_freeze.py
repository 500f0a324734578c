"""How long the guest loses its CPUs, seen from inside: one SCHED_FIFO 99 probe per CPU.

Run: ``.venv/bin/python bench/bench_freeze.py [--duration 60] [--busy]`` (root, for
SCHED_FIFO; after ``make install`` nothing else is needed).

Each probe is a process pinned to one CPU at the highest real-time priority, so nothing
inside this machine can hold it off; it sleeps 0.5 ms in a loop and records every wake-up
more than ``--gap`` late. Such a gap is time the CPU did not run the guest at all (the
hypervisor took it: steal), or kernel work that preempts even FIFO 99. Gaps on every CPU
at the same moment (starts within ``--together`` of each other) are the whole machine
frozen: then every process of the stack stops at once, the simulator as much as the
host, and whichever timer runs first when the machine resumes sees the whole silence.
``--busy`` keeps one core busy with ``python3 -c 'while True: pass'`` meanwhile; ``--hogs N``
runs N such programs (2: both cores busy); ``--duty F`` one more that is busy for the fraction
F of every millisecond and sleeps the rest (a loop that leaves its CPU idle time).

What it showed (2026-12-16, this project's 2-core VM, 15-20 s each): no gap of 90 ms or
more with nothing else running or with one core busy, and a dozen or more of about 100 ms
with both cores busy. The host takes a CPU away for a whole 100 ms when the guest keeps
both busy; a stack that needs most of the two CPUs meets it too.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "bench"))
from machine import describe_machine  # noqa: E402

DUTY = """
import sys, time
busy = float(sys.argv[1]) * 1e-3
while True:
    start = time.perf_counter()
    while time.perf_counter() - start < busy:
        pass
    time.sleep(max(0.0, 1e-3 - busy - 60e-6))
"""

PROBE = """
import os, sys, time
cpu, duration, gap = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
os.sched_setaffinity(0, {cpu})
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(99))
last = time.monotonic()
end = last + duration
while last < end:
    time.sleep(0.0005)
    now = time.monotonic()
    if now - last > gap:
        print(f"{last:.6f} {now - last:.6f}", flush=True)
    last = now
"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="[s] (default 60)")
    parser.add_argument("--gap", type=float, default=0.004,
                        help="[s] a wake-up this late is a gap (default 0.004)")
    parser.add_argument("--together", type=float, default=0.002,
                        help="[s] gaps on all CPUs starting within this are one freeze (default 0.002)")
    parser.add_argument("--busy", action="store_true", help="keep one core busy meanwhile (= --hogs 1)")
    parser.add_argument("--hogs", type=int, default=0, help="busy programs to run meanwhile (default 0)")
    parser.add_argument("--duty", type=float, default=0.0,
                        help="one more program busy this fraction of every 1 ms (default 0: none)")
    parser.add_argument("--long", type=float, default=0.09,
                        help="[s] gaps this long are counted apart (default 0.09: the host's 100 ms)")
    args = parser.parse_args()
    hogs = max(args.hogs, 1 if args.busy else 0)
    cpus = sorted(os.sched_getaffinity(0))
    print(f"machine: {describe_machine()}; load average before: {os.getloadavg()[0]:.2f}")
    print(f"command: {' '.join(sys.argv)}")
    hog_procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(hogs)]
    if args.duty > 0.0:
        hog_procs.append(subprocess.Popen([sys.executable, "-c", DUTY, str(min(args.duty, 1.0))]))
    duty = f", and one busy {100 * args.duty:.0f} % of each ms" if args.duty > 0.0 else ""
    print(f"busy programs meanwhile: {hogs}{duty}")
    try:
        probes = [subprocess.Popen([sys.executable, "-c", PROBE, str(c), str(args.duration), str(args.gap)],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for c in cpus]
        outputs = [p.communicate(timeout=args.duration + 30.0) for p in probes]
    finally:
        for hog in hog_procs:
            hog.kill()
            hog.wait()
    gaps: list[list[tuple[float, float]]] = []
    for cpu, (out, err) in zip(cpus, outputs, strict=True):
        if "Operation not permitted" in err or "PermissionError" in err:
            print(f"cpu{cpu}: SCHED_FIFO refused (run as root): {err.strip().splitlines()[-1]}")
            return 1
        gaps.append([(float(a), float(b)) for a, b in (line.split() for line in out.splitlines())])
    for cpu, found in zip(cpus, gaps, strict=True):
        lost = sum(g for _, g in found)
        worst = max((g for _, g in found), default=0.0)
        long_gaps = sum(1 for _, g in found if g >= args.long)
        print(f"cpu{cpu}: {len(found)} gaps > {args.gap * 1e3:.0f} ms, {lost * 1e3:.0f} ms in all "
              f"({100 * lost / args.duration:.2f} %), longest {worst * 1e3:.1f} ms; "
              f"{long_gaps} of {args.long * 1e3:.0f} ms or more")
    frozen: list[float] = []  # [s] the shortest of the simultaneous gaps, per freeze
    for start, gap in gaps[0]:
        matches = [[g for s, g in found if abs(s - start) <= args.together] for found in gaps[1:]]
        if len(gaps) > 1 and all(matches):
            frozen.append(min([gap, *(min(m) for m in matches)]))
    longest = max(frozen, default=0.0)
    print(f"whole machine frozen (a gap on every CPU at once): {len(frozen)} times in {args.duration:.0f} s, "
          f"longest {longest * 1e3:.1f} ms")
    stamp = time.strftime("%Y-%m-%d %H:%M:%S")
    print(f"({stamp}; gaps above {args.gap * 1e3:.0f} ms only)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
