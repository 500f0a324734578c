"""``finger-stack``: the whole stack on the simulator, the main job.

Starts the recorder, the simulator (its CAN hub on 127.0.0.1) and the inner loop:
by default the actuator driver, the F/T reader and the compliance controller in ONE
process (``finger-control-stack``: sense, compute and command in one thread, see
:mod:`finger_driver.control_stack`); with ``--separate-processes`` as three
processes talking over topics. Runs the paper's hybrid wall experiment (seed 000
section 5: position along x, 3 N along y from K_yy = 500 N/m) for ``--duration``
seconds (of simulated time in lock step), printing progress (phase, time, force); stops
everything with SIGINT; then
judges the run from its bag (:mod:`finger_sim.run_check`: the finger pressed, the
ground-truth force stayed in the band of ``config/stack.yaml``, no driver fault, no
dropped torque) and writes the figures.

Exit status: 0 when the run passed, 1 when it ran but failed its check (or a process
failed), 2 for bad options or configuration (refused before anything starts).

``--lockstep``: the simulator advances one cycle per answered feedback and publishes
``/clock``; every node runs on simulated time: the same command gives the same
recorded physics whatever else the machine does (the mode for results tables).

Every child runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the stack's own
``ROS_DOMAIN_ID``: the one in the environment, else one claimed for the run that no other
finger stack or test session on the machine holds (:mod:`finger_control.domain_claim`).
The run folder (``--output``, default ``runs/stack_<time>``) keeps
the generated params file, each process's log, the bag (``bag/``), the figures
(``figures/``) and the verdict (``verdict.txt``).
"""

from __future__ import annotations

import argparse
import math
import os
import random
import shlex
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from finger_control.domain_claim import run_on_own_domain
from finger_control.errors import FingerControlError
from finger_control.params_file import default_config_dir, load_params
from finger_control.realtime import STALL_DUMP_ENV
from finger_control.ros_env import ensure_local_ros_env
from finger_sim.process_group import ProcessExitedError, ProcessGroup, ProcessSpec, wait_for
from finger_sim.run_check import RunCheckConfig, RunVerdict, check_run

CONFIG_FILES = ("finger.yaml", "hardware.yaml", "sim.yaml", "driver.yaml", "controller.yaml", "recorder.yaml")
STACK_FILE = "stack.yaml"
LAYOUTS = ("one_process", "separate")
RECORDER_NODE = "record"


class StackConfigError(FingerControlError, ValueError):
    """The stack's options or config files are unusable (exit status 2)."""


@dataclass(frozen=True)
class StackOptions:
    """What one run of the stack does.

    Attributes:
        duration: [s] how long the experiment runs once every node is up (wall time; with
            ``end_time`` only its bound).
        output: run folder (created).
        config_dir: folder holding the params files of ``CONFIG_FILES`` and ``stack.yaml``.
        cycle_rate: [Hz] bridge feedback / command cycle (``can.cycle_rate``).
        ft_rate: [Hz] the F/T sample rate (``can.ft_rate``, at most ``cycle_rate``).
        scheme: controller scheme (``joint_based`` or ``operational``).
        preload_correction: include the T_phi . H term of eq 34.
        record: run the recorder.
        domain_id: ROS domain of every child.
        layout: ``one_process`` or ``separate``.
        lockstep: deterministic lock-step mode (one-process layout only).
        lockstep_timeout: [s] the bridge's wait for each answer in lock step.
        lockstep_host_timeout: [s] the driver's feedback and command timeouts and the F/T
            reader's stale timeout in lock step (above ``lockstep_timeout``: the simulator's
            pauses are no fault).
        hub_port: TCP port of the CAN hub on 127.0.0.1 (0: a free one).
        realtime_priority: SCHED_FIFO priority of the inner loop and the simulator (0: off).
        progress_period: [s] between progress lines (0: none).
        check: the bounds of a good run.
        sim_faults: faults the simulator injects from the start (``finger_sim.faults``
            specs, e.g. ``locked_actuator actuator=1``).
        pin_cpus: the simulator on the first CPU, the one-process inner loop on the second
            (``stack.yaml`` ``pin_cpus``); the recorder and the rest anywhere.
        sets: parameter overrides ``(node, name, value)`` written into the run's
            stack.yaml after the stack's own (``--set NODE:PARAM=VALUE``).
        probes: ``(t, fx, fy)``: from ``t`` [s of simulated time after the controller's
            first command] on, the tip is pushed by ``(fx, fy)`` [N, base frame] through
            ``/sim/external_wrench`` (the experiment's stiffness probes).
        end_time: [s of simulated time after the first command] stop then (``duration``
            still bounds the wall time); None: run for ``duration``.
        figures: write the bag's figures after the run.
    """

    duration: float
    output: Path
    config_dir: Path
    cycle_rate: float
    ft_rate: float
    scheme: str
    preload_correction: bool
    record: bool
    domain_id: int
    layout: str = "one_process"
    lockstep: bool = False
    lockstep_timeout: float = 0.5
    lockstep_host_timeout: float = 3.0
    hub_port: int = 0
    realtime_priority: int = 50
    progress_period: float = 1.0
    check: RunCheckConfig = field(default_factory=RunCheckConfig)
    sim_faults: tuple[str, ...] = ()
    pin_cpus: bool = True
    sets: tuple[tuple[str, str, Any], ...] = ()
    probes: tuple[tuple[float, float, float], ...] = ()
    end_time: float | None = None
    figures: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration) and self.duration > 0.0):
            raise StackConfigError(f"--duration must be positive [s], got {self.duration!r}")
        if self.end_time is not None and not (math.isfinite(self.end_time) and self.end_time > 0.0):
            raise StackConfigError(f"end time must be positive [s of simulated time], got {self.end_time!r}")
        if self.layout not in LAYOUTS:
            raise StackConfigError(f"layout must be one of {LAYOUTS}, got {self.layout!r}")
        if self.lockstep and self.layout != "one_process":
            raise StackConfigError(
                "--lockstep needs the one-process inner loop (with separate processes the answer "
                "to a cycle depends on topic delivery times): drop --separate-processes"
            )
        if not (self.cycle_rate > 0.0) or self.ft_rate > self.cycle_rate:
            raise StackConfigError(
                f"--cycle-rate {self.cycle_rate:g} Hz must be positive and at least can.ft_rate "
                f"({self.ft_rate:g} Hz, hardware.yaml)"
            )
        if self.lockstep and not self.lockstep_host_timeout > self.lockstep_timeout:
            raise StackConfigError(
                f"lockstep_host_timeout ({self.lockstep_host_timeout:g} s) must exceed lockstep_timeout "
                f"({self.lockstep_timeout:g} s): the host would fault on the simulator's own pauses"
            )
        if self.sim_faults:
            from finger_sim.faults import FaultSpecError, parse_faults

            try:
                parse_faults(list(self.sim_faults))
            except FaultSpecError as err:
                raise StackConfigError(f"--sim-fault: {err}") from err
        if not 0 <= self.hub_port <= 65535:
            raise StackConfigError(f"--hub-port must be in 0..65535 (0 = a free one), got {self.hub_port}")
        if not 0 <= self.realtime_priority <= 99:
            raise StackConfigError(
                f"realtime priority must be in 0..99 (0 = off), got {self.realtime_priority}"
            )


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def _accepts(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def stack_params(options: StackOptions, port: int) -> dict[str, object]:
    """The params file the stack adds after ``config/``: the transport (hub port),
    autostart, the run's rate and scheme, the recorder's output and, in lock step,
    simulated time for every node."""
    # tcp_tune: TCP_NODELAY and QUICKACK; without it Nagle and delayed ACKs hold a command up to 40 ms.
    bus_kwargs = f'{{"host": "127.0.0.1", "port": {port}, "tcp_tune": true}}'
    sim: dict[str, Any] = {
        "transport": "hub",
        "hub": {"host": "127.0.0.1", "port": port},
        "can": {"cycle_rate": options.cycle_rate},
        "realtime_priority": options.realtime_priority,
    }
    if options.lockstep:
        sim["lockstep"] = {"enabled": True, "timeout": options.lockstep_timeout}
    if options.sim_faults:
        sim["faults"] = list(options.sim_faults)
    params: dict[str, object] = {
        "sim": {"ros__parameters": sim},
        "actuator_driver": {
            "ros__parameters": {
                "bus_kwargs": bus_kwargs, "autostart": True, "configure_timeout": 10.0,
                "can": {"cycle_rate": options.cycle_rate},
            }
        },
        "ft_sensor": {"ros__parameters": {"bus_kwargs": bus_kwargs}},
        "compliance_controller": {
            "ros__parameters": {
                "scheme": options.scheme, "preload_correction": options.preload_correction,
                "control_rate": options.cycle_rate,
            }
        },
        "record": {"ros__parameters": {"output": str(options.output / "bag")}},
    }
    for node, name, value in options.sets:
        section = params.setdefault(node, {"ros__parameters": {}})
        section["ros__parameters"][name] = value  # type: ignore[index]
    if options.lockstep:
        params["/**"] = {"ros__parameters": {"use_sim_time": True}}
        # The simulator pauses for late answers: the host's silence timeouts must outlast that.
        driver = params["actuator_driver"]["ros__parameters"]  # type: ignore[index]
        driver["feedback_timeout"] = options.lockstep_host_timeout
        # And the command's age: an answer the host computed slowly (75 ms once, with a core
        # busy) is on time in lock step, and a 50 ms command timeout zeroed its torques.
        driver["command_timeout"] = options.lockstep_host_timeout
        params["ft_sensor"]["ros__parameters"]["stale_timeout"] = options.lockstep_host_timeout  # type: ignore[index]
    return params


def _argv(executable: str, params: Sequence[Path], before: Sequence[str] = ()) -> tuple[str, ...]:
    argv = [sys.executable, "-m", executable, *before, "--ros-args"]
    for path in params:
        argv += ["--params-file", str(path)]
    return tuple(argv)


def loop_cpus(options: StackOptions) -> tuple[frozenset[int] | None, frozenset[int] | None]:
    """CPUs of the simulator and of the inner loop: one each when ``pin_cpus`` and the machine
    has two or more (the simulator stands for hardware that has its own processor, and the
    two real-time processes then never queue behind each other); else anywhere."""
    cpus = sorted(os.sched_getaffinity(0))
    if not options.pin_cpus or len(cpus) < 2:
        return None, None
    return frozenset({cpus[0]}), frozenset({cpus[1]})


def process_specs(options: StackOptions, params: Sequence[Path]) -> list[ProcessSpec]:
    """The processes of the run, in start order."""
    specs = []
    sim_cpus, loop = loop_cpus(options)
    if options.record:
        # Ahead of ordinary programs (not real-time): the bag is what the run is judged by,
        # and a recorder starved by a busy machine subscribed seconds late and fell behind.
        nice = RECORDER_NICE if options.realtime_priority > 0 else 0
        specs.append(ProcessSpec("record", _argv("finger_sim.bags.recorder_node", params), nice=nice))
    specs.append(ProcessSpec("sim", _argv("finger_sim.sim_node", params), sim_cpus))
    if options.layout == "one_process":
        priority = ("--realtime-priority", str(options.realtime_priority))
        specs.append(
            ProcessSpec("control_stack", _argv("finger_driver.control_stack", params, priority), loop)
        )
    else:
        specs += [
            ProcessSpec("actuator_driver", _argv("finger_driver.actuator_driver_node", params)),
            ProcessSpec("ft_sensor", _argv("finger_driver.ft_sensor_node", params)),
            ProcessSpec("compliance_controller", _argv("finger_control.compliance_controller_node", params)),
        ]
    return specs


def _environment(options: StackOptions) -> dict[str, str]:
    return {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") or "LOCALHOST",
        "ROS_DOMAIN_ID": str(options.domain_id),
        "PYTHONUNBUFFERED": "1",
        # A crash (SIGSEGV) or a hang stopped with SIGABRT leaves every thread's stack in the log.
        "PYTHONFAULTHANDLER": "1",
        # A turn of the simulator's or the driver's loop thread longer than this (a hang,
        # not a lock-step wait: those end within lockstep_timeout) dumps every stack too.
        STALL_DUMP_ENV: os.environ.get(STALL_DUMP_ENV) or str(STALL_DUMP_SECONDS),
    }


STALL_DUMP_SECONDS = 0.8
"""[s] ``FINGER_STALL_DUMP`` of the children unless ``finger-stack`` runs with it set: below
the host's 3 s lock-step silence timeout, above the 0.5 s lock-step wait."""
RECORDER_NICE = -10
"""Nice value of the recorder when the loop runs real-time (``realtime_priority`` > 0)."""
LOG_TAIL_LINES = 40
"""Lines of a failed child's log that ``finger-stack`` prints."""
BY_HAND_OUTPUT = Path("runs") / "by_hand"
"""Run folder of ``--print-commands`` when ``--output`` is not given."""
BY_HAND_PORT = 29536
"""Hub port of ``--print-commands`` when ``--hub-port`` is not given (config/driver.yaml's)."""
WATCH_PERIOD = 0.02
"""[s] period of ``finger-stack``'s watch loop: one executor turn for the monitor (progress,
faults, probes), then a sleep for the rest of the period."""


def by_hand_commands(options: StackOptions) -> list[str]:
    """The shell lines that start the same graph by hand (``--print-commands``): the
    environment to set in every terminal, the stack's params file, then one command
    per process in start order (the simulator's hub must accept before the inner loop
    starts: its driver exits when the bus cannot be opened)."""
    port = options.hub_port or BY_HAND_PORT
    run = options.output
    lines = [
        "# in every terminal:",
        f"export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID={options.domain_id}",
        f"export PY={shlex.quote(sys.executable)}",
        f"export CONFIG={shlex.quote(str(options.config_dir))}",
        f"export RUN={shlex.quote(str(run))}",
        "# once: the stack's params file",
        "mkdir -p \"$RUN\" && cat > \"$RUN/stack.yaml\" <<'EOF'",
        yaml.safe_dump(stack_params(options, port), sort_keys=False).rstrip(),
        "EOF",
        f"# then one terminal each, in this order (wait for the simulator's hub on port {port}):",
    ]
    params = " ".join(f'--params-file "$CONFIG/{name}"' for name in CONFIG_FILES)
    params += ' --params-file "$RUN/stack.yaml"'
    for spec in process_specs(options, [Path("/params")]):
        argv = list(spec.argv)
        cut = argv.index("--ros-args")
        module_and_options = " ".join(shlex.quote(a) for a in argv[1:cut])
        lines.append(f'"$PY" {module_and_options} --ros-args {params}')
    return lines


def print_commands(options: StackOptions) -> None:
    """Print :func:`by_hand_commands` (``--print-commands``)."""
    print("\n".join(by_hand_commands(options)))


def log_tail(path: Path, prefix: str, lines: int = LOG_TAIL_LINES) -> str:
    """The last ``lines`` lines of a child's log, each behind ``prefix`` ('' if none)."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return f"{prefix}(no log at {path})"
    return "\n".join(prefix + line for line in text.splitlines()[-lines:])


def run_stack(options: StackOptions) -> int:
    """Run the stack once; return the exit status (0: the run passed its check)."""
    options.output.mkdir(parents=True, exist_ok=False)
    port = options.hub_port or free_port()
    overrides = options.output / "stack.yaml"
    overrides.write_text(yaml.safe_dump(stack_params(options, port), sort_keys=False), encoding="utf-8")
    params = [options.config_dir / name for name in CONFIG_FILES] + [overrides]
    env = _environment(options)
    mode = "lock step" if options.lockstep else "real time"
    print(f"finger-stack: run folder {options.output}, ROS_DOMAIN_ID={options.domain_id}, "
          f"CAN hub 127.0.0.1:{port}, cycle {options.cycle_rate:.0f} Hz, {options.layout}, {mode}")
    specs = process_specs(options, params)
    os.environ.update({k: v for k, v in env.items() if k.startswith("ROS_")})
    monitor = _start_monitor(options)
    problems: list[str] = []
    codes: dict[str, int] = {}
    try:
        with ProcessGroup(env=env, log_dir=options.output / "logs", stop_timeout=10.0) as group:
            for spec in specs:
                group.start(spec)
                if spec.name == "record":
                    # The recorder subscribes to topics as they appear: up before the others, it
                    # records each run from its start (a late one missed seconds on a loaded machine).
                    wait_for(lambda: _node_up(monitor, RECORDER_NODE), 30.0, "the recorder node", group)
                if spec.name == "sim":
                    wait_for(lambda: _accepts(port), 30.0, "the simulator's CAN hub", group)
            span = (f"{options.end_time:.1f} s of simulated time (at most {options.duration:.0f} s)"
                    if options.end_time is not None else f"{options.duration:.1f} s")
            print(f"finger-stack: {len(specs)} processes up; running the wall experiment for {span}")
            problems += _watch(group, monitor, options)
            names = [s.name for s in specs if s.name != "record"]
            codes = group.stop(names)
            codes.update(group.stop(["record"]))
    finally:
        _stop_monitor(monitor)
    for name, code in codes.items():
        print(f"finger-stack: {name} exited with {code}")
        if code != 0:
            problems.append(f"{name} exited with {code}")
            print(log_tail(options.output / "logs" / f"{name}.log", f"finger-stack: {name}.log| "))
    verdict = report(options) if options.record else None
    if verdict is not None and not verdict.ok:
        problems += list(verdict.reasons)
    status = 1 if problems else 0
    text = "ok" if not problems else "FAILED: " + "; ".join(dict.fromkeys(problems))
    (options.output / "verdict.txt").write_text(text + "\n", encoding="utf-8")
    print(f"finger-stack: {text}")
    return status


def _start_monitor(options: StackOptions) -> Any:
    """The progress monitor node and its executor (in this process)."""
    import rclpy
    import rclpy.executors
    import rclpy.signals

    from finger_sim.stack_monitor import StackMonitor

    # No rclpy signal handlers: Ctrl-C must raise KeyboardInterrupt here (the process group
    # stops the children on the way out), not just shut the monitor's context down.
    rclpy.init(args=[], signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = StackMonitor(probes=options.probes, lockstep=options.lockstep)
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    return node, executor


def _node_up(monitor: Any, name: str) -> bool:
    """Spin the monitor once; is a node called ``name`` in the graph?"""
    node, executor = monitor
    executor.spin_once(timeout_sec=0.0)
    return name in node.get_node_names()


def _stop_monitor(monitor: Any) -> None:
    from finger_control.ros_spin import shutdown

    node, _ = monitor
    node.destroy_node()
    shutdown()


def _watch(group: ProcessGroup, monitor: Any, options: StackOptions) -> list[str]:
    """Run for ``duration`` printing progress; stop early when a process dies or the
    driver reports a fault. Returns what went wrong."""
    node, executor = monitor
    deadline = time.monotonic() + options.duration
    next_line = time.monotonic() + options.progress_period
    while time.monotonic() < deadline:
        try:
            group.check_alive()
        except ProcessExitedError as err:
            return [str(err).splitlines()[0]]
        turn = time.monotonic()
        executor.spin_once(timeout_sec=WATCH_PERIOD)
        # Paced: any of the monitor's callbacks takes every message waiting on all its
        # subscriptions, so one turn per period serves them all (a turn per message cost
        # this process a tenth of a core).
        rest = turn + WATCH_PERIOD - time.monotonic()
        if rest > 0.0:
            time.sleep(rest)
        node.update_probes()
        if options.end_time is not None and node.task_time() >= options.end_time:
            return []
        if node.faults:
            print(f"finger-stack: driver fault: {node.faults[0]}; stopping")
            return [f"driver fault: {node.faults[0]}"]
        if options.progress_period > 0.0 and time.monotonic() >= next_line:
            next_line += options.progress_period
            print(f"finger-stack: {node.line()}", flush=True)
    if options.end_time is not None:
        return [f"the simulated time reached {max(node.task_time(), 0.0):.2f} s of {options.end_time:.2f} s "
                f"within the {options.duration:.1f} s wall-time bound"]
    return []


def judge_bag(bag: Path, check: RunCheckConfig) -> RunVerdict:
    """The run's verdict from its bag (ground-truth force, joint efforts, driver faults)."""
    from finger_sim.bags.series import iter_decoded

    force: list[tuple[float, float]] = []
    efforts: list[tuple[float, tuple[float, ...]]] = []
    faults: list[tuple[float, str]] = []
    t0: int | None = None
    for item in iter_decoded(bag, ["/sim/contact_wrench", "/joint_states", "/diagnostics"]):
        t0 = item.t_ns if t0 is None else t0
        t = (item.t_ns - t0) * 1e-9
        if item.topic == "/sim/contact_wrench":
            force.append((t, float(item.msg.wrench.force.y)))
        elif item.topic == "/joint_states":
            efforts.append((t, tuple(float(e) for e in item.msg.effort)))
        else:
            for status in item.msg.status:
                level = status.level
                lvl = level[0] if isinstance(level, (bytes, bytearray)) else int(level)
                if str(status.name).startswith("actuator_driver") and lvl >= 2:
                    faults.append((t, f"{status.name}: {status.message}"))
    return check_run(force, efforts, faults, check)


def report(options: StackOptions) -> RunVerdict | None:
    """Print the run's verdict and force figures from its bag; write the figures."""
    from finger_sim.bags.plot import plot_bag

    bag = options.output / "bag"
    try:
        verdict = judge_bag(bag, options.check)
    except Exception as err:  # a bag that cannot be read is a failed run, said plainly
        print(f"finger-stack: cannot read the bag {bag}: {err}")
        return RunVerdict(False, (f"no readable bag: {err}",), False, 0.0, None, 0.0, 0.0, 0.0, 0, ())
    print(f"finger-stack: check (ground truth /sim/contact_wrench, target {options.check.target:g} N, "
          f"band +-{options.check.force_band:g} N): {verdict.summary()}")
    if not options.figures:
        return verdict
    try:
        result = plot_bag(bag, options.output / "figures", target_force=options.check.target)
    except Exception as err:  # figures are a by-product: say why, keep the verdict
        print(f"finger-stack: figures skipped: {err}")
        return verdict
    for path in result.written:
        print(f"finger-stack: figure {path}")
    for name, reason in result.skipped.items():
        print(f"finger-stack: figure {name} skipped: {reason}")
    return verdict


def _stack_config(config_dir: Path) -> dict[str, Any]:
    path = config_dir / STACK_FILE
    return load_params(path, node_name="finger_stack") if path.is_file() else {}


def _lockstep(args: argparse.Namespace, stack: dict[str, Any]) -> bool:
    """``--lockstep``, else ``stack.yaml``'s ``lockstep`` unless ``--real-time`` or the
    separate-process layout (which cannot run in lock step) is asked for."""
    if args.lockstep:
        return True
    wanted = bool(stack.get("lockstep", False))
    return wanted and not getattr(args, "real_time", False) and not args.separate_processes


def lockstep_wall_bound(duration: float) -> float:
    """[s] wall time a lock-step run of ``duration`` [s of simulated time] may take: four
    times as long (a real-time factor of 0.25), at least a minute."""
    return max(60.0, 4.0 * duration)


def build_options(args: argparse.Namespace) -> StackOptions:
    """The run's options from the command line over ``config/stack.yaml`` and the params files.

    Raises:
        StackConfigError: an option or a config value is unusable.
    """
    config_dir = args.config_dir or default_config_dir()
    try:
        stack = _stack_config(config_dir)
        shared = load_params([config_dir / "finger.yaml", config_dir / "hardware.yaml"])
    except FingerControlError as err:
        raise StackConfigError(f"config: {err}") from err
    try:
        check = RunCheckConfig(
            target=float(shared["experiment.force"]),
            **{k.split(".", 1)[1]: float(v) for k, v in stack.items() if k.startswith("check.")},
        )
        cycle_rate = float(args.cycle_rate if args.cycle_rate is not None else shared["can.cycle_rate"])
        ft_rate = float(shared["can.ft_rate"])
    except (KeyError, TypeError, ValueError) as err:
        raise StackConfigError(f"config: {err}") from err
    output = args.output or Path("runs") / time.strftime("stack_%Y%m%d_%H%M%S")
    domain = int(os.environ.get("ROS_DOMAIN_ID", "") or random.randint(1, 100))
    duration = float(args.duration if args.duration is not None else stack.get("duration", 14.0))
    if not (math.isfinite(duration) and duration > 0.0):
        raise StackConfigError(f"--duration must be positive [s], got {duration!r}")
    lockstep = _lockstep(args, stack)
    options = StackOptions(
        # Lock step: the experiment's time is simulated time, the same in every run however
        # loaded the machine (at a real-time factor of 0.5 a wall-clock duration cut the
        # run at half its slide); the wall clock only bounds it.
        duration=lockstep_wall_bound(duration) if lockstep else duration,
        end_time=duration if lockstep else None,
        output=output, config_dir=config_dir, cycle_rate=cycle_rate, ft_rate=ft_rate,
        scheme=args.scheme, preload_correction=not args.no_preload_correction,
        record=not args.no_record, domain_id=domain,
        layout="separate" if args.separate_processes else str(stack.get("layout", "one_process")),
        lockstep=lockstep,
        lockstep_timeout=float(stack.get("lockstep_timeout", StackOptions.lockstep_timeout)),
        lockstep_host_timeout=float(stack.get("lockstep_host_timeout", StackOptions.lockstep_host_timeout)),
        hub_port=args.hub_port,
        realtime_priority=int(
            stack.get("realtime_priority", 50) if args.realtime_priority is None else args.realtime_priority
        ),
        progress_period=float(stack.get("progress_period", 1.0)),
        check=check,
        sim_faults=tuple(args.sim_fault),
        pin_cpus=bool(stack.get("pin_cpus", True)),
        sets=tuple(parse_set(text) for text in getattr(args, "set", None) or ()),
    )
    return options


def parse_set(text: str) -> tuple[str, str, Any]:
    """``NODE:PARAM=VALUE`` as ``(node, param, value)``; the value is read as YAML
    (``0.01``, ``true``, ``[0.0, 0.0, 0.0, 0.0]``, a string otherwise).

    Raises:
        StackConfigError: not of that form.
    """
    node, sep, rest = text.partition(":")
    name, eq, raw = rest.partition("=")
    if not (sep and eq and node.strip() and name.strip() and raw.strip()):
        raise StackConfigError(
            f"--set wants NODE:PARAM=VALUE (e.g. compliance_controller:force.feedback_gain=0.01): {text!r}"
        )
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError as err:
        raise StackConfigError(f"--set {text!r}: the value is not YAML: {err}") from err
    return node.strip(), name.strip(), value


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``finger-stack``."""
    parser = argparse.ArgumentParser(prog="finger-stack", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--duration", type=float, default=None,
        help="[s] experiment time, simulated in lock step (stack.yaml: 14)",
    )
    parser.add_argument("--output", type=Path, default=None, help="run folder (default runs/stack_<time>)")
    parser.add_argument("--config-dir", type=Path, default=None, help="params files (default: config/)")
    parser.add_argument("--cycle-rate", type=float, default=None,
                        help="[Hz] CAN cycle (hardware.yaml: 1000)")
    parser.add_argument("--scheme", choices=("joint_based", "operational"), default="joint_based")
    parser.add_argument("--no-preload-correction", action="store_true", help="leave out T_phi . H (Fig 6)")
    parser.add_argument("--no-record", action="store_true", help="do not record a bag (no verdict)")
    parser.add_argument("--separate-processes", action="store_true",
                        help="driver, F/T reader and controller as three processes (topics in the loop)")
    parser.add_argument("--lockstep", action="store_true",
                        help="deterministic: the simulator waits for each cycle's answer; sim time")
    parser.add_argument("--real-time", action="store_true",
                        help="real time: the simulator never waits for the host (stack.yaml lockstep: false)")
    parser.add_argument("--hub-port", type=int, default=0,
                        help="TCP port of the CAN hub (default: a free one)")
    parser.add_argument("--realtime-priority", type=int, default=None,
                        help="SCHED_FIFO priority of the inner loop and the simulator, 0 = off "
                        "(stack.yaml: 50)")
    parser.add_argument("--sim-fault", action="append", default=[], metavar="SPEC",
                        help="a fault the simulator injects from the start, e.g. 'locked_actuator "
                        "actuator=1' (repeatable; README: fault injection)")
    parser.add_argument("--set", action="append", default=[], metavar="NODE:PARAM=VALUE",
                        help="a parameter of one node, written into the run's stack.yaml, e.g. "
                        "compliance_controller:force.feedback_gain=0.01 (repeatable)")
    parser.add_argument("--print-commands", action="store_true",
                        help="print the commands that start the same graph by hand, and exit")
    args = parser.parse_args(argv)
    if args.print_commands and args.output is None:
        args.output = BY_HAND_OUTPUT
    ensure_local_ros_env()
    if args.print_commands:
        return _print_commands(args)
    # The user's ROS_DOMAIN_ID, else one claimed for the run (finger_control.domain_claim).
    return run_on_own_domain("finger-stack", lambda: _run(args))


def _print_commands(args: argparse.Namespace) -> int:
    try:
        print_commands(build_options(args))
    except StackConfigError as err:
        print(f"finger-stack: {err}", file=sys.stderr)
        return 2
    return 0


def _run(args: argparse.Namespace) -> int:
    """One run on the domain the environment names."""
    try:
        options = build_options(args)
    except StackConfigError as err:
        print(f"finger-stack: {err}", file=sys.stderr)
        return 2
    try:
        return run_stack(options)
    except (TimeoutError, RuntimeError, OSError) as err:
        print(f"finger-stack: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
