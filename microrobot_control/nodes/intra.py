"""Intra-process delivery for nodes composed in one process (the ``chain`` node).

rclpy has no intra-process transport: two nodes of one process still serialise, send, wake and
deserialise through the middleware for every message, which on a small machine is most of the
chain's cost (benchmarks/). :class:`IntraProcessBus` hands a message published by one composed
node straight to the composed nodes subscribed to that topic, as rclcpp's intra-process
manager does, and still publishes it through the middleware for everyone else (the recorder,
RViz, a lab's tools). A topic coming from outside (the plant's measurement, the reference) gets
one middleware subscription for the whole process instead of one per node, and fans out.

Delivery runs to completion: a callback that publishes queues the hand-offs, and they run, in
publication order, once the callback has returned, so no node is re-entered while it works.
Receivers get the publisher's message object and must not change it. The middleware copy of a
*deferred* topic (one that only observers outside need, such as the state estimate once the
controller has it in the process) is published after the hand-offs have run, so that what the
plant waits for (the applied gradient) leaves the process first.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


class IntraProcessError(RuntimeError):
    """The bus was used out of order (a subscription after :meth:`IntraProcessBus.open`)."""


@dataclass
class _Inbound:
    """An outside topic: the composed nodes that want it and the QoS they asked for."""

    node: Node
    msg_type: Any
    callbacks: list[Callable[[Any], None]] = field(default_factory=list)
    profiles: list[QoSProfile] = field(default_factory=list)
    make: Callable[..., Any] | None = None


def merged_qos(profiles: Iterable[QoSProfile]) -> QoSProfile:
    """One subscription profile that satisfies each of ``profiles``: reliable if any is,
    transient local if any is, keep-last with the largest depth."""
    profiles = list(profiles)
    if not profiles:
        raise ValueError("merged_qos needs at least one profile")
    reliable = any(p.reliability == ReliabilityPolicy.RELIABLE for p in profiles)
    latched = any(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(int(p.depth) for p in profiles),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class LocalPublisher:
    """A middleware publisher that also hands each message to the bus's local subscribers."""

    def __init__(
        self, bus: IntraProcessBus, topic: str, publisher: Any, *, deferred: bool = False
    ) -> None:
        self._bus = bus
        self._topic = topic
        self._deferred = deferred
        self.publisher = publisher

    @property
    def topic_name(self) -> str:
        return self._topic

    def publish(self, msg: Any) -> None:
        if self._deferred:
            self._bus.defer(self.publisher.publish, msg)
        else:
            self.publisher.publish(msg)
        self._bus.deliver(self._topic, msg)

    def get_subscription_count(self) -> int:
        """Middleware subscribers plus the composed ones."""
        return self.publisher.get_subscription_count() + len(self._bus.local_callbacks(self._topic))


class IntraProcessBus:
    """The topics the composed nodes exchange among themselves, and their local subscribers.

    Parameters
    ----------
    local_topics : iterable of str
        Relative topic names published by one of the composed nodes; their subscribers in the
        process get the messages directly. Any other topic a composed node subscribes to is
        an outside input and gets one shared middleware subscription (made by :meth:`open`).
    deferred_topics : iterable of str, keyword-only
        Local topics whose middleware publication waits until the hand-offs have run.

    Use: build the nodes with the bus installed (:func:`microrobot_control.nodes.common.
    use_intra_process`), then call :meth:`open` before spinning.
    """

    def __init__(self, local_topics: Iterable[str], *, deferred_topics: Iterable[str] = ()) -> None:
        self._local_names = set(local_topics)
        self._deferred_names = set(deferred_topics)
        if not self._deferred_names <= self._local_names:
            extra = ", ".join(sorted(self._deferred_names - self._local_names))
            raise ValueError(f"deferred topics {extra} are not local topics")
        self._after: deque[tuple[Callable[[Any], None], Any]] = deque()
        self._local: dict[str, list[Callable[[Any], None]]] = {}
        self._inbound: dict[str, _Inbound] = {}
        self._queue: deque[tuple[Callable[[Any], None], Any]] = deque()
        self._delivering = False
        self._opened = False
        self.delivered = 0

    # -- wiring, while the nodes are built ---------------------------------------------------
    def is_local(self, node: Node, topic: str) -> bool:
        return topic in self._local_names

    def publisher(self, node: Node, topic: str, publisher: Any) -> LocalPublisher:
        resolved = node.resolve_topic_name(topic)
        self._local.setdefault(resolved, [])
        return LocalPublisher(self, resolved, publisher, deferred=topic in self._deferred_names)

    def subscribe(
        self,
        node: Node,
        msg_type: Any,
        topic: str,
        callback: Callable[[Any], None],
        qos: QoSProfile,
        make: Callable[..., Any],
    ) -> None:
        """Register ``callback`` for ``topic``: directly if a composed node publishes it,
        else through the process's one middleware subscription, made by ``make(node,
        msg_type, topic, fan_out, qos)`` in :meth:`open`."""
        if self._opened:
            raise IntraProcessError(f"subscription to {topic!r} after the bus was opened")
        resolved = node.resolve_topic_name(topic)
        if topic in self._local_names:
            self._local.setdefault(resolved, []).append(callback)
            return
        inbound = self._inbound.get(resolved)
        if inbound is None:
            inbound = self._inbound[resolved] = _Inbound(node, msg_type, make=make)
        elif inbound.msg_type is not msg_type:
            raise IntraProcessError(
                f"{resolved}: subscribed as {inbound.msg_type.__name__} and {msg_type.__name__}"
            )
        inbound.callbacks.append(callback)
        inbound.profiles.append(qos)

    def open(self) -> None:
        """Make the shared middleware subscriptions of the outside topics."""
        if self._opened:
            return
        self._opened = True
        for resolved, inbound in self._inbound.items():
            callbacks = tuple(inbound.callbacks)

            def fan_out(msg: Any, callbacks=callbacks) -> None:
                for callback in callbacks:
                    self._enqueue(callback, msg)
                self._run()

            inbound.make(
                inbound.node, inbound.msg_type, resolved, fan_out, merged_qos(inbound.profiles)
            )

    # -- delivery ------------------------------------------------------------------------------
    def local_callbacks(self, resolved: str) -> list[Callable[[Any], None]]:
        return self._local.get(resolved, [])

    def deliver(self, resolved: str, msg: Any) -> None:
        for callback in self._local.get(resolved, ()):
            self._enqueue(callback, msg)
        self._run()

    def _enqueue(self, callback: Callable[[Any], None], msg: Any) -> None:
        self._queue.append((callback, msg))

    def defer(self, publish: Callable[[Any], None], msg: Any) -> None:
        """Run ``publish(msg)`` once the hand-offs queued now (and those they cause) have run."""
        self._after.append((publish, msg))

    def _run(self) -> None:
        if self._delivering:
            return  # the outer _run picks it up once the running callback returns
        self._delivering = True
        try:
            while self._queue:
                callback, msg = self._queue.popleft()
                self.delivered += 1
                callback(msg)
            while self._after:
                publish, msg = self._after.popleft()
                publish(msg)
        finally:
            self._delivering = False
            # after an exception, no stale hand-off or publication survives
            self._queue.clear()
            self._after.clear()
