"""Read a bag's messages as decoded objects and time series (pure: rosbags only).

Types are decoded with rosbags' ROS 2 Jazzy type store; a type the store lacks is
registered from the definition stored in the bag. Times are the recorded receive
times, in s since the bag's first message.
"""

from __future__ import annotations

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
    """A sampled signal: times ``t`` [s since the bag start], values ``v`` (n x m)."""

    t: FloatArray
    v: FloatArray
    labels: tuple[str, ...]

    @property
    def empty(self) -> bool:
        """True without samples."""
        return self.t.size == 0


def _empty(m: int, labels: tuple[str, ...]) -> Series:
    return Series(np.zeros(0), np.zeros((0, m)), labels)


class BagSeries(NamedTuple):
    """The signals the plots and the controller replay use.

    Attributes:
        force: measured contact force (x, y) [N], base frame, from ``/ft_sensor/wrench``.
        sim_force: simulator contact force (x, y) [N] from ``/sim/contact_wrench``.
        tip_force: the controller's tip force estimate (x, y) [N].
        tip: fingertip position (x, y) [m] from ``/compliance_controller/tip``.
        sim_tip: true fingertip position (x, y) [m] from ``/sim/tip``.
        torques: actuator torque commands [N*m], actuator order (joints 1, 3, 4, 5).
        stiffness: ``/compliance_controller/stiffness`` entries (labels from the layout).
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


def _row(kind: str, msg: Any) -> tuple[list[float], tuple[str, ...]]:
    if kind in {"force", "sim_force", "tip_force"}:
        return [float(msg.wrench.force.x), float(msg.wrench.force.y)], ("F_x", "F_y")
    if kind in {"tip", "sim_tip"}:
        return [float(msg.point.x), float(msg.point.y)], ("x", "y")
    data = [float(x) for x in msg.data]
    if kind == "torques":
        return data, tuple(f"tau_{j}" for j in (1, 3, 4, 5))[: len(data)] or ()
    dims = list(getattr(msg.layout, "dim", []) or [])
    labels = tuple(str(d.label) for d in dims) if dims and len(dims) == len(data) else ()
    if not labels:
        labels = {3: ("K_xx", "K_xy", "K_yy"), 4: ("K_xx", "K_xy", "K_yx", "K_yy")}.get(
            len(data), tuple(f"k[{i}]" for i in range(len(data)))
        )
    return data, labels


def read_series(path: Path) -> BagSeries:
    """The :class:`BagSeries` of a bag (series of absent topics are empty).

    Raises:
        BagError: the bag cannot be read.
    """
    by_topic = {v: k for k, v in SERIES_TOPICS.items()}
    rows: dict[str, list[tuple[float, list[float]]]] = {k: [] for k in SERIES_TOPICS}
    labels: dict[str, tuple[str, ...]] = {}
    t0: int | None = None
    for item in iter_decoded(path, list(by_topic)):
        t0 = item.t_ns if t0 is None else t0
        kind = by_topic[item.topic]
        values, names = _row(kind, item.msg)
        if rows[kind] and len(values) != len(rows[kind][-1][1]):
            continue  # a malformed sample: keep the series rectangular
        rows[kind].append(((item.t_ns - t0) / NS, values))
        labels.setdefault(kind, names)
    out: dict[str, Series] = {}
    for kind, samples in rows.items():
        if not samples:
            out[kind] = _empty(2, ())
            continue
        t = np.array([s[0] for s in samples], dtype=float)
        v = np.array([s[1] for s in samples], dtype=float).reshape(len(samples), -1)
        out[kind] = Series(t, v, labels.get(kind, ()))
    return BagSeries(**out)
