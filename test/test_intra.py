"""IntraProcessBus: composed nodes hand messages over in the process, in order, run to
completion, and everyone outside still gets them through the middleware."""

from __future__ import annotations

import time

import pytest
import rclpy
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.context import Context
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from microrobot_control import ros
from microrobot_control.ros.executor import LeanExecutor
from microrobot_control.ros.intra import IntraProcessBus, IntraProcessError, merged_qos


def spin_until(executor, predicate, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    return bool(predicate())


def test_merged_qos_accepts_every_publisher_any_profile_accepts() -> None:
    merged = merged_qos([ros.INPUT_QOS, ros.CHAIN_QOS, ros.LATEST_QOS])
    assert merged.reliability == ReliabilityPolicy.RELIABLE
    assert merged.durability == DurabilityPolicy.VOLATILE  # a volatile publisher still matches
    assert merged.depth == 1000
    latched = merged_qos([ros.CHAIN_QOS, ros.MARKERS_QOS])
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL and latched.depth == 1000
    lossy = merged_qos(
        [ros.LATEST_QOS, QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)]
    )
    assert lossy.reliability == ReliabilityPolicy.BEST_EFFORT and lossy.depth == 5
    with pytest.raises(ValueError):
        merged_qos([])


def test_hand_over_in_order_without_reentry_and_publish_outside(ros_context: Context) -> None:
    """A -> 'command' -> B -> 'applied' -> A, fed by an outside 'measured' topic: each callback
    finishes before the next starts, and an outside node sees 'applied' too."""
    bus = IntraProcessBus(["command", "applied"])
    events: list[str] = []
    busy: list[str] = []
    a = rclpy.create_node("a", context=ros_context)
    b = rclpy.create_node("b", context=ros_context)
    command_pub = ros.make_publisher(a, Vector3Stamped, "command", ros.CHAIN_QOS, bus=bus)
    applied_pub = ros.make_publisher(b, Vector3Stamped, "applied", ros.CHAIN_QOS, bus=bus)

    def guarded(name, body):
        def callback(msg):
            assert not busy, f"{name} entered while {busy} runs"
            busy.append(name)
            events.append(f"{name}:{msg.header.stamp.nanosec}")
            body(msg)
            busy.pop()

        return callback

    def a_measured(msg):
        command_pub.publish(ros.vector3_stamped(msg.header.stamp.nanosec, (1, 2, 3)))

    def b_command(msg):
        applied_pub.publish(msg)

    sub = ros.make_subscription(
        a, PointStamped, "measured", guarded("a.measured", a_measured), ros.INPUT_QOS, bus=bus
    )
    assert sub is None  # registered on the bus, not a subscription of its own
    ros.make_subscription(
        b, PointStamped, "measured", guarded("b.measured", lambda m: None), ros.CHAIN_QOS, bus=bus
    )
    ros.make_subscription(
        b, Vector3Stamped, "command", guarded("b.command", b_command), ros.CHAIN_QOS, bus=bus
    )
    ros.make_subscription(
        a, Vector3Stamped, "applied", guarded("a.applied", lambda m: None), ros.CHAIN_QOS, bus=bus
    )
    bus.open()
    with pytest.raises(IntraProcessError, match="after the bus was opened"):
        bus.subscribe(a, PointStamped, "late", lambda m: None, ros.INPUT_QOS, None)
    # one middleware subscription for the outside topic, none for the local ones
    assert [s.topic_name for s in a.subscriptions] == ["/measured"]
    assert list(b.subscriptions) == []

    outside = rclpy.create_node("outside", context=ros_context)
    seen: list[int] = []
    outside.create_subscription(
        Vector3Stamped, "applied", lambda m: seen.append(m.header.stamp.nanosec), ros.CHAIN_QOS
    )
    measured_pub = outside.create_publisher(PointStamped, "measured", ros.CHAIN_QOS)
    executor = LeanExecutor(context=ros_context)
    for node in (a, b, outside):
        executor.add_node(node)
    try:
        assert spin_until(executor, lambda: measured_pub.get_subscription_count() == 1)
        assert applied_pub.get_subscription_count() == 2  # the outside node and a, locally
        for k in (1, 2):
            msg = PointStamped()
            msg.header.stamp.nanosec = k
            measured_pub.publish(msg)
            assert spin_until(executor, lambda k=k: k in seen)
        assert events == [
            "a.measured:1",
            "b.measured:1",
            "b.command:1",
            "a.applied:1",
            "a.measured:2",
            "b.measured:2",
            "b.command:2",
            "a.applied:2",
        ]
        assert bus.delivered == 8
    finally:
        executor.shutdown()
        for node in (a, b, outside):
            node.destroy_node()


def test_one_topic_one_type(ros_context: Context) -> None:
    bus = IntraProcessBus([])
    node = rclpy.create_node("a", context=ros_context)
    bus.subscribe(node, PointStamped, "x", lambda m: None, ros.INPUT_QOS, None)
    with pytest.raises(IntraProcessError, match="PointStamped and Vector3Stamped"):
        bus.subscribe(node, Vector3Stamped, "x", lambda m: None, ros.INPUT_QOS, None)
    node.destroy_node()


class _FakeNode:
    def resolve_topic_name(self, topic: str) -> str:
        return "/" + topic


class _FakePublisher:
    def __init__(self, topic: str, log: list) -> None:
        self.topic, self.log = topic, log

    def publish(self, msg) -> None:
        self.log.append(("middleware", self.topic, msg))


def test_deferred_topics_leave_the_process_after_the_hand_offs() -> None:
    """The estimate reaches the controller at once and the middleware last: the gradient the
    controller's hand-off causes is published first."""
    log: list = []
    node = _FakeNode()
    bus = IntraProcessBus(["estimate", "gradient"], deferred_topics=["estimate"])
    estimate = bus.publisher(node, "estimate", _FakePublisher("estimate", log))
    gradient = bus.publisher(node, "gradient", _FakePublisher("gradient", log))

    def controller(msg) -> None:
        log.append(("local", "estimate", msg))
        gradient.publish(msg + 1)

    bus.subscribe(node, int, "estimate", controller, ros.CHAIN_QOS, None)
    bus.open()
    estimate.publish(1)
    assert log == [
        ("local", "estimate", 1),
        ("middleware", "gradient", 2),
        ("middleware", "estimate", 1),
    ]
    with pytest.raises(ValueError, match="clock are not local topics"):
        IntraProcessBus(["estimate"], deferred_topics=["clock"])


def test_a_failing_hand_off_leaves_nothing_queued() -> None:
    log: list = []
    node = _FakeNode()
    bus = IntraProcessBus(["estimate"], deferred_topics=["estimate"])
    estimate = bus.publisher(node, "estimate", _FakePublisher("estimate", log))

    def broken(msg) -> None:
        raise RuntimeError("controller bug")

    bus.subscribe(node, int, "estimate", broken, ros.CHAIN_QOS, None)
    bus.open()
    with pytest.raises(RuntimeError, match="controller bug"):
        estimate.publish(1)
    assert log == []
    bus.deliver("/other", 2)  # the bus still works, and the failed publication is gone
    assert log == []


class _RemappingNode(_FakeNode):
    def resolve_topic_name(self, topic: str) -> str:
        return "/elsewhere" if topic == "estimate" else "/" + topic


def test_a_remapped_subscription_gets_the_middleware_not_silence() -> None:
    """A subscriber remapped away from every local publisher is subscribed through the
    middleware; the one left on the local topic is handed over."""
    log: list = []
    made: list = []
    bus = IntraProcessBus(["estimate"])
    publisher = bus.publisher(_FakeNode(), "estimate", _FakePublisher("estimate", log))
    bus.subscribe(
        _FakeNode(), int, "estimate", lambda m: log.append(("local", m)), ros.CHAIN_QOS, None
    )

    def make(node, msg_type, topic, callback, qos):
        made.append(topic)

    bus.subscribe(_RemappingNode(), int, "estimate", lambda m: None, ros.CHAIN_QOS, make)
    bus.open()
    assert made == ["/elsewhere"]
    publisher.publish(3)
    assert log == [("middleware", "estimate", 3), ("local", 3)]
