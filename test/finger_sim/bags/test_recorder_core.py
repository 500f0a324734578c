"""The recorder core (queue + writer thread) without ROS: nothing is lost silently."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
from rosbags.rosbag2 import Reader

from finger_sim.bags.msgtypes import TypeResolver, make_qos
from finger_sim.bags.recorder import RecorderCore
from finger_sim.bags.synth import stack_messages
from finger_sim.bags.writer import BagWriter, TopicSpec, WriterSettings
from finger_sim.errors import BagError


def _spec(resolver: TypeResolver, name: str = "/joint_states") -> TopicSpec:
    return TopicSpec(
        name, resolver.resolve("sensor_msgs/msg/JointState"), (make_qos(reliable=False, depth=5),)
    )


def _payload() -> bytes:
    return next(s.data for s in stack_messages(0.001) if s.topic == "/joint_states")


def _wait(predicate: object, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(0.005)
    return bool(predicate())  # type: ignore[operator]


def test_counts_received_written_flushed_and_paused(tmp_path: Path) -> None:
    core = RecorderCore(tmp_path / "b", WriterSettings(flush_interval=0.05)).start()
    tid = core.add_topic(_spec(TypeResolver()))
    data = _payload()
    for _ in range(100):
        assert core.offer(tid, data)
    core.pause()
    assert not core.offer(tid, data)
    core.resume()
    assert _wait(lambda: core.counts()[0].flushed == 100)  # the flush interval passes
    (c,) = core.close()
    assert (c.received, c.written, c.flushed, c.dropped, c.paused, c.lost) == (100, 100, 100, 0, 1, 0)
    assert core.close() == [c]  # idempotent
    assert not core.offer(tid, data)  # after close: counted as dropped, never silently
    assert core.counts()[0].dropped == 1
    with Reader(tmp_path / "b") as reader:
        assert reader.message_count == 100


def test_full_queue_drops_and_counts(tmp_path: Path) -> None:
    gate = threading.Event()

    class SlowWriter(BagWriter):
        def write(self, topic_id: int, timestamp_ns: int, data: bytes | memoryview) -> None:
            gate.wait(5.0)
            super().write(topic_id, timestamp_ns, data)

    core = RecorderCore(tmp_path / "q", WriterSettings(), queue_size=10)
    core.writer = SlowWriter(tmp_path / "q", WriterSettings())
    core.start()
    tid = core.add_topic(_spec(TypeResolver()))
    data = _payload()
    results = [core.offer(tid, data) for _ in range(30)]
    gate.set()
    (c,) = core.close()
    assert results.count(False) == c.dropped >= 19
    assert c.received == 30 and c.written == 30 - c.dropped == c.flushed


def test_writer_failure_is_reported(tmp_path: Path) -> None:
    class Broken(BagWriter):
        def write(self, topic_id: int, timestamp_ns: int, data: bytes | memoryview) -> None:
            raise OSError("disk full")

    core = RecorderCore(tmp_path / "e", WriterSettings())
    core.writer = Broken(tmp_path / "e", WriterSettings())
    core.start()
    tid = core.add_topic(_spec(TypeResolver()))
    core.offer(tid, _payload())
    assert _wait(lambda: core.error is not None)
    with pytest.raises(BagError, match="disk full"):
        core.close()
    with pytest.raises(BagError):
        RecorderCore(tmp_path / "z", WriterSettings(), queue_size=0)
