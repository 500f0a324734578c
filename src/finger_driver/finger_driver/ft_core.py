"""Pure core of the F/T sensor reader: every decision the ``ft_sensor`` node makes.

No rclpy, no python-can. The node feeds it received frames ``(can_id, payload, now)``
and time ticks (``now``: monotonic time [s]); the core pairs the force (0x1C0) and
torque (0x1C1) frames of one sample by their sequence number, calibrates them and
keeps the fault bookkeeping (``docs/can_protocol.md``).

Calibration. ``w_raw = C @ (s / counts_per_unit)``
(:class:`~finger_driver.protocol.FtCalibration`, ``ft.*`` of ``config/hardware.yaml``):
``w = (Fx, Fy, Fz [N], Tx, Ty, Tz [N*m])`` in the sensor frame, the wrench the fingertip
applies to the wall. The published wrench is ``w_raw - tare_offset``, optionally
low-passed.

Low-pass. First order per axis, ``y += alpha * (w - y)``,
``alpha = 1 - exp(-2 pi f_c dt)`` with ``dt = (sequence step) / ft_rate`` [s] (the
sensor's own clock, not the host's receive time) and ``f_c = cutoff`` [Hz]; ``f_c = 0``
publishes the unfiltered samples. The filter restarts after a stale period.

Tare. The last ``tare_window`` seconds of unfiltered calibrated samples are kept; a tare
takes their mean as the new offset, unless the window is not full, holds a saturated
or faulted sample, or an axis' standard deviation exceeds ``tare_max_std_force`` [N] /
``tare_max_std_torque`` [N*m] (the signal is not steady): then it is rejected with that
reason and the old offset stays.

Faults. Saturation (the SATURATED status bit, a gauge at an int16 rail, or an axis
beyond the rated range) and the sensor's FAULT bit are latched until :meth:`FtCore.reset`.
A saturated sample is still published (it is what the sensor saw; the latch tells that
the data, and the tare, are suspect); a sample with the FAULT bit is not. No complete
sample for ``stale_timeout`` [s] makes the sensor *stale*: nothing is published (no data
arrives to publish) and the node reports ERROR until samples return.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntFlag
from typing import Any

import numpy as np
import numpy.typing as npt

from finger_driver.errors import (
    CalibrationError,
    CanFrameError,
    CrcError,
    FingerDriverError,
)
from finger_driver.protocol import (
    COUNTER_MODULI,
    FT_COUNTS_MAX,
    FT_COUNTS_MIN,
    FT_FORCE_ID,
    FT_TORQUE_ID,
    PROTOCOL_IDS,
    CounterTracker,
    FtCalibration,
    FtForce,
    FtStatus,
    FtTorque,
    decode,
)

FloatArray = npt.NDArray[np.float64]
Six = tuple[float, float, float, float, float, float]

_SEQ_MODULUS = COUNTER_MODULI[FT_FORCE_ID]
# Status bits as plain ints for the per-sample tests (``IntFlag & IntFlag`` makes a flag object).
_SATURATED_BIT = int(FtStatus.SATURATED)
_FAULT_BIT = int(FtStatus.FAULT)


class FtConfigError(FingerDriverError, ValueError):
    """An F/T sensor parameter is out of its range."""


class FtFault(IntFlag):
    """Latched faults of the F/T sensor."""

    NONE = 0
    SATURATED = 0x1
    """A gauge at its limit or the load beyond the rated range."""
    SENSOR_FAULT = 0x2
    """The sensor electronics reported a fault."""


@dataclass(frozen=True, slots=True)
class FtConfig:
    """The F/T reader's configuration, SI units.

    Attributes:
        calibration: matrix, counts per unit and rated range.
        ft_rate: [Hz] sample rate of the bridge (``can.ft_rate``).
        cutoff: [Hz] low-pass cutoff, 0 for none.
        stale_timeout: [s] no complete sample for this long: stale (ERROR).
        tare_window: [s] the window a tare averages.
        tare_max_std_force: [N] largest standard deviation of a force axis for a tare.
        tare_max_std_torque: [N*m] the same for a torque axis.

    Raises:
        FtConfigError: a value is out of range.
    """

    calibration: FtCalibration
    ft_rate: float = 500.0
    cutoff: float = 0.0
    stale_timeout: float = 0.05
    tare_window: float = 0.1
    tare_max_std_force: float = 0.05
    tare_max_std_torque: float = 0.005

    def __post_init__(self) -> None:
        for name in ("ft_rate", "stale_timeout", "tare_window", "tare_max_std_force", "tare_max_std_torque"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise FtConfigError(f"{name} must be positive and finite, got {value!r}")
        if not (math.isfinite(self.cutoff) and self.cutoff >= 0.0):
            raise FtConfigError(f"cutoff must be >= 0 Hz and finite, got {self.cutoff!r}")
        if self.cutoff >= self.ft_rate / 2.0:
            raise FtConfigError(
                f"cutoff {self.cutoff} Hz must be below the Nyquist rate {self.ft_rate / 2} Hz"
            )

    @property
    def tare_samples(self) -> int:
        """Samples in the tare window (at least 2)."""
        return max(2, round(self.tare_window * self.ft_rate))

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> FtConfig:
        """From flat parameters ``ft.*``, ``can.ft_rate`` (``config/hardware.yaml``) and
        the node's own (``cutoff``, ``stale_timeout``, ``tare_*``; defaults when absent).

        Raises:
            FtConfigError: a value is missing or invalid.
        """
        try:
            calibration = FtCalibration.from_params(params)
            own = {
                name: float(params[name])
                for name in (
                    "cutoff",
                    "stale_timeout",
                    "tare_window",
                    "tare_max_std_force",
                    "tare_max_std_torque",
                )
                if name in params
            }
            return cls(calibration, ft_rate=float(params.get("can.ft_rate", 500.0)), **own)
        except CalibrationError as err:
            raise FtConfigError(str(err)) from err
        except (TypeError, ValueError) as err:
            if isinstance(err, FtConfigError):
                raise
            raise FtConfigError(f"bad F/T parameter: {err}") from err


@dataclass(frozen=True, slots=True)
class WrenchSample:
    """One calibrated, tared (and filtered) F/T sample.

    Attributes:
        wrench: (Fx, Fy, Fz [N], Tx, Ty, Tz [N*m]) in the sensor frame.
        seq: the sample's sequence number, 0..63.
        saturated: this sample is saturated.
        stamp: [s] monotonic receive time of its second frame.
    """

    wrench: Six
    seq: int
    saturated: bool
    stamp: float


@dataclass(frozen=True, slots=True)
class FtResult:
    """Outcome of a tare or a reset.

    Attributes:
        ok: it happened.
        message: what was done, or why not.
    """

    ok: bool
    message: str


@dataclass(frozen=True, slots=True)
class FtSnapshot:
    """Counters and state of the reader (for ``/diagnostics``).

    Attributes:
        faults: latched faults.
        fault_reason: the first latched fault's cause ("" when none).
        stale: no complete sample within ``stale_timeout`` (or none yet).
        sample_age: [s] since the last complete sample (inf before the first).
        samples: complete samples.
        published: samples handed out for publishing.
        frames_received: frames handed to the core (any identifier).
        crc_errors: frames with a bad CRC.
        malformed: frames with a bad length or field.
        counter_errors: frames dropped for a repeated sequence number.
        unpaired: frames dropped for lack of their partner.
        seq_gaps: forward jumps of the paired sequence number.
        lost_samples: samples missing across those jumps.
        unknown_ids: frames with an identifier outside the protocol.
        stale_events: times the stream went stale.
        saturated_samples: saturated samples seen.
        tare_offset: (N, N*m) current tare offset.
        tare_window_fill: samples now in the tare window (a tare needs ``tare_samples``).
        last_wrench: the last published wrench, NaN before one.
    """

    faults: FtFault
    fault_reason: str
    stale: bool
    sample_age: float
    samples: int
    published: int
    frames_received: int
    crc_errors: int
    malformed: int
    counter_errors: int
    unpaired: int
    seq_gaps: int
    lost_samples: int
    unknown_ids: int
    stale_events: int
    saturated_samples: int
    tare_offset: Six
    tare_window_fill: int
    last_wrench: Six


def _six(values: FloatArray) -> Six:
    return (
        float(values[0]),
        float(values[1]),
        float(values[2]),
        float(values[3]),
        float(values[4]),
        float(values[5]),
    )


class FtCore:
    """F/T frame pairing, calibration, tare, filtering and fault bookkeeping.

    Not thread-safe: the node serialises calls with one lock.

    Args:
        config: the reader configuration.
    """

    def __init__(self, config: FtConfig) -> None:
        self.config = config
        self._tracker = CounterTracker()
        self._pending: FtForce | None = None
        self._last_seq: int | None = None
        self._last_time: float | None = None
        self._stale = True
        self._window: deque[FloatArray] = deque(maxlen=config.tare_samples)
        self._window_bad: deque[bool] = deque(maxlen=config.tare_samples)
        self._offset = np.zeros(6)
        self._filtered: FloatArray | None = None
        self._faults = FtFault.NONE
        self._fault_reason = ""
        self._current_status = FtStatus.NONE
        self._current_saturated = False
        self._last_wrench: Six = (math.nan,) * 6
        self._count = {
            "samples": 0,
            "published": 0,
            "frames": 0,
            "crc": 0,
            "malformed": 0,
            "unpaired": 0,
            "gaps": 0,
            "lost": 0,
            "unknown": 0,
            "stale_events": 0,
            "saturated": 0,
        }

    def reconfigure(self, config: FtConfig) -> None:
        """Take new parameters; the tare offset, the latched faults and the counters
        stay (the tare window keeps its newest samples)."""
        if config.tare_samples != self.config.tare_samples:
            self._window = deque(self._window, maxlen=config.tare_samples)
            self._window_bad = deque(self._window_bad, maxlen=config.tare_samples)
        if config.cutoff != self.config.cutoff:
            self._filtered = None
        self.config = config

    @property
    def faults(self) -> FtFault:
        """Latched faults."""
        return self._faults

    @property
    def stale(self) -> bool:
        """Whether the stream is stale (or never started)."""
        return self._stale

    # ---------------------------------------------------------------- frames
    def on_frame(self, can_id: int, data: bytes | bytearray | memoryview, now: float) -> WrenchSample | None:
        """Process one received frame.

        Args:
            can_id: the 11-bit identifier.
            data: the payload, CRC included.
            now: [s] monotonic receive time.

        Returns:
            The sample to publish when this frame completed one, else ``None``.
        """
        count = self._count
        count["frames"] += 1
        if can_id not in (FT_FORCE_ID, FT_TORQUE_ID):
            if can_id not in PROTOCOL_IDS:
                count["unknown"] += 1
            return None
        try:
            frame = decode(can_id, data)
        except CanFrameError as err:
            count["crc" if isinstance(err, CrcError) else "malformed"] += 1
            return None
        if not self._tracker.check(can_id, frame.seq).accepted:  # type: ignore[union-attr]
            return None
        if isinstance(frame, FtForce):
            if self._pending is not None:
                count["unpaired"] += 1
            self._pending = frame
            return None
        assert isinstance(frame, FtTorque)
        force = self._pending
        self._pending = None
        if force is None or force.seq != frame.seq:
            count["unpaired"] += 1 if force is None else 2
            return None
        return self._on_sample(force, frame, now)

    def _on_sample(self, force: FtForce, torque: FtTorque, now: float) -> WrenchSample | None:
        count = self._count
        count["samples"] += 1
        seq = force.seq
        step = 1
        if self._last_seq is not None and not self._stale:
            step = (seq - self._last_seq) % _SEQ_MODULUS
            if step > 1:
                count["gaps"] += 1
                count["lost"] += step - 1
        self._last_seq = seq
        restarted = self._stale
        self._stale = False
        self._last_time = now
        counts = (*force.counts, *torque.counts)
        status = force.status | torque.status
        bits = int(status)
        raw = self.config.calibration.to_wrench(counts)
        at_rail = FT_COUNTS_MIN in counts or FT_COUNTS_MAX in counts
        beyond = self.config.calibration.beyond_rated(raw)
        saturated = bool(bits & _SATURATED_BIT) or at_rail or beyond
        self._current_status = status
        self._current_saturated = saturated
        if saturated:
            count["saturated"] += 1
            why = (
                "status bit"
                if bits & _SATURATED_BIT
                else ("gauge at its rail" if at_rail else "beyond rated")
            )
            self._latch(FtFault.SATURATED, f"saturated ({why}) at seq {seq}")
        faulty = bool(bits & _FAULT_BIT)
        if faulty:
            self._latch(FtFault.SENSOR_FAULT, f"sensor fault bit at seq {seq}")
        self._window.append(raw)
        self._window_bad.append(saturated or faulty)
        if faulty:
            return None
        wrench = raw - self._offset
        cutoff = self.config.cutoff
        if cutoff > 0.0 and self._filtered is not None and not restarted:
            alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff * step / self.config.ft_rate)
            self._filtered = self._filtered + alpha * (wrench - self._filtered)
        else:
            self._filtered = wrench
        out = _six(self._filtered)
        self._last_wrench = out
        count["published"] += 1
        return WrenchSample(out, seq, saturated, now)

    def _latch(self, fault: FtFault, reason: str) -> None:
        if not self._faults:
            self._fault_reason = reason
        self._faults |= fault

    # ----------------------------------------------------------------- ticks
    def on_tick(self, now: float) -> bool:
        """Time-based check: go stale after ``stale_timeout`` without a sample.

        Returns:
            True when the stream just went stale.
        """
        if self._stale or self._last_time is None:
            return False
        if now - self._last_time > self.config.stale_timeout:
            self._stale = True
            self._count["stale_events"] += 1
            self._window.clear()
            self._window_bad.clear()
            self._pending = None
            return True
        return False

    # -------------------------------------------------------------- services
    def tare(self) -> FtResult:
        """Take the mean of the last ``tare_window`` as the new offset, if steady.

        Returns:
            Success and the offset, or the reason of the rejection.
        """
        needed = self.config.tare_samples
        if self._stale:
            return FtResult(False, "rejected: no data (stale)")
        if len(self._window) < needed:
            return FtResult(False, f"rejected: {len(self._window)} of {needed} samples in the window")
        if any(self._window_bad):
            return FtResult(False, "rejected: the window holds saturated or faulted samples")
        window = np.array(self._window)
        std = window.std(axis=0)
        limits = np.array([self.config.tare_max_std_force] * 3 + [self.config.tare_max_std_torque] * 3)
        axes = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
        units = ("N", "N", "N", "N*m", "N*m", "N*m")
        unsteady = [
            f"{axes[i]} std {std[i]:.4g} {units[i]} > {limits[i]:.4g}" for i in range(6) if std[i] > limits[i]
        ]
        if unsteady:
            return FtResult(False, "rejected: signal not steady: " + ", ".join(unsteady))
        self._offset = window.mean(axis=0)
        self._filtered = None
        offset = ", ".join(f"{axes[i]}={self._offset[i]:.4g}" for i in range(6))
        return FtResult(True, f"tared over {needed} samples: offset {offset}")

    def reset(self) -> FtResult:
        """Clear the latched faults, unless the last sample still shows them."""
        if self._current_saturated or self._current_status & FtStatus.FAULT:
            return FtResult(False, "cannot reset: the sensor is still saturated or faulted")
        previous = self._fault_reason or "none"
        self._faults = FtFault.NONE
        self._fault_reason = ""
        return FtResult(True, f"faults cleared (was: {previous})")

    # ------------------------------------------------------------- reporting
    def snapshot(self, now: float) -> FtSnapshot:
        """Counters and state now."""
        count = self._count
        repeated = self._tracker.stats(FT_FORCE_ID).repeated + self._tracker.stats(FT_TORQUE_ID).repeated
        return FtSnapshot(
            faults=self._faults,
            fault_reason=self._fault_reason,
            stale=self._stale,
            sample_age=math.inf if self._last_time is None else now - self._last_time,
            samples=count["samples"],
            published=count["published"],
            frames_received=count["frames"],
            crc_errors=count["crc"],
            malformed=count["malformed"],
            counter_errors=repeated,
            unpaired=count["unpaired"],
            seq_gaps=count["gaps"],
            lost_samples=count["lost"],
            unknown_ids=count["unknown"],
            stale_events=count["stale_events"],
            saturated_samples=count["saturated"],
            tare_offset=_six(self._offset),
            tare_window_fill=len(self._window),
            last_wrench=self._last_wrench,
        )
