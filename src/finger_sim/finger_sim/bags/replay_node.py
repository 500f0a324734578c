"""``ros2 run finger_sim replay`` (``finger-replay``): publish a bag's messages.

Node name ``replay``; parameters in ``config/recorder.yaml`` (section ``replay``):

* ``bag`` (string, required): the bag folder.
* ``rate`` (factor, > 0): playback speed; ``loop`` (bool): start again at the end.
* ``topics`` (string[]): topics to replay (empty: all); ``exclude`` (string[]).
* ``remap`` (string[]): ``/from:=/to`` pairs (recorded name to published name).
* ``start_offset`` [s]: skip this much of the bag's beginning.
* ``clock`` [Hz]: publish ``/clock`` (rosgraph_msgs/Clock, the playback bag time) at
  this rate of wall time, on a fixed grid checked between batches of the publishing
  tick (:func:`finger_sim.bags.replay.publish_due`); 0 = off.
* ``delay`` [s]: wait this long before the first message, so subscribers are matched
  (discovery takes a few hundred ms).
* ``start_paused`` (bool); ``tick_period`` [s]: publishing timer period;
  ``exit_at_end`` (bool): the executable exits after the last message.
* ``min_depth`` [messages]: smallest keep-last depth of the publishers.

Services ``~/pause``, ``~/resume`` (std_srvs/Trigger). Messages are published as
recorded (serialized bytes, header stamps untouched) with the recorded timing (receive
times), on publishers whose reliability and durability are the recorded publishers'
(:func:`finger_sim.bags.msgtypes.publisher_qos`), so a controller subscribed with the
sensor-data profile gets replayed ``/joint_states`` and ``/ft_sensor/wrench`` exactly
as live ones.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from finger_control.errors import FingerControlError
from finger_control.node_config import CheckedParameters, check_names
from finger_control.ros_spin import CONFIG_ERROR, config_error_line, shutdown, spin_until_shutdown, start_ros
from finger_sim.bags.msgtypes import publisher_qos
from finger_sim.bags.replay import (
    NS,
    BagSource,
    ClockSchedule,
    Due,
    ReplayCore,
    ReplayError,
    parse_remaps,
    publish_due,
    select_topics,
)
from finger_sim.bags.ros import message_class, profile_from_choice
from finger_sim.errors import BagError

NODE_NAME = "replay"
LINGER = 0.5  # [s] spun after the last message before exiting


def _float(desc: str, lo: float, hi: float) -> ParameterDescriptor:
    return ParameterDescriptor(
        description=desc,
        read_only=True,
        floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi)],
    )


class ReplayNode(CheckedParameters, Node):  # type: ignore[misc]  # rclpy is untyped
    """Publishes a bag through a :class:`ReplayCore` on a timer."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        text = ParameterDescriptor
        self.declare_parameter("bag", "", text(description="bag folder to replay", read_only=True))
        self.declare_parameter("rate", 1.0, _float("playback speed factor", 1e-3, 1e3))
        self.declare_parameter("loop", False, text(description="start again at the end", read_only=True))
        self.declare_parameter(
            "topics", [""], text(description="topics to replay (empty: all)", read_only=True)
        )
        self.declare_parameter("exclude", [""], text(description="topics not replayed", read_only=True))
        self.declare_parameter("remap", [""], text(description="'/from:=/to' topic renames", read_only=True))
        self.declare_parameter("start_offset", 0.0, _float("skip the bag's first seconds [s]", 0.0, 1e9))
        self.declare_parameter("clock", 0.0, _float("/clock rate [Hz], 0 = off", 0.0, 1e4))
        self.declare_parameter("start_paused", False, text(description="start paused", read_only=True))
        self.declare_parameter(
            "delay", 1.0, _float("wait before the first message (discovery) [s]", 0.0, 3600.0)
        )
        self.declare_parameter("tick_period", 0.001, _float("publishing timer period [s]", 1e-4, 1.0))
        self.declare_parameter(
            "exit_at_end", True, text(description="exit after the last message", read_only=True)
        )
        self.declare_parameter(
            "min_depth",
            10,
            ParameterDescriptor(
                description="smallest publisher keep-last depth [messages]",
                read_only=True,
                integer_range=[IntegerRange(from_value=1, to_value=100_000)],
            ),
        )

        check_names([self], bare=False)
        p = self.get_parameter
        bag = str(p("bag").value)
        if not bag:
            raise ReplayError("parameter 'bag' (the bag folder) is required")
        self.source = BagSource(Path(bag))
        remaps = parse_remaps(p("remap").value or [])
        names = select_topics(self.source.topics, p("topics").value or [], p("exclude").value or [])
        self._bag_publishers: dict[str, Any] = {}
        min_depth = int(p("min_depth").value)
        for name in names:
            topic = self.source.topics[name]
            qos = profile_from_choice(publisher_qos(topic.qos, min_depth))
            cls = message_class(topic.msgtype)
            self._bag_publishers[name] = self.create_publisher(cls, remaps.get(name, name), qos)
        offset_ns = int(float(p("start_offset").value) * NS)
        first = self.source.start_ns + offset_ns

        def stream() -> Any:
            return self.source.messages(names, first)

        self.core = ReplayCore(
            stream,
            first,
            rate=float(p("rate").value),
            loop=bool(p("loop").value),
            now=time.monotonic() + float(p("delay").value),
            paused=bool(p("start_paused").value),
        )
        self.exit_at_end = bool(p("exit_at_end").value)
        self._clock_pub = None
        self.clock: ClockSchedule | None = None
        clock_hz = float(p("clock").value)
        if clock_hz > 0:
            self._clock_pub = self.create_publisher(
                Clock, "/clock", QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
            )
            self.clock = ClockSchedule(clock_hz, time.monotonic())
        self.create_service(Trigger, "~/pause", self._on_pause)
        self.create_service(Trigger, "~/resume", self._on_resume)
        self._timer = self.create_timer(float(p("tick_period").value), self.tick)
        self.get_logger().info(
            f"replaying {len(names)} topics of {bag} at rate {self.core.rate}"
            + (f", remapped {remaps}" if remaps else "")
        )

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name == "remap":
                try:
                    parse_remaps(param.value or [])
                except ReplayError as err:
                    return SetParametersResult(successful=False, reason=str(err))
            if param.name == "rate" and not float(param.value) > 0:
                return SetParametersResult(successful=False, reason="rate must be > 0")
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter]) -> None:
        """All parameters are read-only after start: nothing to apply at run time."""

    def subscriber_counts(self) -> dict[str, int]:
        """Published topic (after remapping) -> subscriptions matched so far."""
        return {pub.topic_name: int(pub.get_subscription_count()) for pub in self._bag_publishers.values()}

    @property
    def finished(self) -> bool:
        """Every message has been published (never while looping)."""
        return self.core.finished

    def tick(self) -> int:
        """Publish the messages now due, and ``/clock`` when due; returns how many messages."""
        return publish_due(self.core, self.clock, time.monotonic, self._publish, self._publish_clock)

    def _publish(self, msg: Due) -> None:
        self._bag_publishers[msg.topic].publish(msg.data)

    def _publish_clock(self, now: float) -> None:
        assert self._clock_pub is not None
        ns = self.core.bag_time_ns(now)
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(ns, NS)
        self._clock_pub.publish(msg)

    def summary(self) -> str:
        """``published N messages`` (and the ``/clock`` count when it is on)."""
        text = f"published {self.core.published} messages"
        if self.clock is not None:
            text += f", {self.clock.sent} /clock"
        return text

    def _on_pause(self, _req: Any, res: Any) -> Any:
        self.core.pause(time.monotonic())
        res.success, res.message = True, "paused"
        return res

    def _on_resume(self, _req: Any, res: Any) -> Any:
        self.core.resume(time.monotonic())
        res.success, res.message = True, "playing"
        return res

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node."""
        self.source.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Replay until the bag ends (``exit_at_end``) or SIGINT/SIGTERM; prints how many
    messages were published in every case (also after a signal)."""
    refused = start_ros(args, "finger-replay")
    if refused is not None:
        print(refused, file=sys.stderr, flush=True)
        return CONFIG_ERROR
    node: ReplayNode | None = None
    status = 0
    try:
        executor = SingleThreadedExecutor()  # before the node (see finger_control.ros_spin.run_node)
        node = ReplayNode()
        check_names([node])
        executor.add_node(node)
        ended: list[float] = []

        def done() -> bool:
            if not (node is not None and node.exit_at_end and node.finished):
                return False
            if not ended:
                ended.append(time.monotonic())
            return time.monotonic() - ended[0] > LINGER  # let the last messages go out

        spin_until_shutdown(executor, done)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BagError as err:
        print(f"finger-replay: {err}", file=sys.stderr, flush=True)
        status = 1 if node is not None else CONFIG_ERROR  # refused at start: its configuration
    except (ParameterException, FingerControlError) as err:
        print(config_error_line(err, "finger-replay", ("replay",)), file=sys.stderr, flush=True)
        status = CONFIG_ERROR
    finally:
        if node is not None:
            print(f"finger-replay: {node.summary()}", flush=True)
            node.destroy_node()
        shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
