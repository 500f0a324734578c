"""Does rclpy's ``publish()`` let other Python threads run? How much of a publish another thread gets.

Run: ``.venv/bin/python bench/bench_publish_gil.py [--size 30000000] [--count 5]`` (after
``make install``; ROS traffic on loopback only, its own ``ROS_DOMAIN_ID``).

A thread counts in a tight loop while the main thread publishes large ``UInt8MultiArray``
messages (one subscriber in the same process, best effort). Its count during each publish,
divided by its rate when nothing is published, is the time it ran inside that publish.
Near 0: ``publish()`` holds the GIL the whole time, so a middleware write that blocks stops
every thread of the process (the driver's receive thread and the simulator's loop among them).
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import describe_machine


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=30_000_000, help="[bytes] per message (default 30 MB)")
    parser.add_argument("--count", type=int, default=5, help="publishes (default 5)")
    args = parser.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", "89")
    sys.setswitchinterval(0.0002)  # as the stack's processes
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import UInt8MultiArray

    print(f"machine: {describe_machine()}; load average before: {os.getloadavg()[0]:.2f}")
    print(f"command: {' '.join(sys.argv)}")
    rclpy.init()
    node = rclpy.create_node("bench_publish_gil")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    pub = node.create_publisher(UInt8MultiArray, "bench_publish_gil", qos)
    sub = node.create_subscription(UInt8MultiArray, "bench_publish_gil", lambda _: None, qos)
    msg = UInt8MultiArray()
    msg.data = bytes(args.size)
    stop = threading.Event()
    count = [0]

    def spin() -> None:
        while not stop.is_set():
            count[0] += 1

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        time.sleep(0.5)
        start, c0 = time.perf_counter(), count[0]
        time.sleep(0.1)
        rate = (count[0] - c0) / (time.perf_counter() - start)  # [counts/s] with nothing published
        for _ in range(args.count):
            c0, start = count[0], time.perf_counter()
            pub.publish(msg)
            spent, ran = time.perf_counter() - start, (count[0] - c0) / rate
            print(f"publish of {args.size / 1e6:.0f} MB: {spent * 1e3:6.1f} ms; "
                  f"the other thread ran {ran * 1e3:5.1f} ms of it ({100 * ran / spent:4.1f} %)")
    finally:
        stop.set()
        thread.join(1.0)
        node.destroy_subscription(sub)
        node.destroy_node()
        rclpy.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
