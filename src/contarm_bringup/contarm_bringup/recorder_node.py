"""recorder_node: record contarm topics into a rosbag2 bag (MCAP, raw CDR).

    ros2 run contarm_bringup recorder_node --ros-args -p output:=runs/my_run
    recorder_node --ros-args -p topics:="['/tendon_command', '/ee_position']"

Parameters (all read-only after start):
  output            bag directory to create; '' = ./rosbag2_YYYY_MM_DD-HH_MM_SS.
                    An existing path is never overwritten: the node refuses to start.
  storage           'mcap' (default, like Jazzy's ros2 bag) or 'sqlite3'.
  topics            fully qualified topics to record; [] (default) = every topic
                    discovered, including topics that appear later.
  exclude           regular expressions of topics never recorded
                    (default: /rosout and /parameter_events).
  include_hidden    also record hidden topics (action/service internals).
  discovery_period  seconds between graph scans for new topics.
  queue_depth       subscription history depth per topic.

On SIGINT or SIGTERM the node stops taking new work, takes every message
already delivered to it, writes it, and closes the bag; it logs a summary line
'recorded N messages on K topics to PATH'.
"""
from __future__ import annotations

import importlib
import signal
import sys
import time
from pathlib import Path

import rclpy
from contarm_common.recording import (
    DEFAULT_EXCLUDE,
    STORAGE_PLUGINS,
    BagRecorder,
    DefinitionError,
    OfferedQos,
    RecordingError,
    TopicSelector,
    default_bag_name,
)
from contarm_common.ros.params import EMPTY_STRINGS, ParameterError, declare_validated
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.signals import SignalHandlerOptions


def offered_qos_of(info) -> OfferedQos:
    """rclpy TopicEndpointInfo -> OfferedQos (rmw enum values)."""
    qos = info.qos_profile
    return OfferedQos(
        history=int(qos.history),
        depth=int(qos.depth),
        reliability=int(qos.reliability),
        durability=int(qos.durability),
        deadline_ns=qos.deadline.nanoseconds,
        lifespan_ns=qos.lifespan.nanoseconds,
        liveliness=int(qos.liveliness),
        liveliness_lease_duration_ns=qos.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
    )


def subscription_qos(publishers, depth: int) -> QoSProfile:
    """The QoS that matches every publisher, as `ros2 bag record` adapts it:
    reliable only if all publishers are, transient-local only if all are."""
    reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers)
    latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def message_class(msgtype: str):
    """'pkg/msg/Name' -> the generated Python class."""
    package, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        try:
            self._setup()
        except BaseException:
            # a refused start leaves no half-built node (its DDS participant) to the interpreter's
            # teardown (suspected in a CI run where the process printed its complaint, then did not
            # exit for 20 s; not reproduced)
            self.destroy_node()
            raise

    def _setup(self) -> None:
        p = declare_validated(self, {
            "output": ("", "bag directory to create ('' = ./rosbag2_<date>-<time>)", None),
            "storage": ("mcap", "storage plugin: " + ", ".join(sorted(STORAGE_PLUGINS)),
                        lambda v: v in STORAGE_PLUGINS or f"must be one of {sorted(STORAGE_PLUGINS)}"),
            "topics": (EMPTY_STRINGS,
                       "topics to record; empty = every topic discovered", None),
            "exclude": (list(DEFAULT_EXCLUDE), "regular expressions of topics never recorded", None),
            "include_hidden": (False, "also record hidden topics (names with a '_' component)", None),
            "discovery_period": (0.2, "seconds between graph scans for new topics",
                                 (0.01, 60.0)),
            "queue_depth": (1000, "subscription history depth per topic", (1, 100000)),
        })
        try:
            self._selector = TopicSelector(p["topics"], p["exclude"], p["include_hidden"])
        except ValueError as error:
            raise ParameterError(str(error)) from None
        output = p["output"] or default_bag_name(time.localtime()[:6])
        self._depth = p["queue_depth"]
        self._bag = BagRecorder(Path(output).expanduser().absolute(), storage=p["storage"])
        self._recorded_topics = {}
        self._skipped: set[str] = set()
        self._received = 0
        self.get_logger().info(
            f"recording {'all discovered topics' if self._selector.records_all else sorted(p['topics'])} "
            f"to {self._bag.path} ({p['storage']})")
        self._discover()
        self._discovery = self.create_timer(p["discovery_period"], self._discover)

    @property
    def received(self) -> int:
        return self._received

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded_topics or topic in self._skipped or not self._selector.wants(topic):
                continue
            if len(types) != 1:
                self._skip(topic, f"has {len(types)} types {types}; a bag topic needs exactly one")
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue  # only subscribers so far: wait until someone publishes
            self._start(topic, types[0], publishers)

    def _start(self, topic: str, msgtype: str, publishers) -> None:
        type_hash = str(publishers[0].topic_type_hash) if publishers else None
        if type_hash and not type_hash.startswith("RIHS01_"):
            type_hash = None
        try:
            cls = message_class(msgtype)
            self._bag.add_topic(topic, msgtype, [offered_qos_of(p) for p in publishers], type_hash)
        except (DefinitionError, ImportError, AttributeError, ValueError) as error:
            self._skip(topic, f"cannot be recorded: {error}")
            return

        def on_message(data: bytes, topic: str = topic) -> None:
            self._received += 1
            self._bag.write(topic, data, self.get_clock().now().nanoseconds)

        self._recorded_topics[topic] = self.create_subscription(
            cls, topic, on_message, subscription_qos(publishers, self._depth), raw=True)
        self.get_logger().info(f"recording {topic} [{msgtype}]")

    def _skip(self, topic: str, why: str) -> None:
        self._skipped.add(topic)
        self.get_logger().warning(f"not recording {topic}: {why}")

    def stop_discovery(self) -> None:
        """No new topics from now on (shutdown has begun)."""
        self.destroy_timer(self._discovery)

    def finish(self) -> None:
        self._bag.close()
        counts = self._bag.message_counts
        self.get_logger().info(
            f"recorded {self._bag.total_messages} messages on {len(counts)} topics to {self._bag.path}")


def drain(executor: SingleThreadedExecutor, node: RecorderNode, quiet_s: float = 0.1,
          limit_s: float = 1.0) -> None:
    """Take every message already delivered: spin until none arrives for `quiet_s`, at most `limit_s`
    (a stream that never pauses, a live arm's 100 Hz ee_position, would otherwise be recorded on after
    the stop: with 5 s, Ctrl-C on the hardware graph took 5 s to close the bag)."""
    deadline = time.monotonic() + limit_s
    last, quiet_since = node.received, time.monotonic()
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
        if node.received != last:
            last, quiet_since = node.received, time.monotonic()
        elif time.monotonic() - quiet_since >= quiet_s:
            return


def main(args=None) -> int:
    # Our own signal handling: SIGINT/SIGTERM must close the bag after taking
    # what was delivered, not tear the context down under the subscriptions.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    node = None
    try:
        node = RecorderNode()
    except (ParameterError, RecordingError) as error:
        print(f"recorder_node: {error}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop:
            executor.spin_once(timeout_sec=0.1)
        node.stop_discovery()
        drain(executor, node)
    finally:
        node.finish()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
