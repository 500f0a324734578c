"""The recorder node with real rclpy nodes: counts equal, late topics, SIGINT/SIGTERM, pause."""

from __future__ import annotations

import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from finger_sim.bags.procs import RecorderProcess

pytestmark = [pytest.mark.ros]

rclpy = pytest.importorskip("rclpy")
from geometry_msgs.msg import PointStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from finger_sim.bags.recorder_node import RecorderNode  # noqa: E402

RELIABLE = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)


def _bag_counts(path: Path) -> dict[str, int]:
    with Reader(path) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


def _publish(executor: Any, pub: Any, n: int, start: int = 0) -> None:
    """Publish ``n`` joint states at ~300 Hz (one spin of at most 3.3 ms between them)."""
    msg = JointState(name=["joint1"], position=[0.0])
    for i in range(n):
        msg.position[0] = float(start + i)
        pub.publish(msg)
        executor.spin_once(timeout_sec=1.0 / 300.0)


def _received(counts: dict[str, dict[str, int]], topic: str) -> int:
    return counts.get(topic, {}).get("received", -1)


def _diag(msg: Any, into: dict[str, dict[str, int]]) -> None:
    for status in msg.status:
        if status.name.startswith("record: "):
            for kv in status.values:
                if kv.key.startswith("/"):
                    into[kv.key] = {k: int(v) for k, v in (p.split("=") for p in kv.value.split())}


@pytest.mark.slow
@pytest.mark.parametrize(
    "case", [("mcap", signal.SIGINT), ("sqlite3", signal.SIGTERM)], ids=["mcap-SIGINT", "sqlite3-SIGTERM"]
)
def test_recorder_process_counts_equal_and_closes_cleanly(
    tmp_path: Path, config_dir: Path, ros_context: Any, spin_until: Callable[..., bool], case: tuple[str, int]
) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    storage, sig = case
    bag = tmp_path / "run"
    node = rclpy.create_node("rec_test_pub", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    pub = node.create_publisher(JointState, "/joint_states", RELIABLE)
    seen: dict[str, dict[str, int]] = {}
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: _diag(m, seen), 10)
    params = {"output": str(bag), "storage": storage, "discovery_period": 0.2, "diagnostics_period": 0.2}
    rec = RecorderProcess(params, tmp_path / "rec.log", params_file=config_dir / "recorder.yaml").start()
    n = 300
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 20.0), rec.output()
        _publish(executor, pub, n)
        late = node.create_publisher(PointStamped, "/sim/tip", RELIABLE)  # appears after the start
        assert spin_until(executor, lambda: late.get_subscription_count() > 0, 10.0), rec.output()
        for _ in range(20):
            late.publish(PointStamped())
            executor.spin_once(timeout_sec=0.003)
        assert spin_until(
            executor,
            lambda: _received(seen, "/joint_states") == n and _received(seen, "/sim/tip") == 20,
            10.0,
        ), seen
    finally:
        status = rec.stop(sig)
        node.destroy_node()
    assert status == 0, rec.output()
    counts = rec.counts()
    for topic, expected in (("/joint_states", n), ("/sim/tip", 20)):
        assert counts[topic] == {
            "received": expected,
            "written": expected,
            "flushed": expected,
            "dropped": 0,
            "paused": 0,
        }, rec.output()
    assert (bag / "metadata.yaml").is_file()
    got = _bag_counts(bag)
    assert got["/joint_states"] == n and got["/sim/tip"] == 20
    assert not list(bag.glob("*-wal"))
    with Reader(bag) as reader:
        conn = next(c for c in reader.connections if c.topic == "/joint_states")
        assert conn.ext.offered_qos_profiles[0].reliability.name == "RELIABLE"
        ts = get_typestore(Stores.ROS2_JAZZY)
        positions = [ts.deserialize_cdr(d, conn.msgtype).position[0] for _c, _t, d in reader.messages([conn])]
    assert positions == [float(i) for i in range(n)]


def _call(executor: Any, client: Any, spin_until: Callable[..., bool]) -> Any:
    assert spin_until(executor, client.service_is_ready, 10.0)
    future = client.call_async(Trigger.Request())
    assert spin_until(executor, future.done, 10.0)
    return future.result()


def test_pause_resume_and_diagnostics_in_process(
    tmp_path: Path, ros_context: Any, spin_until: Callable[..., bool]
) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter import Parameter

    bag = tmp_path / "paused"
    overrides = [
        Parameter("output", value=str(bag)),
        Parameter("topics", value=["/joint_states"]),
        Parameter("discovery_period", value=0.1),
        Parameter("diagnostics_period", value=0.1),
    ]
    recorder = RecorderNode(context=ros_context, parameter_overrides=overrides)
    node = rclpy.create_node("pause_test", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(recorder)
    executor.add_node(node)
    pub = node.create_publisher(JointState, "/joint_states", RELIABLE)
    seen: dict[str, dict[str, int]] = {}
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: _diag(m, seen), 10)
    pause = node.create_client(Trigger, "/record/pause")
    resume = node.create_client(Trigger, "/record/resume")
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 10.0)
        _publish(executor, pub, 50)
        assert spin_until(executor, lambda: _received(seen, "/joint_states") == 50, 10.0), seen
        assert _call(executor, pause, spin_until).success
        _publish(executor, pub, 30, start=50)
        assert spin_until(executor, lambda: seen.get("/joint_states", {}).get("paused") == 30, 10.0), seen
        assert _call(executor, resume, spin_until).success
        _publish(executor, pub, 20, start=80)
        assert spin_until(
            executor,
            lambda: _received(seen, "/joint_states") == 70 and seen["/joint_states"]["flushed"] == 70,
            10.0,
        ), seen
    finally:
        counts = recorder.close()
        executor.remove_node(recorder)
        recorder.destroy_node()
        node.destroy_node()
    (js,) = [c for c in counts if c.topic == "/joint_states"]
    assert (js.received, js.paused, js.written, js.dropped) == (70, 30, 70, 0)
    with Reader(bag) as reader:
        values = []
        ts = get_typestore(Stores.ROS2_JAZZY)
        for conn, _t, data in reader.messages():
            if conn.topic == "/joint_states":
                values.append(ts.deserialize_cdr(data, conn.msgtype).position[0])
    assert values == [float(i) for i in range(50)] + [float(i) for i in range(80, 100)]


def test_bad_storage_parameter_is_rejected(tmp_path: Path, ros_context: Any) -> None:
    from rclpy.exceptions import InvalidParameterValueException
    from rclpy.parameter import Parameter

    overrides = [Parameter("output", value=str(tmp_path / "x")), Parameter("storage", value="rosbag1")]
    with pytest.raises(InvalidParameterValueException):
        RecorderNode(context=ros_context, parameter_overrides=overrides)
    assert not (tmp_path / "x").exists()


def test_turn_pause_defaults_to_the_config_value_and_refuses_more_than_its_bound(
    tmp_path: Path, ros_context: Any, config_dir: Path
) -> None:
    import yaml
    from rclpy.exceptions import InvalidParameterValueException
    from rclpy.parameter import Parameter

    from finger_sim.bags.recorder_node import DEFAULT_TURN_PAUSE, MAX_TURN_PAUSE

    config = yaml.safe_load((config_dir / "recorder.yaml").read_text())
    assert config["record"]["ros__parameters"]["turn_pause"] == DEFAULT_TURN_PAUSE

    first = [Parameter("output", value=str(tmp_path / "a"))]
    node = RecorderNode(context=ros_context, parameter_overrides=first)
    try:
        assert node.get_parameter("turn_pause").value == DEFAULT_TURN_PAUSE
    finally:
        node.destroy_node()
    overrides = [
        Parameter("output", value=str(tmp_path / "b")),
        Parameter("turn_pause", value=2 * MAX_TURN_PAUSE),
    ]
    with pytest.raises(InvalidParameterValueException):
        RecorderNode(context=ros_context, parameter_overrides=overrides)
    assert not (tmp_path / "b").exists()


def test_a_pause_with_too_small_a_drain_batch_is_refused_and_without_a_pause_it_is_not(
    tmp_path: Path, ros_context: Any
) -> None:
    from rclpy.exceptions import InvalidParameterValueException
    from rclpy.parameter import Parameter

    small = [Parameter("output", value=str(tmp_path / "a")), Parameter("drain_batch", value=0)]
    with pytest.raises(InvalidParameterValueException, match="drain_batch >= 30"):
        RecorderNode(context=ros_context, parameter_overrides=small)  # the default 3 ms pause
    unpaused = RecorderNode(
        context=ros_context,
        parameter_overrides=[
            *small[:1],
            Parameter("drain_batch", value=0),
            Parameter("turn_pause", value=0.0),
        ],
    )
    unpaused.destroy_node()


def test_all_topics_with_exclusions(
    tmp_path: Path, ros_context: Any, spin_until: Callable[..., bool]
) -> None:
    from rclpy.parameter import Parameter
    from std_msgs.msg import String

    bag = tmp_path / "all"
    overrides = [
        Parameter("output", value=str(bag)),
        Parameter("storage", value="sqlite3"),
        Parameter("all", value=True),
        Parameter("exclude", value=["/rosout", "/parameter_events"]),
        Parameter("discovery_period", value=0.1),
    ]
    recorder = RecorderNode(context=ros_context, parameter_overrides=overrides)
    node = rclpy.create_node("all_test", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(recorder)
    executor.add_node(node)
    pub = node.create_publisher(String, "/some/other_topic", RELIABLE)
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 10.0)
        for i in range(10):
            pub.publish(String(data=f"m{i}"))
        assert spin_until(executor, lambda: any(c.written == 10 for c in recorder.core.counts()), 10.0)
    finally:
        counts = {c.topic: c for c in recorder.close()}
        executor.remove_node(recorder)
        recorder.destroy_node()
        node.destroy_node()
    assert counts["/some/other_topic"].written == 10
    assert "/rosout" not in counts and "/parameter_events" not in counts
    assert _bag_counts(bag)["/some/other_topic"] == 10


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_compression_parameter_writes_compressed_chunks(
    tmp_path: Path, ros_context: Any, spin_until: Callable[..., bool], compression: str
) -> None:
    from rclpy.parameter import Parameter

    from finger_sim.bags.mcap_file import McapCompression
    from finger_sim.bags.mcap_recovery import scan_mcap

    bag = tmp_path / "zip"
    overrides = [
        Parameter("output", value=str(bag)),
        Parameter("topics", value=["/joint_states"]),
        Parameter("compression", value=compression),
        Parameter("fsync", value=True),
        Parameter("chunk_size", value=2000),
        Parameter("discovery_period", value=0.1),
    ]
    recorder = RecorderNode(context=ros_context, parameter_overrides=overrides)
    node = rclpy.create_node("zip_test", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(recorder)
    executor.add_node(node)
    pub = node.create_publisher(JointState, "/joint_states", RELIABLE)
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 10.0)
        _publish(executor, pub, 60)
        assert spin_until(executor, lambda: any(c.written == 60 for c in recorder.core.counts()), 10.0)
    finally:
        recorder.close()
        executor.remove_node(recorder)
        recorder.destroy_node()
        node.destroy_node()
    assert _bag_counts(bag)["/joint_states"] == 60
    scan = scan_mcap((bag / "zip_0.mcap").read_bytes())
    assert scan.complete and len(scan.contents.chunks) > 1
    assert {c.compression for c in scan.contents.chunks} == {McapCompression(compression)}


def test_a_split_size_below_one_file_stops_the_recorder_with_the_reason(tmp_path: Path) -> None:
    bag = tmp_path / "tiny"
    params = {"output": str(bag), "storage": "sqlite3", "max_bagfile_size": 2000}
    rec = RecorderProcess(params, tmp_path / "rec.log").start()
    try:
        assert rec.wait_for_output(r"finger-record: max_bagfile_size 2000 B is below", 30.0), rec.output()
        assert "at least 86016 B" in rec.output()
        status = rec.wait(30.0)
    finally:
        rec.stop(signal.SIGKILL)
    assert status == 2, rec.output()  # a configuration refused at start
    assert not bag.exists()
