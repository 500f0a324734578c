"""Open a python-can bus from node parameters; the one transport helper of the stack.

The drivers and the simulator choose their CAN transport by parameters only:

- the simulator's CAN hub (or a real socketcand): ``interface=socketcand``,
  ``channel=can0``, ``kwargs={"host": "127.0.0.1", "port": P}``;
- python-can's in-process virtual bus: ``interface=virtual``, ``channel=finger``;
- the real finger: ``interface=socketcan``, ``channel=can0``, ``bitrate=1000000``.

Any other python-can interface works the same way. Extra keyword arguments come
as a JSON object (``{"host": "127.0.0.1", "port": 29536}``) or as comma-separated
``key=value`` pairs (``host=127.0.0.1,port=29536``), values read as JSON scalars
where they parse (numbers, ``true``/``false``, ``null``) and as strings otherwise.

Every python-can failure on opening or sending is translated to
:class:`~finger_driver.errors.CanBusError` (an ``OSError``).

End of stream. python-can's socketcand client does not report a server that closed the
connection: ``recv`` finds the socket readable, reads nothing and returns ``None`` ("no
message") at once, for ever (a receive loop then spins at a full core).
:func:`stream_ended` tells that case apart by peeking at the client's socket.
"""

from __future__ import annotations

import json
import logging
import select
import socket
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from finger_driver.errors import CanBusConfigError, CanBusError

if TYPE_CHECKING:
    import can

SOCKETCAND_LOGGER = "can.interfaces.socketcand.socketcand"
"""The logger of python-can's socketcand client."""

_INCOMPLETE_PREFIX = "Got incomplete message"
_FAILED_PREFIX = "Failed to receive"


class _IncompleteMessageFilter(logging.Filter):
    """Drops python-can's socketcand "Got incomplete message => waiting for more data"
    warning: it fires whenever a frame's text is split across two TCP reads, which
    is normal on a stream socket; the client then waits for the rest and loses
    nothing. Also drops its "Failed to receive: ... Traceback ..." error: the exception
    it raises right after carries the same text, and the receive thread reports it in
    one line (:func:`describe_error`), traceback-free. Every other record (including
    the one about discarding data) passes."""

    def filter(self, record: logging.LogRecord) -> bool:
        text = str(record.msg)
        return not (text.startswith(_INCOMPLETE_PREFIX) or text.startswith(_FAILED_PREFIX))


_FILTER = _IncompleteMessageFilter()


def quiet_socketcand_logger() -> None:
    """Install the filter for the benign split-frame warning on python-can's socketcand
    logger (idempotent)."""
    logger = logging.getLogger(SOCKETCAND_LOGGER)
    if _FILTER not in logger.filters:
        logger.addFilter(_FILTER)


def _scalar(text: str) -> Any:
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        return text
    return value if isinstance(value, (int, float, bool, type(None))) else text


def parse_bus_kwargs(text: str | Mapping[str, Any] | None) -> dict[str, Any]:
    """Extra bus arguments from a parameter string.

    >>> parse_bus_kwargs('{"host": "127.0.0.1", "port": 29536}')
    {'host': '127.0.0.1', 'port': 29536}
    >>> parse_bus_kwargs("host=127.0.0.1, port=29536, tcp_tune=true")
    {'host': '127.0.0.1', 'port': 29536, 'tcp_tune': True}
    >>> parse_bus_kwargs("")
    {}

    Args:
        text: a JSON object, ``key=value`` pairs separated by commas, empty, ``None``,
            or an already parsed mapping.

    Returns:
        The keyword arguments.

    Raises:
        CanBusConfigError: the text is neither form.
    """
    if text is None:
        return {}
    if isinstance(text, Mapping):
        return {str(k): v for k, v in text.items()}
    stripped = text.strip()
    if not stripped:
        return {}
    if stripped.startswith("{"):
        try:
            value = json.loads(stripped)
        except json.JSONDecodeError as err:
            raise CanBusConfigError(f"bus kwargs {text!r} are not a valid JSON object: {err}") from err
        if not isinstance(value, dict):
            raise CanBusConfigError(f"bus kwargs {text!r} must be a JSON object")
        return value
    result: dict[str, Any] = {}
    for item in stripped.split(","):
        key, sep, value_text = item.partition("=")
        if not sep or not key.strip():
            raise CanBusConfigError(f"bus kwargs {text!r}: {item.strip()!r} is not key=value")
        result[key.strip()] = _scalar(value_text.strip())
    return result


def _prepare_socketcand(arguments: dict[str, Any]) -> None:
    """Normalise socketcand arguments and probe the server, so that a missing server
    fails at once (python-can's client retries connecting for 10 s)."""
    quiet_socketcand_logger()
    arguments.setdefault("host", "127.0.0.1")
    connect_timeout = float(arguments.pop("connect_timeout", 2.0))
    if "port" not in arguments:
        raise CanBusConfigError("socketcand needs a 'port' in the bus kwargs")
    try:
        arguments["port"] = int(arguments["port"])
    except (TypeError, ValueError) as err:
        raise CanBusConfigError(f"socketcand port must be an integer: {arguments['port']!r}") from err
    try:
        probe = socket.create_connection((arguments["host"], arguments["port"]), timeout=connect_timeout)
    except OSError as err:
        raise CanBusError(f"no socketcand server at {arguments['host']}:{arguments['port']}: {err}") from err
    probe.close()


def check_bus_params(interface: str, kwargs: str | Mapping[str, Any] | None = None) -> None:
    """Refuse what no connection attempt can fix: an interface python-can does not
    know, or extra arguments that do not parse.

    Raises:
        CanBusConfigError: with the allowed interfaces, or the kwargs problem.
    """
    try:
        import can
    except ImportError as err:  # pragma: no cover - python-can is a dependency
        raise CanBusError(f"python-can is not installed: {err}") from err
    valid = sorted(can.interfaces.VALID_INTERFACES)
    if interface not in valid:
        raise CanBusConfigError(
            f"parameter interface = {interface!r}: not a python-can interface, one of {valid}"
        )
    try:
        parse_bus_kwargs(kwargs)
    except CanBusConfigError as err:
        raise CanBusConfigError(f"parameter bus_kwargs: {err}") from err


def open_bus(
    interface: str,
    channel: str,
    bitrate: int | None = None,
    kwargs: str | Mapping[str, Any] | None = None,
    **extra: Any,
) -> can.BusABC:
    """Open a python-can bus.

    Args:
        interface: python-can interface name (``socketcand``, ``virtual``, ``socketcan``, ...).
        channel: the interface's channel (``can0``, a virtual bus name, ...).
        bitrate: [bit/s], passed when given (interfaces that set no bitrate ignore it).
        kwargs: extra arguments as a parameter string (see :func:`parse_bus_kwargs`)
            or a mapping.
        **extra: more keyword arguments, overriding ``kwargs``.

    Returns:
        The open bus; the caller shuts it down (it is a context manager).

    Raises:
        CanBusConfigError: empty interface, or malformed kwargs.
        CanBusError: python-can cannot open the bus (unknown interface, no server, ...).

    For ``socketcand``, ``host`` defaults to 127.0.0.1, ``port`` is required and an
    extra ``connect_timeout`` [s] (default 2) bounds the wait for the server.
    """
    if not interface:
        raise CanBusConfigError("CAN interface must not be empty")
    arguments = parse_bus_kwargs(kwargs)
    arguments.update(extra)
    if bitrate is not None and bitrate > 0:
        arguments.setdefault("bitrate", int(bitrate))
    if interface == "socketcand":
        _prepare_socketcand(arguments)
    try:
        import can
    except ImportError as err:  # pragma: no cover - python-can is a dependency
        raise CanBusError(f"python-can is not installed: {err}") from err
    try:
        return can.Bus(interface=interface, channel=channel, **arguments)
    except (can.CanError, OSError, ValueError, TypeError, ImportError, NotImplementedError) as err:
        raise CanBusError(f"cannot open CAN bus {interface}:{channel} ({arguments}): {err}") from err


def send_frame(bus: can.BusABC, can_id: int, data: bytes, timeout: float | None = None) -> None:
    """Send one classic 11-bit data frame.

    Args:
        bus: an open bus.
        can_id: the 11-bit identifier.
        data: payload, 0..8 bytes.
        timeout: [s] passed to ``bus.send``.

    Raises:
        CanBusError: the bus refused the frame (bus-off, closed socket, full queue).
    """
    import can

    message = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
    try:
        bus.send(message, timeout=timeout)
    except (can.CanError, OSError, ValueError) as err:
        raise CanBusError(f"sending frame 0x{can_id:X} failed: {err}") from err


def describe_error(exc: BaseException) -> str:
    """One line for a log or a fault reason: the exception's type and the first line of
    its message, without the traceback some python-can errors carry in their text.

    >>> describe_error(OSError("Failed to receive: reset  Traceback (most recent call last):\\n  File"))
    'OSError: Failed to receive: reset'
    """
    text = str(exc).split("\n", 1)[0]
    text = text.split("Traceback (most recent call last)", 1)[0].strip()
    name = type(exc).__name__
    return f"{name}: {text}" if text else name


def _socketcand_socket(bus: object) -> socket.socket | None:
    """The TCP socket of python-can's socketcand client (a private attribute), or ``None``."""
    sock = getattr(bus, "_SocketCanDaemonBus__socket", None)
    return sock if isinstance(sock, socket.socket) else None


def stream_ended(bus: object) -> bool:
    """Whether the bus's connection has ended (the peer closed it, or it failed).

    Only stream transports can end: for python-can's socketcand client, true when its
    socket is closed, or readable with nothing to read (end of stream) or a reset
    connection. Every other bus: false (a SocketCAN interface that goes down makes
    ``recv`` raise instead). Never blocks, never consumes data.
    """
    sock = _socketcand_socket(bus)
    if sock is None:
        return False
    if sock.fileno() < 0:
        return True
    try:
        readable, _, _ = select.select([sock], [], [], 0.0)
        if not readable:
            return False
        return sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
    except BlockingIOError:
        return False
    except (OSError, ValueError):
        return True
