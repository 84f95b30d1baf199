"""LeanExecutor: the graph's default executor delivers what rclpy's would, services included.

Each test has its own rclpy context, a fresh ROS_DOMAIN_ID and localhost-only discovery.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import pytest
import rclpy
from geometry_msgs.msg import PointStamped
from rcl_interfaces.srv import GetParameters
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from microrobot_control import ros
from microrobot_control.ros.executor import LeanExecutor


def spin_until(executor, predicate: Callable[[], bool], timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    return bool(predicate())


def point(k: int) -> PointStamped:
    msg = PointStamped()
    msg.header.stamp = ros.ns_to_stamp(k)
    msg.point.x = float(k)
    return msg


def test_delivers_every_message_in_order_and_runs_timers(ros_context: Context) -> None:
    node = rclpy.create_node("lean_test", context=ros_context)
    got: list[float] = []
    ticks: list[float] = []
    node.create_subscription(PointStamped, "p", lambda m: got.append(m.point.x), ros.CHAIN_QOS)
    pub = node.create_publisher(PointStamped, "p", ros.CHAIN_QOS)
    node.create_timer(0.01, lambda: ticks.append(time.monotonic()))
    executor = LeanExecutor(context=ros_context)
    executor.add_node(node)
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() == 1)
        for k in range(300):  # a burst, more than one wait's worth of takes
            pub.publish(point(k))
        assert spin_until(executor, lambda: len(got) == 300)
        assert got == [float(k) for k in range(300)]
        start = len(ticks)
        assert spin_until(executor, lambda: len(ticks) >= start + 10)
    finally:
        executor.shutdown()
        node.destroy_node()


def test_message_info_callbacks_and_entities_made_while_spinning(ros_context: Context) -> None:
    node = rclpy.create_node("lean_test", context=ros_context)
    pub = node.create_publisher(PointStamped, "p", ros.CHAIN_QOS)
    executor = LeanExecutor(context=ros_context)
    executor.add_node(node)
    first: list[float] = []
    sub = node.create_subscription(
        PointStamped, "p", lambda m: first.append(m.point.x), ros.CHAIN_QOS
    )
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() == 1)
        pub.publish(point(1))
        assert spin_until(executor, lambda: first == [1.0])
        # A subscription added while the executor spins (and one destroyed) is seen at once.
        node.destroy_subscription(sub)
        infos: list[dict] = []
        node.create_subscription(
            PointStamped, "p", lambda m, info: infos.append(info), ros.CHAIN_QOS
        )
        assert spin_until(executor, lambda: pub.get_subscription_count() == 1)
        pub.publish(point(2))
        assert spin_until(executor, lambda: len(infos) >= 1)
        assert infos[-1]["source_timestamp"] > 0
        assert first == [1.0]
    finally:
        executor.shutdown()
        node.destroy_node()


def test_parameter_services_are_answered(ros_context: Context) -> None:
    """Services go through the inherited spin_once every housekeeping period."""
    served = rclpy.create_node("served", context=ros_context)
    served.declare_parameter("alpha", 80.0)
    lean = LeanExecutor(context=ros_context, housekeeping_period_s=0.02)
    lean.add_node(served)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            lean.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin)
    thread.start()
    asker = rclpy.create_node("asker", context=ros_context)
    other = SingleThreadedExecutor(context=ros_context)
    other.add_node(asker)
    try:
        client = asker.create_client(GetParameters, "/served/get_parameters")
        assert client.wait_for_service(timeout_sec=5.0)
        future = client.call_async(GetParameters.Request(names=["alpha"]))
        other.spin_until_future_complete(future, timeout_sec=5.0)
        assert future.done()
        assert future.result().values[0].double_value == 80.0
    finally:
        stop.set()
        thread.join(timeout=5.0)
        other.shutdown()
        lean.shutdown()
        asker.destroy_node()
        served.destroy_node()


def test_shutdown_of_the_context_ends_the_spin(ros_context: Context) -> None:
    node = rclpy.create_node("lean_test", context=ros_context)
    node.create_subscription(PointStamped, "p", lambda m: None, ros.CHAIN_QOS)
    executor = LeanExecutor(context=ros_context, housekeeping_period_s=10.0)
    executor.add_node(node)
    executor.spin_once(timeout_sec=0.0)  # the housekeeping turn; the next is on the hot path
    threading.Timer(0.2, lambda: rclpy.try_shutdown(context=ros_context)).start()
    with pytest.raises(ExternalShutdownException):
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=1.0)
    node.destroy_node()


def test_housekeeping_period_must_be_positive(ros_context: Context) -> None:
    with pytest.raises(ValueError, match="housekeeping_period_s"):
        LeanExecutor(context=ros_context, housekeeping_period_s=0.0)


def test_make_executor_follows_the_environment_variable(ros_context: Context, monkeypatch) -> None:
    monkeypatch.setenv("MICROROBOT_EXECUTOR", "fast")
    with pytest.raises(ros.NodeConfigError, match="MICROROBOT_EXECUTOR='fast'"):
        ros.make_executor(context=ros_context)
    for kind, expected in (("lean", LeanExecutor), ("single", SingleThreadedExecutor)):
        monkeypatch.setenv("MICROROBOT_EXECUTOR", kind)
        executor = ros.make_executor(context=ros_context)
        try:
            assert type(executor) is expected
        finally:
            executor.shutdown()
    monkeypatch.delenv("MICROROBOT_EXECUTOR")
    executor = ros.make_executor(context=ros_context)
    try:
        assert type(executor) is LeanExecutor
    finally:
        executor.shutdown()


def test_shutdown_from_another_thread_while_spinning(ros_context: Context) -> None:
    node = rclpy.create_node("lean_test", context=ros_context)
    node.create_subscription(PointStamped, "p", lambda m: None, ros.CHAIN_QOS)
    executor = LeanExecutor(context=ros_context, housekeeping_period_s=10.0)
    executor.add_node(node)
    executor.spin_once(timeout_sec=0.0)
    outcome: list[str] = []

    def spin() -> None:
        try:
            for _ in range(50):
                executor.spin_once(timeout_sec=0.5)
            outcome.append("returned")
        except Exception as exc:  # noqa: BLE001 - reported below
            outcome.append(repr(exc))

    thread = threading.Thread(target=spin)
    thread.start()
    time.sleep(0.2)
    executor.shutdown()
    thread.join(timeout=30.0)
    assert outcome == ["returned"]
    executor.spin_once(timeout_sec=0.0)  # after shutdown: a no-op, not an error
    node.destroy_node()


def test_entities_destroyed_in_callbacks_do_not_stop_the_spin(ros_context: Context) -> None:
    node = rclpy.create_node("lean_test", context=ros_context)
    sub = node.create_subscription(PointStamped, "p", lambda m: None, ros.CHAIN_QOS)
    fired: list[str] = []

    def once() -> None:
        fired.append("once")
        node.destroy_timer(one_shot)  # a one-shot timer, the common idiom
        node.destroy_subscription(sub)

    one_shot = node.create_timer(0.01, once)
    node.create_timer(0.005, lambda: fired.append("tick"))
    executor = LeanExecutor(context=ros_context, housekeeping_period_s=10.0)
    executor.add_node(node)
    try:
        executor.spin_once(timeout_sec=0.0)
        assert spin_until(executor, lambda: fired.count("tick") >= 20)
        assert fired.count("once") == 1
    finally:
        executor.shutdown()
        node.destroy_node()
