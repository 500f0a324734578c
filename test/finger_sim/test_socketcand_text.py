"""The strict socketcand send-line parser: every malformed case is an error, never a
guessed frame."""

from __future__ import annotations

import re

import pytest

from finger_sim.errors import FingerSimError
from finger_sim.socketcand_text import SendLine, SocketcandSyntaxError, parse_send_line


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ("send 100 3 1 a ff", SendLine(0x100, False, b"\x01\x0a\xff")),
        ("send 7ff 0", SendLine(0x7FF, False, b"")),
        ("send 000 1 0", SendLine(0x000, False, b"\x00")),
        ("send 00000100 0", SendLine(0x100, True, b"")),
        ("send 1FFFFFFF 8 0 1 2 3 4 5 6 7", SendLine(0x1FFFFFFF, True, bytes(range(8)))),
        ("  send\t180 2 0A 0b  ", SendLine(0x180, False, b"\x0a\x0b")),
    ],
)
def test_well_formed_lines(body: str, expected: SendLine) -> None:
    assert parse_send_line(body) == expected


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        ("send -1 0", "identifier '-1'"),
        ("send -100 0", "identifier '-100'"),
        ("send 0x100 0", "identifier '0x100'"),
        ("send 0x1 0", "identifier '0x1'"),
        ("send +10 0", "identifier '+10'"),
        ("send 1_0 0", "identifier '1_0'"),
        ("send 12 0", "identifier '12'"),
        ("send 1 0", "identifier '1'"),
        ("send 1234 0", "identifier '1234'"),
        ("send 0000100 0", "identifier '0000100'"),
        ("send 000000100 0", "identifier '000000100'"),
        ("send \uff11\uff10\uff10 0", "identifier"),  # full-width digits: int() would take them
        ("send 800 0", "standard identifier 800 is beyond 0x7FF"),
        ("send FFF 0", "standard identifier FFF is beyond 0x7FF"),
        ("send 20000000 0", "extended identifier 20000000 is beyond 0x1FFFFFFF"),
        ("send 100 9 0 0 0 0 0 0 0 0 0", "dlc 9 is beyond 8"),
        ("send 100 F", "dlc 15 is beyond 8"),
        ("send 100 08 0 0 0 0 0 0 0 0", "dlc '08' is not one hex digit"),
        ("send 100 -1", "dlc '-1'"),
        ("send 100 x", "dlc 'x'"),
        ("send 100 2 1", "dlc 2 does not match the 1 data bytes"),
        ("send 100 1 1 2", "dlc 1 does not match the 2 data bytes"),
        ("send 100 0 ff", "dlc 0 does not match the 1 data bytes"),
        ("send 100 1 g", "data byte 'g'"),
        ("send 100 1 100", "data byte '100'"),
        ("send 100 1 -1", "data byte '-1'"),
        ("send 100 1 0x1", "data byte '0x1'"),
        ("send 100", "needs an identifier and a dlc"),
        ("send", "needs an identifier and a dlc"),
        ("frame 100 0", "not a send command"),
        ("", "not a send command"),
    ],
)
def test_malformed_lines_are_errors(body: str, reason: str) -> None:
    with pytest.raises(SocketcandSyntaxError, match=re.escape(reason)) as info:
        parse_send_line(body)
    assert isinstance(info.value, ValueError) and isinstance(info.value, FingerSimError)


def test_reason_quotes_a_token_safely() -> None:
    with pytest.raises(SocketcandSyntaxError) as info:
        parse_send_line("send <x>" + "z" * 100 + " 0")
    text = str(info.value)
    assert "<" not in text and ">" not in text and len(text) < 100
