"""Re-run the pure controller core over a bag's recorded sensor data (pure).

The regression check after a controller change: the recorded ``/joint_states``
(pot angles of joints 1, 3, 4, 5 picked by name; rates if present) and
``/ft_sensor/wrench`` (force x, y [N]) go through
:class:`finger_control.controller.ComplianceController` in receive-time order, one
``update`` per joint-state message with the latest wrench received before it and
``t`` the receive time [s since the first joint state]. Each recorded
``/finger/effort_command`` (received at ``t_c``) is compared with the torques the
core computed from the latest joint state received before ``t_c``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from finger_sim.bags.series import iter_decoded
from finger_sim.errors import BagError

JOINT_STATES = "/joint_states"
WRENCH = "/ft_sensor/wrench"
COMMAND = "/finger/effort_command"
ACTUATED_NAMES = ("joint1", "joint3", "joint4", "joint5")
NS = 1e9


class ComparisonResult(NamedTuple):
    """How the replayed torques compare with the recorded commands.

    Attributes:
        updates: controller updates run (joint-state messages).
        commands: recorded commands compared.
        rms: RMS difference per actuator [N*m] (joints 1, 3, 4, 5).
        max_abs: largest absolute difference per actuator [N*m].
        tolerance: the accepted largest difference [N*m].
    """

    updates: int
    commands: int
    rms: tuple[float, float, float, float]
    max_abs: tuple[float, float, float, float]
    tolerance: float

    @property
    def passed(self) -> bool:
        """Commands were compared and none differs by more than the tolerance."""
        return self.commands > 0 and max(self.max_abs) <= self.tolerance


def _pick(names: Sequence[str], values: Sequence[float]) -> list[float] | None:
    if len(values) != len(names) or not values:
        return None
    index = {n: i for i, n in enumerate(names)}
    if not all(n in index for n in ACTUATED_NAMES):
        return None
    return [float(values[index[n]]) for n in ACTUATED_NAMES]


def compare_controller(bag: Path, controller: Any, *, tolerance: float = 1e-3) -> ComparisonResult:
    """Run ``controller`` (an object with ``update(q, qd, wrench, t) -> 4 torques``) over ``bag``.

    Args:
        bag: the bag folder.
        controller: a fresh :class:`ComplianceController` (or anything with its ``update``).
        tolerance: accepted largest torque difference [N*m].

    Returns:
        The comparison.

    Raises:
        BagError: the bag lacks joint states or commands, or cannot be read.
    """
    wrench: list[float] | None = None
    latest: NDArray[np.float64] | None = None
    t0: int | None = None
    updates = 0
    diffs: list[NDArray[np.float64]] = []
    for item in iter_decoded(bag, [JOINT_STATES, WRENCH, COMMAND]):
        msg = item.msg
        if item.topic == WRENCH:
            wrench = [float(msg.wrench.force.x), float(msg.wrench.force.y)]
        elif item.topic == JOINT_STATES:
            q = _pick(list(msg.name), list(msg.position))
            if q is None:
                continue
            qd = _pick(list(msg.name), list(msg.velocity))
            t0 = item.t_ns if t0 is None else t0
            latest = np.asarray(controller.update(q, qd, wrench, (item.t_ns - t0) / NS), dtype=float)
            updates += 1
        elif latest is not None:
            recorded = np.asarray([float(x) for x in msg.data], dtype=float)
            if recorded.shape == latest.shape:
                diffs.append(latest - recorded)
    if not updates:
        raise BagError(f"{bag} has no {JOINT_STATES} with {', '.join(ACTUATED_NAMES)}")
    if not diffs:
        raise BagError(f"{bag} has no {COMMAND} after a joint state to compare with")
    d = np.vstack(diffs)
    rms = np.sqrt(np.mean(d**2, axis=0))
    mx = np.max(np.abs(d), axis=0)
    tol = tolerance
    r = [float(x) for x in rms]
    m = [float(x) for x in mx]
    return ComparisonResult(updates, len(diffs), (r[0], r[1], r[2], r[3]), (m[0], m[1], m[2], m[3]), tol)


def make_controller(params_files: Sequence[Path], node_name: str = "compliance_controller") -> Any:
    """A fresh :class:`finger_control.controller.ComplianceController` from params files
    (geometry from the ``/**`` section, settings from ``node_name``'s).

    Raises:
        BagError: the controller core is not installed or the files are invalid.
    """
    try:
        from finger_control.controller import ComplianceController
        from finger_control.controller_settings import ControllerSettings
        from finger_control.kinematics import FiveBarGeometry
        from finger_control.params_file import load_params
    except ImportError as err:
        raise BagError(f"the controller core is not available: {err}") from err
    try:
        params = load_params(list(params_files), node_name)
        geometry = FiveBarGeometry.from_params(params)
        settings = ControllerSettings.from_params(params)
    except (ValueError, KeyError) as err:
        raise BagError(f"cannot configure the controller from {list(map(str, params_files))}: {err}") from err
    return ComplianceController(geometry, settings)
