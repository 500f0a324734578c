"""A CAN hub on 127.0.0.1 speaking the socketcand protocol: the simulator's bus
across processes.

Clients connect with python-can's stock ``socketcand`` interface
(``can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=P)``,
or :func:`finger_driver.can_bus.open_bus`). In-process users (the simulator's
bridge, tests) attach with :meth:`CanHub.local_bus`, a :class:`can.BusABC` that
skips TCP. Bus semantics per channel name: every frame one client sends reaches
every other client of that channel; a sender does not receive its own frames
(unless a local bus asks for them).

The socketcand exchange the hub implements (what python-can's client sends and
expects, one message per TCP write)::

    hub -> client   < hi >
    client -> hub   < open can0 >          hub -> client   < ok >
    client -> hub   < rawmode >            hub -> client   < ok >
    client -> hub   < send 100 8 f4 61 f0 0 80 3e 3b 25 >      (id hex, dlc hex, bytes hex)
    hub -> client   < frame 180 1765620000.123456 0A10... >   (id, sec.usec, data as one hex string)
    hub -> client   < error 00000040 1765620000.123456 >     (a CAN error frame, class bits as id)
    client -> hub   < echo >               hub -> client   < echo >
    client -> hub   < send -1 0 >          hub -> client   < error malformed send: ... >

Standard identifiers are written with three hex digits, extended ones with
eight (python-can tells them apart by that width). ``send`` lines are parsed
strictly (:mod:`finger_sim.socketcand_text`): a malformed one is answered with
``< error REASON >`` and not forwarded, never guessed into a frame.

**Order.** Frames from one sender reach every receiver in the order sent. Frames of
in-process buses (the bridge) go first: when a receiver's socket is backed up they
overtake TCP clients' frames still queued for it (as the bridge's frames would win
arbitration against a flood on a real bus). Between TCP clients the hub is fair: in
each turn it handles at most ``_TURN_MESSAGES`` messages of each client.

**Rate.** Each TCP client is served at most ``max_client_rate`` messages per second
(valid or not; a token bucket of ``client_burst`` messages). Beyond it the hub stops
reading that client's socket until the bucket refills: TCP flow control then slows
the sender, as a real bus slows a node that has more to send than the bus carries.
Nothing is lost. The default, 8000/s, is about what a 1 Mbit/s classic CAN bus
carries in 8-byte frames (7.4k/s); the protocol needs 3.5k/s.

**Garbage.** A client whose last ``max_malformed_run`` messages were all malformed
(nothing valid in between) is told ``< error too many malformed messages;
disconnecting >``, disconnected and counted. A turn's replies go out in one write. Malformed messages are
logged rate-limited (:class:`~finger_sim.log_throttle.ThrottledLog`: one line per
kind per ``log_interval`` with the count), never one line each.

**Backlog.** Nothing is dropped: a client's outgoing text (frames and replies,
error replies included) is buffered without loss until its socket takes it; a
client whose backlog passes ``max_backlog`` bytes (it stopped reading) is
disconnected and counted, never silently thinned. Frames reaching a client in its
first ``rawmode_grace`` seconds after ``< ok >`` to ``< rawmode >`` are held, then
delivered: python-can's client reads that ``< ok >`` with a single ``recv`` and
compares it exactly, so it must arrive alone.

**Close.** A client that closes (or whose socket fails on writing: a peer that
closed with unread input resets the connection) is no longer written to, but what
it sent before is read and delivered before its socket is closed.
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
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import can

from finger_control.realtime import boost_current_thread
from finger_sim.errors import FingerSimError
from finger_sim.log_throttle import ThrottledLog
from finger_sim.socketcand_text import SocketcandSyntaxError, parse_send_line

LOG = logging.getLogger(__name__)

_MAX_LINE = 4096
"""[bytes] a client message longer than this without a closing '>' is garbage."""
_READ_CHUNK = 16384
"""[bytes] read from a client's socket at most per turn, and only while its unparsed
input is shorter than this (the rest waits in the kernel: TCP flow control)."""
_TURN_MESSAGES = 64
"""[messages] handled per client per turn of the hub thread (fairness between clients)."""
_WRITE_CHUNK = 65536
"""[bytes] joined into one ``send`` at most."""
_SELECT_FD_LIMIT = 1024
"""``select()`` watches descriptors below this only (FD_SETSIZE). The hub waits in
``select()`` while it can: it takes a timeout in microseconds, where ``epoll`` rounds
every timeout up to whole milliseconds (a 0.3 ms wait of the simulator's loop thread,
served by :meth:`CanHub.serve`, became 1 ms). A descriptor at or above the limit
moves the hub to the system's default selector."""


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class CanHubConfigError(FingerSimError, ValueError):
    """The hub was asked to bind an address it must not, or given a bad limit."""


class CanHubError(FingerSimError, OSError):
    """The hub cannot bind its port, or is used after shutdown."""


@dataclass(frozen=True, slots=True)
class HubStats:
    """Counters of a running hub.

    Attributes:
        clients: TCP clients connected now (not closing).
        local_buses: in-process buses attached now.
        frames_in: frames (data and error) received from all clients.
        deliveries: frames handed to a receiver (one frame to three receivers counts 3).
        malformed: client messages that did not parse (answered, dropped, logged rate-limited).
        dropped_clients: clients disconnected because their backlog passed ``max_backlog``.
        error_replies: ``< error ... >`` replies queued to clients (inside their backlog).
        garbage_clients: clients disconnected for ``max_malformed_run`` malformed messages in a row.
        throttled: times the hub paused reading a client that had used up its rate.
        backlog: [bytes] text queued for TCP clients now, over all clients.
    """

    clients: int
    local_buses: int
    frames_in: int
    deliveries: int
    malformed: int
    dropped_clients: int
    error_replies: int = 0
    garbage_clients: int = 0
    throttled: int = 0
    backlog: int = 0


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
    """Parse the inside of a ``< send ID DLC B0 B1 ... >`` message, strictly
    (:func:`finger_sim.socketcand_text.parse_send_line`).

    Args:
        body: the text between ``<`` and ``>``.

    Returns:
        The frame (classic CAN, up to 8 bytes).

    Raises:
        SocketcandSyntaxError: (a ``ValueError``) not a well-formed send command.
    """
    line = parse_send_line(body)
    return can.Message(
        arbitration_id=line.can_id, is_extended_id=line.extended, data=line.data, dlc=len(line.data)
    )


class _Outbox:
    """A client's unsent text: the rest of a partly sent chunk first, then the urgent
    lane (frames of in-process buses), then the normal lane (frames of TCP clients,
    replies). Chunks are whole messages, so a lane switch never splits one."""

    __slots__ = ("head", "normal", "size", "urgent")

    def __init__(self) -> None:
        self.head = memoryview(b"")
        self.urgent: deque[bytes] = deque()
        self.normal: deque[bytes] = deque()
        self.size = 0
        """[bytes] queued in all."""

    def __bool__(self) -> bool:
        return self.size > 0

    def put(self, text: bytes, urgent: bool) -> None:
        (self.urgent if urgent else self.normal).append(text)
        self.size += len(text)

    def put_head(self, text: bytes) -> None:
        """The unsent rest of a message whose start is on the wire (outbox was empty)."""
        self.head = memoryview(text)
        self.size += len(text)

    def take(self) -> memoryview:
        """The next bytes to write (up to ``_WRITE_CHUNK`` joined from one lane)."""
        if not self.head:
            lane = self.urgent if self.urgent else self.normal
            parts = [lane.popleft()]
            length = len(parts[0])
            while lane and length + len(lane[0]) <= _WRITE_CHUNK:
                length += len(lane[0])
                parts.append(lane.popleft())
            self.head = memoryview(b"".join(parts))
        return self.head

    def sent(self, count: int) -> None:
        self.head = self.head[count:]
        self.size -= count

    def clear(self) -> None:
        self.head = memoryview(b"")
        self.urgent.clear()
        self.normal.clear()
        self.size = 0


class _TcpClient:
    """One socketcand connection. Its input (``inbox``, ``readable``, ``work``, the rate
    bucket) belongs to the serving thread (the hub thread, or the one that called
    :meth:`CanHub.serve_here`); its output and flags are guarded by the hub lock."""

    HELLO, OPEN, RAW = range(3)

    def __init__(self, sock: socket.socket, address: Any, tokens: float, now: float) -> None:
        self.sock = sock
        self.address = address
        self.state = self.HELLO
        self.channel = ""
        self.inbox = bytearray()
        self.outbox = _Outbox()
        self.ready_at = 0.0
        self.writing = False
        """The outbox is not empty and the hub thread watches the socket for writing."""
        self.events = 0
        """The selector events the socket is registered for (0: not registered)."""
        self.readable = False
        """The selector reported input not read yet."""
        self.work = False
        """Complete messages (or the end of input) wait in ``inbox``."""
        self.eof = False
        """The input ended (peer closed, or reading failed)."""
        self.out_dead = False
        """Writing failed (the peer is gone): nothing more is sent to it."""
        self.drop_reason: str | None = None
        """Disconnect now, without draining its input (backlog, garbage)."""
        self.tokens = tokens
        self.refilled = now
        self.paused = False
        """Reading is paused: the client used up its rate."""
        self.malformed_run = 0
        self.garbage = False
        """It sent ``max_malformed_run`` malformed messages in a row: disconnect after this turn."""
        self.replies: list[bytes] = []
        """Replies of the current turn, written together at its end."""

    @property
    def closing(self) -> bool:
        return self.eof or self.out_dead or self.drop_reason is not None


_WAKE: Any = object()
"""What :meth:`HubBus.wake` puts in the queue: no frame."""


class HubBus(can.BusABC):  # type: ignore[misc]  # python-can is untyped here
    """An in-process client of a :class:`CanHub`: a python-can bus whose frames go to
    every other client of its channel and which receives theirs.

    Its frames go first: they overtake TCP clients' frames still queued for a
    receiver (see the :mod:`finger_sim.can_hub` docstring). Error frames
    (``is_error_frame=True``) travel too: TCP clients get them as socketcand
    ``< error ... >`` messages, so a bridge on a local bus can show a bus-off on the
    wire.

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
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()  # frames, or _WAKE
        super().__init__(channel=channel, **kwargs)

    def _deliver(self, message: can.Message) -> None:
        self._queue.put(message)

    @property
    def hub(self) -> CanHub:
        """The hub this bus is attached to."""
        return self._hub

    def wake(self) -> None:
        """End a ``recv`` waiting now (it returns ``None`` if its timeout is past, else
        waits on); without one waiting, the next ``recv`` looks once more. Also ends a
        :meth:`CanHub.serve` waiting now. For a watchdog of the thread that waits
        (``finger_sim.sim_runner``)."""
        self._queue.put(_WAKE)
        self._hub._wake()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            if timeout is not None and timeout <= 0:
                item = self._queue.get_nowait()
            else:
                item = self._queue.get(timeout=timeout)
        except queue.Empty:
            return None, False
        return (None, False) if item is _WAKE else (item, False)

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
        max_backlog: [bytes] per-client unsent text (frames and replies) beyond which
            the client is disconnected (it stopped reading).
        rawmode_grace: [s] delay before frames go to a client that just entered raw
            mode (see the module docstring); 0.3 s because a client on a loaded machine
            took longer than the former 50 ms to read its ``< ok >`` (the benchmark's
            sniffer failed its handshake on frames that came with it).
        max_client_rate: [messages/s] most messages the hub handles per second from
            one TCP client (see *Rate* in the module docstring).
        client_burst: [messages] size of that rate's bucket.
        max_malformed_run: [messages] malformed messages in a row (nothing valid in
            between) after which a client is disconnected.
        log_interval: [s] shortest time between two log lines of one kind of client
            misbehaviour (the lines carry counts).

    Raises:
        CanHubConfigError: a non-loopback ``host`` or a limit out of range.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        max_backlog: int = 16 * 1024 * 1024,
        rawmode_grace: float = 0.3,
        max_client_rate: float = 8000.0,
        client_burst: int = 256,
        max_malformed_run: int = 64,
        log_interval: float = 5.0,
    ) -> None:
        if not _is_loopback(host):
            raise CanHubConfigError(
                f"the CAN hub binds only a loopback address (127.0.0.1), not {host!r}: "
                "it carries unauthenticated torque commands"
            )
        if not max_client_rate > 0.0 or client_burst < 1 or max_malformed_run < 1 or max_backlog < 1:
            raise CanHubConfigError(
                "CAN hub limits must be positive: "
                f"max_client_rate={max_client_rate}, client_burst={client_burst}, "
                f"max_malformed_run={max_malformed_run}, max_backlog={max_backlog}"
            )
        self._host = host
        self._requested_port = port
        self._max_backlog = max_backlog
        self._grace = rawmode_grace
        self._rate = float(max_client_rate)
        self._burst = float(client_burst)
        self._max_malformed_run = max_malformed_run
        self._log = ThrottledLog(LOG, log_interval)
        self._lock = threading.Lock()
        self._clients: dict[int, _TcpClient] = {}
        self._locals: list[HubBus] = []
        self._selector: selectors.BaseSelector | None = None
        self._server: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._thread: threading.Thread | None = None
        #: The thread that serves the sockets: the hub thread, or the one that called
        #: :meth:`serve_here` (it then calls :meth:`serve`).
        self._serving: threading.Thread | None = None
        self._handed_over = False
        self._stop = threading.Event()
        self._started = False
        self._closed = False
        self._port = 0
        self._frames_in = 0
        self._deliveries = 0
        self._malformed = 0
        self._dropped = 0
        self._error_replies = 0
        self._garbage_clients = 0
        self._throttled = 0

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
        self._selector = (
            selectors.SelectSelector()
            if max(server.fileno(), self._wake_r.fileno()) < _SELECT_FD_LIMIT
            else selectors.DefaultSelector()
        )
        self._selector.register(server, selectors.EVENT_READ, None)
        self._selector.register(self._wake_r, selectors.EVENT_READ, None)
        self._started = True
        self._start_thread()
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
        if self._thread is not None and self._thread is not threading.current_thread():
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
        self._log.flush()

    def __enter__(self) -> CanHub:
        return self.start()

    def _start_thread(self) -> None:
        self._thread = threading.Thread(target=self._run, name=f"can-hub:{self._port}", daemon=True)
        self._serving = self._thread
        self._thread.start()

    def serve_here(self) -> None:
        """Serve the sockets from the calling thread from now on: the hub thread ends,
        and the caller must call :meth:`serve` (what it waits in) until
        :meth:`serve_in_thread` or :meth:`shutdown`.

        For the simulator's loop thread: a host's command is then parsed and handed to
        the bridge by the thread that waits for it, with no second thread to wake and
        no other thread of the hub holding the interpreter when a cycle is due.

        Raises:
            CanHubError: the hub is not running, another thread serves it already (two
                runners on one hub: the second waits on its bus's queue instead), or the
                hub thread did not stop within 5 s (the hub thread then serves on).
        """
        if not self.running:
            raise CanHubError("the CAN hub is not running")
        me = threading.current_thread()
        if self._handed_over:
            if self._serving is me:
                return
            if self._serving is not None and self._serving.is_alive():
                raise CanHubError(f"the CAN hub is served by thread {self._serving.name} already")
        self._handed_over = True
        self._wake()
        if self._thread is not None and self._thread is not me:
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():
                self._handed_over = False  # it serves on
                raise CanHubError("the CAN hub thread did not stop")
        self._thread = None
        self._serving = me

    def serve_in_thread(self) -> None:
        """Undo :meth:`serve_here`: the hub thread serves again (no-op when it does,
        after :meth:`shutdown`, or from a thread that is not the one serving)."""
        if not self._handed_over or self._closed or self._serving is not threading.current_thread():
            return
        self._handed_over = False
        self._start_thread()

    def serve(self, timeout: float) -> None:
        """One turn of the hub in the calling thread (after :meth:`serve_here`): wait at
        most ``timeout`` [s] (0: only look) for the sockets, then handle what they hold;
        frames for in-process buses are in their queues when it returns.

        Raises:
            CanHubError: called from a thread other than the one that called
                :meth:`serve_here`.
        """
        if self._serving is not threading.current_thread():
            raise CanHubError("CanHub.serve() is for the thread that called serve_here()")
        if self._closed:
            time.sleep(max(0.0, timeout))  # as a wait on a bus with nothing to come
            return
        try:
            self._turn_once(max(0.0, timeout))
        except (OSError, ValueError):
            if not self._closed:
                raise
            # shut down from another thread meanwhile: its sockets are closed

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
        """Whether the hub is serving (started, not shut down)."""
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
                clients=sum(1 for c in self._clients.values() if not c.closing),
                local_buses=len(self._locals),
                frames_in=self._frames_in,
                deliveries=self._deliveries,
                malformed=self._malformed,
                dropped_clients=self._dropped,
                error_replies=self._error_replies,
                garbage_clients=self._garbage_clients,
                throttled=self._throttled,
                backlog=sum(c.outbox.size for c in self._clients.values()),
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
                    if c.state == c.RAW and c.ready_at <= now and not c.closing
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
        TCP client gets them in one write; frames of a local bus in the urgent lane)."""
        stamp = time.time()
        text: bytes | None = None
        need_wake = False
        count = len(messages)
        urgent = not isinstance(source, _TcpClient)
        with self._lock:
            if self._closed:
                raise can.CanOperationError("the CAN hub is shut down")
            self._frames_in += count
            for bus in self._locals:
                if bus.channel == channel and (bus is not source or bus.receive_own_messages):
                    for message in messages:
                        bus._deliver(_received(message, stamp, channel))
                    self._deliveries += count
                    # A thread serving the hub (serve_here) waits in select, not on the queue.
                    need_wake |= self._handed_over
            now = time.monotonic()
            for client in self._clients.values():
                if (
                    client is source
                    or client.closing
                    or client.state != client.RAW
                    or client.channel != channel
                ):
                    continue
                if text is None:
                    text = b"".join(frame_text(message, stamp) for message in messages)
                need_wake |= self._enqueue(client, text, now, urgent=urgent, hold=True)
                self._deliveries += count
        if need_wake and threading.current_thread() is not self._serving:
            self._wake()

    def _enqueue(self, client: _TcpClient, text: bytes, now: float, urgent: bool, hold: bool) -> bool:
        """Under the lock: send now if the client is idle, else buffer (counted in its
        backlog). ``hold``: frames, held during the rawmode grace. Returns whether the
        serving thread must start watching the client's socket for writing."""
        if client.out_dead or client.drop_reason is not None:
            return False
        if not client.outbox and not (hold and now < client.ready_at):
            try:
                sent = client.sock.send(text)
            except BlockingIOError:
                sent = 0
            except OSError:
                self._writing_failed(client)
                return True
            if sent == len(text):
                return False
            client.outbox.put_head(text[sent:])
        else:
            client.outbox.put(text, urgent)
        if client.outbox.size > self._max_backlog:
            client.drop_reason = f"stopped reading ({client.outbox.size} bytes queued)"
            self._dropped += 1
            self._log.event(
                "backlog",
                logging.ERROR,
                f"CAN hub: client {client.address} stopped reading "
                f"({client.outbox.size} bytes queued); disconnecting it",
            )
            client.outbox.clear()
            return True
        return not client.writing

    @staticmethod
    def _writing_failed(client: _TcpClient) -> None:
        """Under the lock: the peer is gone; stop writing, keep draining its input."""
        client.out_dead = True
        client.writing = False
        client.outbox.clear()

    def _reply(self, client: _TcpClient, text: bytes) -> None:
        """Under the lock: a protocol reply, in one write if the client is idle (never
        coalesced with frames: frames are only queued to clients in raw mode, after
        their grace period)."""
        self._enqueue(client, text, time.monotonic(), urgent=False, hold=False)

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
        boost_current_thread()  # it carries the host's commands to the bridge: loop thread
        try:
            while not self._stop.is_set() and not self._handed_over:
                self._turn_once(None)
        except Exception:  # pragma: no cover - a bug in the hub must be loud
            LOG.exception("CAN hub thread failed")
            raise

    def _turn_once(self, limit: float | None) -> None:
        """Wait for the sockets (at most ``limit`` [s]; ``None``: as long as nothing is
        due), then serve them."""
        assert self._selector is not None
        timeout = self._housekeeping()
        if limit is not None:
            timeout = limit if timeout is None else min(timeout, limit)
        for key, events in self._selector.select(timeout):
            if key.fileobj is self._server:
                self._accept()
            elif key.fileobj is self._wake_r:
                self._drain_wake()
            else:
                client: _TcpClient = key.data
                if events & selectors.EVENT_READ:
                    client.readable = True
                if events & selectors.EVENT_WRITE:
                    self._flush(client)
        self._serve()

    def _refill(self, client: _TcpClient, now: float) -> float:
        """The client's rate bucket [messages] at ``now``, refilled."""
        client.tokens = min(self._burst, client.tokens + (now - client.refilled) * self._rate)
        client.refilled = now
        return client.tokens

    def _housekeeping(self) -> float | None:
        """Close finished clients, set what the selector watches; the select timeout [s]."""
        assert self._selector is not None
        now = time.monotonic()
        timeout: float | None = None
        closed: list[_TcpClient] = []
        with self._lock:
            for fd, client in list(self._clients.items()):
                if client.drop_reason is not None or (client.eof and not client.work):
                    del self._clients[fd]
                    self._set_events(client, 0)
                    self._close_socket(client)
                    closed.append(client)
                    continue
                events = 0
                tokens = self._refill(client, now)
                if tokens < 1.0:
                    wait = (1.0 - tokens) / self._rate
                    timeout = wait if timeout is None else min(timeout, wait)
                    if not client.paused:
                        client.paused = True
                        self._throttled += 1
                elif client.work or client.readable:
                    client.paused = False
                    timeout = 0.0
                elif not client.eof and len(client.inbox) < _READ_CHUNK:
                    client.paused = False
                    events |= selectors.EVENT_READ
                if client.outbox and not client.out_dead:
                    if now >= client.ready_at:
                        client.writing = True
                        events |= selectors.EVENT_WRITE
                    else:
                        wait = client.ready_at - now
                        timeout = wait if timeout is None else min(timeout, wait)
                self._set_events(client, events)
        for client in closed:
            LOG.debug("CAN hub: client %s disconnected", client.address)
        return timeout

    def _set_events(self, client: _TcpClient, events: int) -> None:
        assert self._selector is not None
        if events == client.events:
            return
        if isinstance(self._selector, selectors.SelectSelector) and client.sock.fileno() >= _SELECT_FD_LIMIT:
            self._leave_select()
        with contextlib.suppress(KeyError, ValueError, OSError):
            if not events:
                self._selector.unregister(client.sock)
            elif not client.events:
                self._selector.register(client.sock, events, client)
            else:
                self._selector.modify(client.sock, events, client)
        client.events = events

    def _leave_select(self) -> None:
        """Move every registration to the default selector (a descriptor beyond
        :data:`_SELECT_FD_LIMIT`; serving thread only)."""
        assert self._selector is not None
        old, new = self._selector, selectors.DefaultSelector()
        for key in list(old.get_map().values()):
            new.register(key.fileobj, key.events, key.data)
        old.close()
        self._selector = new
        LOG.info(
            "CAN hub: descriptors beyond %d; waiting with %s from now on",
            _SELECT_FD_LIMIT,
            type(new).__name__,
        )

    @staticmethod
    def _close_socket(client: _TcpClient) -> None:
        client.eof = True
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
        assert self._server is not None
        try:
            sock, address = self._server.accept()
        except (BlockingIOError, OSError):
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        client = _TcpClient(sock, address, self._burst, time.monotonic())
        with self._lock:
            self._clients[sock.fileno()] = client
            self._set_events(client, selectors.EVENT_READ)
            self._reply(client, b"< hi >")
        LOG.debug("CAN hub: client %s connected", address)

    def _serve(self) -> None:
        """One turn for every client with input: bounded work each (fairness)."""
        now = time.monotonic()
        for client in list(self._clients.values()):
            if client.drop_reason is None and (client.readable or client.work):
                self._turn(client, now)

    def _turn(self, client: _TcpClient, now: float) -> None:
        if self._refill(client, now) < 1.0:
            return
        if client.readable and not client.eof and len(client.inbox) < _READ_CHUNK:
            client.readable = False
            try:
                chunk = client.sock.recv(_READ_CHUNK)
            except BlockingIOError:
                chunk = None
            except OSError:
                chunk = b""  # reset: what arrived before was read by earlier turns
            if chunk:
                client.inbox += chunk
            elif chunk is not None:
                client.eof = True
        if client.eof:
            client.readable = False
        budget = min(_TURN_MESSAGES, int(client.tokens))
        client.tokens -= self._process(client, budget)
        inbox = client.inbox
        client.work = client.drop_reason is None and (
            inbox.find(b">") >= 0 or len(inbox) > _MAX_LINE or (client.eof and bool(inbox))
        )

    def _process(self, client: _TcpClient, budget: int) -> int:
        """Handle up to ``budget`` complete messages of the client's input; publish its
        frames as one delivery. Returns the messages handled."""
        inbox = client.inbox
        pos = 0
        used = 0
        batch: list[can.Message] = []
        while used < budget and client.drop_reason is None and not client.garbage:
            end = inbox.find(b">", pos)
            if end < 0:
                rest = len(inbox) - pos
                if rest > _MAX_LINE:
                    self._bad(client, f"{rest} bytes without '>'")
                    used += 1
                    pos = len(inbox)
                elif client.eof and rest:
                    self._bad(client, f"{rest} bytes cut off by the end of input", reply=False)
                    used += 1
                    pos = len(inbox)
                break
            used += 1
            start = inbox.find(b"<", pos, end)
            if start < 0:
                self._bad(client, "text without '<' before '>'")
                pos = end + 1
                continue
            if inbox[pos:start].strip():
                self._bad(client, "text outside '< >'")
            body = bytes(inbox[start + 1 : end]).decode("ascii", errors="replace")
            pos = end + 1
            self._message(client, body, batch)
        del inbox[:pos]
        if client.garbage:
            client.replies.append(b"< error too many malformed messages; disconnecting >")
        if client.replies:  # one write for the turn's replies (counted in the backlog)
            with self._lock:
                self._reply(client, b"".join(client.replies))
            client.replies.clear()
        if client.garbage and client.drop_reason is None:
            with self._lock:
                client.drop_reason = "garbage"
        if batch:
            with contextlib.suppress(can.CanOperationError):  # shutting down
                self._publish(batch, client.channel, source=client)
        return used

    def _message(self, client: _TcpClient, body: str, batch: list[can.Message]) -> None:
        tokens = body.split()
        command = tokens[0] if tokens else ""
        if command == "send" and client.state == client.RAW:
            try:
                batch.append(parse_send(body))
            except SocketcandSyntaxError as err:
                self._bad(client, f"malformed send: {err}")
                return
            client.malformed_run = 0
            return
        with self._lock:
            if command == "open" and client.state == client.HELLO and len(tokens) == 2:
                client.channel = tokens[1]
                client.state = client.OPEN
                client.replies.append(b"< ok >")
                client.malformed_run = 0
                return
            if command == "rawmode" and client.state == client.OPEN and len(tokens) == 1:
                # The turn's replies, this "< ok >" last, are queued before the client is RAW:
                # a frame that another thread broadcasts meanwhile then comes after them (the
                # stock client reads "< ok >" with one recv and compares it exactly; a CI run
                # had the frames first, queued while the reply waited for the turn's end).
                client.replies.append(b"< ok >")
                self._reply(client, b"".join(client.replies))
                client.replies.clear()
                client.state = client.RAW
                client.ready_at = time.monotonic() + self._grace
                client.malformed_run = 0
                return
            if command == "echo" and len(tokens) == 1:
                client.replies.append(b"< echo >")
                client.malformed_run = 0
                return
        self._bad(client, "unsupported command", shown=body)

    def _bad(self, client: _TcpClient, reason: str, reply: bool = True, shown: str | None = None) -> None:
        """A malformed message: count it, answer ``< error REASON >`` (inside the
        client's backlog), log rate-limited, disconnect a client sending only garbage."""
        with self._lock:
            self._malformed += 1
            client.malformed_run += 1
            run = client.malformed_run
            if reply and not client.closing:
                self._error_replies += 1
                client.replies.append(f"< error {reason} >".encode("ascii", errors="replace"))
            garbage = run >= self._max_malformed_run and not client.garbage
            if garbage:
                client.garbage = True
                self._garbage_clients += 1
        detail = reason if shown is None else f"{reason} {shown.strip()[:40]!r}"
        self._log.event(
            "malformed", logging.WARNING, f"CAN hub: malformed message from {client.address}: {detail}"
        )
        if garbage:
            self._log.event(
                "garbage",
                logging.WARNING,
                f"CAN hub: client {client.address} sent {run} malformed messages in a row "
                "and nothing valid; disconnecting it",
            )

    def _flush(self, client: _TcpClient) -> None:
        with self._lock:
            if client.out_dead or client.drop_reason is not None:
                return
            outbox = client.outbox
            while outbox:
                chunk = outbox.take()
                try:
                    sent = client.sock.send(chunk)
                except BlockingIOError:
                    return
                except OSError:
                    self._writing_failed(client)
                    return
                outbox.sent(sent)
                if sent < len(chunk):
                    return
            client.writing = False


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
