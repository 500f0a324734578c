"""The recorder's core: a bounded queue and a writer thread in front of a bag (pure).

The subscription callbacks only call :meth:`RecorderCore.offer` (count, time-stamp,
enqueue: no deserialisation, no I/O), so a 1 kHz stack is not slowed by the disk; one
writer thread owns the :class:`~finger_sim.bags.writer.BagWriter`. Nothing is lost
silently: per topic the core counts messages received, dropped because the queue was
full, skipped while paused, written to the storage and flushed to the file
(:class:`TopicCounts`).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from finger_sim.bags.writer import BagWriter, TopicSpec, WriterSettings
from finger_sim.errors import BagError


class TopicCounts(NamedTuple):
    """Messages of one topic (all counts since the recording started).

    Attributes:
        topic: topic name.
        received: messages the subscription delivered while recording.
        dropped: of those, not queued because the queue was full.
        paused: messages delivered while paused (deliberately not recorded).
        written: handed to the storage (in its pending chunk or transaction).
        flushed: in the file (survive a SIGKILL).
    """

    topic: str
    received: int
    dropped: int
    paused: int
    written: int
    flushed: int

    @property
    def lost(self) -> int:
        """Received but not written (dropped, or still queued)."""
        return self.received - self.written


@dataclass
class _In:
    received: int = 0
    dropped: int = 0
    paused: int = 0


_STOP = ("stop", None)


class RecorderCore:
    """Owns the bag, the queue and the writer thread.

    Args:
        path: the bag folder to create.
        settings: how the bag is written.
        queue_size: messages the queue holds before :meth:`offer` drops (and counts).
        clock_ns: time source for receive stamps (ns since the epoch).

    Raises:
        BagError: (from :meth:`start`) the bag cannot be created.
    """

    def __init__(
        self,
        path: Path,
        settings: WriterSettings,
        *,
        queue_size: int = 100_000,
        clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        if queue_size < 1:
            raise BagError("queue_size must be >= 1")
        self.writer = BagWriter(Path(path), settings)
        self.queue_size = int(queue_size)
        self._clock_ns = clock_ns
        self._queue: queue.SimpleQueue[tuple[object, ...]] = queue.SimpleQueue()
        self._incoming: list[_In] = []
        self._names: list[str] = []
        self._written: dict[str, tuple[int, int]] = {}
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.paused = False
        self._closed = False

    # -- lifecycle ------------------------------------------------------------------

    def start(self) -> RecorderCore:
        """Create the bag and start the writer thread; returns self."""
        self.writer.open()
        self._thread = threading.Thread(target=self._run, name="bag-writer", daemon=True)
        self._thread.start()
        return self

    def __enter__(self) -> RecorderCore:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self, timeout: float = 30.0) -> list[TopicCounts]:
        """Write what is queued, close the bag (metadata written); returns the final counts.
        Idempotent.

        Raises:
            BagError: the writer thread failed (the bag is then closed as far as possible).
        """
        if not self._closed:
            self._closed = True
            if self._thread is not None:
                self._queue.put(_STOP)
                self._thread.join(timeout)
            if self.writer.is_open:
                self.writer.close()
            self._snapshot()
        if self._error is not None:
            raise BagError(f"the bag writer failed: {self._error}") from self._error
        return self.counts()

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the writer thread, if any."""
        return self._error

    # -- called from the subscription threads ------------------------------------------

    def add_topic(self, spec: TopicSpec) -> int:
        """Queue a topic for the bag; returns its id for :meth:`offer`."""
        with self._lock:
            self._names.append(spec.name)
            self._incoming.append(_In())
            tid = len(self._names)
        self._queue.put(("topic", spec))
        return tid

    def offer(self, topic_id: int, data: bytes) -> bool:
        """Queue one serialized message received now; False if dropped or paused."""
        counts = self._incoming[topic_id - 1]
        if self.paused:
            counts.paused += 1
            return False
        counts.received += 1
        if self._closed or self._queue.qsize() >= self.queue_size:
            counts.dropped += 1
            return False
        self._queue.put((topic_id, self._clock_ns(), data))
        return True

    def pause(self) -> None:
        """Stop recording (messages are counted as ``paused``)."""
        self.paused = True

    def resume(self) -> None:
        """Record again."""
        self.paused = False

    @property
    def queued(self) -> int:
        """Messages waiting for the writer thread."""
        return self._queue.qsize()

    def counts(self) -> list[TopicCounts]:
        """Per-topic counts (the written/flushed ones as of the writer's last report)."""
        with self._lock:
            written = dict(self._written)
            names = list(self._names)
            incoming = list(self._incoming)
        return [
            TopicCounts(name, c.received, c.dropped, c.paused, *written.get(name, (0, 0)))
            for name, c in zip(names, incoming, strict=True)
        ]

    # -- writer thread ------------------------------------------------------------------

    def _snapshot(self) -> None:
        counts = self.writer.counts()
        with self._lock:
            self._written = counts

    def _run(self) -> None:
        writer = self.writer
        get = self._queue.get
        interval = min(0.1, writer.settings.flush_interval)
        last_report = 0.0
        try:
            while True:
                try:
                    item = get(timeout=interval)
                except queue.Empty:
                    writer.flush_if_due()
                    self._snapshot()
                    continue
                first = item[0]
                if isinstance(first, int):
                    writer.write(first, item[1], item[2])  # type: ignore[arg-type]
                elif first == "topic":
                    writer.add_topic(item[1])  # type: ignore[arg-type]
                elif first == "flush":
                    writer.flush()
                else:  # stop
                    break
                now = time.monotonic()
                if now - last_report > 0.05:
                    last_report = now
                    self._snapshot()
            writer.close()
        except BaseException as err:  # report it from close() and the diagnostics
            self._error = err
            writer.abort()
        finally:
            self._snapshot()

    def request_flush(self) -> None:
        """Ask the writer thread to write out pending messages now."""
        self._queue.put(("flush", None))
