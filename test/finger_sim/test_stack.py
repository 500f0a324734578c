"""finger-stack: the main job, the whole stack on the simulator.

Option and parameter tests are pure. The end-to-end tests start the real executables in
the deterministic lock-step mode (so that they do not depend on the machine's load) and
judge the run as a user would, from its bag and its exit status.
"""

from __future__ import annotations

import argparse
import shlex
import string
import time
from pathlib import Path

import pytest
import yaml

from finger_sim.stack import (
    CONFIG_FILES,
    StackConfigError,
    StackOptions,
    build_options,
    free_port,
    judge_bag,
    lockstep_wall_bound,
    main,
    parse_set,
    process_specs,
    stack_params,
)


def _options(tmp_path: Path, config_dir: Path, **changes: object) -> StackOptions:
    base = {
        "duration": 6.0, "output": tmp_path / "run", "config_dir": config_dir, "cycle_rate": 1000.0,
        "ft_rate": 500.0, "scheme": "joint_based", "preload_correction": True, "record": True,
        "domain_id": 0,
    }
    base.update(changes)
    return StackOptions(**base)  # type: ignore[arg-type]


def test_stack_params_point_every_node_at_one_hub(tmp_path: Path, config_dir: Path) -> None:
    port = free_port()
    params = stack_params(_options(tmp_path, config_dir, scheme="operational"), port)
    sim = params["sim"]["ros__parameters"]  # type: ignore[index]
    assert sim["transport"] == "hub" and sim["hub"] == {"host": "127.0.0.1", "port": port}
    for node in ("actuator_driver", "ft_sensor"):
        kwargs = yaml.safe_load(params[node]["ros__parameters"]["bus_kwargs"])  # type: ignore[index]
        assert kwargs == {"host": "127.0.0.1", "port": port, "tcp_tune": True}
    assert params["actuator_driver"]["ros__parameters"]["autostart"] is True  # type: ignore[index]
    ctl = params["compliance_controller"]["ros__parameters"]  # type: ignore[index]
    assert ctl["scheme"] == "operational" and ctl["preload_correction"] is True
    assert params["record"]["ros__parameters"]["output"] == str(tmp_path / "run" / "bag")  # type: ignore[index]
    assert "/**" not in params and "lockstep" not in sim  # real time: wall clock


def test_lockstep_params_use_sim_time_and_outlast_the_simulators_pauses(
    tmp_path: Path, config_dir: Path
) -> None:
    options = _options(tmp_path, config_dir, lockstep=True, lockstep_timeout=0.5, lockstep_host_timeout=1.0)
    params = stack_params(options, 1234)
    assert params["/**"] == {"ros__parameters": {"use_sim_time": True}}
    sim = params["sim"]["ros__parameters"]  # type: ignore[index]
    assert sim["lockstep"] == {"enabled": True, "timeout": 0.5}
    assert params["actuator_driver"]["ros__parameters"]["feedback_timeout"] == 1.0  # type: ignore[index]
    assert params["actuator_driver"]["ros__parameters"]["command_timeout"] == 1.0  # type: ignore[index]
    assert params["ft_sensor"]["ros__parameters"]["stale_timeout"] == 1.0  # type: ignore[index]


def test_one_process_layout_starts_the_control_stack(tmp_path: Path, config_dir: Path) -> None:
    one = [s.name for s in process_specs(_options(tmp_path, config_dir), [])]
    assert one == ["record", "sim", "control_stack"]
    separate = [s.name for s in process_specs(_options(tmp_path, config_dir, layout="separate"), [])]
    assert separate == ["record", "sim", "actuator_driver", "ft_sensor", "compliance_controller"]


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"lockstep": True, "layout": "separate"}, "one-process"),
        ({"cycle_rate": 250.0}, "can.ft_rate"),
        ({"hub_port": 70000}, "--hub-port"),
        ({"realtime_priority": 120}, r"0\.\.99"),
        ({"sim_faults": ("locked_actuator actuator=9",)}, "--sim-fault"),
        ({"lockstep": True, "lockstep_timeout": 2.0, "lockstep_host_timeout": 1.0}, "lockstep_host_timeout"),
    ],
)
def test_bad_options_are_refused_with_the_reason(
    tmp_path: Path, config_dir: Path, changes: dict[str, object], words: str
) -> None:
    with pytest.raises(StackConfigError, match=words):
        _options(tmp_path, config_dir, **changes)


def test_refused_before_anything_starts(
    tmp_path: Path, config_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code = main(["--cycle-rate", "250", "--output", str(out), "--config-dir", str(config_dir)])
    assert code == 2
    assert "can.ft_rate" in capsys.readouterr().err
    assert not out.exists()


def _expand(printed: str) -> tuple[dict[str, str], dict[str, object], list[list[str]]]:
    """The exports, the generated params file and the argv of each command of ``--print-commands``."""
    lines = printed.splitlines()
    env: dict[str, str] = {}
    for line in lines:
        if line.startswith("export "):
            for word in shlex.split(line[len("export "):]):
                key, _, value = word.partition("=")
                env[key] = value
    start = next(i for i, line in enumerate(lines) if line.endswith("<<'EOF'"))
    end = lines.index("EOF", start)
    params = yaml.safe_load("\n".join(lines[start + 1:end]))
    tail = [line for line in lines[end + 1:] if line.startswith('"$PY"')]
    commands = [shlex.split(string.Template(line).substitute(env)) for line in tail]
    return env, params, commands


@pytest.mark.parametrize(
    "extra",
    [[], ["--separate-processes"], ["--lockstep"], ["--cycle-rate", "800", "--scheme", "operational"]],
)
def test_print_commands_give_the_same_graph(
    tmp_path: Path, config_dir: Path, capsys: pytest.CaptureFixture[str], extra: list[str]
) -> None:
    out = tmp_path / "run"
    argv = ["--print-commands", "--hub-port", "29777", "--output", str(out), "--config-dir", str(config_dir)]
    code = main([*argv, *extra])
    printed = capsys.readouterr().out
    assert code == 0 and not out.exists()
    env, params, commands = _expand(printed)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["RUN"] == str(out)
    parser_args = [*argv[1:], *extra]
    options = build_options(_namespace(parser_args))
    assert params == stack_params(options, 29777)  # the same generated file, hub port included
    files = [config_dir / name for name in CONFIG_FILES] + [out / "stack.yaml"]
    assert commands == [list(spec.argv) for spec in process_specs(options, files)]


def _namespace(argv: list[str]) -> argparse.Namespace:
    """finger-stack's own parse of ``argv`` (without running anything)."""
    from finger_sim import stack

    captured: dict[str, argparse.Namespace] = {}

    def grab(options: argparse.Namespace) -> StackOptions:
        captured["args"] = options
        raise SystemExit(0)

    original = stack.build_options
    stack.build_options = grab  # type: ignore[assignment]
    try:
        with pytest.raises(SystemExit):
            stack.main(argv)
    finally:
        stack.build_options = original  # type: ignore[assignment]
    args = captured["args"]
    args.output = Path(args.output)
    return args


def test_build_options_reads_stack_yaml(config_dir: Path, tmp_path: Path) -> None:
    args = argparse.Namespace(
        config_dir=config_dir, duration=None, cycle_rate=None, output=tmp_path / "o", scheme="joint_based",
        no_preload_correction=False, no_record=False, separate_processes=False, lockstep=False,
        hub_port=0, realtime_priority=None, sim_fault=[],
    )
    options = build_options(args)
    assert options.layout == "one_process" and options.cycle_rate == 1000.0
    assert options.lockstep  # stack.yaml: lock step unless asked for real time
    # Lock step: 14 s of simulated time, the wall clock only bounds it.
    assert options.end_time == 14.0 and options.duration == lockstep_wall_bound(14.0) == 60.0
    args.real_time = True
    assert not build_options(args).lockstep
    assert build_options(args).end_time is None and build_options(args).duration == 14.0
    for bad in (0.0, -5.0, float("nan"), float("inf")):  # refused, also under the lock step's bound
        args.real_time, args.duration = False, bad
        with pytest.raises(StackConfigError, match="--duration must be positive"):
            build_options(args)
    args.real_time, args.separate_processes, args.duration = False, True, None
    assert not build_options(args).lockstep  # the separate layout cannot lock-step
    assert options.check.target == 3.0 and options.check.force_band == 1.5


def _run(tmp_path: Path, config_dir: Path, *extra: str) -> tuple[int, str, Path]:
    out = tmp_path / "run"
    argv = ["--lockstep", "--duration", "9", "--output", str(out), "--config-dir", str(config_dir), *extra]
    code = main(argv)
    return code, (out / "verdict.txt").read_text(encoding="utf-8"), out


@pytest.mark.slow
@pytest.mark.ros
def test_lockstep_slide_passes_its_check_from_the_bag(
    tmp_path: Path, config_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, verdict, out = _run(tmp_path, config_dir)
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert verdict.strip() == "ok"
    for name in ("sim", "control_stack", "record"):
        assert f"{name} exited with 0" in printed
    check = judge_bag(out / "bag", build_options(argparse.Namespace(
        config_dir=config_dir, duration=None, cycle_rate=None, output=None, scheme="joint_based",
        no_preload_correction=False, no_record=False, separate_processes=False, lockstep=True,
        hub_port=0, realtime_priority=None, sim_fault=[],
    )).check)
    assert check.pressed and check.ok and not check.faults
    assert check.fy_max_error < 1.5 and check.window is not None
    assert (out / "figures" / "contact_force.png").is_file()
    # The 9 s are simulated time: the ground truth runs to the end however loaded the machine.
    from finger_sim.bags.series import iter_decoded

    last = max(item.msg.header.stamp.sec + 1e-9 * item.msg.header.stamp.nanosec
               for item in iter_decoded(out / "bag", ["/sim/contact_wrench"]))
    assert last >= 9.0 - 0.05, last


def test_a_lockstep_run_short_of_its_simulated_time_says_so(config_dir: Path, tmp_path: Path) -> None:
    """The wall-time bound ends a run whose simulated clock crawls: that is a failed run."""
    from finger_sim.stack import _watch

    class Node:
        faults: tuple[str, ...] = ()

        def update_probes(self) -> None: ...

        def task_time(self) -> float:
            return 0.4

        def line(self) -> str:
            return ""

    class Executor:
        def spin_once(self, timeout_sec: float) -> None:
            time.sleep(timeout_sec)

    class Group:
        def check_alive(self) -> None: ...

    options = _options(tmp_path, config_dir, duration=0.2, end_time=5.0, progress_period=0.0)
    problems = _watch(Group(), (Node(), Executor()), options)  # type: ignore[arg-type]
    assert problems == ["the simulated time reached 0.40 s of 5.00 s within the 0.2 s wall-time bound"]
    reached = _options(tmp_path, config_dir, duration=0.2, end_time=0.3, progress_period=0.0)
    assert _watch(Group(), (Node(), Executor()), reached) == []  # type: ignore[arg-type]


@pytest.mark.slow
@pytest.mark.ros
def test_a_locked_actuator_fails_the_run_with_the_reason(
    tmp_path: Path, config_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, verdict, _ = _run(tmp_path, config_dir, "--sim-fault", "locked_actuator actuator=1")
    printed = capsys.readouterr().out
    assert code == 1, printed
    assert verdict.startswith("FAILED")
    assert "never pressed" in verdict or "driver fault" in verdict


def test_set_option_writes_node_parameters_into_the_stack_file(tmp_path: Path, config_dir: Path) -> None:
    sets = (
        parse_set("compliance_controller:force.feedback_gain=0.01"),
        parse_set("sim:actuator_model.efficiency=[1.0, 1.0, 1.0, 1.0]"),
        parse_set("compliance_controller:scheme=operational"),
        parse_set("newnode:flag=true"),
    )
    assert sets[0] == ("compliance_controller", "force.feedback_gain", 0.01)
    params = stack_params(_options(tmp_path, config_dir, sets=sets), 1234)
    ctl = params["compliance_controller"]["ros__parameters"]  # type: ignore[index]
    assert ctl["force.feedback_gain"] == 0.01
    assert ctl["scheme"] == "operational"  # after the stack's own value: the --set wins
    assert params["sim"]["ros__parameters"]["actuator_model.efficiency"] == [1.0] * 4  # type: ignore[index]
    assert params["sim"]["ros__parameters"]["transport"] == "hub"  # type: ignore[index]  # the rest kept
    assert params["newnode"] == {"ros__parameters": {"flag": True}}


@pytest.mark.parametrize("text", ["no_colon=1", "node:param", "node:=1", ":p=1", "node:p="])
def test_set_option_refuses_malformed_text(text: str) -> None:
    with pytest.raises(StackConfigError, match="NODE:PARAM=VALUE"):
        parse_set(text)


def test_set_option_from_the_command_line(
    tmp_path: Path, config_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code = main(["--print-commands", "--output", str(out), "--config-dir", str(config_dir),
                 "--set", "compliance_controller:damping=[0.02, 0.02, 0.02, 0.02]"])
    assert code == 0
    assert "damping:" in capsys.readouterr().out
    assert main(["--set", "bad", "--output", str(out), "--config-dir", str(config_dir)]) == 2
