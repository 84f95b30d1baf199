"""Publishers and subscriptions of the graph's nodes, through DDS or the intra-process bus."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile

from ..interface import MEASURED_POSITION
from .intra import IntraProcessBus
from .messages import stamp_to_ns
from .qos import publisher_events, subscription_events


def compose(bus: IntraProcessBus, *factories: Callable[..., Node]) -> list[Node]:
    """The nodes ``factories`` make, each given ``intra_process=bus``, then the bus opened:
    the nodes of one process that hand over to each other (``chain``, ``sim_chain``)."""
    nodes = [factory(intra_process=bus) for factory in factories]
    bus.open()
    return nodes


def make_publisher(
    node: Node, msg_type: Any, topic: str, qos: QoSProfile, *, bus: IntraProcessBus | None = None
):
    """A publisher with the incompatible-QoS log; through ``bus`` when the topic is local to it
    (the middleware publisher still serves the process's outside subscribers)."""
    publisher = node.create_publisher(
        msg_type, topic, qos, event_callbacks=publisher_events(node, topic)
    )
    if bus is not None and bus.is_local(node, topic):
        return bus.publisher(node, topic, publisher)
    return publisher


def _create_subscription(
    node: Node, msg_type: Any, topic: str, callback: Callable, qos: QoSProfile, *, raw: bool = False
):
    return node.create_subscription(
        msg_type, topic, callback, qos, event_callbacks=subscription_events(node, topic), raw=raw
    )


def make_subscription(
    node: Node,
    msg_type: Any,
    topic: str,
    callback: Callable,
    qos: QoSProfile,
    *,
    raw: bool = False,
    bus: IntraProcessBus | None = None,
):
    """A subscription with the incompatible-QoS log; with an intra-process ``bus`` (and not
    ``raw``), registered on the bus instead, and None is returned."""
    callback = _timed(node, topic, callback)
    if bus is not None and not raw:
        bus.subscribe(node, msg_type, topic, callback, qos, _create_subscription)
        return None
    return _create_subscription(node, msg_type, topic, callback, qos, raw=raw)


def _timed(node: Node, topic: str, callback: Callable) -> Callable:
    """``callback`` timed into the node's ``telemetry`` (a :class:`LoopTelemetry`), and for
    ``measured_position`` its frames counted and aged; unchanged for a node without one.
    About 1 us a call."""
    telemetry = getattr(node, "telemetry", None)
    if telemetry is None:
        return callback
    clock = time.perf_counter
    if topic.lstrip("/") != MEASURED_POSITION.lstrip("/"):

        def timed(*args: Any) -> None:
            t0 = clock()
            try:
                callback(*args)
            finally:
                telemetry.callback(clock() - t0)

        return timed

    def timed_frame(msg: Any, *args: Any) -> None:
        t0 = clock()
        header = getattr(msg, "header", None)
        if header is not None:
            telemetry.frame(stamp_to_ns(header.stamp), time.time_ns())
        try:
            callback(msg, *args)
        finally:
            telemetry.callback(clock() - t0)

    return timed_frame
