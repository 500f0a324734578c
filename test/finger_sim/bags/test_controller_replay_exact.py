"""``finger-bag controller-replay`` on the controller's own record (exact replay).

The pure tests write bags the way the node records (``finger_control.cycle_record``):
the settings documents and one record per update of a live core, with a settings
change and a reset in between. The end-to-end test records a real lock-step run with a
live stiffness change through the parameter service and replays its bag.
"""

from __future__ import annotations

import shutil
import threading
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from finger_sim.bags.cli import main as bag_main
from finger_sim.bags.controller_replay import CYCLE_INPUT, SETTINGS, has_cycle_record, replay_recorded
from finger_sim.bags.msgtypes import TypeResolver, make_qos
from finger_sim.bags.series import iter_decoded
from finger_sim.bags.writer import BagWriter, TopicSpec
from finger_sim.errors import BagError

pytest.importorskip("finger_control.controller")

from finger_control.controller import ComplianceController
from finger_control.controller_settings import ControllerSettings
from finger_control.cycle_record import (
    FLAG_COMMANDED,
    FLAG_VELOCITIES,
    FLAG_WRENCH,
    I_TAU,
    I_UPDATE,
    RECORD_SIZE,
    decode_cycle,
    parse_settings_document,
    settings_document,
)
from finger_control.kinematics import FiveBarGeometry
from finger_control.params_file import load_params

REPO = Path(__file__).resolve().parents[3]
T0 = 1_700_000_000_000_000_000
Message = tuple[str, int, Any]  # topic, receive time [ns], payload (settings text or record list)


def _write_bag(path: Path, messages: Iterable[Message]) -> None:
    resolver = TypeResolver()
    ts = resolver.typestore
    T = ts.types
    with BagWriter(path) as bag:
        ids = {
            CYCLE_INPUT: bag.add_topic(
                TopicSpec(
                    CYCLE_INPUT,
                    resolver.resolve("std_msgs/msg/Float64MultiArray"),
                    (make_qos(reliable=True),),
                )
            ),
            SETTINGS: bag.add_topic(
                TopicSpec(
                    SETTINGS,
                    resolver.resolve("std_msgs/msg/String"),
                    (make_qos(reliable=True, transient_local=True),),
                )
            ),
        }
        for topic, t_ns, payload in messages:
            if topic == SETTINGS:
                msg = T["std_msgs/msg/String"](payload)
            else:
                layout = T["std_msgs/msg/MultiArrayLayout"]([], 0)
                msg = T["std_msgs/msg/Float64MultiArray"](layout, np.asarray(payload, dtype=float))
            bag.write(ids[topic], t_ns, ts.serialize_cdr(msg, msg.__msgtype__))


def _read_bag(path: Path) -> list[Message]:
    out: list[Message] = []
    for item in iter_decoded(path, [CYCLE_INPUT, SETTINGS]):
        payload = str(item.msg.data) if item.topic == SETTINGS else [float(x) for x in item.msg.data]
        out.append((item.topic, item.t_ns, payload))
    return out


def _tampered(messages: list[Message], update: int, change: Callable[[list[float]], None]) -> list[Message]:
    out = []
    for topic, t_ns, payload in messages:
        if topic == CYCLE_INPUT and int(payload[I_UPDATE]) == update:
            changed = list(payload)
            change(changed)
            out.append((topic, t_ns, changed))
        else:
            out.append((topic, t_ns, payload))
    return out


def _recorded_run(n: int = 300) -> list[Message]:
    """What the node records on a run of a live core: change 0, ``n`` updates with a
    stiffness change after update 100 and a reset after update 200."""
    params = load_params(
        [REPO / "config" / "finger.yaml", REPO / "config" / "controller.yaml"], "compliance_controller"
    )
    geometry = {k: v for k, v in params.items() if k.startswith("geometry.")}
    settings = ControllerSettings.from_params(params)
    live = ComplianceController(FiveBarGeometry.from_params(geometry), settings)
    msgs: list[Message] = [
        (SETTINGS, T0, settings_document(0, 0, 0, None, geometry=geometry, settings=settings.to_params()))
    ]
    resets = 0
    for i in range(n):
        if i == 100:
            changed = ControllerSettings.from_params({"stiffness.k_yy": 700.0}, base=settings)
            t_change = (i - 1) * 0.001
            live.apply_settings(changed, t_change)
            doc = settings_document(1, i, resets, t_change, geometry=geometry, settings=changed.to_params())
            msgs.append((SETTINGS, T0 + i * 1_000_000 - 500, doc))
        if i == 200:
            live.reset()
            resets += 1
        q = live.finger.inverse((0.03 + 0.01 * i / n, 0.08))
        qa = [float(q[0]), float(q[2]), float(q[3]), float(q[4])]
        qd = [0.01 * i, 0.0, -0.02, 0.0]
        wrench = (0.0, 0.01 * i) if i % 3 else None
        t = i * 0.001 + (0.002 if i > 150 else 0.0)  # a superseded cycle: the time jumps
        tau = live.update(qa, qd, wrench, t)
        flags = FLAG_VELOCITIES | FLAG_COMMANDED | (FLAG_WRENCH if wrench is not None else 0)
        w = wrench if wrench is not None else (0.0, 0.0)
        record = [i + 1, resets, t, *qa, *qd, w[0], w[1], flags, *[float(x) for x in tau]]
        assert len(record) == RECORD_SIZE
        msgs.append((CYCLE_INPUT, T0 + i * 1_000_000 + 200_000, record))
    return msgs


def test_settings_document_round_trips_the_settings_exactly() -> None:
    params = load_params(
        [REPO / "config" / "finger.yaml", REPO / "config" / "controller.yaml"], "compliance_controller"
    )
    settings = ControllerSettings.from_params(
        {"stiffness.k_xy": 0.1 + 0.2}, base=ControllerSettings.from_params(params)
    )
    geometry = {k: v for k, v in params.items() if k.startswith("geometry.")}
    doc = parse_settings_document(
        settings_document(3, 1234, 2, 1.0 / 3.0, geometry=geometry, settings=settings.to_params())
    )
    assert (doc.change, doc.after_updates, doc.after_resets, doc.t) == (3, 1234, 2, 1.0 / 3.0)
    assert ControllerSettings.from_params(doc.settings) == settings
    assert FiveBarGeometry.from_params(doc.geometry) == FiveBarGeometry.from_params(geometry)


def test_a_recorded_run_with_a_change_and_a_reset_replays_bit_for_bit(tmp_path: Path) -> None:
    messages = _recorded_run()
    _write_bag(tmp_path / "run", messages)
    assert has_cycle_record(tmp_path / "run")
    result = replay_recorded(tmp_path / "run")
    assert result.updates == result.commands == 300
    assert result.passed and max(result.max_abs) == 0.0


def test_the_change_and_the_reset_matter(tmp_path: Path) -> None:
    """Replayed without the change (or without the reset) the torques differ: the
    replay is exact because it applies them, not because they do nothing."""
    messages = _recorded_run()
    no_change = [m for m in messages if not (m[0] == SETTINGS and parse_settings_document(m[2]).change == 1)]
    _write_bag(tmp_path / "no_change", no_change)
    assert max(replay_recorded(tmp_path / "no_change").max_abs) > 1e-3

    def no_reset(rec: list[float]) -> None:
        rec[1] = 0.0

    later = [u for u in range(201, 301)]
    unreset = messages
    for u in later:
        unreset = _tampered(unreset, u, no_reset)
    _write_bag(tmp_path / "no_reset", unreset)
    assert max(replay_recorded(tmp_path / "no_reset").max_abs) > 1e-3


def test_a_tampered_command_fails_the_replay(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    def bump(rec: list[float]) -> None:
        rec[I_TAU + 1] += 2e-6

    _write_bag(tmp_path / "bumped", _tampered(_recorded_run(), 250, bump))
    assert bag_main(["controller-replay", str(tmp_path / "bumped")]) == 1
    out = capsys.readouterr().out
    assert "exact replay" in out and "FAIL (tolerance 1e-06 N*m)" in out
    assert "tau_3: rms" in out and "max 2.000e-06 N*m" in out


def test_a_lost_record_or_a_lost_initial_settings_is_refused(tmp_path: Path) -> None:
    messages = _recorded_run()
    lost = [m for m in messages if not (m[0] == CYCLE_INPUT and int(m[2][I_UPDATE]) == 42)]
    _write_bag(tmp_path / "lost", lost)
    with pytest.raises(BagError, match="update 43 follows update 41"):
        replay_recorded(tmp_path / "lost")
    _write_bag(tmp_path / "no_start", messages[1:])
    with pytest.raises(BagError, match="initial settings"):
        replay_recorded(tmp_path / "no_start")
    assert bag_main(["controller-replay", str(tmp_path / "lost")]) == 2


def test_decode_cycle_maps_the_flags_to_none() -> None:
    rec = [7, 1, 0.5, 1, 2, 3, 4, 9, 9, 9, 9, 8, 8, FLAG_COMMANDED, 0.1, 0.2, 0.3, 0.4]
    c = decode_cycle(rec)
    assert c.update == 7 and c.resets == 1 and c.t == 0.5 and c.positions == (1, 2, 3, 4)
    assert c.velocities is None and c.wrench is None and c.commanded
    assert c.torques == (0.1, 0.2, 0.3, 0.4)


@pytest.mark.slow
@pytest.mark.ros
def test_a_real_run_with_a_live_stiffness_change_replays_within_1e_6(
    tmp_path: Path, config_dir: Path, ros_context: Any, spin_until: Callable[..., bool]
) -> None:
    """The whole lock-step stack records its bag while the test changes stiffness.k_yy
    through the parameter service; the bag's replay reproduces every command."""
    import rclpy
    from geometry_msgs.msg import PointStamped
    from rcl_interfaces.srv import SetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data

    from finger_control.ros_env import ensure_local_ros_env
    from finger_sim.stack import main as stack_main

    # The checkout's config with a deeper recorder queue: the recorder runs at nice 19 like
    # the test, so on a loaded machine it stalls for seconds (records lost: the replay refuses).
    config = tmp_path / "config"
    shutil.copytree(config_dir, config)
    recorder = yaml.safe_load((config / "recorder.yaml").read_text(encoding="utf-8"))
    recorder["record"]["ros__parameters"]["subscription_depth"] = 5000
    (config / "recorder.yaml").write_text(yaml.safe_dump(recorder), encoding="utf-8")
    out = tmp_path / "run"
    codes: list[int] = []
    argv = ["--lockstep", "--duration", "8", "--output", str(out), "--config-dir", str(config)]
    ensure_local_ros_env()  # here, in the main thread: the stack's own call may set a signal handler
    stack = threading.Thread(target=lambda: codes.append(stack_main(argv)), daemon=True)
    stack.start()
    node = rclpy.create_node("replay_test", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        # ~/tip (every 10th update) carries the sample's simulated time: 1.6 s of them span at
        # least 1500 updates at 1 kHz, however many of these best-effort messages a starved
        # test process loses.
        tips: list[float] = []
        node.create_subscription(
            PointStamped, "/compliance_controller/tip",
            lambda m: tips.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec),
            qos_profile_sensor_data,
        )
        spanned = lambda: len(tips) >= 2 and tips[-1] - tips[0] >= 1.6  # noqa: E731
        assert spin_until(executor, spanned, timeout=90.0), tips[-3:]
        client = node.create_client(SetParameters, "/compliance_controller/set_parameters")
        assert client.wait_for_service(timeout_sec=10.0)
        request = SetParameters.Request(
            parameters=[Parameter("stiffness.k_yy", value=700.0).to_parameter_msg()]
        )
        future = client.call_async(request)
        assert spin_until(executor, future.done, timeout=10.0)
        answer = future.result().results[0]
        assert answer.successful, answer.reason
    finally:
        executor.shutdown()
        node.destroy_node()
    stack.join(timeout=120.0)
    assert not stack.is_alive() and codes == [0]

    bag = out / "bag"
    changes = [parse_settings_document(m[2]) for m in _read_bag(bag) if m[0] == SETTINGS]
    assert [c.change for c in changes] == [0, 1]
    assert changes[0].settings["stiffness.k_yy"] != 700.0 and changes[1].settings["stiffness.k_yy"] == 700.0
    assert changes[1].after_updates >= 1500
    assert bag_main(["controller-replay", str(bag)]) == 0
    result = replay_recorded(bag)
    assert result.passed and result.updates > changes[1].after_updates + 200

    def bump(rec: list[float]) -> None:
        rec[I_TAU] += 1e-5

    messages = _read_bag(bag)
    _write_bag(tmp_path / "tampered", _tampered(messages, changes[1].after_updates + 100, bump))
    assert bag_main(["controller-replay", str(tmp_path / "tampered")]) == 1
