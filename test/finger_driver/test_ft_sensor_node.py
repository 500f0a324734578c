"""The ft_sensor node against the simulator's bridge.

Real rclpy nodes: the F/T reader and a test-side client (reads /ft_sensor/wrench and
/diagnostics, calls ~/tare and ~/reset) on one SingleThreadedExecutor; the simulated
bridge runs in real time in its own thread, on python-can's in-process ``virtual`` bus
(one channel per test; the reader is a second client of that channel) or behind the
CAN hub (socketcand over TCP). Faults come from the simulator's fault injection.
Tests wait on conditions with deadlines, never on fixed sleeps.
"""

from __future__ import annotations

import math
import queue
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")
can = pytest.importorskip("can")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from finger_control.params_file import load_params  # noqa: E402
from finger_driver.ft_core import FtConfigError, FtFault  # noqa: E402
from finger_driver.ft_sensor_node import FtSensorNode  # noqa: E402
from finger_sim.can_hub import CanHub  # noqa: E402
from finger_sim.faults import Fault  # noqa: E402
from finger_sim.sim_runner import SimBridgeRunner  # noqa: E402

pytestmark = pytest.mark.ros

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
SIM_OVERRIDES = {"gravity": [0.0, 0.0, -9.81], "can.watchdog_timeout": 0.3}
# The simulator shares this process (and a loaded machine): a looser stale timeout
# than the default 50 ms, except where staleness is the subject.
FT_OVERRIDES = {
    "diagnostics_period": 0.2,
    "stale_timeout": 0.3,
    "tare_max_std_force": 0.2,
    "tare_max_std_torque": 0.01,
}


class FtRig:
    """The simulated bridge, the F/T reader and a test client."""

    def __init__(
        self,
        config_dir: Path,
        spin_until: Callable[..., bool],
        overrides: dict[str, Any],
        hub: CanHub | None,
    ) -> None:
        self._spin_until = spin_until
        self.closed = False
        self.channel = f"ft-{uuid.uuid4().hex[:8]}"
        sim_bus = (
            hub.local_bus("can0") if hub is not None else can.Bus(interface="virtual", channel=self.channel)
        )
        self.sim = SimBridgeRunner.from_config_dir(config_dir, sim_bus, overrides=SIM_OVERRIDES, own_bus=True)
        self.sim.start()
        params = load_params(
            [config_dir / "hardware.yaml", config_dir / "driver.yaml"], node_name="ft_sensor"
        )
        if hub is not None:
            params.update(
                interface="socketcand", channel="can0", bus_kwargs=f"host=127.0.0.1,port={hub.port}"
            )
        else:
            params.update(interface="virtual", channel=self.channel, bus_kwargs="")
        params.update(FT_OVERRIDES)
        params.update(overrides)
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = FtSensorNode(
            context=self.context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()]
        )
        self.client = rclpy.create_node(f"ft_test_{self.channel.replace('-', '_')}", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.client)
        self.wrenches: list[WrenchStamped] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.client.create_subscription(
            WrenchStamped, "/ft_sensor/wrench", self.wrenches.append, qos_profile_sensor_data
        )
        self.client.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, RELIABLE)
        self.tare_client = self.client.create_client(Trigger, "/ft_sensor/tare")
        self.reset_client = self.client.create_client(Trigger, "/ft_sensor/reset")

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 5.0) -> bool:
        return self._spin_until(self.executor, predicate, timeout)

    def call(self, client: Any, timeout: float = 5.0) -> Any:
        assert self.spin_until(client.service_is_ready, timeout)
        future = client.call_async(Trigger.Request())
        assert self.spin_until(future.done, timeout)
        return future.result()

    def status(self) -> DiagnosticStatus | None:
        for array in reversed(self.diagnostics):
            for status in array.status:
                if status.name == "ft_sensor: sensor":
                    return status
        return None

    def value(self, key: str) -> str | None:
        status = self.status()
        return None if status is None else next((kv.value for kv in status.values if kv.key == key), None)

    def fresh_status(self, predicate: Callable[[DiagnosticStatus], bool], timeout: float = 5.0) -> bool:
        self.diagnostics.clear()

        def check() -> bool:
            status = self.status()
            return status is not None and predicate(status)

        return self.spin_until(check, timeout)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.sim.shutdown()
        self.executor.shutdown()
        self.node.destroy_node()
        self.client.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def make_rig(config_dir: Path, spin_until: Callable[..., bool]) -> Iterator[Callable[..., FtRig]]:
    rigs: list[FtRig] = []

    def make(hub: CanHub | None = None, **overrides: Any) -> FtRig:
        rig = FtRig(config_dir, spin_until, overrides, hub)
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.close()


@pytest.fixture
def rig(make_rig: Callable[..., FtRig]) -> FtRig:
    return make_rig()


def test_publishes_the_calibrated_wrench_at_the_sensor_rate(rig: FtRig) -> None:
    assert rig.spin_until(lambda: len(rig.wrenches) > 100)
    msg = rig.wrenches[-1]
    assert msg.header.frame_id == "ft_sensor"
    truth = rig.sim.ground_truth().contact_wrench  # no contact: the sensor reads its bias + noise
    bias = (0.05, -0.08, 0.02)
    force = (msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z)
    for axis in range(3):
        assert force[axis] == pytest.approx(truth[axis] + bias[axis], abs=0.1)
    snap = rig.node.snapshot()
    assert snap.published > 100 and snap.seq_gaps <= snap.samples // 50  # pairs by seq, rare losses only
    assert rig.sim.stats().sim_time > 0.0


def test_frame_id_parameter(make_rig: Callable[..., FtRig]) -> None:
    rig = make_rig(frame_id="wall_sensor")
    assert rig.spin_until(lambda: len(rig.wrenches) > 3)
    assert rig.wrenches[-1].header.frame_id == "wall_sensor"


def test_low_pass_reduces_noise(make_rig: Callable[..., FtRig]) -> None:
    rig = make_rig(cutoff=5.0)
    assert rig.spin_until(lambda: len(rig.wrenches) > 400, 8.0)
    fy = [m.wrench.force.y for m in rig.wrenches[-200:]]
    mean = sum(fy) / len(fy)
    std = math.sqrt(sum((f - mean) ** 2 for f in fy) / len(fy))
    assert std < 0.02 / 3  # the sensor noise is 0.02 N; a 5 Hz cutoff at 500 Hz cuts it ~6x


def test_tare_zeroes_the_bias(rig: FtRig) -> None:
    assert rig.spin_until(lambda: rig.node.snapshot().tare_window_fill == 50)
    response = rig.call(rig.tare_client)
    assert response.success, response.message
    count = len(rig.wrenches)
    assert rig.spin_until(lambda: len(rig.wrenches) > count + 50)
    fy = [m.wrench.force.y for m in rig.wrenches[-50:]]
    assert abs(sum(fy) / len(fy)) < 0.02
    assert rig.node.snapshot().tare_offset[1] == pytest.approx(-0.08, abs=0.02)


def test_tare_rejected_when_not_steady(rig: FtRig) -> None:
    assert rig.spin_until(lambda: rig.node.snapshot().tare_window_fill == 50)
    rig.node.set_parameters([Parameter("tare_max_std_force", value=1e-5)])
    response = rig.call(rig.tare_client)
    assert not response.success and "not steady" in response.message
    assert rig.node.snapshot().tare_offset == (0.0,) * 6


def test_invalid_parameter_rejected_as_a_whole(rig: FtRig) -> None:
    result = rig.node.set_parameters([Parameter("cutoff", value=400.0)])  # above Nyquist of 500 Hz
    assert not result[0].successful and "Nyquist" in result[0].reason
    assert rig.node.get_parameter("cutoff").value == 0.0


def test_saturation_is_a_latched_fault(rig: FtRig) -> None:
    assert rig.spin_until(lambda: len(rig.wrenches) > 5)
    assert not rig.node.fault_latched
    rig.sim.inject(Fault.parse("ft_saturation"))
    assert rig.spin_until(lambda: rig.node.snapshot().faults & FtFault.SATURATED)
    assert rig.node.fault_latched  # the one-process law's wrench is None from here
    assert not rig.call(rig.reset_client).success  # still saturated
    rig.sim.clear_faults()
    samples = rig.node.snapshot().samples
    assert rig.spin_until(lambda: rig.node.snapshot().samples > samples + 20)
    assert rig.node.snapshot().faults & FtFault.SATURATED  # latched
    assert rig.fresh_status(lambda s: s.level == DiagnosticStatus.ERROR and "saturated" in s.message)
    assert int(rig.value("saturated_samples") or 0) >= 1
    assert rig.call(rig.reset_client).success
    assert rig.fresh_status(lambda s: s.level == DiagnosticStatus.OK)
    assert not rig.node.fault_latched


def test_sensor_fault_bit_is_latched_and_not_published(rig: FtRig) -> None:
    assert rig.spin_until(lambda: len(rig.wrenches) > 5)
    rig.sim.inject(Fault.parse("ft_fault"))
    assert rig.spin_until(lambda: rig.node.snapshot().faults & FtFault.SENSOR_FAULT)
    published = rig.node.snapshot().published
    samples = rig.node.snapshot().samples
    assert rig.spin_until(lambda: rig.node.snapshot().samples > samples + 20)
    assert rig.node.snapshot().published == published
    rig.sim.clear_faults()
    assert rig.spin_until(lambda: rig.node.snapshot().published > published)
    assert rig.call(rig.reset_client).success


def test_stale_stream_stops_and_reports_error(make_rig: Callable[..., FtRig]) -> None:
    rig = make_rig(stale_timeout=0.05)
    assert rig.spin_until(lambda: len(rig.wrenches) > 5)
    rig.sim.inject(Fault.parse("ft_stopped"))
    assert rig.spin_until(lambda: rig.node.snapshot().stale)
    assert rig.fresh_status(lambda s: s.level == DiagnosticStatus.ERROR and "stale" in s.message)
    count = len(rig.wrenches)
    assert rig.node.snapshot().stale and len(rig.wrenches) == count  # nothing published while stale
    assert int(rig.value("stale_events") or 0) >= 1
    rig.sim.clear_faults()
    assert rig.spin_until(lambda: len(rig.wrenches) > count + 5)  # resumes on fresh data
    assert not rig.node.snapshot().stale


def test_sequence_gaps_are_counted(rig: FtRig) -> None:
    rig.sim.inject(Fault.parse("drop_frames rate=0.3 can_id=0x1C0"))
    assert rig.spin_until(lambda: rig.node.snapshot().seq_gaps >= 5)
    snap = rig.node.snapshot()
    assert snap.lost_samples >= snap.seq_gaps and snap.unpaired >= 5
    assert rig.fresh_status(lambda s: int(next(kv.value for kv in s.values if kv.key == "seq_gaps")) >= 5)


def test_crc_errors_and_repeated_seq_are_counted(rig: FtRig) -> None:
    rig.sim.inject(Fault.parse("corrupt_frames rate=0.5 can_id=0x1C1"))
    assert rig.spin_until(lambda: rig.node.snapshot().crc_errors + rig.node.snapshot().malformed >= 5)
    rig.sim.clear_faults()
    rig.sim.inject(Fault.parse("stale_counter can_id=0x1C0"))
    assert rig.spin_until(lambda: rig.node.snapshot().counter_errors >= 5)


def test_unknown_ids_are_counted(rig: FtRig) -> None:
    rig.sim.inject(Fault.parse("foreign_frames rate=1 can_id=0x555"))
    assert rig.spin_until(lambda: rig.node.snapshot().unknown_ids >= 10)


def test_receive_thread_survives_a_handler_exception(rig: FtRig, monkeypatch: pytest.MonkeyPatch) -> None:
    core = rig.node._core
    original = core.on_frame
    calls = {"n": 0}

    def flaky(can_id: int, data: bytes, now: float) -> Any:
        calls["n"] += 1
        if calls["n"] <= 3:
            raise RuntimeError("listener blew up")
        return original(can_id, data, now)

    monkeypatch.setattr(core, "on_frame", flaky)
    count = len(rig.wrenches)
    assert rig.spin_until(lambda: len(rig.wrenches) > count + 10)
    assert rig.node._pump is not None and rig.node._pump.handler_errors == 3


def test_missing_calibration_refuses_to_start(config_dir: Path, ros_context: Any) -> None:
    with pytest.raises(FtConfigError):
        FtSensorNode(context=ros_context, parameter_overrides=[Parameter("interface", value="virtual")])


def test_over_the_can_hub(make_rig: Callable[..., FtRig]) -> None:
    with CanHub(host="127.0.0.1", port=0) as hub:
        rig = make_rig(hub=hub)
        assert rig.spin_until(lambda: len(rig.wrenches) > 50, 8.0)
        rig.sim.inject(Fault.parse("ft_saturation"))
        assert rig.spin_until(lambda: rig.node.snapshot().faults & FtFault.SATURATED)
        rig.close()  # before the hub goes


def run_until_logged(command: list[str], text: str, timeout: float = 20.0) -> tuple[bool, int]:
    """Start ``command``, wait (deadline) for ``text`` on its stderr, SIGINT it; (seen, rc)."""
    process = subprocess.Popen(command, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(line) for line in process.stderr or []], daemon=True)
    reader.start()
    seen = False
    deadline = time.monotonic() + timeout
    try:
        while not seen and time.monotonic() < deadline:
            try:
                seen = text in lines.get(timeout=0.1)
            except queue.Empty:
                continue
    finally:
        process.send_signal(signal.SIGINT)
        rc = process.wait(timeout=10.0)
    return seen, rc


def test_executable_takes_ros_args_and_stops_on_sigint(config_dir: Path, repo_root: Path) -> None:
    command = [
        sys.executable,
        str(repo_root / "src/finger_driver/scripts/ft_sensor"),
        "--ros-args",
        *("--params-file", str(config_dir / "hardware.yaml")),
        *("--params-file", str(config_dir / "driver.yaml")),
        *("-p", 'ft_sensor:bus_kwargs:="host=127.0.0.1,port=9,connect_timeout=0.2"'),
    ]
    seen, rc = run_until_logged(command, "cannot open the bus (retrying)")
    assert seen and rc == 0
