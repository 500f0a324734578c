"""Read a bag's messages as decoded objects and time series (pure: rosbags only).

Types are decoded with rosbags' ROS 2 Jazzy type store; a type the store lacks is
registered from the definition stored in the bag. Times are the recorded receive
times, in s since the bag's first message.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from rosbags.rosbag2 import Reader

from finger_sim.bags.msgtypes import BagTypeError, TypeResolver
from finger_sim.errors import BagError

FloatArray = NDArray[np.float64]
NS = 1e9


class Decoded(NamedTuple):
    """One decoded message: topic, receive time (ns since the epoch), the message object."""

    topic: str
    t_ns: int
    msg: Any


def open_reader(path: Path) -> Any:
    """An open rosbags :class:`Reader` on the bag folder.

    Raises:
        BagError: missing ``metadata.yaml`` (run ``finger-bag reindex``) or unreadable bag.
    """
    path = Path(path)
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise BagError(
            f"{path} has no metadata.yaml: the recorder did not close it; "
            f"run 'finger-bag reindex {path}' first"
        )
    try:
        reader = Reader(path)
        reader.open()
    except Exception as err:  # rosbags raises its own error types
        raise BagError(f"cannot open bag {path}: {err}") from err
    return reader


def iter_decoded(
    path: Path, topics: Sequence[str] | None = None, resolver: TypeResolver | None = None
) -> Iterator[Decoded]:
    """Decoded messages of ``topics`` (all if None) in receive-time order.

    Raises:
        BagError: the bag cannot be read, or a message does not decode.
    """
    resolver = resolver or TypeResolver()
    reader = open_reader(path)
    try:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn in conns:
            if conn.msgtype not in resolver.typestore.fielddefs:
                try:
                    resolver.register_definition(conn.msgtype, conn.msgdef.data)
                except BagTypeError as err:
                    raise BagError(f"{conn.topic}: {err}") from err
        if not conns:
            return
        for conn, t, data in reader.messages(connections=conns):
            try:
                msg = resolver.deserialize(data, conn.msgtype)
            except Exception as err:  # rosbags raises several error types here
                raise BagError(f"{conn.topic} at {t} ns does not decode as {conn.msgtype}: {err}") from err
            yield Decoded(conn.topic, int(t), msg)
    finally:
        reader.close()


class Series(NamedTuple):
    """A sampled signal: times ``t`` [s since the bag start], values ``v`` (n x m), a label
    per column and its unit (``""`` where unknown)."""

    t: FloatArray
    v: FloatArray
    labels: tuple[str, ...]
    units: tuple[str, ...] = ()

    def unit(self, i: int) -> str:
        """The unit of column ``i`` (``""`` if unknown)."""
        return self.units[i] if i < len(self.units) else ""

    @property
    def empty(self) -> bool:
        """True without samples."""
        return self.t.size == 0


def _empty(m: int, labels: tuple[str, ...]) -> Series:
    return Series(np.zeros(0), np.zeros((0, m)), labels)


_UNIT = re.compile(r"^(?P<name>.*?)\s*\[(?P<unit>[^\]]*)\]\s*$")


def _split_unit(text: str) -> tuple[str, str]:
    """``'name [unit]'`` as (name, unit); (text, '') without a bracketed unit."""
    match = _UNIT.match(text.strip())
    return (match.group("name"), match.group("unit")) if match else (text.strip(), "")


def layout_labels(labels: Sequence[str], n: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Column labels and units of an n-element ``MultiArrayLayout`` from its dimension labels.

    Accepts one label per element (``dim[i].label``), or one dimension whose label lists
    the n names separated by commas (how the controller node labels its arrays); a
    trailing ``[unit]`` on a name, or on the whole list, gives the unit.

    Returns:
        (labels, units), or ((), ()) if the layout does not name n columns.
    """
    if len(labels) == n and n > 1:
        pairs = [_split_unit(lbl) for lbl in labels]
    elif len(labels) >= 1:
        whole, common = _split_unit(labels[0])
        names = whole.split(",")
        if len(names) != n:
            return (), ()
        pairs = [(nm, unit or common) for nm, unit in (_split_unit(x) for x in names)]
    else:
        return (), ()
    if not all(name for name, _ in pairs):
        return (), ()
    return tuple(p[0] for p in pairs), tuple(p[1] for p in pairs)


def stiffness_unit(label: str) -> str:
    """The unit of a stiffness column by its name: ``K_*`` Cartesian [N/m], ``k_joint*``
    joint [N*m/rad]; ``""`` otherwise."""
    if label.startswith("k_joint"):
        return "N*m/rad"
    if label.startswith("K_"):
        return "N/m"
    return ""


class BagSeries(NamedTuple):
    """The signals the plots and the controller replay use.

    Attributes:
        force: measured contact force (x, y) [N], base frame, from ``/ft_sensor/wrench``.
        sim_force: simulator contact force (x, y) [N] from ``/sim/contact_wrench``.
        tip_force: the controller's tip force estimate (x, y) [N].
        tip: fingertip position (x, y) [m] from ``/compliance_controller/tip``.
        sim_tip: true fingertip position (x, y) [m] from ``/sim/tip``.
        torques: actuator torque commands [N*m], actuator order (joints 1, 3, 4, 5).
        stiffness: ``/compliance_controller/stiffness`` entries, labels and units from the
            message's layout (:func:`layout_labels`; Cartesian [N/m], joint [N*m/rad]).
    """

    force: Series
    sim_force: Series
    tip_force: Series
    tip: Series
    sim_tip: Series
    torques: Series
    stiffness: Series


SERIES_TOPICS = {
    "force": "/ft_sensor/wrench",
    "sim_force": "/sim/contact_wrench",
    "tip_force": "/compliance_controller/tip_force",
    "tip": "/compliance_controller/tip",
    "sim_tip": "/sim/tip",
    "torques": "/finger/effort_command",
    "stiffness": "/compliance_controller/stiffness",
}


Labels = tuple[tuple[str, ...], tuple[str, ...]]


def _row(kind: str, msg: Any) -> tuple[list[float], Labels]:
    if kind in {"force", "sim_force", "tip_force"}:
        return [float(msg.wrench.force.x), float(msg.wrench.force.y)], (("F_x", "F_y"), ("N", "N"))
    if kind in {"tip", "sim_tip"}:
        return [float(msg.point.x), float(msg.point.y)], (("x", "y"), ("m", "m"))
    data = [float(x) for x in msg.data]
    if kind == "torques":
        names = tuple(f"tau_{j}" for j in (1, 3, 4, 5))[: len(data)]
        return data, (names, ("N*m",) * len(names))
    dims = list(getattr(msg.layout, "dim", []) or [])
    labels, units = layout_labels([str(d.label) for d in dims], len(data))
    if not labels:
        labels = tuple(f"k[{i}]" for i in range(len(data)))
    units = units or ("",) * len(labels)
    units = tuple(u or stiffness_unit(lbl) for lbl, u in zip(labels, units, strict=True))
    return data, (labels, units)


def read_series(path: Path) -> BagSeries:
    """The :class:`BagSeries` of a bag (series of absent topics are empty).

    Raises:
        BagError: the bag cannot be read.
    """
    by_topic = {v: k for k, v in SERIES_TOPICS.items()}
    rows: dict[str, list[tuple[float, list[float]]]] = {k: [] for k in SERIES_TOPICS}
    labels: dict[str, Labels] = {}
    t0: int | None = None
    for item in iter_decoded(path, list(by_topic)):
        t0 = item.t_ns if t0 is None else t0
        kind = by_topic[item.topic]
        values, named = _row(kind, item.msg)
        if rows[kind] and len(values) != len(rows[kind][-1][1]):
            continue  # a malformed sample: keep the series rectangular
        rows[kind].append(((item.t_ns - t0) / NS, values))
        labels.setdefault(kind, named)
    out: dict[str, Series] = {}
    for kind, samples in rows.items():
        if not samples:
            out[kind] = _empty(2, ())
            continue
        t = np.array([s[0] for s in samples], dtype=float)
        v = np.array([s[1] for s in samples], dtype=float).reshape(len(samples), -1)
        columns, units = labels.get(kind, ((), ()))
        out[kind] = Series(t, v, columns, units)
    return BagSeries(**out)
