"""The replay node with real rclpy nodes: bytes and timing as recorded, remapping,
offset, include/exclude, /clock, pause/resume, loop, and clean exits."""

from __future__ import annotations

import itertools
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from finger_sim.bags.replay import (
    BagSource,
    ClockSchedule,
    Due,
    ReplayCore,
    ReplayError,
    parse_remaps,
    publish_due,
    select_topics,
)
from finger_sim.bags.synth import write_synthetic_bag

TOPICS = ["/joint_states", "/ft_sensor/wrench", "/finger/effort_command"]


@pytest.fixture
def bag(tmp_path: Path) -> Path:
    """0.5 s of three stack topics at 200 Hz (100 messages each)."""
    path = tmp_path / "replayed"
    write_synthetic_bag(path, duration=0.5, rate=200.0, topics=TOPICS)
    return path


def _recorded(path: Path, topic: str) -> list[bytes]:
    with Reader(path) as reader:
        return [bytes(d) for c, _t, d in reader.messages() if c.topic == topic]


# ---------------------------------------------------------------- pure core


def test_replay_core_schedules_rate_pause_and_loop() -> None:
    msgs = [Due("/a", 1_000_000_000 + i * 10_000_000, bytes([i])) for i in range(5)]  # every 10 ms
    core = ReplayCore(lambda: iter(msgs), msgs[0].bag_time_ns, rate=2.0, now=100.0)
    assert [m.data for m in core.due(100.0)] == [b"\x00"]
    assert core.due(100.004) == []
    assert [m.data for m in core.due(100.005)] == [b"\x01"]  # 10 ms of bag time at rate 2
    core.pause(100.006)
    assert core.due(200.0) == [] and core.time_to_next(200.0) is None
    core.resume(200.0)
    assert core.bag_time_ns(200.0) == msgs[0].bag_time_ns + 12_000_000
    assert [m.data for m in core.due(200.0 + 0.004)] == [b"\x02"]
    assert len(core.due(1e9)) == 2 and core.finished
    looped = ReplayCore(lambda: iter(msgs), msgs[0].bag_time_ns, loop=True, now=0.0)
    assert len(looped.due(0.1)) == 5 + 5 + 2 and looped.loops == 2 and not looped.finished
    with pytest.raises(ReplayError):
        ReplayCore(lambda: iter(msgs), 0, rate=0.0)


def _poll(schedule: ClockSchedule, times: list[float]) -> list[float]:
    return [t for t in times if schedule.due(t)]


def test_clock_schedule_keeps_the_asked_rate_under_tick_jitter() -> None:
    rng = np.random.default_rng(7)
    gaps = rng.uniform(0.0002, 0.003, 20_000)  # a ~1 kHz tick with jitter [s]
    gaps[rng.choice(gaps.size, 40, replace=False)] = 0.045  # and 45 ms stalls (> 2 clock periods)
    times = list(100.0 + np.cumsum(gaps))
    for hz in (10.0, 50.0, 200.0):
        sent = _poll(ClockSchedule(hz, 100.0), times)
        span = times[-1] - 100.0
        assert abs(len(sent) - hz * span) <= 1.0, (hz, len(sent), hz * span)
        assert all(b > a for a, b in itertools.pairwise(sent))  # at most one per tick


def test_clock_schedule_drops_a_long_stall_instead_of_bursting() -> None:
    schedule = ClockSchedule(50.0, 0.0)
    assert _poll(schedule, [0.0, 0.001, 0.019, 0.020]) == [0.0, 0.020]
    # a 2 s stall, then a 1 kHz tick again: the backlog beyond max_lag (0.25 s) is dropped
    after = _poll(schedule, [2.0 + 0.001 * i for i in range(1000)])
    assert schedule.dropped > 0
    burst = [t for t in after if t < 2.1]
    assert len(burst) <= 0.25 * 50 + 2 + 0.1 * 50
    assert abs(len(after) - (len(burst) + 50 * (2.999 - 2.1))) <= 2
    with pytest.raises(ReplayError):
        ClockSchedule(0.0, 0.0)


@pytest.mark.parametrize("cost", [0.00002, 0.0003])
def test_clock_keeps_its_rate_while_a_slow_machine_publishes_a_backlog(cost: float) -> None:
    """A fake machine that needs ``cost`` s per published message (0.3 ms: it can publish only
    a third of a 9 kHz bag, so every tick has a backlog) and runs a tick every 1 ms."""
    msgs = [Due("/a", i * 111_111, b"") for i in range(9 * 5000)]  # 9 kHz for 5 s of bag time
    core = ReplayCore(lambda: iter(msgs), 0, now=0.0)
    clock = ClockSchedule(50.0, 0.0)
    t = [0.0]
    clocks: list[float] = []

    def publish(_msg: Due) -> None:
        t[0] += cost

    published = 0
    while t[0] < 4.0:
        tick_start = t[0]
        published += publish_due(core, clock, lambda: t[0], publish, clocks.append)
        t[0] = max(t[0], tick_start + 0.001)
    assert abs(len(clocks) - 50 * t[0]) <= 1.5, (len(clocks), t[0])
    assert published == core.published and (published < 9000 * 4 if cost > 1e-4 else published >= 9000 * 3.9)


def test_remaps_and_selection() -> None:
    assert parse_remaps(["/a:=/b", "", " /c:=/d "]) == {"/a": "/b", "/c": "/d"}
    for bad in ("/a=/b", "a:=/b", "/a:=b"):
        with pytest.raises(ReplayError):
            parse_remaps([bad])
    assert select_topics(["/a", "/b", "/c"], [""], ["/b"]) == ["/a", "/c"]
    assert select_topics(["/a", "/b", "/c"], ["/a", "/b"], ["/b"]) == ["/a"]


def test_bag_source_reads_from_an_offset(bag: Path) -> None:
    with BagSource(bag) as src:
        assert set(src.topics) == set(TOPICS) and src.topics["/joint_states"].messages == 100
        later = list(src.messages(["/joint_states"], src.start_ns + 250_000_000))
    assert len(later) == 50


# ---------------------------------------------------------------- nodes

rclpy = pytest.importorskip("rclpy")


def _replay_node(ros_context: Any, bag: Path, **params: Any) -> Any:
    from rclpy.parameter import Parameter

    from finger_sim.bags.replay_node import ReplayNode

    overrides = [Parameter("bag", value=str(bag)), Parameter("delay", value=0.3)]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return ReplayNode(context=ros_context, parameter_overrides=overrides)


@pytest.mark.ros
def test_replay_into_a_controller_style_subscriber(
    bag: Path, ros_context: Any, spin_until: Callable[..., bool]
) -> None:
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    replay = _replay_node(
        ros_context, bag, rate=2.0, remap=["/finger/effort_command:=/replayed/command"], start_paused=True
    )
    ctl = rclpy.create_node("fake_controller", context=ros_context)
    got: dict[str, list[tuple[float, bytes]]] = {
        t: [] for t in ("/joint_states", "/ft_sensor/wrench", "/cmd")
    }

    def keep(key: str) -> Callable[[bytes], None]:
        return lambda data: got[key].append((time.monotonic(), bytes(data)))

    # The controller's sensor-data QoS (best effort, volatile), with a deeper queue so that a
    # loaded machine cannot overwrite samples before this test takes them.
    sensor = QoSProfile(
        depth=200, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE
    )
    ctl.create_subscription(JointState, "/joint_states", keep("/joint_states"), sensor, raw=True)
    ctl.create_subscription(WrenchStamped, "/ft_sensor/wrench", keep("/ft_sensor/wrench"), sensor, raw=True)
    ctl.create_subscription(
        Float64MultiArray, "/replayed/command", keep("/cmd"), QoSProfile(depth=200), raw=True
    )
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(replay)
    executor.add_node(ctl)
    try:
        assert spin_until(executor, lambda: all(replay.subscriber_counts().values()), 10.0)
        replay.core.resume(time.monotonic())  # discovery is done: nothing can be lost to it
        assert spin_until(
            executor, lambda: replay.finished and all(len(v) == 100 for v in got.values()), 10.0
        ), {k: len(v) for k, v in got.items()}
    finally:
        executor.remove_node(replay)
        replay.destroy_node()
        ctl.destroy_node()
    assert [d for _, d in got["/joint_states"]] == _recorded(bag, "/joint_states")
    assert [d for _, d in got["/ft_sensor/wrench"]] == _recorded(bag, "/ft_sensor/wrench")
    assert [d for _, d in got["/cmd"]] == _recorded(bag, "/finger/effort_command")
    span = got["/joint_states"][-1][0] - got["/joint_states"][0][0]
    assert 0.2 <= span <= 2.0  # 0.495 s of bag time at rate 2 = 0.2475 s; never faster


@pytest.mark.ros
def test_offset_exclude_clock_and_pause(bag: Path, ros_context: Any, spin_until: Callable[..., bool]) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    replay = _replay_node(
        ros_context, bag, start_offset=0.25, exclude=["/ft_sensor/wrench"], clock=200.0, start_paused=True
    )
    sub = rclpy.create_node("offset_sub", context=ros_context)
    joints: list[Any] = []
    clocks: list[int] = []
    deep = QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT)  # sensor data, deeper queue
    sub.create_subscription(JointState, "/joint_states", joints.append, deep)
    sub.create_subscription(
        Clock,
        "/clock",
        lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec),
        QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT),
    )
    resume = sub.create_client(Trigger, "/replay/resume")
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(replay)
    executor.add_node(sub)
    try:
        assert not sub.get_publishers_info_by_topic("/ft_sensor/wrench")
        assert spin_until(executor, lambda: len(clocks) >= 20, 5.0)
        assert not joints  # paused: /clock stands still, nothing is published
        assert len(set(clocks)) == 1
        assert spin_until(
            executor,
            lambda: resume.service_is_ready() and replay.subscriber_counts()["/joint_states"] > 0,
            5.0,
        )
        future = resume.call_async(Trigger.Request())
        assert spin_until(executor, lambda: future.done() and replay.finished and len(joints) == 50, 10.0), (
            len(joints)
        )
    finally:
        executor.remove_node(replay)
        replay.destroy_node()
        sub.destroy_node()
    with BagSource(bag) as src:
        start = src.start_ns
    assert clocks[0] == start + 250_000_000
    assert max(clocks) > clocks[0]
    assert joints[0].position[0] == pytest.approx(0.9 + 0.2 * math.sin(0.5 * 0.25))


def _run_replay(bag: Path, *params: str) -> subprocess.Popen[str]:
    args = [
        sys.executable,
        "-m",
        "finger_sim.bags.replay_node",
        "--ros-args",
        "-p",
        f"bag:={bag}",
        "-p",
        "delay:=0.0",
    ]
    for p in params:
        args += ["-p", p]
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)


@pytest.mark.ros
@pytest.mark.slow
def test_replay_process_exits_at_end_and_on_sigterm(
    bag: Path, ros_context: Any, spin_until: Callable[..., bool]
) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    done = _run_replay(bag, "rate:=5.0")
    out, _ = done.communicate(timeout=30)
    assert done.returncode == 0, out
    assert "published 300 messages" in out
    sub = rclpy.create_node("sigterm_sub", context=ros_context)
    got: list[Any] = []
    sub.create_subscription(JointState, "/joint_states", got.append, qos_profile_sensor_data)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(sub)
    looping = _run_replay(bag, "loop:=true")
    try:
        assert spin_until(executor, lambda: len(got) > 120, 20.0), len(got)  # past the first loop
        looping.send_signal(signal.SIGTERM)
        out, _ = looping.communicate(timeout=20)
    finally:
        if looping.poll() is None:
            looping.kill()
        sub.destroy_node()
    assert looping.returncode == 0, out
    assert "Traceback" not in out


@pytest.mark.ros
@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_clock_comes_out_at_the_asked_rate(
    tmp_path: Path, rate: float, ros_context: Any, spin_until: Callable[..., bool]
) -> None:
    """Counted against bag time: /clock stamps in a window of the bag, 50 Hz of wall time."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    path = tmp_path / "long"
    write_synthetic_bag(path, duration=2.0, rate=1000.0)  # the stack's nine topics at 1 kHz
    replay = _replay_node(ros_context, path, clock=50.0, rate=rate)
    sub = rclpy.create_node("clock_sub", context=ros_context)
    clocks: list[int] = []
    sub.create_subscription(
        Clock,
        "/clock",
        lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec),
        QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT),
    )
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(replay)
    executor.add_node(sub)
    with BagSource(path) as src:
        start, end = src.start_ns, src.end_ns
    try:
        assert spin_until(executor, lambda: bool(clocks) and clocks[-1] >= end, 30.0), len(clocks)
    finally:
        executor.remove_node(replay)
        replay.destroy_node()
        sub.destroy_node()
    lo, hi = start + 250_000_000, end - 250_000_000
    window = [c for c in clocks if lo <= c <= hi]
    expected = 50.0 * (hi - lo) / 1e9 / rate  # 50 per second of wall time
    print(f"\n/clock at rate {rate}: {len(window)} stamps in the window, {expected:.1f} expected")
    # The replay and this subscriber share one executor with 9 kHz of replayed messages: a late
    # /clock tick is skipped, so the count may fall short (79 % seen on a fresh clone); a replay
    # that falls behind the wall clock spends more wall time in the window, so the count may
    # also pass it a little (78 against 75 seen on a loaded fresh clone). A rate ignored (twice
    # the count at 2.0) or a /clock per message would pass the upper bound by far.
    assert 0.6 * expected <= len(window) <= 1.3 * expected + 3
    assert clocks == sorted(clocks)


@pytest.mark.ros
@pytest.mark.slow
def test_replay_prints_its_summary_after_sigint(
    bag: Path, ros_context: Any, spin_until: Callable[..., bool]
) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    sub = rclpy.create_node("sigint_sub", context=ros_context)
    got: list[Any] = []
    sub.create_subscription(JointState, "/joint_states", got.append, qos_profile_sensor_data)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(sub)
    looping = _run_replay(bag, "loop:=true", "clock:=50.0")
    try:
        assert spin_until(executor, lambda: len(got) > 50, 20.0), len(got)
        looping.send_signal(signal.SIGINT)
        out, _ = looping.communicate(timeout=20)
    finally:
        if looping.poll() is None:
            looping.kill()
        sub.destroy_node()
    assert looping.returncode == 0, out
    assert "Traceback" not in out
    match = re.search(r"finger-replay: published (\d+) messages, (\d+) /clock", out)
    assert match, out
    assert int(match.group(1)) >= len(got) and int(match.group(2)) > 0
