"""The compliance controller node's actuator-failure parameters (issue 14), checked without rclpy.

* ``actuators.disabled`` (integer array, live): actuators declared out, as indices 0..3
  in actuator order (joints 1, 3, 4, 5; the simulator's ``actuator=N``); at most one.
  Default ``[]``: all four in use.
* ``detector.enabled`` (bool, read-only, default false): run the failure detector
  (:mod:`finger_control.failure_detector`) in the control cycle.
* ``detector.window`` [cycles], ``detector.max_speed`` [m/s], ``detector.min_residual``
  [N], ``detector.speed_droop`` [N*m*s/rad] (read-only): its settings; its dead zone is the
  controller's ``deadband_compensation``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from finger_control.errors import ParameterConfigError
from finger_control.failure_detector import DetectorSettings, FailureDetectorError

DISABLED = "actuators.disabled"
#: (name, kind, default, description, lo, hi); kinds: int_list, bool, integer, double, double4.
FAILURE_PARAMETERS: tuple[tuple[str, str, Any, str, float | None, float | None], ...] = (
    (
        DISABLED,
        "int_list",
        [],
        "actuators declared out, indices 0..3 in actuator order (joints 1, 3, 4, 5), at most one: "
        "the controller runs on the three left (eq 34 on three)",
        0,
        3,
    ),
    ("detector.enabled", "bool", False, "run the actuator-failure detector in the control cycle", None, None),
    ("detector.window", "integer", 250, "quasi-static cycles the detector's force fit averages", 10, 100000),
    ("detector.max_speed", "double", 0.003, "tip speed below which a cycle is quasi-static [m/s]", 1e-5, 1.0),
    ("detector.min_residual", "double", 0.2, "least mean tip-force residual of a failure [N]", 1e-3, 100.0),
    (
        "detector.speed_droop",
        "double4",
        [0.05, 0.05, 0.05, 0.05],
        "the drives' torque-speed droop [N*m*s/rad] (config/sim.yaml actuator_model.speed_droop)",
        0.0,
        10.0,
    ),
)
FAILURE_NAMES = frozenset(p[0] for p in FAILURE_PARAMETERS)
#: Set only at start-up.
READ_ONLY = frozenset(FAILURE_NAMES - {DISABLED})


def check_disabled(value: Any) -> tuple[int, ...]:
    """``actuators.disabled`` as sorted indices.

    Raises:
        ParameterConfigError: not a list of distinct integers 0..3 with at most one.
    """
    try:
        items = list(value)
    except TypeError as err:
        raise ParameterConfigError(f"{DISABLED} must be a list of actuator indices, got {value!r}") from err
    if any(isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 3 for v in items):
        raise ParameterConfigError(
            f"{DISABLED} elements must be actuator indices 0..3 (joints 1, 3, 4, 5), got {items}"
        )
    if len(set(items)) != len(items):
        raise ParameterConfigError(f"{DISABLED} must not repeat an actuator, got {items}")
    if len(items) > 1:
        raise ParameterConfigError(
            f"{DISABLED} allows at most one actuator out (two leave no redundancy for 2 DOF), got {items}"
        )
    return tuple(sorted(items))


def check_value(name: str, value: Any) -> str | None:
    """The reason ``value`` is not acceptable for the failure parameter ``name``, or None."""
    spec = next((p for p in FAILURE_PARAMETERS if p[0] == name), None)
    if spec is None:
        return None
    _, kind, _, _, lo, hi = spec
    if kind == "int_list":
        try:
            check_disabled(value)
        except ParameterConfigError as err:
            return str(err)
        return None
    if kind == "bool":
        return None if isinstance(value, bool) else f"{name} must be true or false, got {value!r}"
    if kind == "double4":
        items = list(value) if isinstance(value, (list, tuple)) else []
        if len(items) != 4 or not all(
            isinstance(v, (int, float))
            and math.isfinite(v)
            and lo is not None
            and hi is not None
            and lo <= v <= hi
            for v in items
        ):
            return f"{name} must be four numbers in [{lo:g}, {hi:g}], got {value!r}"
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"{name} must be a number, got {value!r}"
    if kind == "integer" and not isinstance(value, int):
        return f"{name} must be an integer, got {value!r}"
    if not math.isfinite(value) or (lo is not None and value < lo) or (hi is not None and value > hi):
        return f"{name} must be in [{lo:g}, {hi:g}], got {value!r}"
    return None


@dataclass(frozen=True)
class FailureConfig:
    """The failure parameters as the node uses them.

    Attributes:
        disabled: actuators declared out (indices).
        detector: the detector's settings, or None when it is off.
    """

    disabled: tuple[int, ...]
    detector: DetectorSettings | None

    @classmethod
    def from_params(
        cls, values: Mapping[str, Any], dead_band: tuple[float, float, float, float]
    ) -> FailureConfig:
        """From the parameter values (missing names take their defaults).

        Args:
            values: name -> value.
            dead_band: the drives' dead zone [N*m] (the controller's ``deadband_compensation``).

        Raises:
            ParameterConfigError: a value is out of range.
        """
        merged = {p[0]: p[2] for p in FAILURE_PARAMETERS}
        merged.update({k: v for k, v in values.items() if k in FAILURE_NAMES})
        for name, value in merged.items():
            reason = check_value(name, value)
            if reason:
                raise ParameterConfigError(reason)
        detector = None
        if merged["detector.enabled"]:
            droop = [float(v) for v in merged["detector.speed_droop"]]
            try:
                detector = DetectorSettings(
                    window=int(merged["detector.window"]),
                    max_speed=float(merged["detector.max_speed"]),
                    min_residual=float(merged["detector.min_residual"]),
                    dead_band=dead_band,
                    speed_droop=(droop[0], droop[1], droop[2], droop[3]),
                )
            except FailureDetectorError as err:
                raise ParameterConfigError(str(err)) from err
        return cls(check_disabled(merged[DISABLED]), detector)
