"""The CAN hub: socketcand protocol, bus semantics, no loss, clean shutdown; and the
transport helper finger_driver.can_bus."""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
from collections.abc import Callable, Iterator

import can
import pytest

from finger_driver.can_bus import SOCKETCAND_LOGGER, open_bus, parse_bus_kwargs, send_frame
from finger_driver.errors import CanBusConfigError, CanBusError
from finger_sim.can_hub import CanHub, CanHubError, frame_text, parse_send

WAIT = 5.0


@pytest.fixture
def hub() -> Iterator[CanHub]:
    with CanHub(port=0) as running:
        yield running


def _client(hub: CanHub, channel: str = "can0") -> can.BusABC:
    return open_bus("socketcand", channel, kwargs={"port": hub.port})


def _recv_all(bus: can.BusABC, count: int, timeout: float = WAIT) -> list[can.Message]:
    deadline = time.monotonic() + timeout
    out: list[can.Message] = []
    while len(out) < count:
        message = bus.recv(timeout=max(0.0, deadline - time.monotonic()))
        if message is None:
            break
        out.append(message)
    return out


def _raw_connect(hub: CanHub) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", hub.port), timeout=WAIT)
    assert sock.recv(64) == b"< hi >"
    return sock


def _recv_text(sock: socket.socket, expected: bytes) -> bytes:
    data = b""
    deadline = time.monotonic() + WAIT
    while len(data) < len(expected) and time.monotonic() < deadline:
        data += sock.recv(4096)
    return data


# ---------------------------------------------------------------------------- protocol


def test_handshake_and_echo_byte_exact(hub: CanHub) -> None:
    sock = _raw_connect(hub)
    try:
        sock.sendall(b"< open can0 >")
        assert sock.recv(64) == b"< ok >"
        sock.sendall(b"< echo >")
        assert sock.recv(64) == b"< echo >"
        sock.sendall(b"< rawmode >")
        assert sock.recv(64) == b"< ok >"
        sock.sendall(b"< bcmmode >")
        assert sock.recv(64) == b"< error unsupported command >"
    finally:
        sock.close()
    assert hub.stats().malformed == 1


def test_frame_text_formats() -> None:
    standard = can.Message(timestamp=12.5, arbitration_id=0x180, is_extended_id=False, data=b"\x0a\xff")
    assert frame_text(standard) == b"< frame 180 12.500000 0AFF >"
    extended = can.Message(timestamp=1.0, arbitration_id=0x1ABCDEF, is_extended_id=True, data=b"")
    assert frame_text(extended) == b"< frame 01ABCDEF 1.000000  >"
    error = can.Message(timestamp=2.0, arbitration_id=0x40, is_error_frame=True, data=bytes(8))
    assert frame_text(error) == b"< error 00000040 2.000000 >"


def test_parse_send() -> None:
    message = parse_send("send 100 3 1 a ff")
    assert (message.arbitration_id, message.is_extended_id, bytes(message.data)) == (
        0x100,
        False,
        b"\x01\x0a\xff",
    )
    assert parse_send("send 00000100 0").is_extended_id
    for bad in [
        "send 100 2 1",
        "send 800 0",
        "send 100 9 0 0 0 0 0 0 0 0 0",
        "send xyz 1 0",
        "frame 1 0",
        "send",
    ]:
        with pytest.raises(ValueError):
            parse_send(bad)


def test_malformed_frames_are_counted_not_forwarded(hub: CanHub) -> None:
    local = hub.local_bus("can0")
    sock = _raw_connect(hub)
    try:
        sock.sendall(b"< open can0 >")
        assert sock.recv(64) == b"< ok >"
        sock.sendall(b"< rawmode >")
        assert sock.recv(64) == b"< ok >"
        # split across writes, garbage without '<', a bad dlc, then a good frame
        sock.sendall(b"< send 1")
        time.sleep(0.01)
        sock.sendall(b"23 1 aa >junk>< send 123 2 1 >< send 7FF 1 5 >")
        got = _recv_all(local, 2)
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x123, b"\xaa"), (0x7FF, b"\x05")]
    finally:
        sock.close()
        local.shutdown()
    assert hub.stats().malformed == 2


# ---------------------------------------------------------------------------- bus semantics


def test_fan_out_reaches_every_other_client_only(hub: CanHub) -> None:
    clients = [_client(hub) for _ in range(3)]
    other_channel = _client(hub, "can1")
    local = hub.local_bus("can0")
    try:
        assert hub.wait_for_clients(4, WAIT)
        clients[0].send(can.Message(arbitration_id=0x100, data=b"\x01", is_extended_id=False))
        assert [m.arbitration_id for m in _recv_all(local, 1)] == [0x100]  # ordered after it
        local.send(can.Message(arbitration_id=0x180, data=b"\x02\x03", is_extended_id=False))
        local.send(can.Message(arbitration_id=0x1ABCDEF, data=b"", is_extended_id=True))
        for index, bus in enumerate(clients):
            expected = [0x100, 0x180, 0x1ABCDEF] if index else [0x180, 0x1ABCDEF]
            got = _recv_all(bus, len(expected))
            assert [m.arbitration_id for m in got] == expected
            assert got[-1].is_extended_id and not got[0].is_extended_id
            assert bus.recv(timeout=0.05) is None, "a sender got its own frame, or a duplicate"
        assert local.recv(timeout=0.05) is None
        assert other_channel.recv(timeout=0.05) is None, "frames leaked into another channel"
        assert hub.stats().clients == 4
    finally:
        for bus in [*clients, other_channel, local]:
            bus.shutdown()


def test_error_frames_reach_socketcand_clients(hub: CanHub) -> None:
    client = _client(hub)
    local = hub.local_bus("can0")
    try:
        assert hub.wait_for_clients(1, WAIT)
        local.send(
            can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8), is_extended_id=False)
        )
        (message,) = _recv_all(client, 1)
        assert message.is_error_frame and message.arbitration_id == 0x040
    finally:
        client.shutdown()
        local.shutdown()


def test_local_buses_talk_to_each_other(hub: CanHub) -> None:
    first, second = hub.local_bus("x"), hub.local_bus("x")
    mirror = hub.local_bus("x", receive_own_messages=True)
    try:
        send_frame(first, 0x181, b"\x09")
        assert [bytes(m.data) for m in _recv_all(second, 1)] == [b"\x09"]
        assert first.recv(timeout=0.0) is None
        mirror.send(can.Message(arbitration_id=0x1, data=b"", is_extended_id=False))
        assert _recv_all(mirror, 2)[-1].arbitration_id == 0x1
    finally:
        for bus in (first, second, mirror):
            bus.shutdown()


def test_no_loss_under_a_burst_both_ways(hub: CanHub) -> None:
    senders = [_client(hub), _client(hub)]
    receiver = _client(hub)
    local = hub.local_bus("can0")
    count = 4000
    try:
        assert hub.wait_for_clients(3, WAIT)

        def blast(bus: can.BusABC, tag: int) -> None:
            for k in range(count):
                bus.send(
                    can.Message(
                        arbitration_id=0x100 + tag, data=k.to_bytes(4, "little"), is_extended_id=False
                    )
                )

        threads = [
            threading.Thread(target=blast, args=(bus, tag)) for tag, bus in enumerate([*senders, local])
        ]
        for thread in threads:
            thread.start()
        got = _recv_all(receiver, 3 * count, timeout=30.0)
        for thread in threads:
            thread.join()
        assert len(got) == 3 * count
        for tag in range(3):
            sequence = [int.from_bytes(m.data, "little") for m in got if m.arbitration_id == 0x100 + tag]
            assert sequence == list(range(count)), f"sender {tag}: lost or reordered frames"
        assert len(_recv_all(local, 2 * count, timeout=30.0)) == 2 * count
        assert receiver.recv(timeout=0.05) is None
    finally:
        for bus in [*senders, receiver, local]:
            bus.shutdown()


def test_frames_during_the_rawmode_grace_are_held_not_lost() -> None:
    with CanHub(port=0, rawmode_grace=0.2) as hub:
        local = hub.local_bus("can0")
        client = _client(hub)
        try:
            for k in range(50):
                local.send(can.Message(arbitration_id=0x180, data=bytes((k,)), is_extended_id=False))
            got = _recv_all(client, 50)
            assert [m.data[0] for m in got] == list(range(50))
        finally:
            client.shutdown()
            local.shutdown()


def test_a_frame_sent_while_a_client_enters_raw_mode_comes_after_its_ok(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Another thread's frame can reach the hub between a client's ``< rawmode >`` and the
    hub's write of ``< ok >`` (a CI run saw it). It must be held behind the ``< ok >``: the
    stock client reads its ``< ok >`` with one ``recv`` and compares it exactly."""
    from finger_sim import can_hub as hub_module

    original = hub_module.CanHub._message
    local_box: list[can.BusABC] = []

    def message_then_a_frame(self: CanHub, client: object, body: str, batch: list) -> None:
        original(self, client, body, batch)
        if body.strip() == "rawmode":  # the frame lands right after the command is taken
            local_box[0].send(can.Message(arbitration_id=0x180, data=b"\x01", is_extended_id=False))

    monkeypatch.setattr(hub_module.CanHub, "_message", message_then_a_frame)
    with CanHub(port=0, rawmode_grace=0.05) as hub:
        local_box.append(hub.local_bus("can0"))
        sock = _raw_connect(hub)
        try:
            sock.sendall(b"< open can0 >")
            assert sock.recv(64) == b"< ok >"
            sock.sendall(b"< rawmode >")
            time.sleep(0.2)  # past the grace: the held frame is out too; both wait in the socket
            assert _recv_text(sock, b"< ok >")[:6] == b"< ok >"
        finally:
            sock.close()
            local_box[0].shutdown()


# ---------------------------------------------------------------------------- lifecycle


def test_clean_shutdown_closes_everything() -> None:
    hub = CanHub(port=0).start()
    port = hub.port
    assert port > 0 and hub.running
    local = hub.local_bus("can0")
    client = _client(hub)
    sock = _raw_connect(hub)
    threads_before = {t.name for t in threading.enumerate()}
    assert f"can-hub:{port}" in threads_before
    hub.shutdown()
    hub.shutdown()  # idempotent
    assert not hub.running
    assert f"can-hub:{port}" not in {t.name for t in threading.enumerate()}
    assert sock.recv(64) == b"", "the hub did not close its connections"
    sock.close()
    with pytest.raises(can.CanOperationError):
        local.send(can.Message(arbitration_id=1, data=b"", is_extended_id=False))
    with pytest.raises(CanHubError):
        hub.local_bus()
    with pytest.raises(CanHubError):
        hub.start()
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
    client.shutdown()


def test_client_disconnect_is_noticed(hub: CanHub) -> None:
    client = _client(hub)
    assert hub.wait_for_clients(1, WAIT)
    client.shutdown()
    deadline = time.monotonic() + WAIT
    while hub.stats().clients and time.monotonic() < deadline:
        time.sleep(0.01)
    assert hub.stats().clients == 0
    local = hub.local_bus("can0")
    local.send(can.Message(arbitration_id=0x100, data=b"", is_extended_id=False))  # nobody left: fine
    local.shutdown()


def test_a_client_that_stops_reading_is_dropped_not_thinned() -> None:
    with CanHub(port=0, max_backlog=64 * 1024, rawmode_grace=0.0) as hub:
        sock = _raw_connect(hub)
        sock.sendall(b"< open can0 >")
        assert sock.recv(64) == b"< ok >"
        sock.sendall(b"< rawmode >")
        assert sock.recv(64) == b"< ok >"
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        local = hub.local_bus("can0")
        deadline = time.monotonic() + WAIT
        while hub.stats().dropped_clients == 0 and time.monotonic() < deadline:
            for _ in range(200):
                local.send(can.Message(arbitration_id=0x180, data=bytes(8), is_extended_id=False))
        assert hub.stats().dropped_clients == 1
        sock.close()
        local.shutdown()


def test_port_in_use_is_a_hub_error(hub: CanHub) -> None:
    with pytest.raises(CanHubError):
        CanHub(port=hub.port).start()


# ---------------------------------------------------------------------------- open_bus


def test_parse_bus_kwargs() -> None:
    assert parse_bus_kwargs('{"host": "127.0.0.1", "port": 1}') == {"host": "127.0.0.1", "port": 1}
    assert parse_bus_kwargs("host=::1, port=5, tcp_tune=false, name=a=b") == {
        "host": "::1",
        "port": 5,
        "tcp_tune": False,
        "name": "a=b",
    }
    assert parse_bus_kwargs(None) == {} and parse_bus_kwargs("  ") == {}
    assert parse_bus_kwargs({"a": 1}) == {"a": 1}
    for bad in ["{not json", "[1, 2]", "port", "=5"]:
        with pytest.raises(CanBusConfigError):
            parse_bus_kwargs(bad)


def test_open_bus_errors_are_can_bus_errors() -> None:
    with pytest.raises(CanBusConfigError):
        open_bus("", "can0")
    with pytest.raises(CanBusConfigError):
        open_bus("socketcand", "can0")  # no port
    with pytest.raises(CanBusConfigError):
        open_bus("socketcand", "can0", kwargs="port=abc")
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        free_port = probe.getsockname()[1]
    start = time.monotonic()
    with pytest.raises(CanBusError):
        open_bus("socketcand", "can0", kwargs={"port": free_port})
    assert time.monotonic() - start < 3.0
    with pytest.raises(CanBusError) as info:
        open_bus("no_such_interface", "can0")
    assert isinstance(info.value, OSError)


def test_open_bus_virtual_and_send_frame() -> None:
    with open_bus("virtual", "ob", bitrate=1_000_000) as a, open_bus("virtual", "ob", kwargs="") as b:
        send_frame(a, 0x100, b"\x01")
        message = b.recv(timeout=1.0)
        assert message is not None and message.arbitration_id == 0x100
    with pytest.raises(CanBusError):
        send_frame(a, 0x100, b"\x01")  # a is shut down


def test_socketcand_split_frame_warning_is_quiet(hub: CanHub, caplog: pytest.LogCaptureFixture) -> None:
    client = _client(hub)
    try:
        logger = logging.getLogger(SOCKETCAND_LOGGER)
        with caplog.at_level(logging.WARNING, logger=SOCKETCAND_LOGGER):
            logger.warning("Got incomplete message => waiting for more data")
            logger.warning("Incomplete message exceeds 200 chars => Discarding")
        messages = [r.getMessage() for r in caplog.records]
        assert messages == ["Incomplete message exceeds 200 chars => Discarding"]
    finally:
        client.shutdown()


def test_send_many_keeps_order_in_one_delivery(hub: CanHub) -> None:
    client = _client(hub)
    sender, other = hub.local_bus("can0"), hub.local_bus("can0")
    try:
        assert hub.wait_for_clients(1, WAIT)
        before = hub.stats().frames_in
        sender.send_many(
            [can.Message(arbitration_id=0x180 + k, data=bytes((k,)), is_extended_id=False) for k in range(3)]
        )
        sender.send_many([])
        assert [m.arbitration_id for m in _recv_all(client, 3)] == [0x180, 0x181, 0x182]
        assert [m.data[0] for m in _recv_all(other, 3)] == [0, 1, 2]
        assert sender.recv(timeout=0.0) is None
        assert hub.stats().frames_in - before == 3
    finally:
        for bus in (client, sender, other):
            bus.shutdown()


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "example.org", ""])
def test_hub_refuses_a_non_loopback_address(host: str) -> None:
    from finger_sim.can_hub import CanHubConfigError

    with pytest.raises(CanHubConfigError, match="loopback"):
        CanHub(host=host)


# ---------------------------------------------------------------------------- hostile clients


def _raw_session(hub: CanHub, rcvbuf: int | None = None) -> socket.socket:
    """A raw socketcand client in raw mode (``rcvbuf``: its receive buffer, set before
    connecting so the window stays small)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    sock.settimeout(WAIT)
    sock.connect(("127.0.0.1", hub.port))
    assert sock.recv(64) == b"< hi >"
    sock.sendall(b"< open can0 >")
    assert sock.recv(64) == b"< ok >"
    sock.sendall(b"< rawmode >")
    assert sock.recv(64) == b"< ok >"
    return sock


def _read_until_closed(sock: socket.socket, timeout: float = WAIT) -> tuple[bytes, bool]:
    """Everything the peer sends until it closes (or ``timeout`` [s]); and whether it closed."""
    data = bytearray()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            chunk = sock.recv(65536)
        except TimeoutError:
            continue
        except OSError:  # reset by the hub (or closed by the test)
            return bytes(data), True
        if not chunk:
            return bytes(data), True
        data += chunk
    return bytes(data), False


def _wait(condition: Callable[[], bool], timeout: float = WAIT) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


@pytest.mark.parametrize(
    "line",
    [
        "send -1 0",
        "send -100 0",
        "send 0x100 0",
        "send 12 0",
        "send 800 0",
        "send 20000000 0",
        "send 100 9 0 0 0 0 0 0 0 0 0",
        "send 100 2 1",
        "send 100 1 1 2",
        "send 100 1 zz",
        "send 100 1 100",
    ],
)
def test_a_malformed_send_gets_an_error_reply_and_is_not_forwarded(hub: CanHub, line: str) -> None:
    local = hub.local_bus("can0")
    sock = _raw_session(hub)
    try:
        sock.sendall(f"< {line} >< send 123 1 7 >".encode())
        reply = b""
        while not reply.endswith(b">"):
            reply += sock.recv(4096)
        assert reply.startswith(b"< error malformed send: ") and reply.count(b"<") == 1
        got = _recv_all(local, 1)
        assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == [(0x123, False, b"\x07")]
        assert local.recv(timeout=0.05) is None, "the malformed line was forwarded"
        stats = hub.stats()
        assert (stats.malformed, stats.error_replies, stats.frames_in) == (1, 1, 1)
    finally:
        sock.close()
        local.shutdown()


def test_a_client_sending_only_garbage_is_disconnected(hub: CanHub) -> None:
    local = hub.local_bus("can0")
    mixed = _raw_session(hub)
    garbage = _raw_session(hub)
    try:
        with contextlib.suppress(OSError):  # the hub may reset it while we still write
            garbage.sendall(b"< >" * 10_000)
        replies, closed = _read_until_closed(garbage)
        assert closed, "the garbage client was not disconnected"
        assert 0 < replies.count(b"< error unsupported command >") <= 64
        assert replies.endswith(b"< error too many malformed messages; disconnecting >")
        # 63 malformed messages between valid ones: never a run of 64, stays connected
        mixed.sendall(b"".join(b"< nonsense >" * 63 + b"< send 181 1 %x >" % k for k in range(5)))
        assert [m.data[0] for m in _recv_all(local, 5)] == list(range(5))
        replies = b""
        while not replies.endswith(b"< echo >"):
            if not replies:
                mixed.sendall(b"< echo >")
            chunk = mixed.recv(65536)
            assert chunk, "the mixed client was disconnected"
            replies += chunk
        stats = hub.stats()
        assert stats.garbage_clients == 1 and stats.clients == 1
        assert stats.malformed >= 64 + 5 * 63
    finally:
        for sock in (mixed, garbage):
            sock.close()
        local.shutdown()


def test_malformed_messages_are_logged_in_bounded_lines_with_counts(caplog: pytest.LogCaptureFixture) -> None:
    count = 20_000
    with caplog.at_level(logging.WARNING, logger="finger_sim.can_hub"):
        with CanHub(port=0, max_malformed_run=10**9, max_client_rate=1e6) as hub:
            sock = _raw_session(hub)
            reader = threading.Thread(target=_read_until_closed, args=(sock, 30.0), daemon=True)
            reader.start()
            sock.sendall(b"< >" * count)
            assert _wait(lambda: hub.stats().malformed == count, timeout=30.0)
            sock.shutdown(socket.SHUT_WR)
            reader.join(timeout=WAIT)
            sock.close()
        stats = hub.stats()
    lines = [r.getMessage() for r in caplog.records if r.name == "finger_sim.can_hub"]
    malformed = [line for line in lines if "malformed message" in line]
    assert 2 <= len(malformed) <= 4, lines  # the first, one per 5 s, the one at shutdown
    assert malformed[-1].endswith(f"{count} in all)")
    assert stats.malformed == stats.error_replies == count


def test_error_replies_count_in_the_backlog_limit() -> None:
    limit = 32 * 1024
    with CanHub(port=0, max_backlog=limit, rawmode_grace=0.0, max_malformed_run=10**9) as hub:
        sock = _raw_session(hub, rcvbuf=4096)  # and never read
        local = hub.local_bus("can0")
        try:
            deadline = time.monotonic() + 30.0
            while hub.stats().backlog == 0 and time.monotonic() < deadline:  # fill the kernel's buffers
                local.send(can.Message(arbitration_id=0x180, data=bytes(8), is_extended_id=False))
            stats = hub.stats()
            assert stats.dropped_clients == 0 and 0 < stats.backlog < 1024
            sock.sendall(b"< >" * 2000)  # 2000 replies of 29 bytes: 58 kB, beyond the limit
            assert _wait(lambda: hub.stats().dropped_clients == 1, timeout=10.0), hub.stats()
            assert hub.stats().error_replies >= limit // len(b"< error unsupported command >")
        finally:
            sock.close()
            local.shutdown()


def test_local_frames_overtake_tcp_frames_queued_for_a_slow_reader() -> None:
    with CanHub(port=0, rawmode_grace=0.0, max_client_rate=1e6) as hub:
        slow = _raw_session(hub, rcvbuf=4096)  # reads only at the end
        flooder = _raw_session(hub)
        local = hub.local_bus("can0")
        try:
            sent = 0
            batch = b"< send 555 2 %x %x >"
            while hub.stats().backlog < 8 * 1024 and sent < 500_000:
                flooder.sendall(b"".join(batch % (k & 0xFF, k >> 8 & 0xFF) for k in range(sent, sent + 500)))
                sent += 500
                assert _wait(lambda total=sent: hub.stats().frames_in == total, timeout=10.0)
            local.send(can.Message(arbitration_id=0x180, data=b"\x01", is_extended_id=False))
            data = b""
            deadline = time.monotonic() + 20.0
            while data.count(b"< frame 555 ") < sent and time.monotonic() < deadline:
                data += slow.recv(65536)
            ids = [part.split()[1] for part in data.split(b"<")[1:]]
            assert ids.count(b"555") == sent and ids.count(b"180") == 1
            position = ids.index(b"180")
            assert position < sent, "the bridge's frame waited behind every queued TCP frame"
        finally:
            for sock in (slow, flooder):
                sock.close()
            local.shutdown()


def test_bridge_frames_reach_a_client_while_another_floods_valid_frames(hub: CanHub) -> None:
    receiver = _client(hub)
    flooder = _raw_session(hub)
    local = hub.local_bus("can0")
    flood_count, bridge_count = 20_000, 200
    try:
        assert hub.wait_for_clients(2, WAIT)
        flood = threading.Thread(target=flooder.sendall, args=(b"< send 555 1 0 >" * flood_count,))

        def bridge() -> None:
            for k in range(bridge_count):  # a cycle's frames, paced at about 1 kHz
                data = k.to_bytes(2, "little")
                local.send(can.Message(arbitration_id=0x180, data=data, is_extended_id=False))
                time.sleep(0.001)

        bridging = threading.Thread(target=bridge)
        flood.start()
        assert _wait(lambda: hub.stats().frames_in > 100)
        bridging.start()
        order: list[int] = []
        deadline = time.monotonic() + 60.0
        while len(order) < flood_count + bridge_count and time.monotonic() < deadline:
            message = receiver.recv(timeout=1.0)
            if message is not None:
                order.append(message.arbitration_id)
        flood.join()
        bridging.join()
        assert order.count(0x555) == flood_count, "flood frames lost"
        bridge_positions = [i for i, can_id in enumerate(order) if can_id == 0x180]
        assert len(bridge_positions) == bridge_count
        assert bridge_positions[-1] < len(order) - 1 - order[::-1].index(0x555), "the flood had ended"
        assert hub.stats().throttled > 0, "the flooder was not held to its rate"
    finally:
        receiver.shutdown()
        flooder.close()
        local.shutdown()


def test_frames_sent_just_before_closing_are_delivered(hub: CanHub) -> None:
    """500 frames, then close at once with unread input (the hub's frames): the peer's
    reset must not cost the frames that arrived before it; a second client keeps the hub
    busy meanwhile."""
    for _ in range(3):
        local = hub.local_bus("can0")
        busy = _raw_session(hub)
        sender = _raw_session(hub)
        try:
            assert hub.wait_for_clients(2, WAIT)
            local.send(can.Message(arbitration_id=0x180, data=b"\x00", is_extended_id=False))  # unread
            flood = threading.Thread(target=busy.sendall, args=(b"< send 555 1 0 >" * 20_000,))
            flood.start()
            before = hub.stats().frames_in
            assert _wait(lambda start=before: hub.stats().frames_in > start + 100)  # the hub is busy
            sender.sendall(b"".join(b"< send 123 2 %x %x >" % (k & 0xFF, k >> 8) for k in range(500)))
            sender.close()
            got: list[int] = []
            deadline = time.monotonic() + 30.0
            while len(got) < 500 and time.monotonic() < deadline:
                local.send(can.Message(arbitration_id=0x180, data=b"\x00", is_extended_id=False))
                message = local.recv(timeout=0.001)
                while message is not None:
                    if message.arbitration_id == 0x123:
                        got.append(message.data[0] | message.data[1] << 8)
                    message = local.recv(timeout=0.0)
            assert got == list(range(500))
            flood.join()
        finally:
            busy.close()
            local.shutdown()


# ---------------------------------------------------------------------------- served by its user


def _serve_until(hub: CanHub, bus: can.BusABC, timeout: float = WAIT) -> can.Message | None:
    """Serve the hub from this thread until ``bus`` has a frame (or ``timeout`` [s])."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        hub.serve(0.05)
        message = bus.recv(timeout=0.0)
        if message is not None:
            return message
    return None


def test_a_hub_served_from_the_callers_thread_delivers_only_when_served(hub: CanHub) -> None:
    """After ``serve_here`` no hub thread reads the sockets: a client's frame waits until
    the serving thread calls ``serve``; another thread may not serve; ``serve_in_thread``
    gives the sockets back to a hub thread."""
    local = hub.local_bus("can0")
    client = _client(hub)
    try:
        assert hub.wait_for_clients(1, WAIT)
        hub.serve_here()
        send_frame(client, 0x100, b"\x01")
        assert not any(t.name == f"can-hub:{hub.port}" for t in threading.enumerate())  # no hub thread
        assert local.recv(timeout=0.0) is None
        served = _serve_until(hub, local)
        assert served is not None and bytes(served.data) == b"\x01"

        errors: list[BaseException] = []

        def other() -> None:
            try:
                hub.serve(0.0)
            except CanHubError as err:
                errors.append(err)

        thread = threading.Thread(target=other)
        thread.start()
        thread.join(WAIT)
        assert len(errors) == 1

        hub.serve_in_thread()
        send_frame(client, 0x100, b"\x02")
        assert [bytes(m.data) for m in _recv_all(local, 1)] == [b"\x02"]
        with pytest.raises(CanHubError):
            hub.serve(0.0)  # the hub thread serves again
    finally:
        client.shutdown()
        local.shutdown()


def test_the_hub_waits_in_select_and_moves_off_it_for_a_high_descriptor(
    hub: CanHub, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``select`` takes a microsecond timeout (``epoll`` rounds up to milliseconds): the
    hub uses it while every descriptor fits, and moves every registration to the default
    selector, losing no client, when one does not."""
    import selectors

    from finger_sim import can_hub

    local = hub.local_bus("can0")
    first = _client(hub)
    try:
        assert hub.wait_for_clients(1, WAIT)
        hub.serve_here()  # this thread owns the selector now
        assert isinstance(hub._selector, selectors.SelectSelector)
        monkeypatch.setattr(can_hub, "_SELECT_FD_LIMIT", 0)  # every new descriptor is "high"
        sock = socket.create_connection(("127.0.0.1", hub.port), timeout=WAIT)
        try:
            deadline = time.monotonic() + WAIT
            while isinstance(hub._selector, selectors.SelectSelector) and time.monotonic() < deadline:
                hub.serve(0.05)
            assert not isinstance(hub._selector, selectors.SelectSelector)
            send_frame(first, 0x100, b"\x07")  # the client from before the move still reaches the bus
            served = _serve_until(hub, local)
            assert served is not None and bytes(served.data) == b"\x07"
        finally:
            sock.close()
        hub.serve_in_thread()
    finally:
        first.shutdown()
        local.shutdown()


def test_a_served_hub_wakes_for_local_frames_and_has_one_serving_thread(hub: CanHub) -> None:
    """A frame another thread sends on a local bus ends the serving thread's wait at once
    (it waits in ``select``, not on its queue); a second thread cannot take the hub over
    from a live one, nor hand it back."""
    waiting, other = hub.local_bus("w"), hub.local_bus("w")
    try:
        hub.serve_here()
        frame = can.Message(arbitration_id=0x42, data=b"\x01", is_extended_id=False)
        threading.Timer(0.05, other.send, (frame,)).start()
        start = time.monotonic()
        hub.serve(WAIT)
        assert time.monotonic() - start < WAIT / 2
        message = waiting.recv(timeout=0.0)
        assert message is not None and message.arbitration_id == 0x42

        outcome: list[object] = []

        def take_over() -> None:
            try:
                hub.serve_here()
                outcome.append("took it")
            except CanHubError as err:
                outcome.append(err)
            hub.serve_in_thread()  # not the serving thread: no effect

        thread = threading.Thread(target=take_over)
        thread.start()
        thread.join(WAIT)
        assert len(outcome) == 1 and isinstance(outcome[0], CanHubError)
        hub.serve(0.0)  # still this thread's
        hub.serve_in_thread()
    finally:
        waiting.shutdown()
        other.shutdown()
