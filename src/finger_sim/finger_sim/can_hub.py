"""A CAN hub on 127.0.0.1 speaking the socketcand protocol: the simulator's bus
across processes.

Clients connect with python-can's stock ``socketcand`` interface
(``can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=P)``,
or :func:`finger_driver.can_bus.open_bus`). In-process users (the simulator's
bridge, tests) attach with :meth:`CanHub.local_bus`, a :class:`can.BusABC` that
skips TCP. Bus semantics per channel name: every frame one client sends reaches
every other client of that channel, in the order the hub received it; a sender
does not receive its own frames (unless a local bus asks for them).

The socketcand exchange the hub implements (what python-can's client sends and
expects, one message per TCP write)::

    hub -> client   < hi >
    client -> hub   < open can0 >          hub -> client   < ok >
    client -> hub   < rawmode >            hub -> client   < ok >
    client -> hub   < send 100 8 f4 61 f0 0 80 3e 3b 25 >      (id hex, dlc hex, bytes hex)
    hub -> client   < frame 180 1765620000.123456 0A10... >   (id, sec.usec, data as one hex string)
    hub -> client   < error 00000040 1765620000.123456 >     (a CAN error frame, class bits as id)
    client -> hub   < echo >               hub -> client   < echo >

Standard identifiers are written with three hex digits, extended ones with
eight (python-can tells them apart by that width).

Nothing is dropped: a client's outgoing text is buffered without loss until its
socket takes it; a client whose backlog passes ``max_backlog`` bytes (it stopped
reading) is disconnected and counted, never silently thinned. Frames reaching a
client in its first ``rawmode_grace`` seconds after ``< ok >`` to ``< rawmode >``
are held, then delivered: python-can's client reads that ``< ok >`` with a single
``recv`` and compares it exactly, so it must arrive alone.
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import queue
import selectors
import socket
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import can

from finger_sim.errors import FingerSimError

LOG = logging.getLogger(__name__)

_MAX_LINE = 4096
"""[bytes] a client message longer than this without a closing '>' is garbage."""


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class CanHubConfigError(FingerSimError, ValueError):
    """The hub was asked to bind an address it must not."""


class CanHubError(FingerSimError, OSError):
    """The hub cannot bind its port, or is used after shutdown."""


@dataclass(frozen=True, slots=True)
class HubStats:
    """Counters of a running hub.

    Attributes:
        clients: TCP clients connected now.
        local_buses: in-process buses attached now.
        frames_in: frames (data and error) received from all clients.
        deliveries: frames handed to a receiver (one frame to three receivers counts 3).
        malformed: client messages that did not parse (dropped and logged).
        dropped_clients: clients disconnected because their backlog passed ``max_backlog``.
    """

    clients: int
    local_buses: int
    frames_in: int
    deliveries: int
    malformed: int
    dropped_clients: int


def frame_text(message: can.Message, timestamp: float | None = None) -> bytes:
    """The socketcand text the hub sends for a received frame.

    Args:
        message: a data or error frame.
        timestamp: [s, UNIX time] the reception time; ``message.timestamp`` if ``None``.

    Returns:
        ``< frame ID SEC.USEC DATA >`` or ``< error ID SEC.USEC >`` as ASCII.
    """
    stamp = f"{message.timestamp if timestamp is None else timestamp:.6f}"
    if message.is_error_frame:
        return f"< error {message.arbitration_id & 0x1FFFFFFF:08X} {stamp} >".encode("ascii")
    ident = (
        f"{message.arbitration_id & 0x1FFFFFFF:08X}"
        if message.is_extended_id
        else f"{message.arbitration_id & 0x7FF:03X}"
    )
    # The trailing space before '>' keeps python-can's parser happy for 0-byte frames too.
    return f"< frame {ident} {stamp} {bytes(message.data).hex().upper()} >".encode("ascii")


def parse_send(body: str) -> can.Message:
    """Parse the inside of a ``< send ID DLC B0 B1 ... >`` message.

    Args:
        body: the text between ``<`` and ``>``, stripped.

    Returns:
        The frame (classic CAN, up to 8 bytes).

    Raises:
        ValueError: not a well-formed send command.
    """
    tokens = body.split()
    if len(tokens) < 3 or tokens[0] != "send":
        raise ValueError(f"not a send command: {body!r}")
    ident_text = tokens[1]
    can_id = int(ident_text, 16)
    extended = len(ident_text) > 3
    if can_id > (0x1FFFFFFF if extended else 0x7FF):
        raise ValueError(f"identifier {ident_text} out of range")
    dlc = int(tokens[2], 16)
    data_tokens = tokens[3:]
    if not 0 <= dlc <= 8 or len(data_tokens) != dlc:
        raise ValueError(f"dlc {dlc} does not match {len(data_tokens)} data bytes (classic CAN)")
    data = bytes(int(token, 16) for token in data_tokens)
    return can.Message(arbitration_id=can_id, is_extended_id=extended, data=data, dlc=dlc)


class _TcpClient:
    """One socketcand connection, owned by the hub thread (its buffers under the hub lock)."""

    HELLO, OPEN, RAW = range(3)

    def __init__(self, sock: socket.socket, address: Any) -> None:
        self.sock = sock
        self.address = address
        self.state = self.HELLO
        self.channel = ""
        self.inbox = bytearray()
        self.outbox = bytearray()
        self.ready_at = 0.0
        self.writing = False
        self.closed = False


class HubBus(can.BusABC):  # type: ignore[misc]  # python-can is untyped here
    """An in-process client of a :class:`CanHub`: a python-can bus whose frames go to
    every other client of its channel and which receives theirs.

    Error frames (``is_error_frame=True``) travel too: TCP clients get them as
    socketcand ``< error ... >`` messages, so a bridge on a local bus can show a
    bus-off on the wire.

    Created by :meth:`CanHub.local_bus`; ``shutdown()`` detaches it (idempotent).
    """

    def __init__(
        self,
        hub: CanHub,
        channel: str = "can0",
        receive_own_messages: bool = False,
        **kwargs: Any,
    ) -> None:
        self._hub = hub
        self.channel = channel
        self.channel_info = f"finger_sim CAN hub {channel} (local)"
        self.receive_own_messages = receive_own_messages
        self._queue: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        super().__init__(channel=channel, **kwargs)

    def _deliver(self, message: can.Message) -> None:
        self._queue.put(message)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            if timeout is not None and timeout <= 0:
                return self._queue.get_nowait(), False
            return self._queue.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put a frame on the hub's bus (``timeout`` is ignored: the hub buffers).

        Raises:
            can.CanOperationError: the bus or the hub was shut down.
        """
        if self._is_shutdown:
            raise can.CanOperationError("hub bus is shut down")
        self._hub._publish((msg,), self.channel, source=self)

    def send_many(self, messages: Sequence[can.Message]) -> None:
        """Put several frames on the bus, in order, as one delivery (one TCP write per
        client instead of one per frame: what the bridge does with a cycle's frames).

        Raises:
            can.CanOperationError: the bus or the hub was shut down.
        """
        if self._is_shutdown:
            raise can.CanOperationError("hub bus is shut down")
        if messages:
            self._hub._publish(messages, self.channel, source=self)

    @property
    def pending(self) -> int:
        """Frames received and not read yet."""
        return self._queue.qsize()

    def shutdown(self) -> None:
        """Detach from the hub (idempotent)."""
        if self._is_shutdown:
            return
        super().shutdown()
        self._hub._detach(self)


class CanHub:
    """The CAN hub: a socketcand server on ``host:port`` plus in-process buses.

    Use as a context manager, or call :meth:`start` and :meth:`shutdown`
    (idempotent)::

        with CanHub(port=0) as hub:
            bridge_bus = hub.local_bus("can0")
            driver_bus = can.Bus(interface="socketcand", channel="can0",
                                 host="127.0.0.1", port=hub.port)

    Args:
        host: address to bind: a loopback address (127.0.0.0/8, ::1 or
            ``localhost``). The hub carries unauthenticated torque commands, so
            any other address is refused.
        port: TCP port; 0 lets the OS choose (read :attr:`port` after :meth:`start`).
        max_backlog: [bytes] per-client unsent text beyond which the client is
            disconnected (it stopped reading).
        rawmode_grace: [s] delay before frames go to a client that just entered raw
            mode (see the module docstring).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        max_backlog: int = 16 * 1024 * 1024,
        rawmode_grace: float = 0.05,
    ) -> None:
        if not _is_loopback(host):
            raise CanHubConfigError(
                f"the CAN hub binds only a loopback address (127.0.0.1), not {host!r}: "
                "it carries unauthenticated torque commands"
            )
        self._host = host
        self._requested_port = port
        self._max_backlog = max_backlog
        self._grace = rawmode_grace
        self._lock = threading.Lock()
        self._clients: dict[int, _TcpClient] = {}
        self._locals: list[HubBus] = []
        self._selector: selectors.BaseSelector | None = None
        self._server: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._started = False
        self._closed = False
        self._port = 0
        self._frames_in = 0
        self._deliveries = 0
        self._malformed = 0
        self._dropped = 0

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> CanHub:
        """Bind, listen and start the hub thread.

        Returns:
            The hub itself.

        Raises:
            CanHubError: the port cannot be bound, or the hub was shut down.
        """
        if self._closed:
            raise CanHubError("the CAN hub was shut down")
        if self._started:
            return self
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            server.bind((self._host, self._requested_port))
            server.listen(16)
            server.setblocking(False)
        except OSError as err:
            server.close()
            raise CanHubError(
                f"cannot bind the CAN hub to {self._host}:{self._requested_port}: {err}"
            ) from err
        self._server = server
        self._port = server.getsockname()[1]
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._selector = selectors.DefaultSelector()
        self._selector.register(server, selectors.EVENT_READ, None)
        self._selector.register(self._wake_r, selectors.EVENT_READ, None)
        self._thread = threading.Thread(target=self._run, name=f"can-hub:{self._port}", daemon=True)
        self._started = True
        self._thread.start()
        LOG.info("CAN hub listening on %s:%d (socketcand)", self._host, self._port)
        return self

    def shutdown(self) -> None:
        """Stop the thread, close every connection and detach the local buses
        (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        with self._lock:
            clients = list(self._clients.values())
            self._clients.clear()
            local_buses = list(self._locals)
            self._locals.clear()
        for client in clients:
            self._close_socket(client)
        for bus in local_buses:
            bus.shutdown()
        for sock in (self._server, self._wake_r, self._wake_w):
            if sock is not None:
                sock.close()
        if self._selector is not None:
            self._selector.close()

    def __enter__(self) -> CanHub:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    # ------------------------------------------------------------------ public API

    @property
    def host(self) -> str:
        """The bound address."""
        return self._host

    @property
    def port(self) -> int:
        """The bound TCP port (0 before :meth:`start`)."""
        return self._port

    @property
    def running(self) -> bool:
        """Whether the hub thread is serving."""
        return self._started and not self._closed

    def local_bus(self, channel: str = "can0", receive_own_messages: bool = False) -> HubBus:
        """Attach an in-process bus to ``channel``.

        Raises:
            CanHubError: the hub is not running.
        """
        if not self.running:
            raise CanHubError("the CAN hub is not running")
        bus = HubBus(self, channel, receive_own_messages)
        with self._lock:
            self._locals.append(bus)
        return bus

    def stats(self) -> HubStats:
        """A snapshot of the hub's counters."""
        with self._lock:
            return HubStats(
                clients=sum(1 for c in self._clients.values() if not c.closed),
                local_buses=len(self._locals),
                frames_in=self._frames_in,
                deliveries=self._deliveries,
                malformed=self._malformed,
                dropped_clients=self._dropped,
            )

    def wait_for_clients(self, count: int, timeout: float) -> bool:
        """Wait until at least ``count`` TCP clients are in raw mode and past their grace
        period (so they receive everything sent from now on).

        Args:
            count: the number of clients.
            timeout: [s] longest wait.

        Returns:
            Whether they are.
        """
        deadline = time.monotonic() + timeout
        while True:
            now = time.monotonic()
            with self._lock:
                ready = sum(
                    1
                    for c in self._clients.values()
                    if c.state == c.RAW and c.ready_at <= now and not c.closed
                )
            if ready >= count:
                return True
            if now >= deadline:
                return False
            time.sleep(0.005)

    # ------------------------------------------------------------------ bus semantics

    def _publish(
        self, messages: Sequence[can.Message], channel: str, source: HubBus | _TcpClient | None
    ) -> None:
        """Deliver frames, in order, to every client of ``channel`` but their source (a
        TCP client gets them in one write)."""
        stamp = time.time()
        text: bytes | None = None
        need_wake = False
        count = len(messages)
        with self._lock:
            if self._closed:
                raise can.CanOperationError("the CAN hub is shut down")
            self._frames_in += count
            for bus in self._locals:
                if bus.channel == channel and (bus is not source or bus.receive_own_messages):
                    for message in messages:
                        bus._deliver(_received(message, stamp, channel))
                    self._deliveries += count
            now = time.monotonic()
            for client in self._clients.values():
                if (
                    client is source
                    or client.closed
                    or client.state != client.RAW
                    or client.channel != channel
                ):
                    continue
                if text is None:
                    text = b"".join(frame_text(message, stamp) for message in messages)
                need_wake |= self._queue_text(client, text, now)
                self._deliveries += count
        if need_wake:
            self._wake()

    def _queue_text(self, client: _TcpClient, text: bytes, now: float) -> bool:
        """Under the lock: send now if the client is idle, else buffer. Returns whether
        the hub thread must start watching the client's socket for writing."""
        if not client.outbox and not client.writing and now >= client.ready_at:
            try:
                sent = client.sock.send(text)
            except BlockingIOError:
                sent = 0
            except OSError:
                client.closed = True
                return True
            if sent == len(text):
                return False
            client.outbox += text[sent:]
        else:
            client.outbox += text
        if len(client.outbox) > self._max_backlog:
            LOG.error(
                "CAN hub: client %s stopped reading (%d bytes queued); disconnecting it",
                client.address,
                len(client.outbox),
            )
            client.closed = True
            self._dropped += 1
        return not client.writing

    def _detach(self, bus: HubBus) -> None:
        with self._lock:
            if bus in self._locals:
                self._locals.remove(bus)

    # ------------------------------------------------------------------ hub thread

    def _wake(self) -> None:
        if self._wake_w is None:
            return
        with contextlib.suppress(OSError):  # already awake (buffer full) or shutting down
            self._wake_w.send(b"\0")

    def _run(self) -> None:
        assert self._selector is not None
        try:
            while not self._stop.is_set():
                timeout = self._housekeeping()
                for key, events in self._selector.select(timeout):
                    if key.fileobj is self._server:
                        self._accept()
                    elif key.fileobj is self._wake_r:
                        self._drain_wake()
                    else:
                        client: _TcpClient = key.data
                        if events & selectors.EVENT_READ:
                            self._read(client)
                        if events & selectors.EVENT_WRITE:
                            self._flush(client)
        except Exception:  # pragma: no cover - a bug in the hub must be loud
            LOG.exception("CAN hub thread failed")
            raise

    def _housekeeping(self) -> float | None:
        """Close dead clients, start flushing held or buffered text; the select timeout."""
        assert self._selector is not None
        now = time.monotonic()
        timeout: float | None = None
        with self._lock:
            for fd, client in list(self._clients.items()):
                if client.closed:
                    del self._clients[fd]
                    self._unregister(client)
                    self._close_socket(client)
                    continue
                if client.outbox and not client.writing:
                    if now >= client.ready_at:
                        client.writing = True
                        self._selector.modify(
                            client.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, client
                        )
                    else:
                        wait = client.ready_at - now
                        timeout = wait if timeout is None else min(timeout, wait)
        return timeout

    def _unregister(self, client: _TcpClient) -> None:
        assert self._selector is not None
        with contextlib.suppress(KeyError, ValueError):
            self._selector.unregister(client.sock)

    @staticmethod
    def _close_socket(client: _TcpClient) -> None:
        client.closed = True
        with contextlib.suppress(OSError):
            client.sock.close()

    def _drain_wake(self) -> None:
        assert self._wake_r is not None
        try:
            while self._wake_r.recv(4096):
                pass
        except (BlockingIOError, OSError):
            pass

    def _accept(self) -> None:
        assert self._server is not None and self._selector is not None
        try:
            sock, address = self._server.accept()
        except (BlockingIOError, OSError):
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        client = _TcpClient(sock, address)
        with self._lock:
            self._clients[sock.fileno()] = client
            self._selector.register(sock, selectors.EVENT_READ, client)
            self._reply(client, b"< hi >")
        LOG.debug("CAN hub: client %s connected", address)

    def _reply(self, client: _TcpClient, text: bytes) -> None:
        """Under the lock: a protocol reply, sent in one write (never coalesced with frames:
        frames are only queued to clients in raw mode, after their grace period)."""
        if client.outbox or client.writing:
            client.outbox += text
            return
        try:
            sent = client.sock.send(text)
        except BlockingIOError:
            sent = 0
        except OSError:
            client.closed = True
            return
        client.outbox += text[sent:]

    def _read(self, client: _TcpClient) -> None:
        try:
            chunk = client.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            chunk = b""
        if not chunk:
            with self._lock:
                client.closed = True
            LOG.debug("CAN hub: client %s disconnected", client.address)
            return
        client.inbox += chunk
        for body in self._messages(client):
            self._handle(client, body)

    def _messages(self, client: _TcpClient) -> Iterator[str]:
        while True:
            end = client.inbox.find(b">")
            if end < 0:
                if len(client.inbox) > _MAX_LINE:
                    with self._lock:
                        self._malformed += 1
                    LOG.warning(
                        "CAN hub: client %s sent %d bytes without '>'; discarded",
                        client.address,
                        len(client.inbox),
                    )
                    client.inbox.clear()
                return
            start = client.inbox.find(b"<", 0, end)
            raw = bytes(client.inbox[start + 1 : end]) if start >= 0 else None
            del client.inbox[: end + 1]
            if raw is None:
                with self._lock:
                    self._malformed += 1
                continue
            yield raw.decode("ascii", errors="replace").strip()

    def _handle(self, client: _TcpClient, body: str) -> None:
        command = body.split(" ", 1)[0]
        if client.state == client.RAW and command == "send":
            try:
                message = parse_send(body)
            except ValueError as err:
                with self._lock:
                    self._malformed += 1
                LOG.warning("CAN hub: malformed frame from %s: %s", client.address, err)
                return
            try:
                self._publish((message,), client.channel, source=client)
            except can.CanOperationError:
                return
            return
        with self._lock:
            if command == "open" and client.state == client.HELLO and len(body.split()) == 2:
                client.channel = body.split()[1]
                client.state = client.OPEN
                self._reply(client, b"< ok >")
            elif command == "rawmode" and client.state == client.OPEN:
                client.state = client.RAW
                client.ready_at = time.monotonic() + self._grace
                self._reply(client, b"< ok >")
            elif command == "echo":
                self._reply(client, b"< echo >")
            else:
                self._malformed += 1
                LOG.warning("CAN hub: unsupported command %r from %s", body, client.address)
                self._reply(client, b"< error unsupported command >")

    def _flush(self, client: _TcpClient) -> None:
        assert self._selector is not None
        with self._lock:
            if client.closed:
                return
            try:
                sent = client.sock.send(client.outbox)
            except BlockingIOError:
                return
            except OSError:
                client.closed = True
                return
            del client.outbox[:sent]
            if not client.outbox:
                client.writing = False
                self._selector.modify(client.sock, selectors.EVENT_READ, client)


def _received(message: can.Message, timestamp: float, channel: str) -> can.Message:
    """A receiver's own copy of a frame, stamped with the hub's reception time [s]."""
    return can.Message(
        timestamp=timestamp,
        arbitration_id=message.arbitration_id,
        is_extended_id=message.is_extended_id,
        is_error_frame=message.is_error_frame,
        is_remote_frame=message.is_remote_frame,
        dlc=message.dlc,
        data=message.data,
        channel=channel,
        is_rx=True,
    )
