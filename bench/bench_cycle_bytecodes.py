"""Python bytecodes per ``ComplianceController.update()`` per scheme: a cost the host's speed does not move.

Run: ``.venv/bin/python bench/bench_cycle_bytecodes.py [--cycles 3000]`` from the checkout.

The schemes and replays of ``bench/bench_controller_cycle.py`` (``scheme_rows``); each
replay runs untraced for its first third, then every update under a ``sys.settrace`` hook
with ``f_trace_opcodes`` that counts the opcode events of every Python frame the call
enters (C functions such as ``math.sin`` count as the one call opcode). Prints the mean
per cycle. Deterministic for a given code and replay, so two checkouts compare exactly;
an opcode is not a fixed time (a float multiply and a call differ), so this ranks
changes, and ``bench_controller_cycle.py`` says what they cost.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from types import FrameType
from typing import Any

REPO = Path(__file__).resolve().parent.parent
for sub in ("src/finger_control", "test/finger_control", "bench"):
    sys.path.insert(0, str(REPO / sub))

from controller_harness import shared_params  # type: ignore[import-not-found]  # noqa: E402

from bench_controller_cycle import scheme_rows  # noqa: E402
from finger_control.controller import ComplianceController  # noqa: E402
from finger_control.kinematics import FiveBarGeometry  # noqa: E402
from machine import describe_machine  # noqa: E402

DT = 0.001  # [s] the 1 kHz cycle


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=3000, help="cycles per scheme (default 3000)")
    args = parser.parse_args()
    print(f"machine: {describe_machine()}")
    print(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}")
    geometry = FiveBarGeometry.from_params(shared_params())
    count = [0]

    def local(frame: FrameType, event: str, arg: Any) -> Any:
        if event == "opcode":
            count[0] += 1
        return local

    def tracer(frame: FrameType, event: str, arg: Any) -> Any:
        frame.f_trace_opcodes = True
        frame.f_trace_lines = False
        return local

    for label, settings, replay in scheme_rows(args.cycles):
        ctl = ComplianceController(geometry, settings)
        start = len(replay) // 3
        total = 0
        for i, (pots, rates, wrench) in enumerate(replay):
            if i < start:
                ctl.update(pots, rates, wrench, i * DT)
                continue
            count[0] = 0
            sys.settrace(tracer)
            ctl.update(pots, rates, wrench, i * DT)
            sys.settrace(None)
            total += count[0]
        mean = total / (len(replay) - start)
        print(f"  {label:40s} {settings.stiffness_pose:8s} {mean:7.0f} bytecodes per cycle")
    return 0


if __name__ == "__main__":
    sys.exit(main())
