"""The one-process inner loop without ROS, for tests: simulator in lock step, driver core
and compliance controller on python-can virtual buses, each in its own thread.

The same pieces as ``finger-stack --lockstep``, minus rclpy: the simulator's real-time
thread (``SimBridgeRunner`` with :class:`~finger_sim.sim_runner.Lockstep`), and a host
thread that reads the bus, feeds :class:`~finger_driver.actuator_core.ActuatorDriverCore`
(its in-cycle law the pure :class:`~finger_control.controller.ComplianceController`) and
sends the command frame that answers each cycle.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can

from finger_control.controller import ComplianceController
from finger_control.controller_settings import ControllerSettings
from finger_control.kinematics import FiveBarGeometry
from finger_control.params_file import load_params
from finger_driver.actuator_core import ActuatorDriverConfig, ActuatorDriverCore, JointSample
from finger_driver.protocol import encode
from finger_sim.sim_runner import CONFIG_FILES, GroundTruth, Lockstep, SimBridgeRunner

CONFIG = Path(__file__).resolve().parents[2] / "config"


class CoreLaw:
    """The pure controller as the driver core's in-cycle law (what the node adapter does)."""

    def __init__(
        self,
        controller: ComplianceController,
        period: float,
        on_command: Callable[[float, ComplianceController, list[float]], None] | None = None,
    ) -> None:
        self.controller = controller
        self.period = period
        self.origin: int | None = None
        self.on_command = on_command

    def on_cycle(self, sample: JointSample) -> Sequence[float] | None:
        if self.origin is None:
            self.origin = sample.cycle
        p = sample.position
        v = sample.velocity
        t = (sample.cycle - self.origin) * self.period
        tau = self.controller.update((p[0], p[2], p[3], p[4]), (v[0], v[2], v[3], v[4]), None, t)
        out = [float(v) for v in tau]
        if self.on_command is not None:
            self.on_command(t, self.controller, out)
        return out

    def on_drives_off(self, reason: str) -> None:
        self.origin = None
        self.controller.reset()


def run_lockstep(
    cycles: int,
    *,
    overrides: dict[str, Any] | None = None,
    pause_every: int = 0,
    pause: float = 0.0,
    max_rtf: float = 0.0,
    hub: bool = False,
    controller_overrides: dict[str, Any] | None = None,
    on_command: Callable[[float, ComplianceController, list[float]], None] | None = None,
) -> list[GroundTruth]:
    """Run the loop in lock step for ``cycles`` armed cycles; return the ground truth of each.

    Args:
        cycles: cycles to record once the lock step is armed.
        overrides: flat parameter overrides for the simulator and the driver (``can.cycle_rate``).
        pause_every: make the host sleep ``pause`` [s] every ``pause_every`` cycles (a loaded
            host); 0: never.
        pause: [s] that sleep.
        controller_overrides: flat controller parameters over config/controller.yaml
            (e.g. ``{"prestress": 0.0}``).
        on_command: called in the host thread with (controller time [s], the controller,
            the torques [N*m]) after every command the controller computes.
    """
    overrides = dict(overrides or {})
    params = load_params([CONFIG / name for name in CONFIG_FILES], node_name="sim")
    params.update(overrides)
    driver_files = [CONFIG / "hardware.yaml", CONFIG / "driver.yaml"]
    driver_params = load_params(driver_files, node_name="actuator_driver")
    # As finger-stack in lock step: the host's silence timeouts raised, the simulator is the
    # clock (config/stack.yaml). At the driver's 50 ms a machine freeze during the test
    # suite latched NO_FEEDBACK, and the torques, hence the physics, differed from cycle 99.
    stack_params = load_params(CONFIG / "stack.yaml", node_name="finger_stack")
    host_timeout = float(stack_params["lockstep_host_timeout"])
    driver_params.update({"feedback_timeout": host_timeout, "command_timeout": host_timeout})
    driver_params.update(overrides)
    shared = load_params(CONFIG / "finger.yaml")
    settings = ControllerSettings.from_params(
        {
            **shared,
            **load_params(CONFIG / "controller.yaml", node_name="compliance_controller"),
            **(controller_overrides or {}),
        }
    )
    controller = ComplianceController(FiveBarGeometry.from_params(shared), settings)
    config = ActuatorDriverConfig.from_params(driver_params)
    law = CoreLaw(controller, 1.0 / config.cycle_rate, on_command)
    core = ActuatorDriverCore(config, controller=law)
    channel = f"lockstep-{uuid.uuid4().hex}"
    truth: list[GroundTruth] = []
    done = threading.Event()
    from contextlib import ExitStack

    from finger_sim.can_hub import CanHub

    with ExitStack() as stack:
        if hub:
            can_hub = CanHub("127.0.0.1", 0).start()
            stack.callback(can_hub.shutdown)
            sim_bus = stack.enter_context(can_hub.local_bus("can0"))
            host_bus = stack.enter_context(
                can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=can_hub.port)
            )
        else:
            sim_bus = stack.enter_context(can.Bus(interface="virtual", channel=channel))
            host_bus = stack.enter_context(can.Bus(interface="virtual", channel=channel))
        runner = SimBridgeRunner.from_params(
            params, sim_bus, seed=int(params.get("seed", 0)), lockstep=Lockstep(timeout=10.0, max_rtf=max_rtf)
        )

        def record(r: SimBridgeRunner) -> None:
            if not r.frozen and not done.is_set():
                truth.append(r.ground_truth())
                if len(truth) >= cycles:
                    done.set()

        runner.add_cycle_hook(record)
        stop = threading.Event()

        def host() -> None:
            enabled = False
            closed = 0
            while not stop.is_set():
                message = host_bus.recv(0.01)
                now = time.monotonic()
                if message is None:
                    core.on_tick(now)
                    continue
                while message is not None:  # read all that waits, then answer the newest cycle
                    core.on_frame(message.arbitration_id, message.data, now, defer=True)
                    message = host_bus.recv(0.0)
                command = core.answer(now)
                if command is None:
                    continue
                can_id, data = encode(command)
                host_bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
                core.on_sent()
                closed += 1
                if not enabled and core.check_ready(now).ok:
                    enabled = core.enable().ok
                if pause_every and closed % pause_every == 0:
                    time.sleep(pause)

        thread = threading.Thread(target=host, daemon=True)
        thread.start()
        runner.start()
        try:
            if not done.wait(120.0):
                raise TimeoutError(f"lock-step loop recorded {len(truth)} of {cycles} cycles in 120 s")
        finally:
            stop.set()
            runner.shutdown()
            thread.join(2.0)
        assert runner.stats().lockstep_timeouts == 0, "the host missed a lock-step answer"
        assert not core.fault_reason, f"the host latched a fault: {core.fault_reason}"
    return truth[:cycles]
