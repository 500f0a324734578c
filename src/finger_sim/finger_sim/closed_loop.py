"""The inner loop without ROS and without threads: simulator, driver core, F/T core and a
cycle law, stepped by hand one bridge cycle at a time (deterministic, faster than real time).

Per :meth:`ClosedLoop.step`: the simulator runs one cycle (:meth:`SimBridgeRunner.step_cycle`:
it applies the host's last answer, sends the feedback of the state now, steps the plant one
period), then the host reads every frame on the bus (driver core with ``defer=True``, F/T
core, the feedback's status bits), answers the newest cycle (the driver core calls the law)
and sends the command, as ``finger-stack --lockstep`` does on its one-process layout. The F/T
reader is tared once, at rest before the drives come on.

Used by the actuator-failure tests and ``bench/bench_actuator_failure.py``.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from finger_control.controller import ComplianceController
from finger_control.controller_settings import ControllerSettings
from finger_control.failure_detector import FailureDetector
from finger_control.failure_supervisor import FailureStatus, FailureSupervisor
from finger_control.kinematics import FiveBarGeometry
from finger_control.params_file import load_params
from finger_driver.actuator_core import ActuatorDriverConfig, ActuatorDriverCore, JointSample
from finger_driver.ft_core import FtConfig, FtCore
from finger_driver.protocol import FEEDBACK_IDS, ActuatorFeedback, ActuatorStatus, decode, encode
from finger_sim.sim_runner import CONFIG_FILES, GroundTruth, SimBridgeRunner

Quad = tuple[float, float, float, float]
Status4 = tuple[ActuatorStatus, ActuatorStatus, ActuatorStatus, ActuatorStatus]

#: F/T samples averaged by the tare before the drives come on.
_TARE_CYCLES = 120


@dataclass(frozen=True, slots=True)
class LoopCycle:
    """One host cycle of :class:`ClosedLoop`.

    Attributes:
        cycle: host cycles since the loop was built.
        truth: the plant's true state after the simulator's step [SI, base frame].
        sample: the driver's joint sample of this cycle (None before the first complete one).
        command: the torques sent in answer [N*m, actuator order], None when none was sent.
        status: the bridge's status bits of each actuator in this cycle's feedback.
        wrench: the tared F/T force (fx, fy) [N] the tip applies, None before the tare.
        commanding: the law was called this cycle (the drives are on).
    """

    cycle: int
    truth: GroundTruth
    sample: JointSample | None
    command: Quad | None
    status: Status4
    wrench: tuple[float, float] | None
    commanding: bool


class _Law:
    """The controller as the driver core's in-cycle law; ``on_cycle`` is the hook point."""

    def __init__(self, loop: ClosedLoop) -> None:
        self.loop = loop
        self.origin: int | None = None

    def on_cycle(self, sample: JointSample) -> Sequence[float] | None:
        if self.origin is None:
            self.origin = sample.cycle
        t = (sample.cycle - self.origin) * self.loop.period
        self.loop._called = True
        self.loop._sample = sample
        return self.loop.law(sample, t, self.loop.wrench)

    def on_drives_off(self, reason: str) -> None:
        self.origin = None
        self.loop.drives_off_reason = reason
        self.loop.controller.reset()

    def publish(self) -> None:
        """Nothing to publish without ROS."""


#: A cycle law: (sample, law time [s], F/T force or None) -> torques [N*m] or None.
CycleLaw = Callable[[JointSample, float, "tuple[float, float] | None"], "Sequence[float] | None"]


class ClosedLoop:
    """Simulator + driver core + F/T core + compliance controller, stepped by hand.

    Args:
        config_dir: the folder with finger.yaml, hardware.yaml, sim.yaml, driver.yaml,
            controller.yaml.
        sim_overrides: flat overrides of the simulator's (and the driver's) parameters.
        controller_overrides: flat overrides of the controller's parameters.
        law: the cycle law; ``None``: the controller's update with the positions and
            rates of joints 1, 3, 4, 5 (no wrench: the force correction is off by default).
    """

    def __init__(
        self,
        config_dir: str | Path,
        *,
        sim_overrides: Mapping[str, Any] | None = None,
        controller_overrides: Mapping[str, Any] | None = None,
        law: CycleLaw | None = None,
    ) -> None:
        config = Path(config_dir)
        params = load_params([config / name for name in CONFIG_FILES], node_name="sim")
        params.update(sim_overrides or {})
        driver_params = load_params(
            [config / "hardware.yaml", config / "driver.yaml"], node_name="actuator_driver"
        )
        driver_params.update({k: v for k, v in (sim_overrides or {}).items() if k.startswith("can.")})
        ft_params = load_params([config / "hardware.yaml", config / "driver.yaml"], node_name="ft_sensor")
        shared = load_params(config / "finger.yaml")
        ctl = load_params(config / "controller.yaml", node_name="compliance_controller")
        ctl.update(controller_overrides or {})
        self.settings = ControllerSettings.from_params({**shared, **ctl})
        self.geometry = FiveBarGeometry.from_params(shared)
        self.controller = ComplianceController(self.geometry, self.settings)
        self.driver_config = ActuatorDriverConfig.from_params(driver_params)
        self.period = 1.0 / self.driver_config.cycle_rate
        self.law: CycleLaw = law if law is not None else self._default_law
        self.core = ActuatorDriverCore(self.driver_config, controller=_Law(self))
        self.ft = FtCore(FtConfig.from_params(ft_params))
        channel = f"closed-loop-{uuid.uuid4().hex}"
        self._sim_bus = can.Bus(interface="virtual", channel=channel)
        self._host_bus = can.Bus(interface="virtual", channel=channel)
        self.runner = SimBridgeRunner.from_params(params, self._sim_bus, seed=int(params.get("seed", 0)))
        self.wrench: tuple[float, float] | None = None
        self.drives_off_reason: str | None = None
        self._tared = False
        self._enabled = False
        self._cycle = 0
        self._called = False
        self._status: list[ActuatorStatus] = [ActuatorStatus.NONE] * 4
        self._sample: JointSample | None = None

    def _default_law(
        self, sample: JointSample, t: float, wrench: tuple[float, float] | None
    ) -> Sequence[float] | None:
        p, v = sample.position, sample.velocity
        tau = self.controller.update((p[0], p[2], p[3], p[4]), (v[0], v[2], v[3], v[4]), None, t)
        return [float(x) for x in tau]

    def close(self) -> None:
        """Shut the buses down."""
        self.runner.shutdown()
        self._sim_bus.shutdown()
        self._host_bus.shutdown()

    def __enter__(self) -> ClosedLoop:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def step(self) -> LoopCycle:
        """One bridge cycle and the host's answer."""
        runner = self.runner
        runner.step_cycle()
        now = runner.time
        self._called = False
        self._sample = None
        message = self._host_bus.recv(0.0)
        while message is not None:
            can_id, data = message.arbitration_id, bytes(message.data)
            self.core.on_frame(can_id, data, now, defer=True)
            ws = self.ft.on_frame(can_id, data, now)
            if ws is not None and self._tared:
                self.wrench = (ws.wrench[0], ws.wrench[1])
            if can_id in FEEDBACK_IDS:
                frame = decode(can_id, data)
                if isinstance(frame, ActuatorFeedback):
                    for slot, index in enumerate(frame.actuators):
                        self._status[index] = frame.status[slot]
            message = self._host_bus.recv(0.0)
        command = self.core.answer(now)
        sent: Quad | None = None
        if command is not None:
            can_id, data = encode(command)
            self._host_bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            self.core.on_sent()
            tq = command.torques
            sent = (float(tq[0]), float(tq[1]), float(tq[2]), float(tq[3]))
            if not self._tared and self._cycle >= _TARE_CYCLES:
                self._tared = self.ft.tare().ok
            if self._tared and not self._enabled and self.core.check_ready(now).ok:
                self._enabled = self.core.enable().ok
        self._cycle += 1
        s = self._status
        return LoopCycle(
            cycle=self._cycle,
            truth=runner.ground_truth(),
            sample=self._sample,
            command=sent,
            status=(s[0], s[1], s[2], s[3]),
            wrench=self.wrench,
            commanding=self._called,
        )


class SupervisedLoop:
    """:class:`ClosedLoop` with the failure handling of issue 14 in the cycle law.

    Each cycle with the drives on: :meth:`FailureSupervisor.on_cycle` (the detector fed
    with the sample's pose, the torques applied over the last period, the tared F/T force
    and the bridge's status bits of the cycle), then the controller's update; each cycle
    with the drives off: :meth:`FailureSupervisor.on_status`.

    Args:
        config_dir: as :class:`ClosedLoop`.
        detector: the detector, or None (only ``disabled`` actuators are left out).
        disabled: actuators declared out.
        sim_overrides, controller_overrides: as :class:`ClosedLoop`.
        use_force: feed the detector the F/T force (else free space is assumed).
    """

    def __init__(
        self,
        config_dir: str | Path,
        *,
        detector: FailureDetector | None = None,
        disabled: Sequence[int] = (),
        sim_overrides: Mapping[str, Any] | None = None,
        controller_overrides: Mapping[str, Any] | None = None,
        use_force: bool = True,
    ) -> None:
        self.loop = ClosedLoop(
            config_dir, sim_overrides=sim_overrides, controller_overrides=controller_overrides, law=self._law
        )
        self.controller = self.loop.controller
        self.supervisor = FailureSupervisor(self.controller, detector, disabled)
        self._use_force = use_force
        self._status: tuple[int, int, int, int] = (0, 0, 0, 0)
        self._cycle = 0

    def _law(
        self, sample: JointSample, t: float, wrench: tuple[float, float] | None
    ) -> Sequence[float] | None:
        p, v, e = sample.position, sample.velocity, sample.effort
        rates = (v[0], v[2], v[3], v[4])
        force = wrench if self._use_force else None
        self.supervisor.on_cycle(sample.cycle, p, rates, (e[0], e[2], e[3], e[4]), t, force, self._status)
        tau = self.controller.update((p[0], p[2], p[3], p[4]), rates, None, t)
        return [float(x) for x in tau]

    def step(self) -> tuple[LoopCycle, FailureStatus]:
        """One cycle; the failure status after it."""
        cycle = self.loop.step()
        self._cycle += 1
        st = cycle.status
        self._status = (int(st[0]), int(st[1]), int(st[2]), int(st[3]))
        if not cycle.commanding:
            self.supervisor.on_status(self._cycle, self._status, cycle.truth.time)
        return cycle, self.supervisor.status

    def close(self) -> None:
        """Shut the buses down."""
        self.loop.close()

    def __enter__(self) -> SupervisedLoop:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
