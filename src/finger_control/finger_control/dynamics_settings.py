"""Settings of the controller's ``dynamics`` scheme (seed 001 eqs 17, 18, 29, 30).

The ``dynamics.*`` parameters of the compliance controller: which law, and its
joint-space gains on the independent coordinates ``q2 = (theta1, theta3)``.
The PD laws (17, 29) take ``kp`` [N*m/rad] and ``kd`` [N*m*s/rad] as
generalised forces; the computed-torque laws (18, 30) place both error poles
of ``e'' + K_D e' + K_P e = 0`` with ``bandwidth`` f [Hz] and ``damping_ratio``
z: ``K_P = (2 pi f)^2`` [1/s^2], ``K_D = 2 z (2 pi f)`` [1/s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from finger_control.dynamics_laws import DynamicsLaw
from finger_control.errors import FingerControlError

Pair = tuple[float, float]


class DynamicsConfigError(FingerControlError, ValueError):
    """A ``dynamics.*`` setting is out of its range."""


def _pair(value: Any, name: str, lo: float) -> Pair:
    try:
        items = [float(v) for v in value]
    except (TypeError, ValueError) as err:
        raise DynamicsConfigError(f"{name} must be two numbers, got {value!r}") from err
    if len(items) != 2 or not all(math.isfinite(v) and v >= lo for v in items):
        raise DynamicsConfigError(f"{name} must be two finite numbers >= {lo:g}, got {value!r}")
    return items[0], items[1]


def _positive(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise DynamicsConfigError(f"{name} must be a finite number, got {value!r}")
    if float(value) <= 0.0:
        raise DynamicsConfigError(f"{name} must be > 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class DynamicsSettings:
    """The ``dynamics`` scheme's law and gains.

    Attributes:
        law: ``augmented_pd`` (eq 17), ``computed_torque`` (eq 18),
            ``amended_pd`` (eq 29) or ``amended_computed_torque`` (eq 30).
        kp: K_P of the PD laws, diagonal for theta1, theta3 [N*m/rad], > 0.
        kd: K_D of the PD laws [N*m*s/rad], >= 0.
        bandwidth: natural frequency of the computed-torque laws' error dynamics [Hz], > 0.
        damping_ratio: their damping ratio [1], > 0.

    Raises:
        DynamicsConfigError: a value is out of range.
    """

    law: DynamicsLaw = DynamicsLaw.AMENDED_PD
    kp: Pair = (16.0, 16.0)
    kd: Pair = (0.02, 0.02)
    bandwidth: float = 50.0
    damping_ratio: float = 0.7

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "law", DynamicsLaw(self.law))
        except ValueError as err:
            raise DynamicsConfigError(
                f"dynamics.law must be one of {[v.value for v in DynamicsLaw]}, got {self.law!r}"
            ) from err
        kp = _pair(self.kp, "dynamics.kp", 0.0)
        if min(kp) <= 0.0:
            raise DynamicsConfigError(f"dynamics.kp must be > 0 N*m/rad, got {list(kp)}")
        object.__setattr__(self, "kp", kp)
        object.__setattr__(self, "kd", _pair(self.kd, "dynamics.kd", 0.0))
        object.__setattr__(self, "bandwidth", _positive(self.bandwidth, "dynamics.bandwidth"))
        object.__setattr__(self, "damping_ratio", _positive(self.damping_ratio, "dynamics.damping_ratio"))

    def gains(self) -> tuple[Pair, Pair]:
        """(K_P, K_D) diagonals of the active law: [N*m/rad], [N*m*s/rad] for the PD laws,
        [1/s^2], [1/s] for the computed-torque laws."""
        if self.law.computed_torque:
            w = 2.0 * math.pi * self.bandwidth
            return (w * w, w * w), (2.0 * self.damping_ratio * w, 2.0 * self.damping_ratio * w)
        return self.kp, self.kd

    def to_params(self) -> dict[str, Any]:
        """The flat ``dynamics.*`` parameter names and their values."""
        return {
            "dynamics.law": self.law.value,
            "dynamics.kp": list(self.kp),
            "dynamics.kd": list(self.kd),
            "dynamics.bandwidth": self.bandwidth,
            "dynamics.damping_ratio": self.damping_ratio,
        }

    @classmethod
    def from_merged(cls, merged: dict[str, Any]) -> DynamicsSettings:
        """From the flat names of :meth:`to_params` (all present).

        Raises:
            DynamicsConfigError: a value is out of range.
        """
        return cls(
            law=merged["dynamics.law"],
            kp=merged["dynamics.kp"],
            kd=merged["dynamics.kd"],
            bandwidth=merged["dynamics.bandwidth"],
            damping_ratio=merged["dynamics.damping_ratio"],
        )
