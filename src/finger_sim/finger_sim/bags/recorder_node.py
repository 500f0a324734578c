"""``ros2 run finger_sim record`` (``finger-record``): record topics into a rosbag2 bag.

Node name ``record``; parameters in ``config/recorder.yaml`` (section ``record``):

* ``output`` (string): bag folder; empty: ``finger_YYYY_MM_DD-HH_MM_SS`` in the working
  directory. Must not exist.
* ``storage`` (string): ``mcap`` (default) or ``sqlite3``.
* ``topics`` (string[]): topics to record; ``all`` (bool): every discovered topic
  instead; ``exclude`` (string[]): never these.
* ``discovery_period`` [s]: how often new topics are looked for (topics that appear
  later are picked up).
* ``max_bagfile_size`` [bytes], ``max_bagfile_duration`` [s]: split limits, 0 = off.
  A size below what one file needs (86016 B for sqlite3, 65536 B for MCAP:
  :data:`finger_sim.bags.writer.MIN_SPLIT_SIZE`) is refused at start.
* ``chunk_size`` [bytes], ``flush_interval`` [s]: pending messages are written to the
  file (MCAP chunk / sqlite3 commit) at this size or age; a SIGKILL loses at most that.
* ``fsync`` (bool): fsync each write-out (power-loss safe).
* ``compression`` (string): MCAP chunk compression, ``none`` (default), ``zstd`` or ``lz4``
  (sqlite3: ``none`` only).
* ``queue_size`` [messages]: writer queue bound; beyond it messages are dropped and
  counted. ``subscription_depth`` [messages]: keep-last depth of the subscriptions.
* ``drain_batch`` [messages]: a callback also takes up to this many messages already
  waiting on each recorded subscription (one executor dispatch per burst).
* ``turn_pause`` [s]: pause after each executor turn, so that what arrives meanwhile
  waits in the subscriptions' queues (``subscription_depth``) and comes in one burst:
  at the stack's 1 kHz, 3 ms cut the recorder's CPU by about half with nothing lost
  (README, *Bags*). 0 = a turn as soon as a message is there. A pause needs
  ``drain_batch >= turn_pause * 10 kHz`` (refused otherwise): a message a keep-last
  subscription queue overwrites is not counted as dropped.
* ``diagnostics_period`` [s]: period of the counts on ``/diagnostics``.
* ``start_paused`` (bool).

Services: ``~/pause`` and ``~/resume`` (std_srvs/Trigger).
Messages are taken serialized (``raw=True``) and stamped with the receive time
(system clock, ns). SIGINT/SIGTERM close the bag (summary and metadata.yaml written);
the per-topic counts are logged and printed at close.
"""

from __future__ import annotations

import functools
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from finger_control.errors import FingerControlError
from finger_control.node_config import CheckedParameters, check_names
from finger_control.ros_spin import (
    CONFIG_ERROR,
    config_error_line,
    shutdown,
    spin_until_shutdown,
    start_ros,
    take_waiting,
)
from finger_sim.bags.mcap_file import McapCompression
from finger_sim.bags.msgtypes import BagTypeError, TypeResolver, subscription_qos
from finger_sim.bags.recorder import RecorderCore, TopicCounts
from finger_sim.bags.ros import message_class, profile_from_choice, qos_from_profile
from finger_sim.bags.writer import StorageId, TopicSpec, WriterSettings
from finger_sim.errors import BagError

NODE_NAME = "record"
DEFAULT_TURN_PAUSE = 0.003
"""[s] default ``turn_pause``: at 1 kHz a few messages of each topic per turn, far below
``subscription_depth``."""
MAX_TURN_PAUSE = 0.1
"""[s] upper bound of ``turn_pause`` (a longer pause would delay the close on SIGINT)."""
PAUSED_TOPIC_RATE = 10_000.0
"""[messages/s] the topic rate a pausing recorder must keep up with: ``turn_pause`` > 0 needs
``drain_batch >= turn_pause * PAUSED_TOPIC_RATE`` (30 for the default 3 ms), or messages
would pile up in the subscriptions' queues, where a keep-last queue overwrites them uncounted."""

DEFAULT_TOPICS = [
    "/joint_states",
    "/finger/effort_command",
    "/ft_sensor/wrench",
    "/compliance_controller/tip",
    "/compliance_controller/tip_force",
    "/compliance_controller/stiffness",
    "/sim/joint_states",
    "/sim/tip",
    "/sim/contact_wrench",
    "/diagnostics",
    "/parameter_events",
    "/rosout",
]


def default_output(now: float | None = None) -> str:
    """``finger_YYYY_MM_DD-HH_MM_SS`` (local time)."""
    return time.strftime("finger_%Y_%m_%d-%H_%M_%S", time.localtime(now))


def format_counts(counts: Sequence[TopicCounts]) -> list[str]:
    """One line per topic: ``topic received=.. written=.. flushed=.. dropped=.. paused=..``."""
    return [
        f"{c.topic} received={c.received} written={c.written} flushed={c.flushed} "
        f"dropped={c.dropped} paused={c.paused}"
        for c in counts
    ]


def _float(desc: str, lo: float, hi: float, read_only: bool = True) -> ParameterDescriptor:
    return ParameterDescriptor(
        description=desc,
        read_only=read_only,
        floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi)],
    )


def _int(desc: str, lo: int, hi: int) -> ParameterDescriptor:
    return ParameterDescriptor(
        description=desc, read_only=True, integer_range=[IntegerRange(from_value=lo, to_value=hi)]
    )


class _Drain:
    """The subscription callback of one topic: hand the raw bytes to the core, then take
    whatever else is already waiting on every recorded subscription (up to ``batch``
    messages each), so the executor's per-dispatch overhead is paid once per burst of
    the whole stack's topics, not once per message. Order within a topic is kept."""

    def __init__(self, core: RecorderCore, topic_id: int, batch: int, group: list[_Drain]) -> None:
        self.offer_raw = functools.partial(core.offer, topic_id)
        self.batch = batch
        self.group = group
        self.subscription: Any = None

    def take_waiting(self) -> None:
        """Take up to ``batch`` messages already waiting on this subscription."""
        if self.subscription is not None:
            take_waiting(self.subscription, self.offer_raw, self.batch, raw=True)

    def __call__(self, data: bytes) -> None:
        self.offer_raw(data)
        for drain in self.group:
            drain.take_waiting()


class RecorderNode(CheckedParameters, Node):  # type: ignore[misc]  # rclpy is untyped
    """Subscribes (raw) to the wanted topics and feeds a :class:`RecorderCore`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        text = ParameterDescriptor
        self.declare_parameter(
            "output", "", text(description="bag folder (created; must not exist)", read_only=True)
        )
        self.declare_parameter("storage", "mcap", text(description="mcap or sqlite3", read_only=True))
        self.declare_parameter("topics", DEFAULT_TOPICS, text(description="topics to record"))
        self.declare_parameter("all", False, text(description="record every discovered topic"))
        self.declare_parameter("exclude", [""], text(description="topics never recorded"))
        self.declare_parameter(
            "discovery_period", 1.0, _float("topic discovery period [s]", 0.05, 60.0, False)
        )
        self.declare_parameter(
            "max_bagfile_size", 0, _int("split at this file size [bytes], 0 = off", 0, 2**62)
        )
        self.declare_parameter(
            "max_bagfile_duration", 0.0, _float("split at this file duration [s], 0 = off", 0.0, 1e9)
        )
        self.declare_parameter("chunk_size", 262_144, _int("write out at this many pending bytes", 1, 2**30))
        self.declare_parameter(
            "flush_interval", 0.5, _float("write out at least this often [s]", 0.001, 60.0)
        )
        self.declare_parameter("fsync", False, text(description="fsync every write-out", read_only=True))
        self.declare_parameter(
            "compression", "none", text(description="MCAP chunk compression: none, zstd, lz4", read_only=True)
        )
        self.declare_parameter("queue_size", 100_000, _int("writer queue bound [messages]", 1, 10**8))
        self.declare_parameter("subscription_depth", 1000, _int("subscription keep-last depth", 1, 10**6))
        self.declare_parameter(
            "drain_batch", 256, _int("messages taken per callback besides the first", 0, 100_000)
        )
        self.declare_parameter(
            "turn_pause",
            DEFAULT_TURN_PAUSE,
            _float("pause after each executor turn [s] (one burst per turn), 0 = none", 0.0, MAX_TURN_PAUSE),
        )
        self.declare_parameter(
            "diagnostics_period", 1.0, _float("counts on /diagnostics [s]", 0.05, 60.0, False)
        )
        self.declare_parameter("start_paused", False, text(description="start paused", read_only=True))
        check_names([self], bare=False)  # before the bag is created

        p = self.get_parameter
        output = str(p("output").value) or default_output()
        settings = WriterSettings(
            storage=StorageId.parse(str(p("storage").value)),
            max_bagfile_size=int(p("max_bagfile_size").value),
            max_bagfile_duration=float(p("max_bagfile_duration").value),
            chunk_size=int(p("chunk_size").value),
            flush_interval=float(p("flush_interval").value),
            fsync=bool(p("fsync").value),
            compression=McapCompression.parse(str(p("compression").value)),
        )
        self.bag_path = Path(output).absolute()
        self.core = RecorderCore(self.bag_path, settings, queue_size=int(p("queue_size").value)).start()
        if bool(p("start_paused").value):
            self.core.pause()
        self._resolver = TypeResolver()
        self._subscribed: dict[str, int] = {}
        self._drains: list[_Drain] = []
        self._skipped: set[str] = set()
        self._closed = False
        self._diag_pub = self.create_publisher(
            DiagnosticArray, "/diagnostics", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        )
        self.create_service(Trigger, "~/pause", self._on_pause)
        self.create_service(Trigger, "~/resume", self._on_resume)
        self._discovery_timer = self.create_timer(float(p("discovery_period").value), self.discover)
        self._diag_timer = self.create_timer(float(p("diagnostics_period").value), self.publish_diagnostics)
        self.get_logger().info(f"recording into {self.bag_path} ({settings.storage.value})")
        self.discover()

    # -- parameters -------------------------------------------------------------------

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name in {"storage", "compression"}:
                try:
                    parse = StorageId.parse if param.name == "storage" else McapCompression.parse
                    parse(str(param.value))
                except BagError as err:
                    return SetParametersResult(successful=False, reason=str(err))
            if param.name == "turn_pause" and self.has_parameter("drain_batch"):
                batch = int(self.get_parameter("drain_batch").value)
                pause = float(param.value)
                need = math.ceil(pause * PAUSED_TOPIC_RATE)
                if pause > 0.0 and batch < need:
                    return SetParametersResult(
                        successful=False,
                        reason=(
                            f"turn_pause {pause:g} s needs drain_batch >= {need} "
                            f"(got {batch}): each turn must take what {PAUSED_TOPIC_RATE:g} messages/s of a "
                            "topic bring during the pause"
                        ),
                    )
            if param.name in {"topics", "exclude"} and any(
                t and not str(t).startswith("/") for t in (param.value or [])
            ):
                return SetParametersResult(
                    successful=False, reason=f"{param.name}: topic names must be absolute"
                )
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter]) -> None:
        for param in params:
            if param.name == "discovery_period" and hasattr(self, "_discovery_timer"):
                self._discovery_timer.timer_period_ns = int(float(param.value) * 1e9)
            elif param.name == "diagnostics_period" and hasattr(self, "_diag_timer"):
                self._diag_timer.timer_period_ns = int(float(param.value) * 1e9)

    # -- topics ---------------------------------------------------------------------

    def _wanted(self, topic: str) -> bool:
        exclude = set(self.get_parameter("exclude").value or [])
        if topic in exclude:
            return False
        if bool(self.get_parameter("all").value):
            return True
        return topic in set(self.get_parameter("topics").value or [])

    def discover(self) -> None:
        """Subscribe to wanted topics that have a publisher and are not recorded yet."""
        if self._closed:
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subscribed or topic in self._skipped or not types or not self._wanted(topic):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            msgtype = types[0]
            try:
                info = self._resolver.resolve(msgtype)
                cls = message_class(msgtype)
            except BagTypeError as err:
                self._skipped.add(topic)
                self.get_logger().warning(f"not recording {topic}: {err}")
                continue
            offered = tuple(qos_from_profile(i.qos_profile) for i in infos if i.topic_type == msgtype)
            tid = self.core.add_topic(TopicSpec(topic, info, offered))
            depth = int(self.get_parameter("subscription_depth").value)
            qos = profile_from_choice(subscription_qos(offered, depth))
            drain = _Drain(self.core, tid, int(self.get_parameter("drain_batch").value), self._drains)
            drain.subscription = self.create_subscription(cls, topic, drain, qos, raw=True)
            self._drains.append(drain)
            self._subscribed[topic] = tid
            self.get_logger().info(f"recording {topic} [{msgtype}]")

    # -- services, diagnostics ---------------------------------------------------------

    def _on_pause(self, _req: Any, res: Any) -> Any:
        self.core.pause()
        res.success, res.message = True, "paused"
        return res

    def _on_resume(self, _req: Any, res: Any) -> Any:
        self.core.resume()
        res.success, res.message = True, "recording"
        return res

    def diagnostic_status(self) -> DiagnosticStatus:
        """The recorder's counts as one DiagnosticStatus (name ``record: <bag folder>``)."""
        counts = self.core.counts()
        total = {
            k: sum(getattr(c, k) for c in counts)
            for k in ("received", "written", "flushed", "dropped", "paused")
        }
        status = DiagnosticStatus()
        status.name = f"{NODE_NAME}: {self.bag_path}"
        status.hardware_id = "bag"
        if self.core.error is not None:
            status.level, status.message = DiagnosticStatus.ERROR, f"writer failed: {self.core.error}"
        elif total["dropped"]:
            status.level, status.message = DiagnosticStatus.WARN, f"{total['dropped']} messages dropped"
        else:
            status.level = DiagnosticStatus.OK
            status.message = "paused" if self.core.paused else "recording"
        values = [KeyValue(key=k, value=str(v)) for k, v in total.items()]
        values.append(KeyValue(key="queued", value=str(self.core.queued)))
        values += [
            KeyValue(key=c.topic, value=line.split(" ", 1)[1])
            for c, line in zip(counts, format_counts(counts), strict=True)
        ]
        status.values = values
        return status

    def publish_diagnostics(self) -> None:
        """Publish :meth:`diagnostic_status` on ``/diagnostics``."""
        if self._closed:
            return
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [self.diagnostic_status()]
        self._diag_pub.publish(msg)

    def close(self) -> list[TopicCounts]:
        """Stop recording and close the bag; logs the counts. Idempotent."""
        first = not self._closed
        self._closed = True
        try:
            counts = self.core.close()
        except BagError as err:
            self.get_logger().error(str(err))
            counts = self.core.counts()
        if first and self.context.ok():
            lines = format_counts(counts)
            self.get_logger().info(f"closed {self.bag_path}:\n  " + "\n  ".join(lines))
        return counts

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node."""
        self.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the recorder until SIGINT/SIGTERM; prints the per-topic counts at close.

    Returns:
        0, or 1 when the settings are refused (message on stderr).
    """
    refused = start_ros(args, "finger-record")
    if refused is not None:
        print(refused, file=sys.stderr, flush=True)
        return CONFIG_ERROR
    node: RecorderNode | None = None
    status = 0
    try:
        executor = SingleThreadedExecutor()  # before the node (see finger_control.ros_spin.run_node)
        node = RecorderNode()
        check_names([node])
        executor.add_node(node)
        pause = float(node.get_parameter("turn_pause").value)
        spin_until_shutdown(executor, timeout_sec=0.1, pause_sec=pause)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BagError as err:
        print(f"finger-record: {err}", file=sys.stderr, flush=True)
        status = 1 if node is not None else CONFIG_ERROR  # refused at start: its configuration
    except (ParameterException, FingerControlError) as err:
        print(config_error_line(err, "finger-record", ("record",)), file=sys.stderr, flush=True)
        status = CONFIG_ERROR
    finally:
        if node is not None:
            counts = node.close()
            print(f"finger-record: closed {node.bag_path}", flush=True)
            for line in format_counts(counts):
                print(f"finger-record:   {line}", flush=True)
            node.destroy_node()
        shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
