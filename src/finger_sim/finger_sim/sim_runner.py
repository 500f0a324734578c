"""The simulated finger behind its bridge, on a python-can bus, without ROS.

:class:`SimBridgeRunner` owns a plant (:class:`finger_sim.plant.FingerPlant`)
and a :class:`finger_sim.bridge.Bridge` and puts the bridge on any python-can
bus: a ``virtual`` bus, a :class:`finger_sim.can_hub.HubBus` of the CAN hub, or
any other interface. Tests and the drivers' tests use it in-process::

    with can.Bus(interface="virtual", channel="t") as bus, \\
         SimBridgeRunner.from_config_dir(config_dir, bus) as sim:
        sim.start()                       # real time, in its own thread
        ...                               # talk to it on another virtual bus "t"

or step it by hand (``sim.step_cycles(n)``: as fast as the CPU goes, frames
exchanged between cycles).

The real-time loop steps one bridge cycle (``1 / can.cycle_rate``) per tick on a
monotonic schedule and waits for the next deadline *in* ``bus.recv``, so a
command is applied when it arrives. On the CAN hub's bus the loop's thread serves
the hub's sockets itself while it runs (``serve_hub``): it waits in the hub's
``select`` and parses the host's frames itself. A tick that starts more than one period late
is an overrun; once it falls ``max_lag`` (default: one period) behind, the loop
drops the backlog instead of catching up: after a stall of the host the plant
goes on at its physical pace (the simulated time then lags the wall clock, which
the real-time factor shows), never in a burst of cycles that would deliver
feedback faster than a real finger moves and leave the commands behind.

Lock-step mode (:class:`Lockstep`, for results that must not depend on the host):
from the host's first command on, the bridge advances one cycle only after a valid
command has arrived since it sent the previous feedback (the host's answer to it),
or after ``timeout`` [s] of wall time (it then runs on, as real hardware would, and
counts it), and never faster than ``max_rtf`` times real time (before that first
command it runs in real time, so that a host can connect and configure; a host that
answers only the newest of the feedback frames waiting for it, as the driver does,
then catches up). Because "a command since the feedback" cannot tell which feedback a
command answers, a host still answering the cycle before would stay one cycle behind,
and a lock step armed in that state runs its commands one cycle later than one armed
in step (seen as a run whose first torque reached the plant one cycle late, about 1 in
40 pairs with a busy core). So while the finger is frozen the loop *settles* before a
feedback whenever the pairing is in doubt: at the host's first command, and whenever a
second command arrives for one feedback (what waits is taken just before each feedback,
so one still in flight then counts too), it sends nothing until no frame has come for
``settle`` [s] of wall time; the host then has answered everything it has seen, and the
next feedback is answered by the command that follows it. Before the host enables the drives the
simulated finger waits, frozen: the plant does not move and every feedback sample
reads the same (the sensor noise restarts from the seed at each one), so the host
configures at its own pace; the first command with a drive enabled *arms* the
lock step: the plant, the sensor noise and the bridge's schedule start from there,
the same in every run. Two runs of the same command then give the same physics,
sample for sample, however the host is loaded (the host must answer each cycle
exactly once and compute its commands from the feedback alone, as the
one-process stack does).
"""

from __future__ import annotations

import bisect
import collections
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import numpy as np
from numpy.typing import NDArray

from finger_control.params_file import load_params
from finger_control.realtime import StallDump, boost_current_thread
from finger_driver.can_bus import open_bus
from finger_driver.protocol import FEEDBACK_IDS
from finger_sim.bridge import Bridge, BridgeConfig, BridgeStats, WireFrame
from finger_sim.can_hub import CanHub, CanHubError, HubBus
from finger_sim.errors import FingerSimError, PlantSingularityError, SimConfigError
from finger_sim.faults import Fault, FaultKind
from finger_sim.log_throttle import ThrottledLog

if TYPE_CHECKING:
    from finger_sim.plant import FingerPlant

LOG = logging.getLogger(__name__)

CONFIG_FILES = ("finger.yaml", "hardware.yaml", "sim.yaml")
"""The params files the simulator reads from a config directory, in order."""
LATENCY_WINDOW = 10_000
"""Cycles over which the host's answer latency is kept (10 s at 1 kHz)."""
OVERSLEEP_MARGIN = 0.2
"""[s] a receive wait that returns this much after its timeout is counted and logged
(``RunnerStats.overslept_receives``)."""
WAKE_PERIOD = 0.02
"""[s] how often the wait watchdog looks at the loop thread's receive wait."""
WAKE_MARGIN = 0.03
"""[s] a receive wait this far past its timeout is ended by the watchdog
(``RunnerStats.woken_waits``)."""
LATE_LOG_THRESHOLD = 0.01
"""[s] in real time, a cycle that starts this late is logged (rate-limited, with its
count): the simulator's process, or its CPU, stood still that long, and the bridge's
frames of that time went out late. Ten 1 kHz cycles; the bridge's command watchdog is
20 ms, the driver's feedback timeout 50 ms. A run's last diagnostics can come before
such a stall (they go out once a second), so the log is what tells it afterwards."""
LATE_LOG_INTERVAL = 1.0
"""[s] shortest time between two of those lines (the others are counted in the next)."""

FloatArray = NDArray[np.float64]


class SimRunnerError(FingerSimError, RuntimeError):
    """The simulation loop stopped on an error (kept in :attr:`SimBridgeRunner.error`)."""


@dataclass(frozen=True, slots=True)
class Lockstep:
    """The lock-step mode (see the module docstring).

    Attributes:
        timeout: [s] wall time a cycle waits for the host's answer before running on.
        max_rtf: highest real-time factor (1.0: never faster than real time; 0: as
            fast as the host answers).
        settle: [s] wall time without a frame from the host after which a frozen
            finger's pairing of feedback and answer is taken as settled (see the module
            docstring); 0: never settle.
    """

    timeout: float = 0.1
    max_rtf: float = 1.0
    settle: float = 0.1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timeout) and self.timeout > 0.0):
            raise SimConfigError(f"lockstep timeout must be positive [s], got {self.timeout!r}")
        if not (math.isfinite(self.max_rtf) and self.max_rtf >= 0.0):
            raise SimConfigError(f"lockstep max_rtf must be >= 0 (0 = unpaced), got {self.max_rtf!r}")
        if not (math.isfinite(self.settle) and 0.0 <= self.settle <= self.timeout):
            raise SimConfigError(
                f"lockstep settle must be within 0 .. timeout ({self.timeout}) [s], got {self.settle!r}"
            )


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """The plant's true state at one instant (what ``/sim/*`` publishes).

    Attributes:
        time: simulated time [s].
        joint_angles: theta1..theta5 [rad].
        joint_velocities: [rad/s], joints 1..5.
        joint_torques: torques the gears apply at joints 1, 3, 4, 5 [N*m].
        tip: fingertip (x, y) [m, base frame].
        contact_wrench: wrench the tip applies to the wall (Fx, Fy, Fz [N], Tx, Ty, Tz
            [N*m]), F/T sensor frame.
    """

    time: float
    joint_angles: tuple[float, ...]
    joint_velocities: tuple[float, ...]
    joint_torques: tuple[float, ...]
    tip: tuple[float, float]
    contact_wrench: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class RunnerStats:
    """Timing of the simulation loop.

    Attributes:
        cycles: bridge cycles stepped.
        sim_time: simulated time [s].
        wall_time: [s] since :meth:`SimBridgeRunner.start` (0 when stepped by hand).
        real_time_factor: simulated over wall time since start (1.0 = real time).
        window_rtf: the same over the last ``stats_window`` seconds.
        overruns: ticks that started more than one period late.
        slips: times the loop dropped its backlog (fell ``max_lag`` behind).
        max_lateness: [s] worst tick start delay.
        mean_cycle_cost: [s] mean CPU time of one cycle (plant + bridge + sends), the
            stepping thread's own (``time.thread_time``): what a cycle needs on an idle core.
        rx_frames: frames read from the bus.
        tx_frames: frames written to the bus.
        send_errors: ``bus.send`` failures (frames lost on our side).
        lockstep: whether the lock-step mode is on.
        lockstep_armed: whether it started (the host enabled the drives).
        lockstep_timeouts: cycles that ran on without the host's answer.
        lockstep_start: [s] simulated time at which the lock step started (NaN before).
        lockstep_settles: times the frozen finger settled the pairing of feedback and
            answer (:attr:`Lockstep.settle`).
        overslept_receives: receive waits that returned more than
            :data:`OVERSLEEP_MARGIN` after the timeout they were given (each is logged).
        max_oversleep: [s] the longest such overrun.
        woken_waits: receive waits the wait watchdog found :data:`WAKE_MARGIN` past
            their timeout and woke (a loop thread merely kept off the CPU that long, with
            its wait over, counts too); logged at the 1st, 10th, 100th and every 1000th.
    """

    cycles: int
    sim_time: float
    wall_time: float
    real_time_factor: float
    window_rtf: float
    overruns: int
    slips: int
    max_lateness: float
    mean_cycle_cost: float
    rx_frames: int
    tx_frames: int
    send_errors: int
    lockstep: bool = False
    lockstep_armed: bool = False
    lockstep_timeouts: int = 0
    lockstep_start: float = math.nan
    lockstep_settles: int = 0
    overslept_receives: int = 0
    max_oversleep: float = 0.0
    woken_waits: int = 0


def _to_message(frame: WireFrame) -> can.Message:
    if frame.is_error:
        return can.Message(
            arbitration_id=frame.can_id, is_error_frame=True, is_extended_id=False, data=frame.data
        )
    return can.Message(arbitration_id=frame.can_id, is_extended_id=False, data=frame.data)


class SimBridgeRunner:
    """Plant + bridge on a python-can bus, stepped by hand or in a real-time thread.

    Args:
        plant: the simulated finger.
        bus: the bus the bridge talks on (not shut down by the runner unless
            ``own_bus``).
        config: the bridge's timing and limits.
        seed: seed of the bridge's fault randomness.
        own_bus: shut the bus down in :meth:`shutdown`.
        max_lag: [s] backlog beyond which the real-time loop drops it instead of catching
            up; ``None``: one period (no burst of cycles at all).
        min_gap: [s] real time: the shortest time from one cycle's feedback to the start
            of the next (a late cycle is caught up over the following cycles, never by
            handing the host a short cycle); 0: none (the next cycle starts on schedule).
        stats_window: [s] window of :attr:`RunnerStats.window_rtf`.
        lockstep: the lock-step mode, or ``None`` (real time).
        serve_hub: on a :class:`~finger_sim.can_hub.HubBus`, the real-time loop's thread
            serves the hub's sockets itself while it runs (:meth:`CanHub.serve_here
            <finger_sim.can_hub.CanHub.serve_here>`): it waits for the host's frames in
            the hub's ``select`` and parses them itself, so no second thread has to wake
            or hold the interpreter when a cycle is due; ``False``: the hub thread serves.
    """

    def __init__(
        self,
        plant: FingerPlant,
        bus: can.BusABC,
        config: BridgeConfig,
        *,
        seed: int = 0,
        own_bus: bool = False,
        max_lag: float | None = None,
        min_gap: float = 0.0,
        stats_window: float = 1.0,
        lockstep: Lockstep | None = None,
        serve_hub: bool = True,
    ) -> None:
        self.plant = plant
        self.bus = bus
        self.bridge = Bridge(plant, config, seed=seed)
        self._seed = seed
        self._lockstep = lockstep
        self._armed = False
        self._gating = False  # lock step: from the host's first command on, every cycle waits for it
        self._answered = False
        self._lockstep_timeouts = 0
        self._lockstep_start = math.nan
        self._accepted_at_feedback = 0
        self._accepted_seen = 0  # commands counted by _handle so far
        self._settle_due = False  # lock step, frozen: which feedback the host answers is in doubt
        self._settles = 0
        self._feedback_sent_at: float | None = None
        self._answer_latency: collections.deque[float] = collections.deque(maxlen=LATENCY_WINDOW)
        self._late_answers = 0
        self._overslept = 0
        self._max_oversleep = 0.0
        # (number, [s] monotonic end) of the loop thread's receive wait now; one attribute,
        # so the watchdog reads both at once.
        self._wait: tuple[int, float] = (0, math.inf)
        self._woken = 0
        self._watchdog: threading.Thread | None = None
        # The sensor noise's generator as it starts, to restart it in lock step.
        self._noise_start = plant.noise_state()
        self.lock = threading.RLock()
        """Held while the loop steps; hold it to read or change the plant from another thread."""
        self._own_bus = own_bus
        # The hub the loop thread serves while it runs (serve_hub), and CanHub.serve meanwhile.
        self._hub: CanHub | None = bus.hub if serve_hub and isinstance(bus, HubBus) else None
        self._serve: Callable[[float], None] | None = None
        self._period = 1.0 / config.cycle_rate
        self._max_lag = self._period if max_lag is None else max_lag
        self._min_gap = min_gap
        self._window = stats_window
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False
        self.error: BaseException | None = None
        """The exception that stopped the real-time loop, if any."""
        self._cycles = 0
        self._overruns = 0
        self._slips = 0
        self._max_late = 0.0
        self._late_log = ThrottledLog(LOG, LATE_LOG_INTERVAL)
        self._cost = 0.0
        self._rx = 0
        self._tx = 0
        self._send_errors = 0
        self._wall_start: float | None = None
        self._sim_start = 0.0
        self._samples: list[tuple[float, float]] = []
        self._hooks: list[Callable[[SimBridgeRunner], None]] = []
        self._step_pending = False  # the feedback of this cycle went out, its plant step not yet
        self._step_frozen = False
        # (simulated time [s], fx [N], fy [N]) of external forces to come, in time order.
        self._force_schedule: list[tuple[float, float, float]] = []
        self.plant_error: PlantSingularityError | None = None
        """Set when the plant jammed at a singular pose (see :meth:`step_cycle`)."""
        angles = plant.joint_angles()
        self._initial_pose = (float(angles[0]), float(angles[2]))
        self._time = plant.time
        with self.lock:
            self.bridge.power_on(self._time)

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_params(
        cls,
        params: Mapping[str, Any],
        bus: can.BusABC,
        seed: int = 0,
        own_bus: bool = False,
        lockstep: Lockstep | None = None,
        *,
        max_lag: float | None = None,
        min_gap: float = 0.0,
    ) -> SimBridgeRunner:
        """Build plant and bridge from flat parameters (``geometry.*``, ``can.*``,
        ``actuators.*``, ``pots.*``, ``ft.*`` and the ``sim`` node's).

        Raises:
            SimConfigError: a parameter is missing or invalid.
        """
        from finger_sim.plant import FingerPlant

        return cls(
            FingerPlant(params),
            bus,
            BridgeConfig.from_params(params),
            seed=seed,
            own_bus=own_bus,
            lockstep=lockstep,
            max_lag=max_lag,
            min_gap=min_gap,
        )

    @classmethod
    def from_config_dir(
        cls,
        config_dir: str | Path,
        bus: can.BusABC,
        overrides: Mapping[str, Any] | None = None,
        seed: int = 0,
        own_bus: bool = False,
        *,
        min_gap: float = 0.0,
    ) -> SimBridgeRunner:
        """Build from ``finger.yaml``, ``hardware.yaml`` and ``sim.yaml`` in ``config_dir``,
        with flat ``overrides`` on top (e.g. ``{"can.cycle_rate": 500.0}``); ``min_gap`` as
        the constructor's.

        Raises:
            SimConfigError: a parameter is missing or invalid.
            ParamsFileError: a file is missing or not a params file.
        """
        params = load_params([Path(config_dir) / name for name in CONFIG_FILES], node_name="sim")
        params.update(overrides or {})
        return cls.from_params(params, bus, seed=seed, own_bus=own_bus, min_gap=min_gap)

    # ------------------------------------------------------------------ stepping

    @property
    def period(self) -> float:
        """[s] one bridge cycle."""
        return self._period

    @property
    def max_lag(self) -> float:
        """[s] how late a real-time cycle may start and keep its place on the schedule."""
        return self._max_lag

    @property
    def min_gap(self) -> float:
        """[s] shortest time from a real-time cycle's feedback to the next cycle's start."""
        return self._min_gap

    def add_cycle_hook(self, hook: Callable[[SimBridgeRunner], None]) -> None:
        """Call ``hook(runner)`` after every cycle, in the loop thread, with the lock held
        (keep it short)."""
        self._hooks.append(hook)

    def _handle(self, message: can.Message, now: float) -> None:
        self._rx += 1
        bridge = self.bridge
        bridge.receive(
            message.arbitration_id,
            bytes(message.data),
            now,
            is_error=bool(message.is_error_frame),
            is_extended=bool(message.is_extended_id or message.is_remote_frame),
        )
        accepted = bridge.accepted_commands
        if accepted == self._accepted_seen:
            return
        new = accepted - self._accepted_seen
        self._accepted_seen = accepted
        if not self._answered and accepted != self._accepted_at_feedback:
            self._answered = True
            new -= 1
            if self._feedback_sent_at is not None:
                self._answer_latency.append(time.monotonic() - self._feedback_sent_at)
        if self._lockstep is not None and self._answered:
            if not self._gating or (new > 0 and not self._armed):
                # The first command, or a second one for one feedback: settle before the next.
                self._settle_due = True
            self._gating = True
            if not self._armed and any(bridge.drives[1]):
                self._arm()

    def _arm(self) -> None:
        """Start the lock step: the first command with a drive enabled arrived."""
        self._armed = True
        self._settle_due = False  # the pairing matters only until now
        self._lockstep_start = self.plant.time
        self.plant.restore_noise(self._noise_start)
        self.bridge.restart_schedule(self._time, self._seed)
        LOG.info("lock step armed at simulated time %.4f s", self.plant.time)

    def _gating_any(self) -> bool:
        """Whether the host has answered any cycle yet (before that nothing counts as late)."""
        return bool(self._answer_latency)

    def answer_latency(self) -> tuple[float, float, float, int, int]:
        """The host's answers to the feedback, over the last ``LATENCY_WINDOW`` cycles.

        Returns:
            (p50, p99, max) [s] from sending a cycle's feedback to the command that
            answered it, the answers counted, and the cycles that stepped before their
            answer had arrived (the plant ran on an older command) since the start.
        """
        with self.lock:  # a copy under the lock (the loop waits for it), the sort outside
            values = list(self._answer_latency)
            late = self._late_answers
        values.sort()
        if not values:
            return math.nan, math.nan, math.nan, 0, late
        def pct(p: float) -> float:
            return values[min(len(values) - 1, int(p * len(values)))]
        return pct(0.5), pct(0.99), values[-1], len(values), late

    @property
    def frozen(self) -> bool:
        """Lock step before the host enabled the drives: the plant waits, unmoved."""
        return self._lockstep is not None and not self._armed

    def _take_in(self) -> None:
        """Serving the hub: parse what its sockets hold into the bus's queue (outside
        the runner's lock: a flood of frames is parsed without holding it)."""
        if self._serve is not None:
            self._serve(0.0)

    def _drain(self) -> None:
        while True:
            message = self.bus.recv(timeout=0.0)
            if message is None:
                return
            self._handle(message, self._time)

    def _send(self, frames: list[WireFrame]) -> None:
        if not frames:
            return
        if isinstance(self.bus, HubBus):
            try:
                self.bus.send_many([_to_message(frame) for frame in frames])
                self._tx += len(frames)
            except can.CanError as err:
                self._send_failed(len(frames), frames[0].can_id, err)
            return
        for frame in frames:
            try:
                self.bus.send(_to_message(frame))
                self._tx += 1
            except (can.CanError, OSError, ValueError) as err:
                self._send_failed(1, frame.can_id, err)

    def _send_failed(self, count: int, can_id: int, err: Exception) -> None:
        before = self._send_errors
        self._send_errors += count
        if before == 0 or self._send_errors // 1000 != before // 1000:
            LOG.warning("bridge: sending 0x%X failed (%d frames so far): %s", can_id, self._send_errors, err)

    @property
    def time(self) -> float:
        """[s] the simulated time of the bridge (the plant's, while it is not jammed)."""
        return self._time

    def step_cycle(self) -> None:
        """One bridge cycle: read what the bus holds (the host's answer to the last
        feedback is applied now), send the bridge's frames (the feedback samples the
        finger as it is at the start of the cycle), then step the plant by one period.

        So the host has a whole period to answer a feedback before the step that its
        command acts in, and the command computed from the sample taken at ``t`` acts
        over ``[t + T, t + 2 T]``: one cycle of delay, as a digital loop with a
        zero-order hold has (and the same in real time and in lock step).

        The loop runs the two halves apart (:meth:`_send_feedback`, then
        :meth:`_step_plant`). In real time the step comes right after the feedback went
        out, while the host computes its answer: where it came before, when the answer
        arrived (0.4-0.9 ms into a 1 ms cycle), its 0.15-0.2 ms often ran past the next
        deadline and made that feedback late (the README's *The simulator* has the
        figures). In lock step it comes when the answer arrives (before the answer is
        applied) or at the next deadline. Either way it uses only the commands applied
        before the feedback: the same physics.

        If the plant reaches a singular pose (:class:`PlantSingularityError`) it stays
        there (:attr:`plant_error` set) and the bridge reports ``FAULT`` with every
        drive off, as a jammed mechanism would; :meth:`reset_plant` recovers.
        """
        self._send_feedback()
        self._step_plant()

    def _send_feedback(self) -> None:
        """The first half of a cycle: the waiting frames applied, the feedback sent (the
        step of the cycle before first, if it is still due)."""
        self._step_plant()
        self._take_in()
        start = time.thread_time()
        with self.lock:
            self._drain()
            if self._feedback_sent_at is not None and not self._answered and self._gating_any():
                self._late_answers += 1  # this step runs on the command of an older cycle
            frozen = self.frozen
            if frozen:
                # Every waiting sample reads the same: the noise restarts from the seed.
                self.plant.restore_noise(self._noise_start)
            frames = self.bridge.tick(self._time)
            self._send(frames)
            self._accepted_at_feedback = self.bridge.accepted_commands
            self._answered = False
            self._feedback_sent_at = (
                time.monotonic() if any(f.can_id == FEEDBACK_IDS[-1] for f in frames) else None
            )
            self._step_frozen = frozen
            self._step_pending = True
        self._cost += time.thread_time() - start

    def _step_plant(self) -> None:
        """The second half: the plant stepped one period on the commands applied before
        the feedback went out, the clock advanced, the hooks called (no-op when done)."""
        if not self._step_pending:
            return
        start = time.thread_time()
        with self.lock:
            self._step_pending = False
            if not self._step_frozen and self.plant_error is None:
                self._apply_due_forces()
                try:
                    self.plant.step(self._period)
                except PlantSingularityError as err:
                    self.plant_error = err
                    LOG.error("plant jammed: %s; the bridge reports FAULT until reset_plant()", err)
                    self.bridge.inject(Fault(FaultKind.BRIDGE_FAULT), self._time)
            self._time += self._period
            self._cycles += 1
            for hook in self._hooks:
                hook(self)
        self._cost += time.thread_time() - start

    def reset_plant(self) -> None:
        """Put the links back at the start pose at rest, clear every fault (plant and
        bridge) and the jam; the bridge then needs an all-clear command to enable."""
        with self.lock:
            self.bridge.clear()
            self.plant.set_state(self._initial_pose, (0.0, 0.0))
            self.plant.time = self._time
            self.plant_error = None

    def step_cycles(self, count: int) -> None:
        """``count`` cycles back to back (faster than real time)."""
        for _ in range(count):
            self.step_cycle()

    def step_until(self, predicate: Callable[[], bool], timeout: float, max_cycles: int = 1_000_000) -> bool:
        """Step cycles as fast as possible until ``predicate()`` holds, or ``timeout``
        [s] of simulated time passed.

        Returns:
            Whether the predicate holds.
        """
        deadline = self._time + timeout
        for _ in range(max_cycles):
            if predicate():
                return True
            if self._time >= deadline:
                break
            self.step_cycle()
        return bool(predicate())

    # ------------------------------------------------------------------ real time

    def start(self) -> SimBridgeRunner:
        """Run in real time in a daemon thread until :meth:`stop`.

        Raises:
            SimRunnerError: already shut down.
        """
        if self._closed:
            raise SimRunnerError("the runner was shut down")
        if self._thread is not None and self._thread.is_alive():
            return self
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="sim-bridge", daemon=True)
        self._thread.start()
        watching = self._watchdog is not None and self._watchdog.is_alive()
        if callable(getattr(self.bus, "wake", None)) and not watching:
            self._watchdog = threading.Thread(target=self._watch_waits, name="sim-wait-watchdog", daemon=True)
            self._watchdog.start()
        return self

    def _watch_waits(self) -> None:
        """End a receive wait of the loop thread that is :data:`WAKE_MARGIN` past its
        timeout (the bus's ``wake``). Two lock-step runs saw the loop thread stay 1 and
        3 s in a wait of at most a period, until a frame from the host woke it (the host
        had faulted on the silence by then); a wake-up is what such a frame did."""
        wake = self.bus.wake
        clock = time.monotonic
        woken = -1  # the number of the last wait woken: each at most once
        while not self._stop.is_set():
            time.sleep(WAKE_PERIOD)  # not a timed lock wait: the kind that got stuck
            number, until = self._wait
            late = clock() - until
            if late > WAKE_MARGIN and number != woken:
                woken = number
                self._woken += 1
                wake()
                if self._woken in (1, 10, 100) or self._woken % 1000 == 0:
                    LOG.warning(
                        "the loop thread's receive wait was %.0f ms past its timeout: woken (%d so far)",
                        late * 1e3,
                        self._woken,
                    )

    @property
    def running(self) -> bool:
        """Whether the real-time thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def _loop(self) -> None:
        boost_current_thread()  # above the node's executor when the process runs real-time
        period = self._period
        clock = time.monotonic
        lockstep = self._lockstep
        min_gap = self._min_gap
        stall = StallDump()
        hub = self._hub
        try:
            if hub is not None and hub.running:
                try:
                    hub.serve_here()  # waits for the hub's thread to hand over: not a late cycle
                    self._serve = hub.serve
                except CanHubError as err:  # served elsewhere: wait on the bus's queue
                    LOG.warning("the loop thread does not serve the CAN hub: %s", err)
            self._wall_start = clock()
            self._sim_start = self._time
            self._samples = [(self._wall_start, self._time)]
            deadline = self._wall_start
            worst_late, worst_at = 0.0, 0.0  # [s] the latest cycle start since the last line, and when
            while not self._stop.is_set():
                stall.arm()
                now = clock()
                late = now - deadline
                self._max_late = max(self._max_late, late)
                if late > period:
                    self._overruns += 1
                    if late > LATE_LOG_THRESHOLD and lockstep is None:
                        # The line names the worst since the last one, and when it began (the
                        # others are counted).
                        if late > worst_late:
                            worst_late, worst_at = late, time.time() - late
                        if self._late_log.event(
                            "late",
                            logging.WARNING,
                            f"a bridge cycle started {worst_late * 1e3:.1f} ms late (due at wall clock "
                            f"{worst_at:.3f} s): the simulator's process stood still (held off its CPU) "
                            "that long, and its frames went out late",
                        ):
                            worst_late = 0.0
                if late > self._max_lag:
                    self._slips += 1
                    deadline = now
                if lockstep is not None and lockstep.settle > 0.0 and self.frozen:
                    # What waits is taken first, so that a command already in counts now.
                    self._step_plant()
                    self._take_in()
                    with self.lock:
                        self._drain()
                    if self._settle_due and self.frozen:
                        self._settle(lockstep.settle)
                        deadline = clock()  # a settle is no lateness of the bridge
                        stall.arm()  # nor a hang
                self._send_feedback()  # after the last cycle's step, if no answer triggered it
                sent = clock()
                self._sample(sent)
                if lockstep is None:
                    self._step_plant()  # now, while the host answers (step_cycle)
                if lockstep is not None and self._gating:
                    self._await_answer(lockstep.timeout)
                    if lockstep.max_rtf <= 0.0:
                        deadline = clock()
                        continue
                    deadline += period / lockstep.max_rtf
                else:
                    deadline += period
                    if min_gap:
                        # Caught up over the next cycles, not by one short cycle for the host.
                        deadline = max(deadline, sent + min_gap)
                self._receive_until(deadline)
        except Exception as err:  # the loop must not die silently
            self.error = err
            LOG.exception("simulation loop stopped")
        finally:
            stall.disarm()
            self._late_log.flush()
            if self._serve is not None:
                self._serve = None
                assert hub is not None
                hub.serve_in_thread()

    def _receive_until(self, deadline: float, until_answered: bool = False) -> bool:
        """Take frames until ``deadline`` (monotonic [s]), or until the host answered.

        Returns:
            Whether the host answered the last feedback (lock step).
        """
        clock = time.monotonic
        while not self._stop.is_set():
            if until_answered and self._answered:
                return True
            remaining = deadline - clock()
            if remaining <= 0.0:
                break
            asked = clock()
            number = self._wait[0] + 1
            self._wait = (number, asked + remaining)
            try:
                if self._serve is None:
                    message = self.bus.recv(timeout=remaining)
                else:
                    message = self.bus.recv(timeout=0.0)
                    if message is None:
                        self._serve(remaining)
                        message = self.bus.recv(timeout=0.0)
            finally:
                self._wait = (number, math.inf)
            took = clock() - asked
            if took - remaining > OVERSLEEP_MARGIN:  # rare: the call only then
                self._note_oversleep(remaining, took, message is not None)
            if message is not None:
                self._step_plant()  # on the commands before this one: the step the feedback promised
                with self.lock:
                    self._handle(message, self._time)
        return self._answered

    def _note_oversleep(self, asked: float, took: float, framed: bool) -> None:
        """Count and log a receive wait of ``asked`` [s] that took ``took`` [s], more than
        :data:`OVERSLEEP_MARGIN` over (whether or not it ended with a frame: one that
        came after the timeout should not have ended it). Lock-step runs saw the
        simulator silent for 1-3 s with this thread inside a wait of at most a period
        (its stack dump) until a frame from the host woke it; this says how long each
        such wait really took."""
        self._overslept += 1
        self._max_oversleep = max(self._max_oversleep, took - asked)
        LOG.warning(
            "a receive wait of %.3f ms took %.1f ms and ended %s (%d so far)",
            asked * 1e3,
            took * 1e3,
            "with a frame" if framed else "without one",
            self._overslept,
        )

    def _settle(self, quiet: float) -> None:
        """Lock step, finger frozen: take the host's frames until none has come for
        ``quiet`` [s] (at most the lock-step timeout), so that every command answering an
        earlier feedback is in before the next feedback goes out (module docstring)."""
        assert self._lockstep is not None
        clock = time.monotonic
        give_up = clock() + self._lockstep.timeout
        self._settles += 1
        while not self._stop.is_set():
            before = self._rx
            self._receive_until(min(clock() + quiet, give_up))
            if self._rx == before or clock() >= give_up or self._armed:
                break
        self._settle_due = False

    def _await_answer(self, timeout: float) -> None:
        """Lock step: wait until a valid command arrived since the last feedback, or
        ``timeout`` [s] (counted; the bridge then runs on)."""
        answered = self._receive_until(time.monotonic() + timeout, until_answered=True)
        if not answered and not self._stop.is_set():
            self._lockstep_timeouts += 1
            if self._lockstep_timeouts in (1, 10, 100) or self._lockstep_timeouts % 1000 == 0:
                LOG.warning(
                    "lock step: no answer to a feedback cycle within %.3f s (%d so far): running on (%s)",
                    timeout,
                    self._lockstep_timeouts,
                    self.bridge.stats(),
                )

    def _sample(self, wall: float) -> None:
        samples = self._samples
        samples.append((wall, self._time))
        if wall - samples[0][0] > 2.0 * self._window:
            cut = 0
            while cut < len(samples) - 2 and wall - samples[cut + 1][0] > self._window:
                cut += 1
            del samples[:cut]

    def stop(self) -> None:
        """Stop the real-time thread (idempotent); the runner can be started again.
        An error that stopped the loop stays in :attr:`error`."""
        self._stop.set()
        if callable(getattr(self.bus, "wake", None)):
            self.bus.wake()  # a stuck wait ends now, not only at the join's timeout
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._watchdog is not None:
            self._watchdog.join(timeout=1.0)
            self._watchdog = None

    def shutdown(self) -> None:
        """Stop and, if it owns it, shut the bus down (idempotent)."""
        if self._closed:
            return
        self.stop()
        self._closed = True
        if self._own_bus:
            self.bus.shutdown()

    def __enter__(self) -> SimBridgeRunner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    # ------------------------------------------------------------------ access

    def stats(self) -> RunnerStats:
        """Loop timing and traffic so far."""
        wall = 0.0 if self._wall_start is None else time.monotonic() - self._wall_start
        sim_elapsed = self._time - self._sim_start
        samples = list(self._samples)
        window_rtf = math.nan
        if len(samples) >= 2 and samples[-1][0] > samples[0][0]:
            window_rtf = (samples[-1][1] - samples[0][1]) / (samples[-1][0] - samples[0][0])
        return RunnerStats(
            cycles=self._cycles,
            sim_time=self._time,
            wall_time=wall,
            real_time_factor=sim_elapsed / wall if wall > 0.0 else math.nan,
            window_rtf=window_rtf,
            overruns=self._overruns,
            slips=self._slips,
            max_lateness=self._max_late,
            mean_cycle_cost=self._cost / self._cycles if self._cycles else math.nan,
            rx_frames=self._rx,
            tx_frames=self._tx,
            send_errors=self._send_errors,
            lockstep=self._lockstep is not None,
            lockstep_armed=self._armed,
            lockstep_timeouts=self._lockstep_timeouts,
            lockstep_start=self._lockstep_start,
            lockstep_settles=self._settles,
            overslept_receives=self._overslept,
            max_oversleep=self._max_oversleep,
            woken_waits=self._woken,
        )

    def bridge_stats(self) -> BridgeStats:
        """The bridge's counters."""
        with self.lock:
            return self.bridge.stats()

    def ground_truth(self) -> GroundTruth:
        """The plant's true state now."""
        with self.lock:
            plant = self.plant
            tip = plant.tip()
            return GroundTruth(
                time=plant.time,
                joint_angles=tuple(float(v) for v in plant.joint_angles()),
                joint_velocities=tuple(float(v) for v in plant.joint_velocities()),
                joint_torques=tuple(float(v) for v in plant.applied_torques()),
                tip=(float(tip[0]), float(tip[1])),
                contact_wrench=tuple(float(v) for v in plant.contact_wrench()),
            )

    def set_external_force(self, fx: float, fy: float) -> None:
        """Force on the fingertip (fx, fy) [N, base frame], held until changed.

        Raises:
            SimConfigError: not finite.
        """
        with self.lock:
            self.plant.set_external_force((fx, fy))

    def schedule_external_force(self, at: float, fx: float, fy: float) -> None:
        """Force (fx, fy) [N, base frame] on the fingertip from simulated time ``at`` [s,
        the plant's clock] on, held until the next change: the step that starts at or
        after ``at`` is the first under it (a whole cycle, the same in every lock-step
        run). A time already past takes effect at the next step.

        Raises:
            SimConfigError: a value is not finite.
        """
        if not all(math.isfinite(v) for v in (at, fx, fy)):
            raise SimConfigError(f"external force ({fx!r}, {fy!r}) N at {at!r} s: not finite")
        with self.lock:
            bisect.insort(self._force_schedule, (float(at), float(fx), float(fy)))

    @property
    def scheduled_forces(self) -> int:
        """External force changes scheduled and not yet applied."""
        with self.lock:
            return len(self._force_schedule)

    def _apply_due_forces(self) -> None:
        """Apply the scheduled forces due at the start of this step (lock held)."""
        schedule = self._force_schedule
        # Half a period of slack: a force stamped on a cycle boundary acts from that cycle.
        now = self.plant.time + 0.5 * self._period
        while schedule and schedule[0][0] <= now:
            _, fx, fy = schedule.pop(0)
            self.plant.set_external_force((fx, fy))

    def inject(self, fault: Fault) -> None:
        """Inject a fault now (simulated time).

        Raises:
            SimConfigError: the plant rejects its values.
        """
        with self.lock:
            self.bridge.inject(fault, self._time)

    def clear_faults(self, fault: Fault | FaultKind | None = None) -> None:
        """Clear one fault, every fault of a kind, or (``None``) all."""
        with self.lock:
            self.bridge.clear(fault)

    def faults(self) -> tuple[Fault, ...]:
        """The faults in force."""
        with self.lock:
            return self.bridge.faults


# ---------------------------------------------------------------------- transports

TRANSPORT_HUB = "hub"
"""Transport name: start the CAN hub and join it in-process."""
TRANSPORT_VIRTUAL = "virtual"
"""Transport name: python-can's in-process virtual bus."""


@dataclass(slots=True)
class Transport:
    """The bus the bridge talks on, and the hub behind it if the sim started one.

    Attributes:
        bus: the bridge's bus.
        hub: the CAN hub (transport ``hub``), else ``None``.
        description: where clients connect, for logs and diagnostics.
    """

    bus: can.BusABC
    hub: CanHub | None
    description: str

    def shutdown(self) -> None:
        """Shut the bus and the hub down (idempotent)."""
        self.bus.shutdown()
        if self.hub is not None:
            self.hub.shutdown()


def open_transport(
    transport: str,
    channel: str,
    hub_host: str = "127.0.0.1",
    hub_port: int = 0,
    bus_kwargs: str | Mapping[str, Any] | None = None,
) -> Transport:
    """Open the bridge's side of the bus.

    Args:
        transport: ``hub`` (start a :class:`~finger_sim.can_hub.CanHub` on
            ``hub_host:hub_port`` and join it in-process), ``virtual`` (python-can
            virtual bus ``channel``), or any python-can interface name (opened with
            :func:`finger_driver.can_bus.open_bus` and ``bus_kwargs``).
        channel: the CAN channel (hub channel, virtual bus name, interface channel).
        hub_host: address the hub binds (127.0.0.1).
        hub_port: the hub's TCP port; 0 lets the OS choose.
        bus_kwargs: extra python-can arguments for other interfaces.

    Returns:
        The transport.

    Raises:
        CanHubError: the hub cannot bind.
        CanBusError: the interface cannot be opened.
    """
    if transport == TRANSPORT_HUB:
        hub = CanHub(hub_host, hub_port).start()
        try:
            bus = hub.local_bus(channel)
        except BaseException:
            hub.shutdown()
            raise
        return Transport(bus, hub, f"socketcand hub {hub.host}:{hub.port} channel {channel}")
    if transport == TRANSPORT_VIRTUAL:
        return Transport(can.Bus(interface="virtual", channel=channel), None, f"virtual bus {channel}")
    bus = open_bus(transport, channel, kwargs=bus_kwargs)
    return Transport(bus, None, f"{transport} {channel}")
