"""What the compliance controller records so that a run can be replayed exactly (pure).

The node publishes two topics for it (``finger_control.cycle_record_publisher``):

``~/cycle_input`` (std_msgs/Float64MultiArray, reliable, transient-local keep-last
:data:`CYCLE_HISTORY`: a recorder joining up to that many updates late can still get the
run from its first update; on a heavily loaded machine the DDS late-join and recorder
stalls can still lose records, and the replay then refuses the bag naming the gap),
one message per
law update, published after the command (:data:`CYCLE_LABELS`, in this order):

* ``update``: the update's number, 1 for the node's first (no gaps: a gap in a bag
  means records were lost);
* ``resets``: how many resets (stop commanding, drives off) came before it;
* ``t``: the law's time passed to ``ComplianceController.update`` [s] (in the
  one-process stack the cycles since the drives came on times the period; with
  separate processes the ``/joint_states`` stamp);
* ``q1 q3 q4 q5``: pot angles of joints 1, 3, 4, 5 [rad];
* ``qd1 qd3 qd4 qd5``: their rates [rad/s] (0 when not given: see ``flags``);
* ``fx fy``: the F/T force the law got [N] (0 when none: see ``flags``);
* ``flags``: :data:`FLAG_VELOCITIES` (rates given, else ``None``), :data:`FLAG_WRENCH`
  (a wrench given, else ``None``), :data:`FLAG_COMMANDED` (the torques went out as the
  command; not set when the update faulted);
* ``tau1 tau3 tau4 tau5``: the torques the update returned [N*m].

``~/settings`` (std_msgs/String, reliable, transient-local keep-last
:data:`SETTINGS_DEPTH`): a YAML document (:func:`settings_document`) with the full
settings: once for the settings the controller was built with (``change: 0``) and
once per accepted parameter change, with the law time it was applied at and the
number of updates and resets before it. Between updates ``n`` and ``n + 1`` the
events happen in this order: the resets up to each change's ``after_resets``, that
change, the remaining resets up to the next record's ``resets``.
"""

from __future__ import annotations

from collections.abc import Mapping
from enum import Enum
from typing import Any, NamedTuple

import yaml

#: Entries of one ``~/cycle_input`` record, in order.
CYCLE_LABELS = (
    "update",
    "resets",
    "t",
    "q1",
    "q3",
    "q4",
    "q5",
    "qd1",
    "qd3",
    "qd4",
    "qd5",
    "fx",
    "fy",
    "flags",
    "tau1",
    "tau3",
    "tau4",
    "tau5",
)
RECORD_SIZE = len(CYCLE_LABELS)
I_UPDATE, I_RESETS, I_T, I_Q, I_QD, I_FX, I_FY, I_FLAGS, I_TAU = 0, 1, 2, 3, 7, 11, 12, 13, 14
FLAG_VELOCITIES = 1
FLAG_WRENCH = 2
FLAG_COMMANDED = 4
#: Keep-last depth of the transient-local ``~/cycle_input`` [records] (10 s at 1 kHz).
CYCLE_HISTORY = 10000
#: Keep-last depth of the transient-local ``~/settings``: a recorder that joins late
#: still gets the last this many documents (the first one included in any usual run).
SETTINGS_DEPTH = 100
FORMAT = "finger_control.cycle_record/1"


class CycleInput(NamedTuple):
    """One decoded ``~/cycle_input`` record (see the module docstring for units)."""

    update: int
    resets: int
    t: float
    positions: tuple[float, float, float, float]
    velocities: tuple[float, float, float, float] | None
    wrench: tuple[float, float] | None
    commanded: bool
    torques: tuple[float, float, float, float]


class SettingsChange(NamedTuple):
    """One decoded ``~/settings`` document.

    Attributes:
        change: 0 for the settings the controller was built with, n for the n-th change.
        after_updates: updates done before it was applied.
        after_resets: resets done before it was applied.
        t: law time passed to ``apply_settings`` [s] (``None`` for change 0).
        geometry: the ``geometry.*`` parameters the controller was built with.
        settings: the ``ControllerSettings.to_params()`` values.
    """

    change: int
    after_updates: int
    after_resets: int
    t: float | None
    geometry: dict[str, Any]
    settings: dict[str, Any]


class CycleRecordError(ValueError):
    """A record or settings document does not follow this module's format."""


def decode_cycle(data: Any) -> CycleInput:
    """A ``~/cycle_input`` message's ``data`` as a :class:`CycleInput`.

    Raises:
        CycleRecordError: the record has the wrong length.
    """
    d = [float(x) for x in data]
    if len(d) != RECORD_SIZE:
        raise CycleRecordError(f"a cycle record has {RECORD_SIZE} entries, got {len(d)}")
    flags = int(d[I_FLAGS])
    q, v, tau = d[I_Q : I_Q + 4], d[I_QD : I_QD + 4], d[I_TAU : I_TAU + 4]
    return CycleInput(
        int(d[I_UPDATE]),
        int(d[I_RESETS]),
        d[I_T],
        (q[0], q[1], q[2], q[3]),
        (v[0], v[1], v[2], v[3]) if flags & FLAG_VELOCITIES else None,
        (d[I_FX], d[I_FY]) if flags & FLAG_WRENCH else None,
        bool(flags & FLAG_COMMANDED),
        (tau[0], tau[1], tau[2], tau[3]),
    )


def _plain(value: Any) -> Any:
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return float(value)
    return value


def settings_document(
    change: int,
    after_updates: int,
    after_resets: int,
    t: float | None,
    *,
    geometry: Mapping[str, Any],
    settings: Mapping[str, Any],
) -> str:
    """The ``~/settings`` YAML text (floats written exactly: ``repr`` round-trips)."""
    doc = {
        "format": FORMAT,
        "change": int(change),
        "after_updates": int(after_updates),
        "after_resets": int(after_resets),
        "t": None if t is None else float(t),
        "geometry": _plain(geometry),
        "settings": _plain(settings),
    }
    return str(yaml.safe_dump(doc, sort_keys=True))


def parse_settings_document(text: str) -> SettingsChange:
    """A ``~/settings`` document as a :class:`SettingsChange`.

    Raises:
        CycleRecordError: not YAML, or not this format.
    """
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise CycleRecordError(f"a settings document is not YAML: {err}") from err
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CycleRecordError(f"a settings document must have format {FORMAT!r}")
    try:
        t = doc["t"]
        return SettingsChange(
            int(doc["change"]),
            int(doc["after_updates"]),
            int(doc["after_resets"]),
            None if t is None else float(t),
            dict(doc["geometry"]),
            dict(doc["settings"]),
        )
    except (KeyError, TypeError, ValueError) as err:
        raise CycleRecordError(f"a settings document lacks or mangles a field: {err}") from err
