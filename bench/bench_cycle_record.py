"""Per-cycle cost of the controller's replay record (``~/cycle_input``).

Run: ``nice -n 19 .venv/bin/python bench/bench_cycle_record.py [--cycles N]`` from the checkout.

Times, in one process with no subscriber and with one subscriber on the same
machine, what the 1 kHz loop pays per update for the record: ``on_update`` (filling
the reused message) and ``publish`` (after the command), against the command's own
publish (``/finger/effort_command``, a 4-element Float64MultiArray) for scale.
Prints the median and the 99th percentile [us].
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
for sub in ("src/finger_control", "src/finger_driver", "src/finger_sim"):
    sys.path.insert(0, str(REPO / sub))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from machine import describe_machine  # noqa: E402


def _pct(xs: list[float], p: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(p * len(s)))]


def main() -> int:
    """Run the benchmark and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=20000)
    args = parser.parse_args()

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    from finger_control.controller_settings import ControllerSettings
    from finger_control.cycle_record_publisher import CycleRecordPublisher

    rclpy.init()
    node = rclpy.create_node("bench_cycle_record")
    record = CycleRecordPublisher(node, {"geometry.l1": 0.05}, ControllerSettings())
    cmd_pub = node.create_publisher(
        Float64MultiArray,
        "/bench/effort_command",
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
    )
    cmd = Float64MultiArray()
    q, qd, w, tau = (0.1, 0.2, 0.3, 0.4), (0.0, 0.01, 0.0, -0.01), (0.1, 3.0), (0.5, -0.2, 0.1, 0.3)
    print(describe_machine(f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}"))
    print(f"command: {' '.join(sys.argv)}")
    for label, subscribed in (("no subscriber", False), ("one subscriber", True)):
        executor = None
        if subscribed:
            sub_node = rclpy.create_node("bench_cycle_record_sub")
            got: list[int] = []
            sub_node.create_subscription(
                Float64MultiArray,
                "/bench_cycle_record/cycle_input",
                lambda m, got=got: got.append(1),
                QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE),
            )
            executor = SingleThreadedExecutor()
            executor.add_node(sub_node)
            deadline = time.monotonic() + 5.0
            while (
                node.count_subscribers("/bench_cycle_record/cycle_input") == 0 and time.monotonic() < deadline
            ):
                executor.spin_once(timeout_sec=0.01)
        fill: list[float] = []
        pub: list[float] = []
        command: list[float] = []
        for i in range(args.cycles):
            t0 = time.perf_counter()
            record.on_update(i * 1e-3, q, qd, w, tau, commanded=True)
            t1 = time.perf_counter()
            cmd.data = list(tau)
            cmd_pub.publish(cmd)
            t2 = time.perf_counter()
            record.publish()
            t3 = time.perf_counter()
            fill.append(t1 - t0)
            command.append(t2 - t1)
            pub.append(t3 - t2)
            if executor is not None and i % 50 == 0:
                executor.spin_once(timeout_sec=0.0)
        for name, xs in (("on_update", fill), ("record publish", pub), ("command publish", command)):
            print(
                f"{label:15s} {name:16s} median {statistics.median(xs) * 1e6:7.2f} us, "
                f"p99 {_pct(xs, 0.99) * 1e6:7.2f} us ({len(xs)} cycles)"
            )
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
