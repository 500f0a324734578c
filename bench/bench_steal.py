"""How often the hypervisor takes this machine's CPUs away (steal time), and for how long.

Run: ``.venv/bin/python bench/bench_steal.py [--duration 60] [--busy]`` from the checkout.
It samples the per-CPU ``steal`` column of ``/proc/stat`` every 10 ms for ``--duration``
seconds (optionally with one core kept busy by another program, ``--busy``) and prints, per
CPU, the stolen time and the number of 10 ms samples with steal in them.

Why: a real-time 1 kHz loop on a virtual machine loses every cycle of a stolen stretch, however
high its priority inside the guest. The kernel counts steal in ticks (10 ms here), so a
burst reads as one or more whole ticks: the figure bounds how many cycles a real-time run can
lose to the host, not to this project's code.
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

SAMPLE = 0.01
"""[s] sampling period."""


def steal_ticks() -> list[int]:
    """The per-CPU steal counters of /proc/stat [ticks]."""
    out = []
    with open("/proc/stat", encoding="ascii") as stat:
        for line in stat:
            if line.startswith("cpu") and line[3] != " ":
                out.append(int(line.split()[8]))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="[s] sampling time")
    parser.add_argument("--busy", action="store_true", help="keep one core busy meanwhile")
    args = parser.parse_args()
    tick = 1.0 / os.sysconf("SC_CLK_TCK")  # [s] per /proc/stat tick
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.busy else None
    try:
        previous = steal_ticks()
        stolen = [0] * len(previous)
        samples = [0] * len(previous)
        start = time.monotonic()
        while time.monotonic() - start < args.duration:
            time.sleep(SAMPLE)
            now = steal_ticks()
            for cpu, (a, b) in enumerate(zip(previous, now, strict=True)):
                stolen[cpu] += b - a
                samples[cpu] += b > a
            previous = now
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    print(describe_machine())
    print(f"command: bench/bench_steal.py --duration {args.duration:g}" + (" --busy" if args.busy else ""))
    for cpu, (s, n) in enumerate(zip(stolen, samples, strict=True)):
        share = s * tick / args.duration
        print(f"cpu{cpu}: stolen {s * tick * 1e3:.0f} ms in {args.duration:.0f} s ({share:.2%}), "
              f"in {n} of the {SAMPLE * 1e3:.0f} ms samples ({n / args.duration:.2f} a second); "
              f"a 1 kHz loop on it loses about {s * tick * 1e3:.0f} cycles to the host")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
