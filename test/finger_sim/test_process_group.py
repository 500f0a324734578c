"""finger_sim.process_group: children started with the group's environment,
stopped with SIGINT in reverse order, and a dead child reported."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from finger_sim.process_group import ProcessExitedError, ProcessGroup, ProcessSpec, wait_for

# A child that reports its environment, then waits for SIGINT and exits 3 on it.
CHILD = (
    "import os, sys, time\n"
    "print(os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'], os.environ['ROS_DOMAIN_ID'], flush=True)\n"
    "try:\n"
    "    time.sleep(60)\n"
    "except KeyboardInterrupt:\n"
    "    print('interrupted', flush=True)\n"
    "    sys.exit(3)\n"
)


def _log(group: ProcessGroup, name: str) -> str:
    return (group.log_dir / f"{name}.log").read_text(encoding="utf-8")


def test_children_get_the_environment_and_stop_on_sigint(tmp_path: Path) -> None:
    with ProcessGroup(env={"ROS_DOMAIN_ID": "42"}, log_dir=tmp_path, stop_timeout=5.0) as group:
        for name in ("a", "b"):
            group.start(ProcessSpec(name, (sys.executable, "-c", CHILD)))
        wait_for(lambda: all(_log(group, n).strip() for n in ("a", "b")), 10.0, "both children")
        group.check_alive()
        codes = group.stop()
    assert codes == {"a": 3, "b": 3}
    assert list(codes) == ["b", "a"], "stopped in reverse start order"
    for name in ("a", "b"):
        assert _log(group, name).split() == ["LOCALHOST", "42", "interrupted"]


def test_a_child_that_exits_is_reported(tmp_path: Path) -> None:
    with ProcessGroup(env={"ROS_DOMAIN_ID": "42"}, log_dir=tmp_path) as group:
        code = "print('bye'); raise SystemExit(7)"
        proc = group.start(ProcessSpec("quitter", (sys.executable, "-c", code)))
        proc.wait(timeout=10.0)
        with pytest.raises(ProcessExitedError, match=r"quitter exited with code 7(.|\n)*bye"):
            group.check_alive()


def test_wait_for_times_out_with_what_it_waited_for(tmp_path: Path) -> None:
    with pytest.raises(TimeoutError, match="the moon"):
        wait_for(lambda: False, 0.1, "the moon")


def test_children_stop_on_sigint_even_when_it_was_ignored(tmp_path: Path) -> None:
    """As in a shell's background job: SIGINT ignored in this process must not be
    inherited by the children (they would not stop on it)."""
    import signal

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with ProcessGroup(env={"ROS_DOMAIN_ID": "42"}, log_dir=tmp_path, stop_timeout=5.0) as group:
            group.start(ProcessSpec("a", (sys.executable, "-c", CHILD)))
            wait_for(lambda: bool(_log(group, "a").strip()), 10.0, "the child")
            assert group.stop() == {"a": 3}
    finally:
        signal.signal(signal.SIGINT, previous)


# A child that will not stop on SIGINT or SIGTERM (a hang): only SIGABRT, then SIGKILL, end it.
STUCK = (
    "import signal, time\n"
    "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
    "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
    "print('stuck', flush=True)\n"
    "def wedged():\n"
    "    while True:\n"
    "        time.sleep(0.01)\n"
    "wedged()\n"
)


def test_a_hung_child_leaves_its_stacks_in_its_log(tmp_path: Path) -> None:
    import signal

    env = {"ROS_DOMAIN_ID": "42", "PYTHONFAULTHANDLER": "1"}
    with ProcessGroup(env=env, log_dir=tmp_path, stop_timeout=0.5) as group:
        group.start(ProcessSpec("stuck", (sys.executable, "-c", STUCK)))
        wait_for(lambda: "stuck" in _log(group, "stuck"), 10.0, "the child")
        codes = group.stop()
    assert codes == {"stuck": -signal.SIGABRT}
    log = _log(group, "stuck")
    assert "Aborted" in log and "in wedged" in log, log


def test_a_child_gets_its_nice_value(tmp_path: Path) -> None:
    report = "import os, time; print(os.getpriority(os.PRIO_PROCESS, 0), flush=True); time.sleep(60)"
    base = __import__("os").getpriority(__import__("os").PRIO_PROCESS, 0)
    with ProcessGroup(env={"ROS_DOMAIN_ID": "42"}, log_dir=tmp_path, stop_timeout=5.0) as group:
        # A raise (positive) needs no privilege; the child reads it after its start-up.
        code = "import time; time.sleep(0.5); " + report
        group.start(ProcessSpec("niced", (sys.executable, "-c", code), nice=base + 5))
        wait_for(lambda: _log(group, "niced").strip() != "", 10.0, "the child")
        group.stop()
    assert int(_log(group, "niced").split()[0]) == base + 5
