"""Node ``bag_recorder``: records graph topics into a rosbag2 bag (MCAP), bytes untouched.

Subscribes to each topic of ``topics`` (default: every topic of :data:`interface.TOPIC_TYPES`)
with ``raw=True`` and writes the CDR bytes as they arrived, so the bag holds exactly what was
on the wire. QoS: ``reference`` :data:`ros.REFERENCE_QOS`, ``/clock``
:data:`ros.CLOCK_QOS`, ``diagnostics`` :data:`ros.DIAGNOSTICS_QOS`, the others
:data:`ros.CHAIN_QOS`, each with its history deepened to :data:`RECORD_DEPTH` so that a
recorder that falls behind does not drop samples. A topic goes into the bag with its message
definition and type hash and with the QoS profiles its publishers offered, as the graph tells
them at its first message (reliability and durability; discovery does not carry history and
depth, which are then stored as unknown and 0, as ``ros2 bag record`` does), or the profile
of the design above for a topic that never had a message.

Log time = the DDS source timestamp (``source_timestamp`` of the message info: the publisher's
system clock when it published). In lock-step the simulated clock stands still while a step
travels plant -> observer -> controller -> coil driver, so sim-time stamps cannot tell how long
that took; the publishers' wall-clock send times can, and ``microrobot report`` takes the
measurement-to-actuation latency from them (log time of ``applied_gradient`` minus log time of
``measured_position`` of the same stamp): the loop's own timestamps, whatever the recorder's
lag. Receive times measured the recorder instead (at nice 10 under load it lagged by seconds,
and a transient-local history matched late arrived in one burst). The recorder's own lag,
receive minus source time, is summarised in the bag's ``custom_data``
(``recorder_lag_{p50,p99,max}_s``, ``recorder_lag_max_topic``). Where the executor gives no
message info (``MICROROBOT_EXECUTOR=events``: rclpy's EventsExecutor fails on callbacks that
take it) the log time is ``time.time_ns()`` in the callback and ``log_time_is: receive`` says
so.

On SIGINT/SIGTERM the recorder first takes what its subscriptions already hold (until nothing
new came for 0.3 s, 8 s at most: :func:`ros.drain`), then closes the bag.

**Gate** (``gate_topic``, ``gate_after``): the recorder subscribes to ``gate_topic`` last, once
each topic of ``gate_after`` has a matched publisher (or after ``gate_timeout`` of wall time,
with a warning naming the topics still unmatched). ``scripts/run_graph`` gates
``measured_position`` after the chain's writers: the plant, which starts once that topic has its
subscribers, then starts only when the recorder has every writer of the session. Matched late,
a writer's transient-local history covers only its last 1000 samples, and a loaded machine
matched the recorder a second and more into a run: the bag lacked the first steps.

A chunk is closed at least every second (``RawBagWriter(flush_period_s=1)``): after a kill -9
the file holds every chunk but the last, and ``microrobot bag-repair`` writes them into a
closed bag (:mod:`microrobot_control.bags.repair`); at most the last second is lost.

The MCAP chunks are zstd-compressed (a recorded session shrinks about sevenfold, for some
2 ms of CPU per MB; every MCAP reader, rosbag2's included, reads them). ``out`` must not
exist. On SIGINT/SIGTERM the bag is closed cleanly (``metadata.yaml`` and the MCAP summary
written) before the process exits.
"""

from __future__ import annotations

import functools
import importlib
import os
import sys
import time
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock as RclpyClock
from rclpy.clock import ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from .. import bags, interface, ros
from ..live.recorder_lag import RecorderLag

QOS_BY_TOPIC: dict[str, QoSProfile] = {
    interface.REFERENCE: ros.REFERENCE_QOS,
    interface.CLOCK: ros.CLOCK_QOS,
    interface.DIAGNOSTICS: ros.DIAGNOSTICS_QOS,
}

#: Topics that only the graph's own (transient-local) publishers feed.
GRAPH_ONLY_TOPICS = (
    interface.STATE_ESTIMATE,
    interface.GRADIENT_COMMAND,
    interface.APPLIED_GRADIENT,
    interface.GROUND_TRUTH,
)

#: History depth of the recorder's subscriptions. The graph does not wait for the recorder,
#: so a lock-step run can outpace it for a while; DDS keeps (and acknowledges) what arrives
#: in this history until the callback takes it. Depth does not enter QoS compatibility.
RECORD_DEPTH = 10_000


def recording_qos(name: str) -> QoSProfile:
    """The topic's profile of :mod:`~microrobot_control.ros.qos`, history deepened.

    Topics only the graph's own nodes publish (``state_estimate``, ``gradient_command``,
    ``applied_gradient``, ``ground_truth``) are recorded transient local, like they are
    published: a subscription matched a few ms late still gets the first samples. The others
    (``measured_position``, ``reference``, ...) may come from a lab's own tools, which publish
    volatile: there the recorder subscribes volatile, compatible with every reliable publisher.
    """
    base = QOS_BY_TOPIC.get(name, ros.CHAIN_QOS)
    own = name.lstrip("/") in GRAPH_ONLY_TOPICS
    return QoSProfile(
        history=base.history,
        depth=max(base.depth, RECORD_DEPTH),
        reliability=base.reliability,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if own else DurabilityPolicy.VOLATILE,
    )


def message_class(msgtype: str) -> Any:
    """``geometry_msgs/msg/PointStamped`` -> the class ``geometry_msgs.msg.PointStamped``."""
    package, kind, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{package}.{kind}"), name)
    except (ImportError, AttributeError):
        raise ros.NodeConfigError(f"message type {msgtype} is not installed") from None


def _duration(d: Any) -> QosTime:
    ns = int(d.nanoseconds)
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def to_bag_qos(profile: QoSProfile) -> Qos:
    """An rclpy QoS profile as rosbags stores it in metadata.yaml."""
    return Qos(
        QosHistory(int(profile.history)),
        int(profile.depth),
        QosReliability(int(profile.reliability)),
        QosDurability(int(profile.durability)),
        _duration(profile.deadline),
        _duration(profile.lifespan),
        QosLiveliness(int(profile.liveliness)),
        _duration(profile.liveliness_lease_duration),
        bool(profile.avoid_ros_namespace_conventions),
    )


def _contract_name(topic: str) -> str | None:
    """The key of interface.TOPIC_TYPES that ``topic`` names (with or without a leading /)."""
    for name in interface.TOPIC_TYPES:
        if name.lstrip("/") == topic.lstrip("/"):
            return name
    return None


class BagRecorder(ros.GraphNode, Node):
    """See the module docstring. ``kwargs`` go to :class:`rclpy.node.Node`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("bag_recorder", **kwargs)
        self.done = False
        self.exit_status = 0
        self.writer: bags.RawBagWriter | None = None
        try:
            out = ros.declare_str(self, "out", "", "bag directory to create (must not exist)")
            topics = self.declare_parameter(
                "topics",
                list(interface.TOPIC_TYPES),
                ParameterDescriptor(description="topics to record (names of the design)"),
            ).value
            gate_after = self.declare_parameter(
                "gate_after",
                Parameter.Type.STRING_ARRAY,
                ParameterDescriptor(
                    description="topics whose publishers must have matched before the gate "
                    "topic is subscribed"
                ),
            ).value
        except ParameterException as exc:
            raise ros.NodeConfigError(str(exc)) from None
        gate = ros.declare_str(
            self,
            "gate_topic",
            "",
            "subscribe to this topic last, once every topic of gate_after has a matched "
            "publisher ('' = no gate)",
        )
        self.gate_timeout = ros.declare_float(
            self,
            "gate_timeout",
            30.0,
            "open the gate after this much wall time even if a writer is missing [s]",
            low=0.0,
            high=3600.0,
        )
        if not out:
            raise ros.NodeConfigError("parameter out is required (-p out:=DIRECTORY)")
        if Path(out).exists():
            raise ros.NodeConfigError(f"{out} exists already; not overwriting it")
        if (
            not isinstance(topics, list)
            or not topics
            or not all(isinstance(t, str) for t in topics)
        ):
            raise ros.NodeConfigError(f"parameter topics = {topics!r} must be a list of names")
        names: list[str] = []
        for topic in topics:
            name = _contract_name(topic)
            if name is None:
                known = ", ".join(interface.TOPIC_TYPES)
                raise ros.NodeConfigError(f"topic {topic!r} is not one of: {known}")
            if name not in names:
                names.append(name)
        gate_after = list(gate_after or [])
        for topic in [gate, *gate_after]:
            if topic and _contract_name(topic) not in names:
                raise ros.NodeConfigError(f"gate topic {topic!r} is not one of the recorded topics")
        self.gate = _contract_name(gate) if gate else None
        self.gate_after = [_contract_name(t) for t in gate_after]
        self.classes = {name: message_class(interface.TOPIC_TYPES[name]) for name in names}
        self.with_info = os.environ.get("MICROROBOT_EXECUTOR", "lean") != "events"
        try:
            self.writer = bags.RawBagWriter(
                out,
                compress=True,
                custom_data={
                    "recorder": "microrobot_control bag_recorder",
                    "log_time": "DDS source timestamp: the publisher's system clock when it "
                    "published (ns since the epoch); the receive time where the executor "
                    "gives no message info (see log_time_is)",
                },
            )
        except bags.BagError as exc:
            raise ros.NodeConfigError(str(exc)) from None
        self.out = out
        self.started = time.monotonic()
        self.lag = RecorderLag()
        self.log_is_receive = False
        self.drain_s = 8.0  # run_graph waits 10 s for a SIGINTed node
        self.counts: dict[str, int] = {}
        self.subs: dict[str, Any] = {}
        self.resolved: dict[str, str] = {}  # contract name -> topic name in the bag
        for name in names:
            if name != self.gate:
                self._subscribe(name)
        if self.gate is not None:
            self.resolved[self.gate] = self.resolve_topic_name(self.gate)
            self.gate_timer = self.create_timer(
                0.05, self.check_gate, clock=RclpyClock(clock_type=ClockType.STEADY_TIME)
            )
        self.get_logger().info(f"recording {len(names)} topics into {out}")

    def _subscribe(self, name: str) -> None:
        qos = recording_qos(name)
        if self.with_info:
            callback = functools.partial(self.on_message, name)
        else:
            callback = functools.partial(self.on_message_no_info, name)
        sub = self.subscription(self.classes[name], name, callback, qos, raw=True)
        self.subs[name] = sub
        self.resolved[name] = sub.topic_name
        self.counts[sub.topic_name] = 0

    def check_gate(self) -> None:
        """Subscribe to the gate topic once every writer of gate_after has matched."""
        missing = [n for n in self.gate_after if self.subs[n].get_publisher_count() == 0]
        waited = time.monotonic() - self.started
        if missing and waited < self.gate_timeout:
            return
        if missing:
            self.get_logger().warning(
                f"no publisher on {', '.join(missing)} after {waited:.0f} s: subscribing to "
                f"{self.gate} anyway"
            )
        self.destroy_timer(self.gate_timer)
        self._subscribe(self.gate)
        self.get_logger().info(f"every writer matched: recording {self.gate} too")

    # -- recording ---------------------------------------------------------------------------
    @property
    def received(self) -> int:
        """Messages written so far (what :func:`ros.drain` watches)."""
        return sum(self.counts.values())

    def on_message(self, name: str, data: bytes, info: dict[str, Any] | None) -> None:
        # The log time is the publisher's: the loop's own clock, whatever the recorder's lag
        # (a transient-local history received in one burst keeps its send times). The lag is
        # kept apart, for the report.
        source = int(info.get("source_timestamp") or 0) if info else 0
        received = int(info.get("received_timestamp") or 0) if info else 0
        if not received:
            received = time.time_ns()
        if source:
            self.lag.add(name, received - source)
            self._write(name, data, source)
        else:
            self._write(name, data, received)

    def on_message_no_info(self, name: str, data: bytes) -> None:
        self.log_is_receive = True
        self._write(name, data, time.time_ns())

    def _write(self, name: str, data: bytes, log_ns: int) -> None:
        if self.writer is None:
            return
        topic = self.resolved[name]
        if not self.writer.has_topic(topic):
            self._add_topic(name, topic, from_graph=True)
        self.writer.write(topic, log_ns, data)
        self.counts[topic] += 1

    def _add_topic(self, name: str, topic: str, *, from_graph: bool) -> None:
        profiles: list[Qos] = []
        if from_graph:
            profiles = [
                to_bag_qos(info.qos_profile) for info in self.get_publishers_info_by_topic(topic)
            ]
        if not profiles:
            profiles = [to_bag_qos(QOS_BY_TOPIC.get(name, ros.CHAIN_QOS))]
        self.writer.add_topic(topic, interface.TOPIC_TYPES[name], offered_qos=profiles)

    # -- end -----------------------------------------------------------------------------------
    def close(self) -> None:
        """Close the bag (idempotent): topics that never had a message are listed with 0."""
        writer = self.writer
        if writer is None:
            return
        for name, topic in self.resolved.items():
            if not writer.has_topic(topic):
                self._add_topic(name, topic, from_graph=False)
            self.counts.setdefault(topic, 0)
        # What recording cost, for the benchmarks (the recorder has no diagnostics of its own:
        # it would record them).
        writer.set_custom_data("recorder_cpu_s", f"{time.process_time():.4f}")
        writer.set_custom_data("recorder_wall_s", f"{time.monotonic() - self.started:.4f}")
        writer.set_custom_data("log_time_is", "receive" if self.log_is_receive else "source")
        for key, value in self.lag.summary().items():
            writer.set_custom_data(key, value)
        self.writer = None
        writer.close()
        total = sum(self.counts.values())
        self.get_logger().info(f"closed {self.out}: {total} messages")

    def before_exit(self) -> None:
        self.close()

    def destroy_node(self) -> None:
        self.close()  # also when before_exit was not called (the context went away first)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return ros.run(BagRecorder, "bag_recorder", args)


if __name__ == "__main__":
    sys.exit(main())
