"""The controller node's replay record: ``~/cycle_input`` and ``~/settings``
(format: :mod:`finger_control.cycle_record`).

Per update the cost is a few stores into one reused ``array('d')`` (no allocation, no
string formatting); the record goes out serialized (:mod:`finger_control.cdr_wire`) in
:meth:`CycleRecordPublisher.publish`, which the node calls after the command. A
settings document is formatted only on a parameter change.

Threads: :meth:`on_update`, :meth:`on_reset` and :meth:`mark_change` run with the
node's controller lock held (the law may run in the driver's receive thread while
parameters change in the executor's), so the counters order the events exactly.
"""

from __future__ import annotations

from array import array
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, String

from finger_control.cdr_wire import Float64ArrayWire
from finger_control.controller_settings import ControllerSettings
from finger_control.cycle_record import (
    CYCLE_HISTORY,
    CYCLE_LABELS,
    FLAG_COMMANDED,
    FLAG_VELOCITIES,
    FLAG_WRENCH,
    RECORD_SIZE,
    SETTINGS_DEPTH,
    settings_document,
)

CYCLE_TOPIC = "~/cycle_input"
SETTINGS_TOPIC = "~/settings"


class ChangeMark(NamedTuple):
    """Where in the event order a settings change was applied (see :mod:`cycle_record`)."""

    change: int
    after_updates: int
    after_resets: int
    t: float


class CycleRecordPublisher:
    """Publishes the node's replay record.

    Args:
        node: the controller node.
        geometry: the ``geometry.*`` parameters the controller was built with.
        settings: the settings it was built with (published at once as change 0).
    """

    def __init__(self, node: Node, geometry: Mapping[str, Any], settings: ControllerSettings) -> None:
        # Transient-local: a recorder that subscribes after the first updates (discovery
        # takes a few hundred ms; in lock step the law starts as soon as the drives are on)
        # still gets the run from update 1, up to CYCLE_HISTORY records late.
        history = QoSProfile(
            depth=CYCLE_HISTORY,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        latched = QoSProfile(
            depth=SETTINGS_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self._cycle_pub = node.create_publisher(Float64MultiArray, CYCLE_TOPIC, history)
        self._settings_pub = node.create_publisher(String, SETTINGS_TOPIC, latched)
        self._geometry = {k: v for k, v in geometry.items() if k.startswith("geometry.")}
        # Published serialized (cdr_wire): the record's layout never changes, and a message
        # object would cost a conversion into C every cycle.
        self._wire = Float64ArrayWire(RECORD_SIZE, ",".join(CYCLE_LABELS))
        self._buf = array("d", [0.0] * RECORD_SIZE)  # this cycle's record, filled in place
        self._updates = 0
        self._resets = 0
        self._changes = 0
        self._unpublished = False
        self.publish_settings(ChangeMark(0, 0, 0, float("nan")), settings)

    def on_update(
        self,
        t: float,
        positions: Sequence[float],
        velocities: Sequence[float] | None,
        wrench: tuple[float, float] | None,
        torques: Sequence[float] | NDArray[np.float64],
        *,
        commanded: bool,
    ) -> None:
        """Fill the record of the update just run (lock held). A record still
        unpublished (an update whose command never went out) is published first."""
        if self._unpublished:
            self._cycle_pub.publish(self._wire.encode(self._buf))
        self._updates += 1
        b = self._buf
        b[0] = self._updates
        b[1] = self._resets
        b[2] = t
        b[3], b[4], b[5], b[6] = positions[0], positions[1], positions[2], positions[3]
        flags = FLAG_COMMANDED if commanded else 0
        if velocities is not None:
            b[7], b[8], b[9], b[10] = velocities[0], velocities[1], velocities[2], velocities[3]
            flags |= FLAG_VELOCITIES
        else:
            b[7] = b[8] = b[9] = b[10] = 0.0
        if wrench is not None:
            b[11], b[12] = wrench[0], wrench[1]
            flags |= FLAG_WRENCH
        else:
            b[11] = b[12] = 0.0
        b[13] = flags
        b[14], b[15], b[16], b[17] = torques[0], torques[1], torques[2], torques[3]
        self._unpublished = True

    def on_reset(self) -> None:
        """The controller was reset (lock held)."""
        self._resets += 1

    def mark_change(self, t: float) -> ChangeMark:
        """A settings change was applied at law time ``t`` [s] (lock held)."""
        self._changes += 1
        return ChangeMark(self._changes, self._updates, self._resets, t)

    def publish_settings(self, mark: ChangeMark, settings: ControllerSettings) -> None:
        """Publish the settings document of ``mark`` (lock not needed)."""
        t = None if mark.change == 0 else mark.t
        text = settings_document(
            mark.change,
            mark.after_updates,
            mark.after_resets,
            t,
            geometry=self._geometry,
            settings=settings.to_params(),
        )
        self._settings_pub.publish(String(data=text))

    def publish(self) -> None:
        """Publish the last update's record (after its command went out)."""
        if self._unpublished:
            self._unpublished = False
            self._cycle_pub.publish(self._wire.encode(self._buf))
