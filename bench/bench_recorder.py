"""Does the recorder keep up with the stack's topics at 1 kHz, with zero loss?

Run: .venv/bin/python bench/bench_recorder.py [--duration 60] [--rate 1000] [--storage mcap]
     [--compression none|zstd|lz4] [--sigkill]   (the issue's figure: --duration 600)

A publisher in this process emulates the running stack: the nine 1 kHz topics
(joint states, commands, wrench, controller tip/force/stiffness, simulator ground truth;
CDR bytes from finger_sim.bags.synth, published serialized with the stack's QoS:
sensor-data for the state, reliable depth 10 for the command) at ``--rate`` Hz each.
The recorder runs as its own process (``python -m finger_sim.bags.recorder_node``) with its
defaults (MCAP through the official mcap Writer, 256 KiB chunks, 0.5 s flush) but for
``--storage`` and ``--compression``. At the end the publisher waits for the
recorder's /diagnostics to report every message received (or 10 s), stops it with SIGINT
and reads its close report. Printed: messages sent and received, written and dropped
per topic, messages/s, the recorder's CPU use (share of one core, from /proc), the
publisher's, the bag size, the machine and the load average.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
SRC = [str(REPO / "src" / pkg) for pkg in ("finger_control", "finger_driver", "finger_sim")]
for _p in reversed(SRC):
    sys.path.insert(0, _p)
os.environ["PYTHONPATH"] = os.pathsep.join([*SRC, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))

from finger_sim.bags.procs import RecorderProcess  # noqa: E402
from finger_sim.bags.synth import STACK_TOPICS, stack_messages  # noqa: E402
from machine import describe_machine  # noqa: E402


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process [s] (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _diag(msg: Any, into: dict[str, dict[str, int]]) -> None:
    for status in msg.status:
        if status.name.startswith("record: "):
            for kv in status.values:
                if kv.key.startswith("/"):
                    into[kv.key] = {k: int(v) for k, v in (p.split("=") for p in kv.value.split())}


def run(
    duration: float, rate: float, storage: str, out: Path, *, sigkill: bool = False, compression: str = "none"
) -> int:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    from finger_sim.bags.ros import message_class

    rclpy.init()
    node = rclpy.create_node("bench_stack")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    pubs = {}
    for topic, (msgtype, qos) in STACK_TOPICS.items():
        profile = (
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
            if qos.reliability.name == "RELIABLE"
            else qos_profile_sensor_data
        )
        pubs[topic] = node.create_publisher(message_class(msgtype), topic, profile)
    seen: dict[str, dict[str, int]] = {}
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: _diag(m, seen), 10)
    cycle = [(pubs[s.topic], s.data) for s in stack_messages(0.001, 1000.0)]  # one cycle: 9 messages
    bag = out / "bench_bag"
    rec = RecorderProcess(
        {"output": str(bag), "storage": storage, "compression": compression, "discovery_period": 0.2},
        out / "recorder.log",
    )
    rec.start()
    sent = dict.fromkeys(pubs, 0)
    try:
        deadline = time.monotonic() + 30.0
        while not all(p.get_subscription_count() for p in pubs.values()):
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                print("recorder did not subscribe:\n" + rec.output())
                return 2
        cpu0, pub0, t0 = _cpu_seconds(rec.pid), time.process_time(), time.monotonic()
        period = 1.0 / rate
        n_cycles = round(duration * rate)
        late = 0
        for i in range(n_cycles):
            for pub, data in cycle:
                pub.publish(data)
            executor.spin_once(timeout_sec=0.0)
            wake = t0 + (i + 1) * period
            slack = wake - time.monotonic()
            if slack > 0:
                time.sleep(slack)
            else:
                late += 1
        t_pub = time.monotonic() - t0
        for topic in sent:
            sent[topic] = n_cycles
        cpu_pub = time.process_time() - pub0
        if sigkill:
            label = storage if compression == "none" else f"{storage} ({compression})"
            return _killed(rec, bag, sent, seen, t_pub=t_pub, storage=label, rate=rate, duration=duration)
        wait_until = time.monotonic() + 10.0
        while time.monotonic() < wait_until:
            executor.spin_once(timeout_sec=0.05)
            if all(seen.get(t, {}).get("received", -1) >= n for t, n in sent.items()):
                break
        t_all = time.monotonic() - t0
        cpu_rec = _cpu_seconds(rec.pid) - cpu0
    finally:
        status = rec.stop(signal.SIGINT, timeout=60.0)
        node.destroy_node()
        rclpy.try_shutdown()
    counts = rec.counts()
    total_sent = sum(sent.values())
    total_rec = sum(c["received"] for t, c in counts.items() if t in sent)
    total_written = sum(c["written"] for t, c in counts.items() if t in sent)
    total_dropped = sum(c["dropped"] for t, c in counts.items() if t in sent)
    size = sum(f.stat().st_size for f in bag.iterdir()) if bag.exists() else 0
    load = os.getloadavg()
    print(f"machine: {describe_machine(platform.system())}; load average {load[0]:.2f} {load[1]:.2f}")
    print(f"command: {' '.join(sys.argv)}")
    print(
        f"storage {storage} (compression {compression}), {len(sent)} topics at {rate:g} Hz "
        f"for {duration:g} s (publisher took {t_pub:.2f} s, {late} late cycles); "
        f"recorder exit status {status}"
    )
    print(f"{'topic':34} {'sent':>9} {'received':>9} {'written':>9} {'dropped':>8}")
    for topic in sent:
        c = counts.get(topic, {})
        print(
            f"{topic:34} {sent[topic]:>9} {c.get('received', 0):>9} {c.get('written', 0):>9} "
            f"{c.get('dropped', 0):>8}"
        )
    lost = total_sent - total_written
    print(
        f"total: sent {total_sent}, received {total_rec}, written {total_written}, queue-dropped "
        f"{total_dropped}, lost {lost} ({100.0 * lost / max(total_sent, 1):.3f} %)"
    )
    print(
        f"throughput: {total_written / t_pub:.0f} msgs/s recorded ({total_sent / t_pub:.0f} msgs/s offered)"
    )
    print(
        f"recorder CPU: {cpu_rec:.2f} s over {t_all:.2f} s = {100.0 * cpu_rec / t_all:.1f} % of one core; "
        f"publisher CPU {100.0 * cpu_pub / t_pub:.1f} %"
    )
    print(f"bag: {size / 1e6:.1f} MB ({size / 1e6 / t_pub:.2f} MB/s) in {bag}")
    return 0 if lost == 0 and status == 0 else 1


def _killed(
    rec: RecorderProcess,
    bag: Path,
    sent: dict[str, int],
    seen: dict[str, dict[str, int]],
    *,
    t_pub: float,
    storage: str,
    rate: float,
    duration: float,
) -> int:
    """SIGKILL the recorder right after the last message, reindex, report what survived."""
    from finger_sim.bags.reindex import reindex

    rec.stop(signal.SIGKILL)
    t_kill = time.monotonic()
    report = reindex(bag)
    t_reindex = time.monotonic() - t_kill
    total = sum(sent.values())
    kept = sum(n for t, n in report.topics.items() if t in sent)
    per_s = total / t_pub
    load = os.getloadavg()
    print(f"machine: {describe_machine(platform.system())}; load average {load[0]:.2f} {load[1]:.2f}")
    print(f"command: {' '.join(sys.argv)}")
    print(
        f"storage {storage}, {len(sent)} topics at {rate:g} Hz for {duration:g} s, recorder SIGKILLed "
        f"right after the last message; reindex took {t_reindex:.2f} s"
    )
    received = sum(c.get("received", 0) for t, c in seen.items() if t in sent)
    flushed = sum(c.get("flushed", 0) for t, c in seen.items() if t in sent)
    print(
        f"last /diagnostics before the kill: received {received}, flushed {flushed} "
        f"(the recorder was {total - received} messages behind the publisher)"
    )
    print(
        f"recovered {kept} of {total} messages ({100.0 * kept / total:.2f} %); lost {total - kept} "
        f"= the last {1e3 * (total - kept) / per_s:.0f} ms of the run"
    )
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="recording length [s] (issue: 600)")
    parser.add_argument("--rate", type=float, default=1000.0, help="rate of each topic [Hz]")
    parser.add_argument("--storage", default="mcap", choices=["mcap", "sqlite3"])
    parser.add_argument("--compression", default="none", choices=["none", "zstd", "lz4"], help="MCAP only")
    parser.add_argument(
        "--sigkill", action="store_true", help="SIGKILL the recorder at the end, then reindex"
    )
    parser.add_argument("--out", type=Path, help="folder for the bag (default: a temporary one, removed)")
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_recorder_"))
    out.mkdir(parents=True, exist_ok=True)
    try:
        return run(
            args.duration, args.rate, args.storage, out, sigkill=args.sigkill, compression=args.compression
        )
    finally:
        if args.out is None:
            shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
