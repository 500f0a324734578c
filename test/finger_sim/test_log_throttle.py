"""Rate-limited logging: bounded lines per kind, with counts that add up."""

from __future__ import annotations

import logging
import re

import pytest

from finger_sim.log_throttle import ThrottledLog


class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_one_line_per_kind_and_interval_with_counts(caplog: pytest.LogCaptureFixture) -> None:
    clock = _Clock()
    log = ThrottledLog(logging.getLogger("throttle-test"), interval=5.0, clock=clock)
    with caplog.at_level(logging.WARNING, logger="throttle-test"):
        written = []
        for k in range(10_000):  # 10 s of events at 1 kHz, two kinds
            clock.now = 100.0 + k * 1e-3
            written.append(log.event("bad", logging.WARNING, f"bad {k}"))
            if k % 10 == 0:
                log.event("other", logging.ERROR, "other")
        log.flush()
        log.flush()  # nothing pending: no line
    lines = [r.getMessage() for r in caplog.records]
    bad = [line for line in lines if line.startswith("bad")]
    assert bad[0] == "bad 0"
    assert sum(written) == len(bad) - 1 == 2  # at 0, 5 s, 10 s (the last by flush)
    counts = [int(m.group(1)) for m in (re.search(r"\((\d+) of this kind", x) for x in bad[1:]) if m]
    assert sum(counts) == 10_000 - 1 and bad[-1].endswith("10000 in all)")
    assert len([line for line in lines if line.startswith("other")]) == 3
    assert log.total("bad") == 10_000 and log.total("none") == 0
    assert {r.levelno for r in caplog.records if r.getMessage().startswith("other")} == {logging.ERROR}
