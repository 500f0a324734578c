"""The exception tree of finger_control.

Every error raised on purpose by this package derives from
:class:`FingerControlError` and, where it means bad input, from the matching
builtin too, so callers may catch either::

    try:
        q = finger.inverse((0.3, 0.0))
    except ValueError as err:       # or FingerKinematicsError
        print(err)
"""

from __future__ import annotations


class FingerControlError(Exception):
    """Base class of every error raised by finger_control."""


class ParamsFileError(FingerControlError, ValueError):
    """A ROS 2 params file is missing, unreadable or lacks a required key."""
