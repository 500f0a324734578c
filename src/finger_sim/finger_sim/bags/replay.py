"""The replay core: which of a bag's messages are due at a given wall time (pure).

A message received at bag time ``t`` (ns) is due at wall time
``anchor + (t - t_first - start_offset) / rate``; pausing holds the bag time still
(the anchor moves on resume); looping restarts at the offset after the last message.
The bag is read lazily (rosbags' reader) so long bags do not fill memory.
:class:`ClockSchedule` says when a ``/clock`` message is due: on a fixed grid of wall
time; :func:`publish_due` checks it between batches of a tick's messages, so ``/clock``
comes out at the asked rate even when a tick has a long backlog to publish (a separate
ROS timer fired at most once per executor round, and those rounds were as long as the
backlogs of a loaded machine: 19-24 Hz when 50 Hz was asked).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader

from finger_sim.errors import BagError

NS = 1_000_000_000


class ReplayError(BagError, ValueError):
    """Replay options that cannot be applied (bad remap, rate, offset)."""


class BagTopic(NamedTuple):
    """A topic of the bag to replay: name, type and the offered QoS profiles recorded."""

    name: str
    msgtype: str
    qos: tuple[Qos, ...]
    messages: int


class Due(NamedTuple):
    """A message to publish now: recorded topic, bag time (ns), CDR bytes."""

    topic: str
    bag_time_ns: int
    data: bytes


def parse_remaps(items: Iterable[str]) -> dict[str, str]:
    """``["/a:=/b", ...]`` as ``{"/a": "/b"}``; empty items are ignored.

    Raises:
        ReplayError: an item is not ``from:=to`` with absolute names.
    """
    out: dict[str, str] = {}
    for raw in items:
        item = raw.strip()
        if not item:
            continue
        src, sep, dst = item.partition(":=")
        if not sep or not src.startswith("/") or not dst.startswith("/"):
            raise ReplayError(f"remap {item!r} is not '/from:=/to'")
        out[src] = dst
    return out


def select_topics(names: Iterable[str], include: Sequence[str], exclude: Sequence[str]) -> list[str]:
    """The names to replay: those in ``include`` (all if it is empty), minus ``exclude``."""
    inc = {t for t in include if t}
    exc = {t for t in exclude if t}
    return [n for n in names if (not inc or n in inc) and n not in exc]


class BagSource:
    """A bag opened with rosbags' reader; :meth:`messages` iterates from an offset.

    Args:
        path: the bag folder.

    Raises:
        BagError: the bag cannot be opened.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as err:  # rosbags raises its own error types
            raise BagError(f"cannot open bag {self.path}: {err}") from err
        self.start_ns = int(self._reader.start_time) if self._reader.message_count else 0
        self.end_ns = int(self._reader.end_time) if self._reader.message_count else 0
        topics: dict[str, BagTopic] = {}
        for c in self._reader.connections:
            have = topics.get(c.topic)
            qos = tuple(getattr(c.ext, "offered_qos_profiles", ()) or ())
            count = c.msgcount + (have.messages if have else 0)
            topics[c.topic] = BagTopic(c.topic, c.msgtype, qos or (have.qos if have else ()), count)
        self.topics = topics

    def messages(self, topics: Sequence[str], start_ns: int | None = None) -> Iterator[Due]:
        """The messages of ``topics`` in time order, from bag time ``start_ns`` on."""
        wanted = set(topics)
        conns = [c for c in self._reader.connections if c.topic in wanted]
        if not conns:
            return
        for conn, t, data in self._reader.messages(connections=conns, start=start_ns):
            yield Due(conn.topic, int(t), bytes(data))

    def close(self) -> None:
        """Close the reader. Idempotent."""
        reader: Any = self._reader
        if reader is not None:
            reader.close()
            self._reader = None

    def __enter__(self) -> BagSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ReplayCore:
    """Schedules a message stream against the wall clock.

    Args:
        open_stream: returns a fresh iterator of the messages from the offset on (called
            again for each loop).
        first_ns: bag time of the replay start (the first message's time plus the offset).
        rate: playback speed factor (> 0; 2 = twice as fast).
        loop: start again after the last message.
        now: wall time at the start (s, monotonic).
        paused: start paused.

    Raises:
        ReplayError: rate not > 0.
    """

    def __init__(
        self,
        open_stream: Callable[[], Iterator[Due]],
        first_ns: int,
        *,
        rate: float = 1.0,
        loop: bool = False,
        now: float = 0.0,
        paused: bool = False,
    ) -> None:
        if not rate > 0:
            raise ReplayError(f"rate must be > 0, got {rate}")
        self._open = open_stream
        self.first_ns = int(first_ns)
        self.rate = float(rate)
        self.loop = loop
        self._stream = open_stream()
        self._next: Due | None = next(self._stream, None)
        self._anchor = now
        self._paused_at: float | None = now if paused else None
        self._loop_base = 0
        self._last_ns = self.first_ns
        self.published = 0
        self.loops = 0

    @property
    def paused(self) -> bool:
        """True while paused."""
        return self._paused_at is not None

    @property
    def finished(self) -> bool:
        """True when every message has been handed out (never while looping with messages)."""
        return self._next is None

    def pause(self, now: float) -> None:
        """Hold the bag time at wall time ``now`` (s)."""
        if self._paused_at is None:
            self._paused_at = now

    def resume(self, now: float) -> None:
        """Continue from where :meth:`pause` held it."""
        if self._paused_at is not None:
            self._anchor += now - self._paused_at
            self._paused_at = None

    def bag_time_ns(self, now: float) -> int:
        """The playback position at wall time ``now`` (bag time, ns; the start until it begins)."""
        at = self._paused_at if self._paused_at is not None else now
        return max(self.first_ns, self.first_ns + int((at - self._anchor) * self.rate * NS) - self._loop_base)

    def due_at(self, msg: Due) -> float:
        """Wall time (s) at which ``msg`` is published."""
        return self._anchor + (msg.bag_time_ns - self.first_ns + self._loop_base) / (self.rate * NS)

    def time_to_next(self, now: float) -> float | None:
        """Seconds until the next message is due (0 if overdue); None if finished or paused."""
        if self._next is None or self._paused_at is not None:
            return None
        return max(0.0, self.due_at(self._next) - now)

    def due(self, now: float, limit: int = 10_000) -> list[Due]:
        """The messages due by wall time ``now`` (s), at most ``limit``, in order."""
        out: list[Due] = []
        if self._paused_at is not None:
            return out
        while self._next is not None and len(out) < limit and self.due_at(self._next) <= now:
            out.append(self._next)
            self._last_ns = self._next.bag_time_ns
            self._next = next(self._stream, None)
            if self._next is None and self.loop:
                self._loop_base += self._last_ns - self.first_ns + 1
                self._stream = self._open()
                self._next = next(self._stream, None)
                self.loops += 1
        self.published += len(out)
        return out


class ClockSchedule:
    """When ``/clock`` messages are due: every ``1/rate_hz`` s of wall time on a fixed grid.

    :meth:`due` is polled from the publishing tick (faster than the clock). A message is
    due once per grid point passed, at most one per poll; polls that come late catch up
    on the following polls, so the count over any stretch of wall time is ``rate_hz``
    times its length (within one), without drift. After a stall of more than
    ``max_lag`` the missed grid points are dropped (no burst) and the grid restarts.

    Args:
        rate_hz: messages per second of wall time (> 0) [Hz].
        start: wall time of the first message (s, monotonic).
        max_lag: longest backlog caught up [s]; default max(0.25 s, 2 periods).

    Raises:
        ReplayError: rate not > 0.
    """

    def __init__(self, rate_hz: float, start: float, max_lag: float | None = None) -> None:
        if not rate_hz > 0:
            raise ReplayError(f"clock rate must be > 0 Hz, got {rate_hz}")
        self.period = 1.0 / float(rate_hz)
        self.max_lag = max(0.25, 2.0 * self.period) if max_lag is None else float(max_lag)
        self._next = float(start)
        self.sent = 0
        self.dropped = 0

    def due(self, now: float) -> bool:
        """True if a message is due at wall time ``now`` (s); advances the grid by one point."""
        if now < self._next:
            return False
        self._next += self.period
        lag = now - self._next
        if lag > self.max_lag:
            missed = int(lag / self.period) + 1
            self.dropped += missed
            self._next += missed * self.period
        self.sent += 1
        return True


def publish_due(
    core: ReplayCore,
    clock: ClockSchedule | None,
    now: Callable[[], float],
    publish: Callable[[Due], None],
    publish_clock: Callable[[float], None],
    *,
    batch: int = 32,
    budget: float = 0.05,
) -> int:
    """One publishing tick: the messages due, in batches, with ``/clock`` checked before
    each batch; returns how many messages were published.

    Args:
        core: the schedule of the bag's messages.
        clock: the ``/clock`` schedule, or None (off).
        now: the wall clock (s, monotonic).
        publish: publishes one message.
        publish_clock: publishes ``/clock`` for wall time ``t`` (s).
        batch: messages between two clock checks.
        budget: longest tick (s): the rest waits for the next tick, so that the
            executor serves the services in between.
    """
    start = now()
    count = 0
    while True:
        t = now()
        if clock is not None and clock.due(t):
            publish_clock(t)
        due = core.due(t, limit=batch)
        for msg in due:
            publish(msg)
        count += len(due)
        if len(due) < batch or now() - start >= budget:
            return count
