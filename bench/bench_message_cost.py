"""What one ROS message costs the stack's processes at 1 kHz: the publisher's and the subscriber's CPU.

Run: ``.venv/bin/python bench/bench_message_cost.py [--count 3000]`` (after ``make install``;
ROS traffic on loopback only, its own ``ROS_DOMAIN_ID``).

The 1 kHz stack sends about 4.4 messages a millisecond to the recorder (``/joint_states``,
``/finger/effort_command`` and ``~/cycle_input`` at 1 kHz, the F/T at 500 Hz, the ground
truth at 200 Hz, three controller topics at 100 Hz), so what one message costs bounds how
far below a whole core a Python stack can go here. Two measurements:

1. **Publisher.** ``publish()`` of a ``sensor_msgs/JointState`` (5 joints, sensor-data QoS,
   as the driver's) and of a ``std_msgs/Float64MultiArray`` of 30 values (reliable, depth
   10, as the command): p50 and p99 of the call [us] and the publishing process's CPU per
   message [us] (``time.process_time``; one message every 1 ms, the sleep between them
   included: the first row, a message made but not published, is that loop's own cost),
   with no subscriber and with one subscriber in another process (raw, as the recorder's);
   the ``serialized`` rows publish what the driver does, the bytes of a
   ``finger_control.cdr_wire`` template (filling it counted in the CPU, not in the call).
2. **Subscriber.** The subscribing process's CPU per message [us] (``/proc/PID/stat``
   over the run) with rclpy's ``SingleThreadedExecutor`` turn per message (``spin_once``),
   and with the recorder's way: the callback also takes what else is waiting, and the
   loop sleeps ``--pause`` after each turn (``turn_pause``, default 3 ms).

The machine, its load average and the command line are printed with the figures.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import describe_machine

TOPIC_STATE = "/bench_message_cost/state"
TOPIC_COMMAND = "/bench_message_cost/command"

SUBSCRIBER = textwrap.dedent(
    """
    import sys, time
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    pause = float(sys.argv[1])
    rclpy.init()
    node = rclpy.create_node("bench_message_cost_sub")
    subs = []
    got = [0]

    def drain(first):
        got[0] += 1
        if pause <= 0.0:
            return
        for sub in subs:
            while True:
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, True)
                if taken is None:
                    break
                got[0] += 1

    deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
    subs.append(node.create_subscription(JointState, "{state}", drain, deep, raw=True))
    subs.append(node.create_subscription(
        Float64MultiArray, "{command}", drain,
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE), raw=True))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print("ready", flush=True)
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
            if pause > 0.0:
                time.sleep(pause)
    except BaseException:
        pass
    finally:
        print(got[0], flush=True)
    """
)


def _cpu_seconds(pid: int) -> float:
    """User + system CPU [s] of a live process (``/proc/PID/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _publish_run(publisher: object, make: object, count: int, period: float) -> tuple[float, float, float]:
    """(p50, p99 of ``publish()`` [us], process CPU per message [us])."""
    times: list[float] = []
    cpu0 = time.process_time()
    next_at = time.perf_counter()
    for _ in range(count):
        msg = make()  # type: ignore[operator]
        start = time.perf_counter()
        publisher.publish(msg)  # type: ignore[attr-defined]
        times.append(time.perf_counter() - start)
        next_at += period
        rest = next_at - time.perf_counter()
        if rest > 0.0:
            time.sleep(rest)
    cpu = (time.process_time() - cpu0) / count
    times.sort()
    return times[len(times) // 2] * 1e6, times[int(0.99 * len(times))] * 1e6, cpu * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=3000, help="messages per case (default 3000)")
    parser.add_argument("--pause", type=float, default=0.003, help="[s] the batching subscriber's pause")
    args = parser.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from finger_control.cdr_wire import JointStateWire, stamp_parts

    print(f"machine: {describe_machine()}; load average before: {os.getloadavg()[0]:.2f}")
    print(f"command: {' '.join(sys.argv)}")
    rclpy.init()
    node = rclpy.create_node("bench_message_cost")
    state_pub = node.create_publisher(JointState, TOPIC_STATE, qos_profile_sensor_data)
    command_pub = node.create_publisher(
        Float64MultiArray, TOPIC_COMMAND, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    )
    names = [f"joint{i}" for i in range(1, 6)]

    def state() -> JointState:
        msg = JointState()
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.name = list(names)
        msg.position = [0.1] * 5
        msg.velocity = [0.2] * 5
        msg.effort = [0.3] * 5
        return msg

    wire = JointStateWire(names)

    def state_serialized() -> bytes:
        # What the driver publishes: the message serialized into a fixed template.
        sec, nanosec = stamp_parts(node.get_clock().now().nanoseconds)
        return wire.encode(sec, nanosec, [0.1] * 5, [0.2] * 5, [0.3] * 5)

    def command() -> Float64MultiArray:
        msg = Float64MultiArray()
        msg.data = [0.1] * 30
        return msg

    period = 0.001
    print(f"publisher: one message every {period * 1e3:.0f} ms, {args.count} per case")
    print("  case                              publish p50 / p99 [us]   process CPU per message [us]")

    class _Nothing:
        def publish(self, msg: object) -> None:
            pass

    for label, pub, make in (
        ("JointState made, not published", _Nothing(), state),
        ("JointState, no subscriber", state_pub, state),
        ("JointState serialized, no subscriber", state_pub, state_serialized),
        ("Float64MultiArray, no subscriber", command_pub, command),
    ):
        p50, p99, cpu = _publish_run(pub, make, args.count, period)
        print(f"  {label:38s} {p50:7.1f} / {p99:7.1f}           {cpu:7.1f}")
    results = {}
    for pause in (0.0, args.pause):
        sub = subprocess.Popen(
            [sys.executable, "-c", SUBSCRIBER.format(state=TOPIC_STATE, command=TOPIC_COMMAND), str(pause)],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert sub.stdout is not None
        sub.stdout.readline()  # "ready"
        deadline = time.monotonic() + 15.0
        while (state_pub.get_subscription_count() == 0 or command_pub.get_subscription_count() == 0) and (
            time.monotonic() < deadline
        ):
            time.sleep(0.05)
        time.sleep(1.0)
        sub_cpu0 = _cpu_seconds(sub.pid)
        rows = []
        for label, pub, make in (
            ("JointState, 1 subscriber", state_pub, state),
            ("JointState serialized, 1 subscriber", state_pub, state_serialized),
            ("Float64MultiArray, 1 subscriber", command_pub, command),
        ):
            rows.append((label, *_publish_run(pub, make, args.count, period)))
        time.sleep(0.2)
        sub_cpu = _cpu_seconds(sub.pid) - sub_cpu0
        sub.send_signal(2)
        out, _ = sub.communicate(timeout=10.0)
        received = int(out.strip().splitlines()[-1]) if out.strip() else 0
        results[pause] = (rows, sub_cpu, received)
        if pause == 0.0:
            for label, p50, p99, cpu in rows:
                print(f"  {label:38s} {p50:7.1f} / {p99:7.1f}           {cpu:7.1f}")
    print("subscriber (another process, raw):")
    for pause, (_, sub_cpu, received) in results.items():
        how = (
            "one executor turn per message"
            if pause == 0.0
            else (f"drain + {pause * 1e3:.0f} ms pause after each turn")
        )
        per = sub_cpu / max(received, 1) * 1e6
        print(f"  {how:44s} received {received:5d} of {3 * args.count}, CPU {per:6.1f} us per message")
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
