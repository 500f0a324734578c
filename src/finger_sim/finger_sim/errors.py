"""The exception tree of finger_sim.

Every error raised on purpose by this package derives from
:class:`FingerSimError`, and from the matching builtin where there is one.
"""

from __future__ import annotations


class FingerSimError(Exception):
    """Base class of every error raised by finger_sim."""


class SimConfigError(FingerSimError, ValueError):
    """A simulator parameter is missing or out of its range."""


class BagError(FingerSimError, OSError):
    """A bag cannot be opened, written, recovered or replayed."""


class PlantSingularityError(FingerSimError, RuntimeError):
    """The simulated mechanism reached a pose the closure cannot resolve
    (singular, out of the working mode, or the loop cannot close)."""
