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

#: Installed by a process that composes several nodes (the ``chain`` node); None otherwise.
_INTRA_PROCESS: IntraProcessBus | None = None


def use_intra_process(bus: IntraProcessBus | None) -> None:
    """Route the publishers and subscriptions made from now on through ``bus`` (None: off)."""
    global _INTRA_PROCESS
    _INTRA_PROCESS = bus


def compose(bus: IntraProcessBus, *factories: Callable[[], Node]) -> list[Node]:
    """The nodes ``factories`` make, built with ``bus`` installed, then the bus opened: the
    nodes of one process that hand over to each other (``chain``, ``sim_chain``)."""
    use_intra_process(bus)
    try:
        nodes = [factory() for factory in factories]
    finally:
        use_intra_process(None)
    bus.open()
    return nodes


def make_publisher(node: Node, msg_type: Any, topic: str, qos: QoSProfile):
    publisher = node.create_publisher(
        msg_type, topic, qos, event_callbacks=publisher_events(node, topic)
    )
    if _INTRA_PROCESS is not None and _INTRA_PROCESS.is_local(node, topic):
        return _INTRA_PROCESS.publisher(node, topic, publisher)
    return publisher


def _create_subscription(
    node: Node, msg_type: Any, topic: str, callback: Callable, qos: QoSProfile, *, raw: bool = False
):
    return node.create_subscription(
        msg_type, topic, callback, qos, event_callbacks=subscription_events(node, topic), raw=raw
    )


def make_subscription(
    node: Node, msg_type: Any, topic: str, callback: Callable, qos: QoSProfile, *, raw: bool = False
):
    """A subscription with the incompatible-QoS log; with an intra-process bus installed (and
    not ``raw``), registered on the bus instead, and None is returned."""
    callback = _timed(node, topic, callback)
    if _INTRA_PROCESS is not None and not raw:
        _INTRA_PROCESS.subscribe(node, msg_type, topic, callback, qos, _create_subscription)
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
