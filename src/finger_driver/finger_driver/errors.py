"""The exception tree of finger_driver.

Every error raised on purpose by this package derives from
:class:`FingerDriverError`, and from the matching builtin where there is one::

    try:
        frame = decode(can_id, data)
    except CrcError:                 # a CanFrameError, also a ValueError
        counters.crc_errors += 1
    except UnknownFrameIdError:
        counters.unknown_ids += 1
    except CanFrameError:
        counters.bad_frames += 1
"""

from __future__ import annotations


class FingerDriverError(Exception):
    """Base class of every error raised by finger_driver."""


class CanFrameError(FingerDriverError, ValueError):
    """A CAN frame does not decode: wrong length, unknown layout, bad field."""


class CrcError(CanFrameError):
    """A frame's CRC-8 does not match its identifier and payload."""


class UnknownFrameIdError(CanFrameError, KeyError):
    """The CAN identifier is not part of the bridge protocol."""

    # KeyError would quote the message; print it as the other frame errors do.
    __str__ = Exception.__str__


class FrameLengthError(CanFrameError):
    """A frame's data length (DLC) is not the one its identifier requires."""


class FieldRangeError(CanFrameError):
    """A field value cannot be represented on the wire (encoding), or a decoded
    field holds a value the protocol does not define (e.g. an unknown bridge state)."""


class CanBusError(FingerDriverError, OSError):
    """The CAN bus could not be opened, or sending on it failed."""


class CanBusConfigError(CanBusError, ValueError):
    """The CAN bus parameters (interface, channel, extra kwargs) are malformed."""


class CalibrationError(FingerDriverError, ValueError):
    """A pot or F/T calibration is malformed (wrong shape, zero gain, not finite)."""
