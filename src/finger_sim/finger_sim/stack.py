"""``finger-stack``: the whole stack on the simulator, as separate processes.

Starts the simulator (its CAN hub on 127.0.0.1), the actuator driver and the
F/T reader (python-can ``socketcand`` clients of that hub), the compliance
controller and the recorder; runs the paper's hybrid wall experiment (seed 000
section 5: position along x, 3 N along y from K_yy = 500 N/m) for
``--duration`` seconds; stops everything with SIGINT; then reads the bag back
and prints the contact-force tracking and writes the figures.

Every child runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the
stack's own ``ROS_DOMAIN_ID``. The run folder (``--output``, default
``runs/stack_<time>``) keeps the generated params file, each process's log,
the bag (``bag/``) and the PNG figures (``figures/``).
"""

from __future__ import annotations

import argparse
import os
import random
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from finger_control.params_file import default_config_dir, load_params
from finger_control.ros_env import ensure_local_ros_env
from finger_sim.process_group import ProcessGroup, ProcessSpec, wait_for

CONFIG_FILES = ("finger.yaml", "hardware.yaml", "sim.yaml", "driver.yaml", "controller.yaml", "recorder.yaml")


@dataclass(frozen=True)
class StackOptions:
    """What one run of the stack does.

    Attributes:
        duration: [s] how long the experiment runs once every node is up.
        output: run folder (created).
        config_dir: folder holding the params files of ``CONFIG_FILES``.
        cycle_rate: [Hz] bridge feedback / command cycle (``can.cycle_rate``).
        scheme: controller scheme (``joint_based`` or ``operational``).
        preload_correction: include the T_phi . H term of eq 34.
        record: run the recorder.
        domain_id: ROS domain of every child.
    """

    duration: float
    output: Path
    config_dir: Path
    cycle_rate: float
    scheme: str
    preload_correction: bool
    record: bool
    domain_id: int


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
    """The params file the stack adds after ``config/``: transport, autostart,
    the run's rates and the relaxed watchdogs a loaded 2-core machine needs
    (a Python simulator may stall tens of ms under load)."""
    bus_kwargs = f'{{"host": "127.0.0.1", "port": {port}}}'
    can = {"cycle_rate": options.cycle_rate, "watchdog_timeout": 0.1}
    return {
        "sim": {
            "ros__parameters": {"transport": "hub", "hub": {"host": "127.0.0.1", "port": port}, "can": can}
        },
        "actuator_driver": {
            "ros__parameters": {
                "bus_kwargs": bus_kwargs, "autostart": True, "feedback_timeout": 0.2,
                "configure_timeout": 5.0, "can": {"cycle_rate": options.cycle_rate},
            }
        },
        "ft_sensor": {"ros__parameters": {"bus_kwargs": bus_kwargs, "stale_timeout": 0.2}},
        "compliance_controller": {
            "ros__parameters": {
                "scheme": options.scheme, "preload_correction": options.preload_correction,
                "control_rate": options.cycle_rate, "joint_state_timeout": 0.1,
            }
        },
        "record": {"ros__parameters": {"output": str(options.output / "bag")}},
    }


def _node(module: str, params: Sequence[Path]) -> tuple[str, ...]:
    argv = [sys.executable, "-m", module, "--ros-args"]
    for path in params:
        argv += ["--params-file", str(path)]
    return tuple(argv)


def run_stack(options: StackOptions) -> int:
    """Run the stack once; return 0 when every node ran and stopped cleanly."""
    options.output.mkdir(parents=True, exist_ok=False)
    port = free_port()
    overrides = options.output / "stack.yaml"
    overrides.write_text(yaml.safe_dump(stack_params(options, port), sort_keys=False), encoding="utf-8")
    params = [options.config_dir / name for name in CONFIG_FILES] + [overrides]
    env = {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") or "LOCALHOST",
        "ROS_DOMAIN_ID": str(options.domain_id),
        "PYTHONUNBUFFERED": "1",
    }
    print(f"finger-stack: run folder {options.output}, ROS_DOMAIN_ID={options.domain_id}, "
          f"CAN hub 127.0.0.1:{port}, cycle {options.cycle_rate:.0f} Hz")
    specs = [
        ProcessSpec("sim", _node("finger_sim.sim_node", params)),
        ProcessSpec("actuator_driver", _node("finger_driver.actuator_driver_node", params)),
        ProcessSpec("ft_sensor", _node("finger_driver.ft_sensor_node", params)),
        ProcessSpec("compliance_controller", _node("finger_control.compliance_controller_node", params)),
    ]
    if options.record:
        specs.insert(0, ProcessSpec("record", _node("finger_sim.bags.recorder_node", params)))
    with ProcessGroup(env=env, log_dir=options.output / "logs", stop_timeout=10.0) as group:
        for spec in specs:
            group.start(spec)
            if spec.name == "sim":
                wait_for(lambda: _accepts(port), 30.0, "the simulator's CAN hub", group)
        print(f"finger-stack: {len(specs)} processes up; running the wall experiment "
              f"for {options.duration:.1f} s")
        deadline = time.monotonic() + options.duration
        while time.monotonic() < deadline:
            group.check_alive()
            time.sleep(0.1)
        codes = group.stop([s.name for s in specs if s.name != "record"])
        codes.update(group.stop(["record"]))
    failed = {name: code for name, code in codes.items() if code != 0}
    for name, code in codes.items():
        print(f"finger-stack: {name} exited with {code}")
    if options.record:
        report(options)
    return 1 if failed else 0


def report(options: StackOptions) -> None:
    """Print the contact-force tracking of the run and write its figures."""
    from finger_sim.bags.plot import plot_bag
    from finger_sim.bags.series import read_series

    bag = options.output / "bag"
    experiment = load_params(options.config_dir / "finger.yaml")
    target = float(experiment["experiment.force"])
    series = read_series(bag)
    # The pressing phase: from the first sample at 90 % of the target to the last command
    # (after it the drives are off and the finger only rests where it stopped).
    end = float(series.torques.t[-1]) if not series.torques.empty else float("inf")
    for name, s in (("F/T sensor", series.force), ("simulator", series.sim_force)):
        if s.empty:
            print(f"finger-stack: no {name} force recorded")
            continue
        fy = s.v[:, 1]
        reached = np.flatnonzero(fy >= 0.9 * target)
        if reached.size == 0:
            print(f"finger-stack: {name}: the finger never pressed the wall (max Fy {fy.max():.2f} N)")
            continue
        window = (s.t >= s.t[reached[0]]) & (s.t <= end)
        err = fy[window] - target
        span = float(s.t[window][-1] - s.t[window][0])
        print(f"finger-stack: {name} Fy while pressing ({span:.1f} s): mean {fy[window].mean():.3f} N, "
              f"RMS error {np.sqrt(np.mean(err**2)):.3f} N, max |error| {np.abs(err).max():.3f} N "
              f"against {target:.2f} N")
    if not series.sim_tip.empty:
        x = series.sim_tip.v[:, 0]
        print(f"finger-stack: fingertip x from {1e3 * x.min():.1f} to {1e3 * x.max():.1f} mm")
    result = plot_bag(bag, options.output / "figures", target_force=target)
    for path in result.written:
        print(f"finger-stack: figure {path}")
    for name, reason in result.skipped.items():
        print(f"finger-stack: figure {name} skipped: {reason}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``finger-stack``."""
    parser = argparse.ArgumentParser(prog="finger-stack", description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=14.0, help="[s] experiment time (default 14)")
    parser.add_argument("--output", type=Path, default=None, help="run folder (default runs/stack_<time>)")
    parser.add_argument("--config-dir", type=Path, default=None, help="params files (default: config/)")
    parser.add_argument("--cycle-rate", type=float, default=500.0, help="[Hz] CAN cycle (default 500)")
    parser.add_argument("--scheme", choices=("joint_based", "operational"), default="joint_based")
    parser.add_argument("--no-preload-correction", action="store_true", help="leave out T_phi . H (Fig 6)")
    parser.add_argument("--no-record", action="store_true", help="do not record a bag")
    args = parser.parse_args(argv)
    ensure_local_ros_env()
    output = args.output or Path("runs") / time.strftime("stack_%Y%m%d_%H%M%S")
    domain = int(os.environ.get("ROS_DOMAIN_ID", "") or random.randint(1, 100))
    options = StackOptions(
        duration=args.duration, output=output, config_dir=args.config_dir or default_config_dir(),
        cycle_rate=args.cycle_rate, scheme=args.scheme, preload_correction=not args.no_preload_correction,
        record=not args.no_record, domain_id=domain,
    )
    try:
        return run_stack(options)
    except (TimeoutError, RuntimeError, OSError) as err:
        print(f"finger-stack: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
