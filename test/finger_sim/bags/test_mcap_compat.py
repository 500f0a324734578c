"""Our MCAP bags open with an independent implementation: the ``mcap`` library's readers
and ``mcap-ros2-support`` decoding, every message decoded and equal to what was sent."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import NonSeekingReader, make_reader
from mcap_ros2.decoder import DecoderFactory

from finger_sim.bags.msgtypes import TypeResolver, make_qos
from finger_sim.bags.recorder import RecorderCore
from finger_sim.bags.writer import TopicSpec, WriterSettings


def _decode_all(path: Path) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for _schema, channel, _message, decoded in reader.iter_decoded_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append(decoded)
        assert sum(len(v) for v in out.values()) == summary.statistics.message_count
    with open(path, "rb") as f:  # the streaming reader ignores the summary: records must be in order
        streamed = sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages())
    assert streamed == sum(len(v) for v in out.values())
    return out


def test_rclpy_serialized_messages_decode_with_mcap_ros2(tmp_path: Path) -> None:
    serialization = pytest.importorskip("rclpy.serialization")
    from geometry_msgs.msg import PointStamped, WrenchStamped
    from rcl_interfaces.msg import Log
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    js = JointState(name=["joint1", "joint3"], position=[0.25, -1.5], velocity=[0.1, 0.2])
    js.header.stamp.sec, js.header.frame_id = 7, "base"
    wrench = WrenchStamped()
    wrench.wrench.force.y = 3.0
    point = PointStamped()
    point.point.x = 0.042
    log = Log(level=20, name="record", msg="hello", file="f.py", function="fn", line=3)
    sent = {
        "/joint_states": ("sensor_msgs/msg/JointState", js),
        "/ft_sensor/wrench": ("geometry_msgs/msg/WrenchStamped", wrench),
        "/finger/effort_command": (
            "std_msgs/msg/Float64MultiArray",
            Float64MultiArray(data=[0.1, 0.2, 0.3, 0.4]),
        ),
        "/compliance_controller/tip": ("geometry_msgs/msg/PointStamped", point),
        "/rosout": ("rcl_interfaces/msg/Log", log),
    }
    resolver = TypeResolver()
    bag = tmp_path / "compat"
    with RecorderCore(bag, WriterSettings(chunk_size=4096)) as core:
        ids = {
            t: core.add_topic(TopicSpec(t, resolver.resolve(mt), (make_qos(reliable=True),)))
            for t, (mt, _) in sent.items()
        }
        for _ in range(50):
            for topic, (_mt, msg) in sent.items():
                assert core.offer(ids[topic], serialization.serialize_message(msg))
    decoded = _decode_all(bag / "compat_0.mcap")
    assert {t: len(v) for t, v in decoded.items()} == dict.fromkeys(sent, 50)
    d = decoded["/joint_states"][-1]
    assert list(d.name) == ["joint1", "joint3"] and list(d.position) == [0.25, -1.5]
    assert d.header.stamp.sec == 7 and d.header.frame_id == "base"
    assert decoded["/ft_sensor/wrench"][0].wrench.force.y == 3.0
    assert list(decoded["/finger/effort_command"][0].data) == [0.1, 0.2, 0.3, 0.4]
    assert decoded["/compliance_controller/tip"][0].point.x == 0.042
    assert decoded["/rosout"][0].msg == "hello"


def _diag_counts(msg: Any) -> dict[str, dict[str, int]]:
    out: dict[str, dict[str, int]] = {}
    for status in msg.status:
        if not status.name.startswith("record: "):
            continue
        for kv in status.values:
            if kv.key.startswith("/"):
                out[kv.key] = {k: int(v) for k, v in (p.split("=") for p in kv.value.split())}
    return out


@pytest.mark.ros
@pytest.mark.slow
def test_bag_the_recorder_node_wrote_decodes_completely(
    tmp_path: Path, ros_context: Any, spin_until: Callable[..., bool]
) -> None:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from finger_sim.bags.procs import RecorderProcess

    bag = tmp_path / "rec"
    node = rclpy.create_node("compat_pub", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {
        "/joint_states": node.create_publisher(JointState, "/joint_states", qos),
        "/ft_sensor/wrench": node.create_publisher(WrenchStamped, "/ft_sensor/wrench", qos),
        "/finger/effort_command": node.create_publisher(Float64MultiArray, "/finger/effort_command", qos),
    }
    seen: dict[str, dict[str, int]] = {}
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: seen.update(_diag_counts(m)), 10)
    n = 100
    with RecorderProcess(
        {"output": str(bag), "discovery_period": 0.2, "diagnostics_period": 0.2}, tmp_path / "rec.log"
    ) as rec:
        try:
            assert spin_until(
                executor, lambda: all(p.get_subscription_count() for p in pubs.values()), 20.0
            ), rec.output()
            for i in range(n):
                pubs["/joint_states"].publish(JointState(name=["joint1"], position=[float(i)]))
                w = WrenchStamped()
                w.wrench.force.y = float(i)
                pubs["/ft_sensor/wrench"].publish(w)
                pubs["/finger/effort_command"].publish(Float64MultiArray(data=[float(i)] * 4))
                executor.spin_once(timeout_sec=0.0)
                time.sleep(0.004)  # pacing the publisher at ~250 Hz, not waiting for a result
            done = lambda: all(seen.get(t, {}).get("received") == n for t in pubs)  # noqa: E731
            assert spin_until(executor, done, 10.0), seen
        finally:
            assert rec.stop(signal.SIGINT) == 0, rec.output()
            node.destroy_node()
    decoded = _decode_all(bag / "rec_0.mcap")
    for topic in pubs:
        assert len(decoded[topic]) == n, topic
    assert [m.position[0] for m in decoded["/joint_states"]] == [float(i) for i in range(n)]
    assert [m.wrench.force.y for m in decoded["/ft_sensor/wrench"]] == [float(i) for i in range(n)]
    assert "/diagnostics" in decoded and "/rosout" in decoded
