"""SIGKILL during recording, then ``reindex``: everything flushed is recovered.

Prints the recovered share for both storages (run with ``-s`` to see it).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from rosbags.rosbag2 import Reader

from finger_sim.bags.cli import main as bag_main
from finger_sim.bags.mcap_file import OP_MESSAGE_INDEX, McapCompression
from finger_sim.bags.mcap_recovery import scan_mcap
from finger_sim.bags.reindex import reindex
from finger_sim.bags.writer import StorageId

STORAGES = [StorageId.MCAP, StorageId.SQLITE3]

# Writes ``n`` synthetic messages, prints the written/flushed counts, then SIGKILLs itself.
_KILLED_WRITER = """
import json, os, signal, sys
from pathlib import Path
from finger_sim.bags.synth import STACK_TOPICS, stack_messages
from finger_sim.bags.msgtypes import TypeResolver
from finger_sim.bags.mcap_file import McapCompression
from finger_sim.bags.writer import BagWriter, StorageId, TopicSpec, WriterSettings
path, storage, n = Path(sys.argv[1]), StorageId(sys.argv[2]), int(sys.argv[3])
compression = McapCompression(sys.argv[4])
r = TypeResolver()
settings = WriterSettings(storage=storage, chunk_size=16384, flush_interval=60.0, compression=compression)
bag = BagWriter(path, settings).open()
ids = {t: bag.add_topic(TopicSpec(t, r.resolve(mt), (q,))) for t, (mt, q) in STACK_TOPICS.items()}
for i, s in enumerate(stack_messages(10.0, 1000.0, resolver=r)):
    if i == n:
        break
    bag.write(ids[s.topic], s.t_ns, s.data)
print(json.dumps(bag.counts()), flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def _kill_writer(
    path: Path, storage: StorageId, n: int, compression: McapCompression = McapCompression.NONE
) -> dict[str, list[int]]:
    proc = subprocess.run(
        [sys.executable, "-c", _KILLED_WRITER, str(path), storage.value, str(n), compression.value],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    return dict(json.loads(proc.stdout))


def _read_count(path: Path) -> int:
    with Reader(path) as reader:
        return sum(1 for _ in reader.messages())


@pytest.mark.parametrize(
    ("storage", "compression"),
    [(StorageId.SQLITE3, McapCompression.NONE), *((StorageId.MCAP, c) for c in McapCompression)],
)
def test_reindex_recovers_exactly_what_was_flushed(
    tmp_path: Path, storage: StorageId, compression: McapCompression
) -> None:
    bag = tmp_path / "killed"
    n = 2500
    counts = _kill_writer(bag, storage, n, compression)
    written = sum(w for w, _ in counts.values())
    flushed = sum(f for _, f in counts.values())
    assert written == n and 0 < flushed < n
    assert not (bag / "metadata.yaml").exists()
    report = reindex(bag)
    assert report.messages == flushed
    assert report.topics == {t: f for t, (_, f) in counts.items()}
    assert _read_count(bag) == flushed
    print(
        f"\n[{storage.value}, {compression.value}] synthetic writer SIGKILLed after {n} messages: "
        f"recovered {flushed} "
        f"({100.0 * flushed / n:.1f} %), lost the unflushed last chunk of {n - flushed}"
    )
    again = reindex(bag)  # idempotent
    assert again.messages == flushed and all(f.was_complete for f in again.files)


def test_torn_tail_and_missing_message_index_are_repaired(tmp_path: Path) -> None:
    bag = tmp_path / "torn"
    counts = _kill_writer(bag, StorageId.MCAP, 2000)
    flushed = sum(f for _, f in counts.values())
    mcap = bag / "torn_0.mcap"
    data = mcap.read_bytes()
    scan = scan_mcap(data)
    assert not scan.complete and scan.problem is None and scan.good_end == len(data)
    last = scan.contents.chunks[-1]
    chunk_end = last.offset + last.length
    # Cut into the last chunk's message indexes (a torn write), and add a torn record.
    assert data[chunk_end] == OP_MESSAGE_INDEX
    mcap.write_bytes(data[: chunk_end + 5] + b"\x06\xff\xff")
    report = reindex(bag)
    assert report.files[0].dropped_bytes > 0
    assert report.messages == flushed  # the chunk is complete; only its index was cut
    assert _read_count(bag) == flushed
    # Cut into the middle of the last chunk: that chunk is lost, the others stay.
    counts = _kill_writer(tmp_path / "torn2", StorageId.MCAP, 2000)
    mcap2 = tmp_path / "torn2" / "torn2_0.mcap"
    data = mcap2.read_bytes()
    last = scan_mcap(data).contents.chunks[-1]
    lost = sum(last.counts.values())
    mcap2.write_bytes(data[: last.offset + last.length // 2])
    assert reindex(tmp_path / "torn2").messages == sum(f for _, f in counts.values()) - lost


def test_reindex_cli_reports(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "cli"
    counts = _kill_writer(bag, StorageId.SQLITE3, 1500)
    assert bag_main(["reindex", str(bag), "--dry-run"]) == 0
    assert not (bag / "metadata.yaml").exists()
    assert bag_main(["reindex", str(bag)]) == 0
    out = capsys.readouterr().out
    assert f"{sum(f for _, f in counts.values())} messages in 1 file(s)" in out
    assert bag_main(["info", str(tmp_path / "nothing")]) == 2


def _diag_flushed(msg: Any, into: dict[str, int]) -> None:
    for status in msg.status:
        if status.name.startswith("record: "):
            for kv in status.values:
                if kv.key == "flushed":
                    into["flushed"] = max(into.get("flushed", 0), int(kv.value))


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("storage", STORAGES)
def test_sigkill_of_the_recorder_node_then_reindex(
    tmp_path: Path, storage: StorageId, ros_context: Any, spin_until: Callable[..., bool]
) -> None:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from finger_sim.bags.procs import RecorderProcess

    bag = tmp_path / f"kill_{storage.value}"
    node = rclpy.create_node("crash_pub", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    pub = node.create_publisher(
        JointState, "/joint_states", QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    )
    seen: dict[str, int] = {}
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: _diag_flushed(m, seen), 10)
    params = {
        "output": str(bag),
        "storage": storage.value,
        "topics": ["/joint_states"],
        "discovery_period": 0.2,
        "diagnostics_period": 0.1,
        "flush_interval": 0.25,
    }
    rec = RecorderProcess(params, tmp_path / "rec.log").start()
    sent = 0
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 20.0), rec.output()
        t_end = time.monotonic() + 2.0
        msg = JointState(name=["joint1", "joint2", "joint3", "joint4", "joint5"], position=[0.0] * 5)
        while time.monotonic() < t_end:
            msg.position[0] = float(sent)
            pub.publish(msg)
            sent += 1
            executor.spin_once(timeout_sec=0.002)  # ~400 Hz, and the diagnostics come in
        flushed_before = seen.get("flushed", 0)
        assert flushed_before > 0, seen
    finally:
        rec.stop(signal.SIGKILL)
        node.destroy_node()
    report = reindex(bag)
    recovered = report.topics.get("/joint_states", 0)
    print(
        f"\n[{storage.value}] recorder SIGKILLed after {sent} messages at ~400 Hz: recovered {recovered} "
        f"({100.0 * recovered / sent:.1f} %); flushed per the last diagnostics: {flushed_before}"
    )
    assert flushed_before <= recovered <= sent
    assert _read_count(bag) == report.messages
