"""Fault-to-safe-state latency of the actuator driver, per fault (printed, not asserted).

Runs the simulated bridge in real time on python-can's in-process ``virtual`` bus and
the ``actuator_driver`` lifecycle node (active, torque enabled) in this process, with
the default parameters of ``config/driver.yaml`` and ``config/hardware.yaml``
(1 kHz cycle, 20 ms bridge watchdog, 50 ms feedback timeout). For each fault, several
times: inject it with the simulator's fault injection and measure

* detect: injection -> the driver latches the fault (the core's fault time), and
* safe:   injection -> the bridge has every drive disabled (first simulated cycle that
  sees it, stamped with the wall clock in the simulator's loop).

The finger lies horizontal (no gravity in its plane) so that a zero command holds it.
Both figures include the simulator's own scheduling on this machine (it shares the
process and the CPU with the driver), so they are upper bounds of what the driver
adds.

A second commander: a third client of the bus sniffs one of the driver's command frames
and sends a forged one (the next counter, correct CRC, drives on, a small torque: the
bridge accepts it) or replays the sniffed one; ``detect`` is then the time from the first
foreign frame to the driver's ``FOREIGN_COMMANDER`` fault. With ``--hub`` every trial runs
over the simulator's CAN hub (socketcand over TCP on 127.0.0.1, the third client
python-can's stock socketcand client), and one more case kills the hub (``BUS_ERROR``:
the end of the stream). Run::

    .venv/bin/python bench/bench_driver_faults.py [--repeats N] [--hub]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
for _pkg in ("finger_control", "finger_driver", "finger_sim"):
    sys.path.insert(0, str(REPO / "src" / _pkg))

import can  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from finger_control.params_file import load_params  # noqa: E402
from finger_control.ros_env import ensure_local_ros_env  # noqa: E402
from finger_driver.actuator_core import DriverMode  # noqa: E402
from finger_driver.actuator_driver_node import ActuatorDriverNode  # noqa: E402
from finger_driver.protocol import TORQUE_COMMAND_ID, TorqueCommand, decode, encode  # noqa: E402
from finger_sim.can_hub import CanHub  # noqa: E402
from finger_sim.faults import Fault  # noqa: E402
from finger_sim.sim_runner import SimBridgeRunner  # noqa: E402

CONFIG = REPO / "config"
SIM_OVERRIDES = {"gravity": [0.0, 0.0, -9.81]}


class Trial:
    """One sim + driver pair, brought up to active (on a virtual bus, or over the CAN hub)."""

    use_hub = False
    """Class-wide: run over the CAN hub (``--hub``)."""

    def __init__(self) -> None:
        self.channel = f"bench-{uuid.uuid4().hex[:8]}"
        self.hub: CanHub | None = CanHub("127.0.0.1", 0).start() if self.use_hub else None
        if self.hub is not None:
            bus = self.hub.local_bus("can0")
        else:
            bus = can.Bus(interface="virtual", channel=self.channel)
        self.sim = SimBridgeRunner.from_config_dir(CONFIG, bus, overrides=SIM_OVERRIDES, own_bus=True)
        self.safe_time: float | None = None
        self.armed = False
        self.sim.add_cycle_hook(self._hook)
        self.sim.start()
        params = load_params(
            [CONFIG / "finger.yaml", CONFIG / "hardware.yaml", CONFIG / "driver.yaml"],
            node_name="actuator_driver",
        )
        if self.hub is not None:
            bus_kwargs = f'{{"host": "127.0.0.1", "port": {self.hub.port}, "tcp_tune": true}}'
            params.update(interface="socketcand", channel="can0", bus_kwargs=bus_kwargs)
        else:
            params.update(interface="virtual", channel=self.channel, bus_kwargs="")
        params.update(diagnostics_period=1.0)
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = ActuatorDriverNode(
            context=self.context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()]
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _hook(self, runner: SimBridgeRunner) -> None:
        if self.armed and self.safe_time is None and not any(runner.bridge.drives[1]):
            self.safe_time = time.monotonic()

    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.005)
        return predicate()

    def bring_up(self) -> bool:
        from rclpy.lifecycle import TransitionCallbackReturn

        if self.node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            return False
        if self.node.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            return False
        return self.spin_until(lambda: all(self.sim.bridge.drives[1]), 3.0) and self.spin_until(
            lambda: self.node.snapshot().cycles > 200, 3.0
        )

    def third_client(self) -> Any:
        """Another node on the same bus."""
        if self.hub is not None:
            return can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=self.hub.port)
        return can.Bus(interface="virtual", channel=self.channel)

    def close(self) -> None:
        self.sim.shutdown()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        if self.hub is not None:
            self.hub.shutdown()


class Commander:
    """A third client that has sniffed one of the driver's command frames (set up before
    the clock starts); :meth:`forge` / :meth:`replay` send one foreign frame."""

    def __init__(self, trial: Trial) -> None:
        self.bus = trial.third_client()
        if trial.hub is not None:
            trial.hub.wait_for_clients(2, 5.0)
        self.sniffed: Any = None
        deadline = time.monotonic() + 5.0
        while self.sniffed is None and time.monotonic() < deadline:
            message = self.bus.recv(0.1)
            if message is not None and message.arbitration_id == TORQUE_COMMAND_ID:
                self.sniffed = message
        if self.sniffed is None:
            raise RuntimeError("no command frame sniffed")
        self.counter = decode(TORQUE_COMMAND_ID, bytes(self.sniffed.data)).counter  # type: ignore[union-attr]

    def forge(self) -> None:
        """The next counter after the sniffed one, correct CRC, drives on, 0.01 N*m."""
        command = TorqueCommand((0.01, 0.0, 0.0, 0.0), (True,) * 4, (self.counter + 1) % 16)
        can_id, data = encode(command)
        self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def replay(self) -> None:
        self.bus.send(self.sniffed)


_PREPARED: dict[int, Commander] = {}
"""The commander of the running trial (prepared before the clock starts)."""


def _prepare_commander(trial: Trial) -> None:
    _PREPARED[id(trial)] = Commander(trial)


def _forge(trial: Trial) -> None:
    _PREPARED[id(trial)].forge()


def _replay(trial: Trial) -> None:
    _PREPARED[id(trial)].replay()


def _kill_hub(trial: Trial) -> None:
    assert trial.hub is not None
    trial.hub.shutdown()  # the bridge's bus goes with it: the drives stop getting commands


def _send_failure(trial: Trial) -> None:
    def broken(msg: Any, timeout: float | None = None) -> None:
        raise can.CanOperationError("transmit failed (bus-off)")

    trial.node._bus.send = broken  # the driver's next command frame fails


def _estop(trial: Trial) -> None:
    from std_srvs.srv import Trigger

    trial.node._on_estop(Trigger.Request(), Trigger.Response())


def _injector(spec: str) -> Callable[[Trial], None]:
    fault = Fault.parse(spec)

    def inject(trial: Trial) -> None:
        trial.sim.inject(fault)

    return inject


SIM_FAULTS = (
    ("corrupt_frames rate=1 can_id=0x181", "BAD_FRAMES"),
    ("stale_counter can_id=0x180", "BAD_FRAMES"),
    ("drop_frames rate=1 can_id=0x181", "NO_FEEDBACK"),
    ("pot_open_wire actuator=2 level=4095", "OUT_OF_RANGE"),
    ("pot_noise_burst actuator=1 std=300", "JUMP"),
    ("locked_actuator actuator=0", "MOTOR_FAULT"),
    ("actuator_no_response actuator=3", "NO_RESPONSE"),
    ("bus_off", "BUS_ERROR"),
    ("bridge_fault", "BRIDGE_FAULT|DRIVE_OFF"),  # the feedback shows the drives off first
    ("reboot", "BRIDGE_REBOOT"),
)
"""Faults injected through the simulator (``finger_sim.faults`` specs) and the words (``|``
separated) one of which the driver's fault reason must carry (else the trial caught
another, spurious, fault)."""

FAULTS: list[tuple[str, str, Callable[[Trial], None]]] = [
    *((spec, word, _injector(spec)) for spec, word in SIM_FAULTS),
    ("send() failure", "SEND_FAILED", _send_failure),
    ("forged 0x100 from a third client", "FOREIGN_COMMANDER", _forge),
    ("replayed 0x100 from a third client", "FOREIGN_COMMANDER", _replay),
    ("estop service (not a fault)", "", _estop),
]
HUB_FAULTS: list[tuple[str, str, Callable[[Trial], None]]] = [
    ("CAN hub killed (end of stream)", "BUS_ERROR", _kill_hub),
]
"""Cases only over the hub (``--hub``)."""

PREPARE: dict[Callable[[Trial], None], Callable[[Trial], None]] = {
    _forge: _prepare_commander,
    _replay: _prepare_commander,
}
"""Set-up of a case done after bring-up, before the clock starts."""


def measure(name: str, word: str, inject: Callable[[Trial], None]) -> tuple[float, float] | str:
    """(detect, safe) latencies [s] of one trial, or why it does not count."""
    trial = Trial()
    try:
        if not trial.bring_up():
            snap = trial.node.snapshot()
            return f"bring-up failed: {None if snap is None else snap.fault_reason}"
        prepare = PREPARE.get(inject)
        if prepare is not None:
            prepare(trial)
        snap = trial.node.snapshot()
        if snap is None or snap.mode is not DriverMode.ENABLED:
            return f"spurious fault before injection: {None if snap is None else snap.fault_reason}"
        with trial.sim.lock:
            trial.armed = True
            t0 = time.monotonic()
        inject(trial)
        estop = name.startswith("estop")
        latched = trial.spin_until(
            lambda: (
                (snap := trial.node.snapshot()) is not None
                and (snap.mode is DriverMode.ESTOP if estop else snap.mode is DriverMode.FAULT)
            ),
            3.0,
        )
        trial.spin_until(lambda: trial.safe_time is not None, 3.0)
        if not latched or trial.safe_time is None:
            return "not detected / not safe within 3 s"
        snap = trial.node.snapshot()
        detect = t0 if estop else snap.fault_time
        if detect is None or not any(w in snap.fault_reason for w in word.split("|")):
            return f"another fault came first: {snap.fault_reason}"
        return detect - t0, trial.safe_time - t0
    finally:
        commander = _PREPARED.pop(id(trial), None)
        if commander is not None:
            commander.bus.shutdown()
        trial.close()


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=5, help="trials per fault (default 5)")
    parser.add_argument("--hub", action="store_true", help="over the CAN hub (socketcand, TCP) instead")
    parser.add_argument("--only", default="", help="run only the faults whose name contains this")
    args = parser.parse_args()
    ensure_local_ros_env()
    Trial.use_hub = args.hub
    transport = "CAN hub, socketcand over TCP" if args.hub else "virtual bus"
    print(f"bench_driver_faults: fault -> safe-state latency of actuator_driver (real-time sim, {transport})")
    machine = f"{platform.node()} {platform.machine()}, {os.cpu_count()} CPUs"
    command = " ".join([sys.executable, *sys.argv])
    load = os.getloadavg()[0]
    print(f"machine: {machine}, Python {platform.python_version()}, load {load:.2f}; command: {command}")
    print(f"{'fault':40s} {'detect median/max [ms]':>24s} {'safe median/max [ms]':>22s}  n")
    discarded: list[str] = []
    cases = FAULTS + (HUB_FAULTS if args.hub else [])
    for name, word, inject in cases:
        if args.only not in name:
            continue
        detects, safes = [], []
        for _ in range(args.repeats):
            result = measure(name, word, inject)
            if isinstance(result, str):
                discarded.append(f"{name}: {result}")
                continue
            detects.append(result[0] * 1e3)
            safes.append(result[1] * 1e3)
        if not detects:
            print(f"{name:40s} {'n/a':>24s} {'n/a':>22s}  0")
            continue
        print(
            f"{name:40s} {statistics.median(detects):11.1f} / {max(detects):7.1f}"
            f"     {statistics.median(safes):9.1f} / {max(safes):7.1f}  {len(detects)}"
        )
    print(f"trials discarded: {len(discarded)}")
    for line in discarded:
        print(f"  {line}")
    print(f"threads alive at exit: {threading.active_count()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
