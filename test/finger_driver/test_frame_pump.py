"""The receive thread survives its handlers' and the bus's exceptions (no ROS, no CAN)."""

from __future__ import annotations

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
