"""What one executor wake-up of the one-process control stack costs: single-threaded vs events.

Run: ``.venv/bin/python bench/bench_executor_wake.py [--seconds 10]`` (after ``make install``;
ROS traffic on loopback only, its own ``ROS_DOMAIN_ID``).

Builds the control stack's three nodes (``finger_driver.control_stack.build_nodes``, the
driver unconfigured: no bus) from ``config/``, once on rclpy's ``SingleThreadedExecutor`` and
once on the ``EventsExecutor`` (``control_stack.make_executor``), and spins each with
``spin_once`` for ``--seconds``. Every ``spin_once`` that ran a callback (the controller's
10 Hz idle timer, the nodes' 1 Hz diagnostics) is timed with ``time.thread_time``: the
interpreter time one wake-up takes from the driver's receive thread. Prints the wake-ups
per second and their CPU p50 / p90 / max [ms], with the machine and the command.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import describe_machine

REPO = Path(__file__).resolve().parents[1]
CONFIG = ("finger.yaml", "hardware.yaml", "driver.yaml", "controller.yaml")


def measure(kind: str, seconds: float) -> list[float]:
    """CPU [s] of each ``spin_once`` that was not a bare timeout, on executor ``kind``."""
    import rclpy
    import rclpy.executors

    from finger_driver.control_stack import build_nodes, make_executor

    args = ["bench", "--ros-args"]
    for name in CONFIG:
        args += ["--params-file", str(REPO / "config" / name)]
    context = rclpy.context.Context()
    rclpy.init(args=args, context=context)
    executor = (
        rclpy.executors.SingleThreadedExecutor(context=context)
        if kind == "single"
        else make_executor(context=context)
    )
    nodes = build_nodes(context=context)
    for node in nodes:
        executor.add_node(node)
    wakes: list[float] = []
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            wall, cpu = time.monotonic(), time.thread_time()
            executor.spin_once(timeout_sec=0.5)
            if time.monotonic() - wall < 0.45:  # woke for something, not the timeout
                wakes.append(time.thread_time() - cpu)
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    return wakes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", "97")
    import numpy as np

    print(f"machine: {describe_machine()}; load average before: {os.getloadavg()[0]:.2f}")
    print(f"command: {' '.join(sys.argv)}")
    print(f"{'executor':8s} {'wakes/s':>8s} {'cpu p50 ms':>11s} {'p90 ms':>8s} {'max ms':>8s}")
    for kind in ("single", "events"):
        wakes = np.array(measure(kind, args.seconds)) * 1e3
        if not wakes.size:
            print(f"{kind:8s} no wake-up")
            continue
        p50, p90 = np.percentile(wakes, [50, 90])
        print(f"{kind:8s} {wakes.size / args.seconds:8.1f} {p50:11.3f} {p90:8.3f} {wakes.max():8.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
