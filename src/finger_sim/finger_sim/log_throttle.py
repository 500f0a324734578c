"""Rate-limited logging: at most one line per kind of event per interval, with the
count of the events it stands for (pure, thread-safe, clock injectable)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(slots=True)
class _Kind:
    pending: int = 0
    total: int = 0
    last_line: float = -float("inf")


class ThrottledLog:
    """Log repeated events as bounded lines with counts.

    The first event of a kind is logged at once; later ones are counted and written
    as one line ``"<text> (N events of this kind in the last T s, M in all)"`` once
    ``interval`` passed since the kind's last line. :meth:`flush` writes what is
    still pending (e.g. at shutdown). Lines per kind: at most one per ``interval``,
    plus the one of :meth:`flush`.

    Args:
        logger: where the lines go.
        interval: [s] shortest time between two lines of one kind.
        clock: [s] a monotonic clock.
    """

    def __init__(
        self,
        logger: logging.Logger,
        interval: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._logger = logger
        self._interval = interval
        self._clock = clock
        self._kinds: dict[str, _Kind] = {}
        self._last_text: dict[str, tuple[int, str]] = {}
        self._lock = threading.Lock()

    def event(self, kind: str, level: int, text: str) -> bool:
        """Count one event of ``kind``; log ``text`` if the kind's interval passed.

        Args:
            kind: the event class (one counter and one interval per kind).
            level: the logging level of the line.
            text: the line (already formatted; not %-interpolated).

        Returns:
            Whether a line was written.
        """
        now = self._clock()
        with self._lock:
            entry = self._kinds.setdefault(kind, _Kind())
            entry.pending += 1
            entry.total += 1
            self._last_text[kind] = (level, text)
            if now - entry.last_line < self._interval:
                return False
            count, total, since = entry.pending, entry.total, now - entry.last_line
            entry.pending = 0
            entry.last_line = now
        self._write(level, text, count, total, since)
        return True

    def total(self, kind: str) -> int:
        """Events of ``kind`` counted so far (logged or not)."""
        with self._lock:
            entry = self._kinds.get(kind)
            return 0 if entry is None else entry.total

    def flush(self) -> None:
        """Write one line for every kind with events not reported yet."""
        now = self._clock()
        lines = []
        with self._lock:
            for kind, entry in self._kinds.items():
                if entry.pending:
                    level, text = self._last_text[kind]
                    lines.append((level, text, entry.pending, entry.total, now - entry.last_line))
                    entry.pending = 0
                    entry.last_line = now
        for line in lines:
            self._write(*line)

    def _write(self, level: int, text: str, count: int, total: int, since: float) -> None:
        if total == 1:
            self._logger.log(level, "%s", text)
        elif since == float("inf"):
            self._logger.log(level, "%s (%d of this kind in all)", text, total)
        else:
            self._logger.log(
                level, "%s (%d of this kind in the last %.1f s, %d in all)", text, count, since, total
            )
