"""Re-run the pure controller core over a bag's recorded sensor data (pure).

Exact replay (:func:`replay_recorded`, bags with ``/compliance_controller/cycle_input``):
the controller is rebuilt from the first recorded ``/compliance_controller/settings``
document (geometry and settings), and the recorded events run in the order the node
ran them: each update with the inputs it got (the law time, positions, velocities,
wrench: :mod:`finger_control.cycle_record`), the resets and the settings changes at
their law times in between. Every recorded torque is compared with the replayed one
(a run reproduces within 1e-6 N*m; with the same core, bit for bit).

Approximate replay (:func:`compare_controller`, older bags without the record): the recorded ``/joint_states``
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
CYCLE_INPUT = "/compliance_controller/cycle_input"
SETTINGS = "/compliance_controller/settings"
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


def has_cycle_record(bag: Path, cycle_topic: str = CYCLE_INPUT) -> bool:
    """The bag holds the controller's replay record (``cycle_topic``).

    Raises:
        BagError: the bag cannot be opened.
    """
    from finger_sim.bags.series import open_reader

    reader = open_reader(bag)
    try:
        return any(c.topic == cycle_topic and int(c.msgcount) > 0 for c in reader.connections)
    finally:
        reader.close()


def _settings_changes(bag: Path, settings_topic: str) -> list[Any]:
    from finger_control.cycle_record import CycleRecordError, parse_settings_document

    changes: dict[int, Any] = {}
    for item in iter_decoded(bag, [settings_topic]):
        try:
            change = parse_settings_document(str(item.msg.data))
        except CycleRecordError as err:
            raise BagError(f"{settings_topic} at {item.t_ns} ns: {err}") from err
        changes.setdefault(change.change, change)  # a latched document may come twice
    ordered = [changes[k] for k in sorted(changes)]
    if not ordered or ordered[0].change != 0:
        raise BagError(f"{bag} lacks the controller's initial settings (change 0 on {settings_topic})")
    missing = sorted(set(range(ordered[-1].change + 1)) - set(changes))
    if missing:
        raise BagError(f"{bag} lacks settings change(s) {missing} on {settings_topic}")
    return ordered


def replay_recorded(
    bag: Path,
    *,
    tolerance: float = 1e-6,
    cycle_topic: str = CYCLE_INPUT,
    settings_topic: str = SETTINGS,
) -> ComparisonResult:
    """Replay the controller's recorded updates exactly (see the module docstring).

    Args:
        bag: the bag folder.
        tolerance: accepted largest torque difference [N*m].
        cycle_topic: the record topic.
        settings_topic: the settings topic.

    Returns:
        The comparison of every recorded update's torques (``updates`` = ``commands`` =
        records replayed).

    Raises:
        BagError: the record is incomplete (a lost update or settings change: the
            controller's history cannot be rebuilt), malformed, or the core is missing.
    """
    try:
        from finger_control.controller import ComplianceController
        from finger_control.controller_settings import ControllerSettings
        from finger_control.cycle_record import CycleRecordError, decode_cycle
        from finger_control.kinematics import FiveBarGeometry
    except ImportError as err:
        raise BagError(f"the controller core is not available: {err}") from err
    changes = _settings_changes(bag, settings_topic)
    try:
        first = changes[0]
        controller = ComplianceController(
            FiveBarGeometry.from_params(first.geometry), ControllerSettings.from_params(first.settings)
        )
        later = [(c, ControllerSettings.from_params(c.settings)) for c in changes[1:]]
    except (ValueError, KeyError, TypeError) as err:
        raise BagError(f"{settings_topic}: the recorded settings do not build a controller: {err}") from err
    pending = iter(later)
    change = next(pending, None)
    done_updates = done_resets = 0
    diffs: list[NDArray[np.float64]] = []
    for item in iter_decoded(bag, [cycle_topic]):
        try:
            rec = decode_cycle(item.msg.data)
        except CycleRecordError as err:
            raise BagError(f"{cycle_topic} at {item.t_ns} ns: {err}") from err
        if rec.update != done_updates + 1:
            raise BagError(
                f"{cycle_topic}: update {rec.update} follows update {done_updates}: "
                "records are missing, the controller's history cannot be rebuilt"
            )
        while change is not None and change[0].after_updates == done_updates:
            c, settings = change
            while done_resets < c.after_resets:
                controller.reset()
                done_resets += 1
            controller.apply_settings(settings, float(c.t))
            change = next(pending, None)
        while done_resets < rec.resets:
            controller.reset()
            done_resets += 1
        tau = controller.update(rec.positions, rec.velocities, rec.wrench, rec.t)
        done_updates += 1
        diffs.append(np.asarray(tau, dtype=float) - np.asarray(rec.torques, dtype=float))
    if not diffs:
        raise BagError(f"{bag} has no {cycle_topic} records")
    d = np.vstack(diffs)
    rms = [float(x) for x in np.sqrt(np.mean(d**2, axis=0))]
    mx = [float(x) for x in np.max(np.abs(d), axis=0)]
    return ComparisonResult(
        done_updates, len(diffs), (rms[0], rms[1], rms[2], rms[3]), (mx[0], mx[1], mx[2], mx[3]), tolerance
    )
