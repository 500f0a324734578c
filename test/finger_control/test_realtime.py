"""Scheduling priority and garbage-collector pauses of the loop processes."""

from __future__ import annotations

import gc
import os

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
