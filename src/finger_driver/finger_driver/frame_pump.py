"""A receive thread for one python-can bus that survives its handlers' exceptions.

Both driver nodes use it instead of ``can.Notifier``: besides handing every received
message to a handler, it calls an *idle* handler at a fixed period even while frames
keep arriving (the time-based fault checks need that) and when none do. An exception
raised by a handler is caught, counted and reported, and the loop goes on; an
exception raised by ``bus.recv`` (the bus failed) is reported and the loop backs off
for ``error_backoff`` seconds before it tries again. The thread only stops on
:meth:`FramePump.shutdown`.

This module does not import python-can: it only calls ``bus.recv(timeout)``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from finger_control.realtime import boost_current_thread

LOG = logging.getLogger(__name__)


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
    ) -> None:
        self._boost = boost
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

    def _run(self) -> None:
        if self._boost:
            boost_current_thread()
        next_idle = time.monotonic() + self._idle_period
        while not self._stop.is_set():
            try:
                message = self._bus.recv(self._idle_period)
            except Exception as exc:
                self.recv_errors += 1
                self._report(exc, "recv")
                self._stop.wait(self._error_backoff)
                message = None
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
