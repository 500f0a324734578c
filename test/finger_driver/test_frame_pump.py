"""The receive thread survives its handlers' and the bus's exceptions (no ROS, no CAN)."""

from __future__ import annotations

import itertools
import queue
import threading
import time
from typing import Any

from finger_driver.frame_pump import FramePump


class FakeBus:
    """``recv(timeout)`` from a queue; an Exception item is raised instead of returned."""

    def __init__(self) -> None:
        self.items: queue.Queue[Any] = queue.Queue()

    def recv(self, timeout: float | None = None) -> Any:
        try:
            item = self.items.get(timeout=timeout)
        except queue.Empty:
            return None
        if isinstance(item, Exception):
            raise item
        return item


def wait_for(predicate: Any, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.001)
    return bool(predicate())


def test_handler_and_recv_exceptions_do_not_stop_the_loop() -> None:
    bus = FakeBus()
    seen: list[Any] = []
    errors: list[tuple[str, str]] = []
    idles: list[float] = []

    def on_message(message: Any, now: float) -> None:
        if message == "boom":
            raise RuntimeError("handler failed")
        seen.append(message)

    def on_error(exc: BaseException, where: str) -> None:
        errors.append((where, str(exc)))
        raise ValueError("the reporter fails too")  # must not kill the loop either

    with FramePump(
        bus,
        on_message=on_message,
        on_idle=idles.append,
        on_error=on_error,
        idle_period=0.001,
        error_backoff=0.001,
    ) as pump:
        for item in ("a", "boom", OSError("bus down"), "b"):
            bus.items.put(item)
        assert wait_for(lambda: seen == ["a", "b"])
        assert pump.running
        assert pump.handler_errors == 1 and pump.recv_errors == 1 and pump.messages == 3
        assert errors == [("handler", "handler failed"), ("recv", "bus down")]
        assert wait_for(lambda: len(idles) >= 3)
    assert not pump.running


def test_after_a_receive_error_the_pump_is_not_listening_until_a_wait_succeeds() -> None:
    """The idle tick right after a receive error's back-off sees ``listening`` false (the
    gap was the bus's, not a stalled host's); the next clean wait makes it true again."""
    bus = FakeBus()
    seen: list[bool] = []
    holder: list[FramePump] = []

    def on_idle(now: float) -> None:
        if holder:
            seen.append(holder[0].listening)

    pump = FramePump(
        bus,
        on_message=lambda m, n: None,
        on_idle=on_idle,
        on_error=lambda e, w: None,
        idle_period=0.001,
        error_backoff=0.01,
    )
    holder.append(pump)
    with pump:
        assert wait_for(lambda: len(seen) >= 3) and all(seen)
        bus.items.put(OSError("bus hiccup"))
        assert wait_for(lambda: pump.recv_errors == 1)
        assert wait_for(lambda: False in seen and seen[-1])


def test_idle_runs_while_frames_keep_coming() -> None:
    bus = FakeBus()
    idles: list[float] = []
    stop = threading.Event()

    def flood() -> None:
        while not stop.is_set():
            bus.items.put("x")
            time.sleep(0.0002)

    feeder = threading.Thread(target=flood, daemon=True)
    feeder.start()
    pump = FramePump(
        bus, on_message=lambda m, n: None, on_idle=idles.append, on_error=lambda e, w: None, idle_period=0.005
    ).start()
    try:
        assert wait_for(lambda: len(idles) >= 5)
    finally:
        stop.set()
        pump.shutdown()
        pump.shutdown()  # idempotent
        feeder.join()


def test_batch_end_comes_after_every_waiting_message() -> None:
    """Frames that are already waiting are all handled before ``on_batch_end``: the host
    answers the newest state, once, not each stale frame in turn."""
    bus = FakeBus()
    events: list[str] = []
    for item in ("a", "b", "c"):
        bus.items.put(item)  # waiting before the pump starts
    with FramePump(
        bus,
        on_message=lambda m, n: events.append(m),
        on_idle=lambda n: None,
        on_error=lambda e, w: None,
        on_batch_end=lambda n: events.append("end"),
        idle_period=0.002,
    ):
        assert wait_for(lambda: "end" in events)
        bus.items.put("d")
        assert wait_for(lambda: events.count("end") == 2)
    assert events == ["a", "b", "c", "end", "d", "end"]


class EndedBus:
    """A bus whose peer went away: ``recv`` returns "no message" at once, for ever (what
    python-can's socketcand client does at end of stream)."""

    def __init__(self) -> None:
        self.recv_calls = 0
        self.closed = False

    def recv(self, timeout: float | None = None) -> Any:
        self.recv_calls += 1
        return None

    def shutdown(self) -> None:
        self.closed = True


def test_end_of_stream_is_a_loss_then_the_pump_reconnects_with_back_off() -> None:
    dead = EndedBus()
    fresh = FakeBus()
    fresh.items.put("after")
    attempts: list[float] = []
    lost: list[str] = []
    restored: list[Any] = []
    seen: list[Any] = []

    def reconnect() -> Any:
        attempts.append(time.monotonic())
        if len(attempts) < 3:
            raise OSError("connection refused")
        return fresh

    with FramePump(
        dead,
        on_message=lambda message, now: seen.append(message),
        on_idle=lambda now: None,
        on_error=lambda exc, where: None,
        idle_period=0.01,
        ended=lambda bus: bus is dead,
        reconnect=reconnect,
        on_lost=lost.append,
        on_restored=lambda bus, now: restored.append(bus),
        reconnect_period=0.02,
    ) as pump:
        assert wait_for(lambda: seen == ["after"])
        assert lost == ["end of stream: the server closed the connection"] and dead.closed
        assert restored == [fresh] and pump.connected
        assert pump.losses == 1 and pump.reconnects == 1 and pump.reconnect_failures == 2
        # It slept between attempts, no spinning: the first wait, then twice as long.
        waits = [b - a for a, b in itertools.pairwise(attempts)]
        assert waits[0] >= 0.04 - 0.005 and waits[1] >= 0.08 - 0.005
        assert dead.recv_calls == 1


def test_recv_failing_in_a_row_is_a_loss() -> None:
    bus = FakeBus()
    for _ in range(3):
        bus.items.put(OSError("Failed to receive: reset  Traceback (most recent call last):\n x"))
    lost: list[str] = []
    with FramePump(
        bus,
        on_message=lambda message, now: None,
        on_idle=lambda now: None,
        on_error=lambda exc, where: None,
        idle_period=0.001,
        error_backoff=0.001,
        ended=lambda bus: False,
        on_lost=lost.append,
    ) as pump:
        assert wait_for(lambda: bool(lost))
        assert lost == ["receive failed 3 time(s): OSError: Failed to receive: reset"]
        assert not pump.connected and pump.recv_errors == 3
