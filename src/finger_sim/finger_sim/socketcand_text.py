"""The strict parser of socketcand ``< send ID DLC B0 B1 ... >`` lines (pure: no
python-can, no sockets).

What a well-formed line is (what python-can's ``socketcand`` client writes, and
nothing else)::

    send ID DLC B0 .. B(DLC-1)

* ``ID``: exactly 3 hex digits for a standard (11-bit) identifier, at most 0x7FF, or
  exactly 8 hex digits for an extended (29-bit) one, at most 0x1FFFFFFF. No sign, no
  ``0x`` prefix, no other width: ``-1``, ``0x100``, ``1_00`` or ``12`` are errors, never
  guessed into an identifier.
* ``DLC``: one hex digit, 0..8 (classic CAN).
* ``Bk``: one or two hex digits each, exactly ``DLC`` of them.

Tokens are separated by whitespace. Anything else raises :class:`SocketcandSyntaxError`
with a reason the hub sends back in its ``< error ... >`` reply.
"""

from __future__ import annotations

import re
from typing import NamedTuple

from finger_sim.errors import FingerSimError

STANDARD_ID_MAX = 0x7FF
"""Largest 11-bit identifier."""
EXTENDED_ID_MAX = 0x1FFFFFFF
"""Largest 29-bit identifier."""
MAX_DLC = 8
"""Classic CAN: at most 8 data bytes."""

_HEX_ID = re.compile(r"[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8}", re.ASCII)
_HEX_DLC = re.compile(r"[0-9A-Fa-f]", re.ASCII)
_HEX_BYTE = re.compile(r"[0-9A-Fa-f]{1,2}", re.ASCII)
_SHOWN = 24
"""[characters] of a bad token quoted in an error reason."""


class SocketcandSyntaxError(FingerSimError, ValueError):
    """A socketcand message that is not a well-formed ``send`` line."""


class SendLine(NamedTuple):
    """A parsed ``send`` line.

    Attributes:
        can_id: the identifier (11 or 29 bit).
        extended: whether it was written as an extended (8-digit) identifier.
        data: the payload, ``DLC`` bytes.
    """

    can_id: int
    extended: bool
    data: bytes


def _shown(token: str) -> str:
    """A token quoted for an error reason: printable ASCII only, no ``<``/``>``, short."""
    clean = "".join(c if c.isascii() and c.isprintable() and c not in "<>" else "?" for c in token)
    return repr(clean[:_SHOWN] + ("..." if len(clean) > _SHOWN else ""))


def parse_send_line(body: str) -> SendLine:
    """Parse the inside of a ``< send ... >`` message (see the module docstring).

    Args:
        body: the text between ``<`` and ``>``.

    Returns:
        The identifier, its width and the data bytes.

    Raises:
        SocketcandSyntaxError: not a well-formed send line; the message says why.
    """
    tokens = body.split()
    if not tokens or tokens[0] != "send":
        raise SocketcandSyntaxError("not a send command")
    if len(tokens) < 3:
        raise SocketcandSyntaxError("send needs an identifier and a dlc")
    ident, dlc_text, byte_tokens = tokens[1], tokens[2], tokens[3:]
    if _HEX_ID.fullmatch(ident) is None:
        raise SocketcandSyntaxError(
            f"identifier {_shown(ident)} is not 3 (standard) or 8 (extended) hex digits"
        )
    extended = len(ident) == 8
    can_id = int(ident, 16)
    limit = EXTENDED_ID_MAX if extended else STANDARD_ID_MAX
    if can_id > limit:
        width = "extended" if extended else "standard"
        raise SocketcandSyntaxError(f"{width} identifier {ident} is beyond 0x{limit:X}")
    if _HEX_DLC.fullmatch(dlc_text) is None:
        raise SocketcandSyntaxError(f"dlc {_shown(dlc_text)} is not one hex digit")
    dlc = int(dlc_text, 16)
    if dlc > MAX_DLC:
        raise SocketcandSyntaxError(f"dlc {dlc} is beyond {MAX_DLC} (classic CAN)")
    if len(byte_tokens) != dlc:
        raise SocketcandSyntaxError(f"dlc {dlc} does not match the {len(byte_tokens)} data bytes")
    for token in byte_tokens:
        if _HEX_BYTE.fullmatch(token) is None:
            raise SocketcandSyntaxError(f"data byte {_shown(token)} is not one or two hex digits")
    return SendLine(can_id, extended, bytes(int(token, 16) for token in byte_tokens))
