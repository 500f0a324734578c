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
adds. Run::

    .venv/bin/python bench/bench_driver_faults.py [--repeats N]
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
from finger_sim.faults import Fault  # noqa: E402
from finger_sim.sim_runner import SimBridgeRunner  # noqa: E402

CONFIG = REPO / "config"
SIM_OVERRIDES = {"gravity": [0.0, 0.0, -9.81]}


class Trial:
    """One sim + driver pair, brought up to active."""

    def __init__(self) -> None:
        self.channel = f"bench-{uuid.uuid4().hex[:8]}"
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
        params.update(interface="virtual", channel=self.channel, bus_kwargs="", diagnostics_period=1.0)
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

    def close(self) -> None:
        self.sim.shutdown()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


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
    ("estop service (not a fault)", "", _estop),
]


def measure(name: str, word: str, inject: Callable[[Trial], None]) -> tuple[float, float] | str:
    """(detect, safe) latencies [s] of one trial, or why it does not count."""
    trial = Trial()
    try:
        if not trial.bring_up():
            snap = trial.node.snapshot()
            return f"bring-up failed: {None if snap is None else snap.fault_reason}"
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
        trial.close()


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=5, help="trials per fault (default 5)")
    args = parser.parse_args()
    ensure_local_ros_env()
    print("bench_driver_faults: fault -> safe-state latency of actuator_driver (real-time sim, virtual bus)")
    machine = f"{platform.node()} {platform.machine()}, {os.cpu_count()} CPUs"
    command = " ".join([sys.executable, *sys.argv])
    load = os.getloadavg()[0]
    print(f"machine: {machine}, Python {platform.python_version()}, load {load:.2f}; command: {command}")
    print(f"{'fault':40s} {'detect median/max [ms]':>24s} {'safe median/max [ms]':>22s}  n")
    discarded: list[str] = []
    for name, word, inject in FAULTS:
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
