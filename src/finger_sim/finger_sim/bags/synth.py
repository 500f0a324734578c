"""Synthetic bags of the stack's topics, for tests, benchmarks and demos (pure).

:func:`stack_messages` makes, per control cycle, the messages the running stack
publishes (joint states, commands, wrench, controller tip/force/stiffness and the
simulator's ground truth), serialized to CDR with rosbags; :func:`write_synthetic_bag`
writes them with :class:`~finger_sim.bags.writer.BagWriter`. The values follow a
smooth made-up wall-contact run (not a simulation): the tip slides along x while the
normal force rises to ``target_force``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from finger_sim.bags.msgtypes import TypeResolver, make_qos
from finger_sim.bags.writer import BagWriter, StorageId, TopicSpec, WriterSettings

SENSOR = make_qos(reliable=False, depth=5)
COMMAND = make_qos(reliable=True, depth=10)

STACK_TOPICS: dict[str, tuple[str, Any]] = {
    "/joint_states": ("sensor_msgs/msg/JointState", SENSOR),
    "/finger/effort_command": ("std_msgs/msg/Float64MultiArray", COMMAND),
    "/ft_sensor/wrench": ("geometry_msgs/msg/WrenchStamped", SENSOR),
    "/compliance_controller/tip": ("geometry_msgs/msg/PointStamped", SENSOR),
    "/compliance_controller/tip_force": ("geometry_msgs/msg/WrenchStamped", SENSOR),
    "/compliance_controller/stiffness": ("std_msgs/msg/Float64MultiArray", SENSOR),
    "/sim/joint_states": ("sensor_msgs/msg/JointState", SENSOR),
    "/sim/tip": ("geometry_msgs/msg/PointStamped", SENSOR),
    "/sim/contact_wrench": ("geometry_msgs/msg/WrenchStamped", SENSOR),
}

JOINT_NAMES = ["joint1", "joint2", "joint3", "joint4", "joint5"]


class Sample(NamedTuple):
    """One synthetic message: topic, time (ns since the epoch), CDR bytes."""

    topic: str
    t_ns: int
    data: bytes


class _Builder:
    def __init__(self, resolver: TypeResolver) -> None:
        self.ts = resolver.typestore
        t = self.ts.types
        self.Time, self.Header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]
        self.JointState, self.Vec = t["sensor_msgs/msg/JointState"], t["geometry_msgs/msg/Vector3"]
        self.Wrench, self.WrenchStamped = t["geometry_msgs/msg/Wrench"], t["geometry_msgs/msg/WrenchStamped"]
        self.Point, self.PointStamped = t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/PointStamped"]
        self.Array, self.Layout = t["std_msgs/msg/Float64MultiArray"], t["std_msgs/msg/MultiArrayLayout"]
        self.Dim = t["std_msgs/msg/MultiArrayDimension"]

    def header(self, t_ns: int, frame: str) -> Any:
        return self.Header(self.Time(t_ns // 1_000_000_000, t_ns % 1_000_000_000), frame)

    def ser(self, msg: Any) -> bytes:
        return bytes(self.ts.serialize_cdr(msg, msg.__msgtype__))

    def joints(self, t_ns: int, q: list[float], qd: list[float]) -> bytes:
        return self.ser(
            self.JointState(self.header(t_ns, ""), JOINT_NAMES, np.array(q), np.array(qd), np.zeros(0))
        )

    def wrench(self, t_ns: int, fx: float, fy: float, frame: str) -> bytes:
        w = self.Wrench(self.Vec(fx, fy, 0.0), self.Vec(0.0, 0.0, 0.0))
        return self.ser(self.WrenchStamped(self.header(t_ns, frame), w))

    def point(self, t_ns: int, x: float, y: float) -> bytes:
        return self.ser(self.PointStamped(self.header(t_ns, "base"), self.Point(x, y, 0.0)))

    def array(self, values: list[float], label: str = "") -> bytes:
        """A Float64MultiArray with one dimension labelled ``label`` (as the controller does)."""
        dims = [self.Dim(label, len(values), len(values))] if label else []
        return self.ser(self.Array(self.Layout(dims, 0), np.array(values, dtype=float)))


STIFFNESS_LABELS = (
    *(f"K_realised_{c}" for c in ("xx", "xy", "yx", "yy")),
    *(f"K_desired_{c}" for c in ("xx", "xy", "yx", "yy")),
    *(f"k_joint{j}" for j in (1, 3, 4, 5)),
    "commanding",
)
"""The layout labels of ``/compliance_controller/stiffness``, as the controller node
publishes them (one dimension, comma-joined): realised and desired Cartesian stiffness
[N/m], then the joint stiffnesses [N*m/rad], then 1 while commanding (0: the realised
values are NaN)."""
TORQUE_LABEL = "joint1,joint3,joint4,joint5 [N*m]"


def stack_messages(
    duration: float,
    rate: float = 1000.0,
    *,
    start_ns: int = 1_700_000_000_000_000_000,
    target_force: float = 3.0,
    resolver: TypeResolver | None = None,
) -> Iterator[Sample]:
    """The stack's messages for ``duration`` s at ``rate`` Hz (9 topics per cycle).

    Args:
        duration: run length [s].
        rate: control rate [Hz].
        start_ns: time of the first cycle [ns since the epoch].
        target_force: the normal force the run settles at [N].
        resolver: type store to serialize with (a new one if None).
    """
    b = _Builder(resolver or TypeResolver())
    n = round(duration * rate)
    for i in range(n):
        t = i / rate
        t_ns = start_ns + round(t * 1e9)
        s = 1.0 - math.exp(-t / 0.3)
        q = [0.9 + 0.2 * math.sin(0.5 * t), 1.1, 2.0 - 0.1 * t, 0.4, 0.7]
        qd = [0.1 * math.cos(0.5 * t), 0.0, -0.1, 0.0, 0.0]
        fy = target_force * s
        x, y = 0.02 + 0.005 * t, 0.08 + 0.006 * s
        tau = [0.05 * s, -0.03 * s, 0.02, -0.01]
        yield Sample("/joint_states", t_ns, b.joints(t_ns, q, qd))
        yield Sample("/sim/joint_states", t_ns + 5_000, b.joints(t_ns, q, qd))
        yield Sample("/sim/tip", t_ns + 6_000, b.point(t_ns, x, y + 0.0002))
        yield Sample("/sim/contact_wrench", t_ns + 7_000, b.wrench(t_ns, 0.1 * s, fy * 1.01, "base"))
        yield Sample("/ft_sensor/wrench", t_ns + 10_000, b.wrench(t_ns, 0.1 * s, fy, "ft_sensor"))
        yield Sample("/finger/effort_command", t_ns + 200_000, b.array(tau, TORQUE_LABEL))
        yield Sample("/compliance_controller/tip", t_ns + 210_000, b.point(t_ns, x, y))
        yield Sample("/compliance_controller/tip_force", t_ns + 220_000, b.wrench(t_ns, 0.0, fy, "base"))
        yield Sample(
            "/compliance_controller/stiffness",
            t_ns + 230_000,
            b.array(
                [
                    *(190.0 + 10.0 * s, 2.0 * s, 2.0 * s, 500.0 * (0.9 + 0.1 * s)),
                    *(200.0, 0.0, 0.0, 500.0),
                    *(0.8 + 0.1 * s, 0.5, 0.6, 0.7 - 0.05 * s),
                    1.0,
                ],
                ",".join(STIFFNESS_LABELS),
            ),
        )


def write_synthetic_bag(
    path: Path,
    *,
    storage: StorageId = StorageId.MCAP,
    duration: float = 1.0,
    rate: float = 1000.0,
    settings: WriterSettings | None = None,
    topics: list[str] | None = None,
) -> dict[str, int]:
    """Write a bag of :func:`stack_messages`; returns the count per topic.

    Args:
        path: the bag folder to create.
        storage: MCAP or sqlite3 (ignored if ``settings`` is given).
        duration: run length [s]; rate: control rate [Hz].
        settings: writer settings (default: ``WriterSettings(storage=storage)``).
        topics: only these topics (default: all of :data:`STACK_TOPICS`).
    """
    resolver = TypeResolver()
    wanted = topics or list(STACK_TOPICS)
    counts = dict.fromkeys(wanted, 0)
    with BagWriter(Path(path), settings or WriterSettings(storage=storage)) as bag:
        ids = {}
        for name in wanted:
            msgtype, qos = STACK_TOPICS[name]
            ids[name] = bag.add_topic(TopicSpec(name, resolver.resolve(msgtype), (qos,)))
        for sample in stack_messages(duration, rate, resolver=resolver):
            if sample.topic in ids:
                bag.write(ids[sample.topic], sample.t_ns, sample.data)
                counts[sample.topic] += 1
    return counts
