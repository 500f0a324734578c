"""The exception tree of finger_driver.

Every error raised on purpose by this package derives from
:class:`FingerDriverError`, and from the matching builtin where there is one::

    try:
        frame = decode(can_id, data)
    except CanFrameError as err:     # also a ValueError
        counters.bad_frames += 1
"""

from __future__ import annotations


class FingerDriverError(Exception):
    """Base class of every error raised by finger_driver."""


class CanFrameError(FingerDriverError, ValueError):
    """A CAN frame does not decode: wrong length, unknown layout, bad field."""


class CrcError(CanFrameError):
    """A frame's CRC-8 does not match its payload."""


class UnknownFrameIdError(CanFrameError, KeyError):
    """The CAN identifier is not part of the bridge protocol."""


class CanBusError(FingerDriverError, OSError):
    """The CAN bus could not be opened, or sending on it failed."""
