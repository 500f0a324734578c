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
