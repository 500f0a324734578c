"""Joint potentiometers and the 6-axis F/T sensor behind the wall.

Potentiometers (one per actuated joint, actuator order): a 12-bit ADC with
``counts = offset + gain * theta`` (``pots.offset`` [counts], ``pots.gain``
[counts/rad] from config/hardware.yaml), plus Gaussian noise
(``pot_model.noise`` [counts, std]), rounded and clipped to 0..4095.
Faults per pot: *open wire* (the reading sticks at 0 or 4095) and *noise
burst* (extra noise of a given std [counts]); each stays until cleared.

F/T sensor (config/hardware.yaml ``ft.*``): the host computes
``w = calibration @ (s / counts_per_unit)``, so the sensor produces
``s = counts_per_unit * calibration^-1 @ w_measured`` as int16, with
``w_measured = clip(w + bias + noise, -rated, +rated)``. Any axis beyond its
rated value (``ft.rated_force`` [N], ``ft.rated_torque`` [N*m]) sets the
saturation flag and reads at its limit. Fault: *forced saturation* (flag
set and every axis at the limit of its sign).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from finger_sim.dynamics import read_float, read_floats
from finger_sim.errors import SimConfigError

ADC_MAX = 4095
INT16_MIN, INT16_MAX = -32768, 32767


class Potentiometers:
    """Four joint potentiometers on a 12-bit ADC.

    Args:
        offset: counts at theta = 0, per pot [counts].
        gain: [counts/rad] per pot.
        noise: noise std [counts].
        rng: the plant's random generator.

    Raises:
        SimConfigError: not four offsets and gains, or negative noise.
    """

    def __init__(
        self, offset: Sequence[float], gain: Sequence[float], noise: float, rng: np.random.Generator
    ) -> None:
        if len(offset) != 4 or len(gain) != 4:
            raise SimConfigError("pots.offset and pots.gain need four values each")
        if noise < 0.0:
            raise SimConfigError(f"pot_model.noise must be >= 0 [counts], got {noise}")
        self.offset = [float(v) for v in offset]
        self.gain = [float(v) for v in gain]
        self.noise = float(noise)
        self._rng = rng
        self.open_wire: list[int | None] = [None] * 4
        self.burst: list[float] = [0.0] * 4

    @classmethod
    def from_params(cls, params: Mapping[str, Any], rng: np.random.Generator) -> Potentiometers:
        """From ``pots.offset``, ``pots.gain`` (hardware) and ``pot_model.noise`` (sim).

        Raises:
            SimConfigError: a parameter is missing or invalid.
        """
        return cls(read_floats(params, "pots.offset", 4), read_floats(params, "pots.gain", 4),
                   read_float(params, "pot_model.noise"), rng)

    def set_open_wire(self, i: int, level: int | None) -> None:
        """Open-wire fault on pot ``i``: reads ``level`` (0 or 4095); ``None`` clears.

        Raises:
            SimConfigError: ``level`` is neither 0, 4095 nor None.
        """
        if level not in (None, 0, ADC_MAX):
            raise SimConfigError(f"an open wire reads 0 or {ADC_MAX}, got {level!r}")
        self.open_wire[i] = level

    def set_noise_burst(self, i: int, std: float) -> None:
        """Noise-burst fault on pot ``i`` with extra noise ``std`` [counts]; 0 clears.

        Raises:
            SimConfigError: negative or non-finite ``std``.
        """
        if not (math.isfinite(std) and std >= 0.0):
            raise SimConfigError(f"noise burst std must be >= 0 [counts], got {std!r}")
        self.burst[i] = float(std)

    def ideal(self, i: int, theta: float) -> float:
        """Noise-free counts of pot ``i`` at ``theta`` [rad], unrounded."""
        return self.offset[i] + self.gain[i] * theta

    def read(self, angles: Sequence[float]) -> tuple[int, int, int, int]:
        """Counts of the four pots at the actuated joint angles [rad]."""
        noise = self._rng.standard_normal(4).tolist() if self.noise > 0.0 or any(self.burst) else [0.0] * 4
        out = [0, 0, 0, 0]
        for i in range(4):
            wire = self.open_wire[i]
            if wire is not None:
                out[i] = wire
                continue
            std = math.hypot(self.noise, self.burst[i])
            value = round(self.offset[i] + self.gain[i] * angles[i] + std * noise[i])
            out[i] = min(ADC_MAX, max(0, value))
        return out[0], out[1], out[2], out[3]


class ForceTorqueSensor:
    """The 6-axis F/T sensor behind the wall, in raw int16 gauge counts.

    Args:
        calibration: 6x6 calibration matrix (row-major, 36 values) of config/hardware.yaml.
        counts_per_force: [counts/N]; counts_per_torque: [counts/(N*m)].
        rated_force: [N]; rated_torque: [N*m] per axis.
        noise_force: [N, std]; noise_torque: [N*m, std].
        bias: (6,) wrench bias [N, N*m].
        rng: the plant's random generator.

    Raises:
        SimConfigError: a singular calibration, non-positive scales or ranges.
    """

    def __init__(
        self,
        *,
        calibration: Sequence[float],
        counts_per_force: float,
        counts_per_torque: float,
        rated_force: float,
        rated_torque: float,
        noise_force: float,
        noise_torque: float,
        bias: Sequence[float],
        rng: np.random.Generator,
    ) -> None:
        cal = np.asarray(calibration, dtype=float)
        if cal.size != 36 or len(bias) != 6:
            raise SimConfigError("ft.calibration needs 36 values and ft_model.bias 6")
        cal = cal.reshape(6, 6)
        if min(counts_per_force, counts_per_torque, rated_force, rated_torque) <= 0.0:
            raise SimConfigError("F/T counts per unit and rated values must be > 0")
        if min(noise_force, noise_torque) < 0.0:
            raise SimConfigError("F/T noise must be >= 0")
        try:
            inverse = np.linalg.inv(cal)
        except np.linalg.LinAlgError as err:
            raise SimConfigError("ft.calibration is singular") from err
        cpu = np.array([counts_per_force] * 3 + [counts_per_torque] * 3)
        # counts = diag(cpu) @ inv(cal) @ w, kept as plain rows: the sample runs once per
        # F/T cycle on six numbers, where a plain loop is several times cheaper than
        # numpy's calls, and more so on a cold cache (README, The simulator).
        self._to_counts: tuple[tuple[float, ...], ...] = tuple(
            tuple(float(v) for v in row) for row in cpu[:, None] * inverse
        )
        self.rated: tuple[float, ...] = (float(rated_force),) * 3 + (float(rated_torque),) * 3
        self._noise: tuple[float, ...] = (float(noise_force),) * 3 + (float(noise_torque),) * 3
        self.bias: list[float] = [float(v) for v in bias]
        self._rng = rng
        self.forced_saturation = False

    @classmethod
    def from_params(cls, params: Mapping[str, Any], rng: np.random.Generator) -> ForceTorqueSensor:
        """From ``ft.*`` (hardware) and ``ft_model.*`` (sim).

        Raises:
            SimConfigError: a parameter is missing or invalid.
        """
        return cls(
            calibration=read_floats(params, "ft.calibration", 36),
            counts_per_force=read_float(params, "ft.counts_per_force"),
            counts_per_torque=read_float(params, "ft.counts_per_torque"),
            rated_force=read_float(params, "ft.rated_force"),
            rated_torque=read_float(params, "ft.rated_torque"),
            noise_force=read_float(params, "ft_model.noise_force"),
            noise_torque=read_float(params, "ft_model.noise_torque"),
            bias=read_floats(params, "ft_model.bias", 6),
            rng=rng,
        )

    def sample(self, wrench: Sequence[float]) -> tuple[tuple[int, int, int, int, int, int], bool]:
        """Raw counts and the saturation flag for the true wrench on the wall.

        Args:
            wrench: (Fx, Fy, Fz, Tx, Ty, Tz) [N, N*m, sensor frame].

        Returns:
            Six int16 counts and whether the sensor is saturated.
        """
        noise = self._rng.standard_normal(6).tolist()
        w = [wrench[i] + self.bias[i] + self._noise[i] * noise[i] for i in range(6)]
        rated = self.rated
        if self.forced_saturation:
            w = [rated[i] if w[i] >= 0.0 else -rated[i] for i in range(6)]
            saturated = True
        else:
            saturated = False
            for i in range(6):
                if w[i] > rated[i]:
                    w[i], saturated = rated[i], True
                elif w[i] < -rated[i]:
                    w[i], saturated = -rated[i], True
        counts = [0, 0, 0, 0, 0, 0]
        for i, row in enumerate(self._to_counts):
            value = round(
                row[0] * w[0] + row[1] * w[1] + row[2] * w[2] + row[3] * w[3] + row[4] * w[4] + row[5] * w[5]
            )
            counts[i] = INT16_MIN if value < INT16_MIN else INT16_MAX if value > INT16_MAX else value
        return (counts[0], counts[1], counts[2], counts[3], counts[4], counts[5]), saturated
