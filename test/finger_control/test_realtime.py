"""Scheduling priority and garbage-collector pauses of the loop processes."""

from __future__ import annotations

import gc
import os
from pathlib import Path

import pytest

from finger_control import realtime


def test_priority_zero_asks_for_nothing() -> None:
    before = os.sched_getscheduler(0)
    result = realtime.raise_priority(0)
    assert result.policy == "normal" and result.value == 0
    assert os.sched_getscheduler(0) == before


@pytest.mark.parametrize("priority", [-1, 100])
def test_priority_out_of_range_is_an_error(priority: int) -> None:
    with pytest.raises(ValueError, match=r"0\.\.99"):
        realtime.raise_priority(priority)


def test_refused_fifo_falls_back_without_raising(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: object) -> None:
        raise PermissionError("not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "nice", lambda inc: (_ for _ in ()).throw(PermissionError("no nice")))
    result = realtime.raise_priority(50)
    assert result.policy == "normal" and "refused" in result.message


def test_boost_needs_a_fifo_process() -> None:
    if os.sched_getscheduler(0) == os.SCHED_FIFO:
        pytest.skip("the test process itself runs SCHED_FIFO")
    assert realtime.boost_current_thread() is False


def test_quiet_gc_freezes_and_times_collections() -> None:
    pauses = realtime.quiet_gc()
    try:
        assert gc.get_freeze_count() > 0
        count = pauses.count
        gc.collect()
        assert pauses.count >= count + 1 and pauses.longest > 0.0 and pauses.total >= pauses.longest
    finally:
        gc.unfreeze()


def test_a_stalled_loop_turn_writes_the_stacks(tmp_path: Path) -> None:
    """``StallDump`` from ``FINGER_STALL_DUMP``: a turn longer than it names where it hung."""
    import os
    import subprocess
    import sys

    code = (
        "import time\n"
        "from finger_control.realtime import StallDump\n"
        "stall = StallDump()\n"
        "stall.arm()\n"
        "def hung_turn():\n"
        "    time.sleep(1.0)\n"
        "hung_turn()\n"
        "stall.arm()\n"
        "stall.disarm()\n"
        "time.sleep(0.4)\n"
    )
    env = {**os.environ, "FINGER_STALL_DUMP": "0.2"}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=30, check=False
    )
    assert out.returncode == 0
    assert out.stderr.count("Timeout (0:00:00.200000)!") == 1, out.stderr  # once: disarmed after
    assert "in hung_turn" in out.stderr


def test_stall_dump_is_off_without_the_variable() -> None:
    from finger_control.realtime import StallDump

    assert StallDump(0.0).seconds == 0.0
    assert StallDump(-1.0).seconds == 0.0
    assert StallDump(0.5).seconds == 0.5


def test_stall_dump_restarts_its_watchdog_rarely_and_still_catches_a_stall(tmp_path: Path) -> None:
    """A 1 kHz loop arms every turn; the watchdog (one OS thread per start in CPython) is
    restarted only every ``seconds / REARM_FRACTION``, and a later stall is still caught."""
    import os
    import subprocess
    import sys

    code = (
        "import time\n"
        "from finger_control.realtime import StallDump\n"
        "stall = StallDump(0.4)\n"
        "end = time.monotonic() + 0.5\n"
        "turns = 0\n"
        "while time.monotonic() < end:\n"
        "    stall.arm()\n"
        "    turns += 1\n"
        "    time.sleep(0.001)\n"
        "print('turns', turns, 'armings', stall.armings, flush=True)\n"
        "def hung_turn():\n"
        "    time.sleep(0.8)\n"
        "hung_turn()\n"
        "stall.arm()\n"
        "stall.disarm()\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "FINGER_STALL_DUMP"}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=30, check=False
    )
    assert out.returncode == 0, out.stderr
    _, turns, _, armings = out.stdout.split()
    assert int(turns) > 50
    # 0.5 s at one start per 0.05 s: about 10, never one per turn
    assert 2 <= int(armings) <= 15, out.stdout
    assert out.stderr.count("Timeout (0:00:00.400000)!") == 1, out.stderr
    assert "in hung_turn" in out.stderr
