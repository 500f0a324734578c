"""A receive thread for one python-can bus that survives its handlers' exceptions.

Both driver nodes use it instead of ``can.Notifier``: besides handing every received
message to a handler, it calls an *idle* handler at a fixed period even while frames
keep arriving (the time-based fault checks need that) and when none do. An exception
raised by a handler is caught, counted and reported, and the loop goes on; an
exception raised by ``bus.recv`` (the bus failed) is reported and the loop backs off
for ``error_backoff`` seconds before it tries again. The thread only stops on
:meth:`FramePump.shutdown`.

Lost connection. A stream transport whose peer went away (python-can's socketcand
client after the hub died) finds its socket readable with nothing to read: its
``recv(timeout)`` then spins for the whole timeout and returns "no message", for ever (a
full core). With an ``ended`` probe (:func:`finger_driver.can_bus.stream_ended`) the pump
checks after a "no message" (at most every :data:`PROBE_INTERVAL`) and after every
``recv`` error; the connection counts as lost when the probe says it ended or
``recv`` failed ``lost_after_errors`` times in a row. Then ``on_lost(reason)`` is called
once, the old bus is shut down, and the pump calls ``reconnect()`` (a bus factory) after
``reconnect_period``, doubling the wait after each failed attempt up to
``4 * reconnect_period``; ``on_restored(bus, now)`` once a new bus is open. Meanwhile it
sleeps (``on_idle`` keeps its period, at least 10 ms): no spinning.

This module does not import python-can: it only calls ``bus.recv(timeout)``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from finger_control.realtime import StallDump, boost_current_thread
from finger_driver.can_bus import describe_error

LOG = logging.getLogger(__name__)

PROBE_INTERVAL = 0.01
"""[s] shortest time between two end-of-stream probes after "no message" (a probe is one
``select``; it bounds the spinning on a dead stream to about this long)."""


class FramePump:
    """Receive loop on its own daemon thread.

    Args:
        bus: an open python-can bus (anything with ``recv(timeout)``).
        on_message: called as ``on_message(message, now)`` for every received message;
            ``now`` is ``time.monotonic()`` [s] right after ``recv`` returned.
        on_idle: called as ``on_idle(now)`` at least every ``idle_period`` [s].
        on_batch_end: called as ``on_batch_end(now)`` once no further message is waiting
            after one or more were handled (every frame that had arrived is read before
            the host answers: it answers the newest state, not each stale one).
        on_error: called as ``on_error(exc, where)`` when a handler (``where`` =
            ``"handler"``) or ``recv`` (``where`` = ``"recv"``) raised; its own
            exceptions are logged and swallowed.
        idle_period: [s] period of ``on_idle``, also the ``recv`` timeout.
        error_backoff: [s] pause after ``recv`` raised.
        name: the thread's name.
        boost: run the thread above the rest of its process when the process runs
            real-time (:func:`finger_control.realtime.boost_current_thread`): the thread
            that carries the control loop.
        ended: probe ``ended(bus) -> bool``: whether the bus's connection has ended
            (``None``: never checked, a lost connection is not detected).
        reconnect: bus factory called after a loss (``None``: stay disconnected); it
            raises when the bus cannot be opened yet.
        on_lost: called as ``on_lost(reason)`` once per loss, before the old bus closes.
        on_restored: called as ``on_restored(bus, now)`` once a new bus is open.
        reconnect_period: [s] first wait after a loss, doubled per failed attempt up to
            four times this.
        lost_after_errors: ``recv`` errors in a row that count as a lost connection.
    """

    def __init__(
        self,
        bus: Any,
        *,
        on_message: Callable[[Any, float], None],
        on_idle: Callable[[float], None],
        on_error: Callable[[BaseException, str], None],
        on_batch_end: Callable[[float], None] | None = None,
        idle_period: float = 0.001,
        error_backoff: float = 0.05,
        name: str = "frame-pump",
        boost: bool = False,
        ended: Callable[[Any], bool] | None = None,
        reconnect: Callable[[], Any] | None = None,
        on_lost: Callable[[str], None] | None = None,
        on_restored: Callable[[Any, float], None] | None = None,
        reconnect_period: float = 1.0,
        lost_after_errors: int = 3,
    ) -> None:
        self._boost = boost
        self._ended = ended
        self._reconnect = reconnect
        self._on_lost = on_lost
        self._on_restored = on_restored
        self._reconnect_period = reconnect_period
        self._lost_after_errors = max(1, lost_after_errors)
        self._retry_delay = reconnect_period
        self._next_attempt = 0.0
        self._errors_in_row = 0
        self._last_probe = -PROBE_INTERVAL
        self._bus = bus
        self._on_message = on_message
        self._on_idle = on_idle
        self._on_error = on_error
        self._on_batch_end = on_batch_end
        self._idle_period = idle_period
        self._error_backoff = error_backoff
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.handler_errors = 0
        """Exceptions raised by the handlers (each one caught)."""
        self.recv_errors = 0
        """Exceptions raised by ``bus.recv``."""
        self.messages = 0
        """Messages received."""
        self.losses = 0
        """Times the connection was lost."""
        self.reconnects = 0
        """Times a new connection was opened after a loss."""
        self.reconnect_failures = 0
        """Reconnection attempts that failed."""

    @property
    def connected(self) -> bool:
        """Whether the pump has a bus (false between a loss and the reconnection)."""
        return self._bus is not None

    @property
    def listening(self) -> bool:
        """Whether the thread's last receive wait listened: it has a bus and its last
        ``recv`` did not raise (false during the back-off after a receive error, when the
        gap before the next turn is the bus's, not a stalled host's)."""
        return self._bus is not None and self._errors_in_row == 0

    def start(self) -> FramePump:
        """Start the thread (once). Returns ``self``."""
        self._thread.start()
        return self

    def __enter__(self) -> FramePump:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    @property
    def running(self) -> bool:
        """Whether the thread runs."""
        return self._thread.is_alive()

    def shutdown(self, timeout: float = 1.0) -> None:
        """Stop the thread and wait for it (idempotent). Does not close the bus."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def _report(self, exc: BaseException, where: str) -> None:
        try:
            self._on_error(exc, where)
        except Exception:  # the error reporter must not kill the loop either
            LOG.exception("frame pump: error handler raised")

    def _next_waiting(self) -> Any:
        """The next message if one is already waiting, else ``None`` (never blocks)."""
        try:
            return self._bus.recv(0.0)
        except Exception as exc:
            self.recv_errors += 1
            self._report(exc, "recv")
            return None

    def _probe_ended(self) -> bool:
        if self._ended is None:
            return False
        try:
            return bool(self._ended(self._bus))
        except Exception as exc:
            self._report(exc, "handler")
            return False

    def _lose(self, reason: str) -> None:
        """The connection is lost: tell the owner, close the old bus, schedule a reconnect."""
        old, self._bus = self._bus, None
        self.losses += 1
        self._errors_in_row = 0
        if self._on_lost is not None:
            try:
                self._on_lost(reason)
            except Exception as exc:
                self.handler_errors += 1
                self._report(exc, "handler")
        try:
            old.shutdown()
        except Exception as exc:  # a dead socket may fail to close cleanly: it is gone anyway
            LOG.debug("frame pump: closing the lost bus raised %r", exc)
        self._retry_delay = self._reconnect_period
        self._next_attempt = time.monotonic() + self._retry_delay

    def _disconnected_turn(self, next_idle: float) -> float:
        """One turn without a bus: sleep, idle tick, maybe reconnect. Returns next_idle."""
        now = time.monotonic()
        wake = min(next_idle, self._next_attempt)
        if wake > now:
            self._stop.wait(wake - now)
            now = time.monotonic()
        if self._stop.is_set():
            return next_idle
        if now >= next_idle:
            next_idle = now + max(self._idle_period, 0.01)
            try:
                self._on_idle(now)
            except Exception as exc:
                self.handler_errors += 1
                self._report(exc, "handler")
        if now < self._next_attempt:
            return next_idle
        if self._reconnect is None:
            self._next_attempt = float("inf")
            return next_idle
        try:
            bus = self._reconnect()
        except Exception as exc:
            self.reconnect_failures += 1
            self._report(exc, "reconnect")
            self._retry_delay = min(2.0 * self._retry_delay, 4.0 * self._reconnect_period)
            self._next_attempt = time.monotonic() + self._retry_delay
            return next_idle
        self._bus = bus
        self.reconnects += 1
        if self._on_restored is not None:
            try:
                self._on_restored(bus, time.monotonic())
            except Exception as exc:
                self.handler_errors += 1
                self._report(exc, "handler")
        return next_idle

    def _run(self) -> None:
        if self._boost:
            boost_current_thread()
        next_idle = time.monotonic() + self._idle_period
        stall = StallDump()
        try:
            self._turns(next_idle, stall)
        finally:
            stall.disarm()

    def _turns(self, next_idle: float, stall: StallDump) -> None:
        while not self._stop.is_set():
            stall.arm()
            if self._bus is None:
                next_idle = self._disconnected_turn(next_idle)
                continue
            try:
                message = self._bus.recv(self._idle_period)
            except Exception as exc:
                self.recv_errors += 1
                self._errors_in_row += 1
                self._report(exc, "recv")
                if self._probe_ended() or self._errors_in_row >= self._lost_after_errors:
                    self._lose(f"receive failed {self._errors_in_row} time(s): {describe_error(exc)}")
                    continue
                self._stop.wait(self._error_backoff)
                message = None
            else:
                self._errors_in_row = 0
                if message is None and self._ended is not None:
                    probe_time = time.monotonic()
                    if probe_time - self._last_probe >= PROBE_INTERVAL:
                        self._last_probe = probe_time
                        if self._probe_ended():
                            self._lose("end of stream: the server closed the connection")
                            continue
            now = time.monotonic()
            if message is not None:
                while message is not None:
                    self.messages += 1
                    try:
                        self._on_message(message, now)
                    except Exception as exc:
                        self.handler_errors += 1
                        self._report(exc, "handler")
                    message = self._next_waiting()
                    now = time.monotonic()
                if self._on_batch_end is not None:
                    try:
                        self._on_batch_end(now)
                    except Exception as exc:
                        self.handler_errors += 1
                        self._report(exc, "handler")
            if now >= next_idle:
                next_idle = now + self._idle_period
                try:
                    self._on_idle(now)
                except Exception as exc:
                    self.handler_errors += 1
                    self._report(exc, "handler")
