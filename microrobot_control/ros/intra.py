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
from rclpy.serialization import deserialize_message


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
    """One subscription profile for several subscribers to an outside topic: it matches every
    publisher that any of ``profiles`` would match (best effort if any is, volatile if any is:
    a reliable or transient-local subscription refuses publishers that a best-effort or
    volatile one accepts, such as a lab's own vision system), keep-last with the largest depth.
    """
    profiles = list(profiles)
    if not profiles:
        raise ValueError("merged_qos needs at least one profile")
    best_effort = any(p.reliability == ReliabilityPolicy.BEST_EFFORT for p in profiles)
    volatile = any(p.durability == DurabilityPolicy.VOLATILE for p in profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(int(p.depth) for p in profiles),
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE if volatile else DurabilityPolicy.TRANSIENT_LOCAL,
    )


class LocalPublisher:
    """A middleware publisher that also hands each message to the bus's local subscribers."""

    def __init__(
        self,
        bus: IntraProcessBus,
        topic: str,
        publisher: Any,
        *,
        deferred: bool = False,
        next_turn: Any = None,
    ) -> None:
        self._bus = bus
        self._topic = topic
        self._deferred = deferred
        self._next_turn = next_turn  # a guard condition of the publishing node, or None
        self.publisher = publisher

    @property
    def topic_name(self) -> str:
        return self._topic

    def publish(self, msg: Any) -> None:
        """Publish ``msg`` (a message, or its serialised bytes: the local subscribers then get
        it deserialised)."""
        if self._deferred:
            self._bus.defer(self.publisher.publish, msg)
        else:
            self.publisher.publish(msg)
        if isinstance(msg, bytes) and self._bus.local_callbacks(self._topic):
            msg = deserialize_message(msg, self.publisher.msg_type)
        if self._next_turn is not None:
            self._bus.post(self._topic, msg, self._next_turn)
        else:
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
    next_turn_topics : iterable of str, keyword-only
        Local topics handed over on the executor's next turn (through a guard condition of
        the publishing node) instead of at once: a loop closed inside the process (the plant's
        measurement, through the chain, to the applied gradient and the plant's next
        measurement) would otherwise never return to the executor, which then could take no
        reference, run no timer and see no SIGINT.

    Use: build the nodes with the bus (``intra_process=bus``, as
    :func:`microrobot_control.ros.compose` does), then call :meth:`open` before spinning.
    """

    def __init__(
        self,
        local_topics: Iterable[str],
        *,
        deferred_topics: Iterable[str] = (),
        next_turn_topics: Iterable[str] = (),
    ) -> None:
        self._local_names = set(local_topics)
        self._deferred_names = set(deferred_topics)
        self._next_turn_names = set(next_turn_topics)
        for kind, names in (
            ("deferred", self._deferred_names),
            ("next-turn", self._next_turn_names),
        ):
            if not names <= self._local_names:
                extra = ", ".join(sorted(names - self._local_names))
                raise ValueError(f"{kind} topics {extra} are not local topics")
        self._posted: deque[tuple[str, Any]] = deque()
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
        next_turn = None
        if topic in self._next_turn_names:
            next_turn = node.create_guard_condition(self._run_posted)
        return LocalPublisher(
            self, resolved, publisher, deferred=topic in self._deferred_names, next_turn=next_turn
        )

    def subscribe(
        self,
        node: Node,
        msg_type: Any,
        topic: str,
        callback: Callable[[Any], None],
        qos: QoSProfile,
        make: Callable[..., Any],
    ) -> None:
        """Register ``callback`` for ``topic``: at :meth:`open`, handed over directly if a
        composed node publishes that (resolved) topic, else through the process's one
        middleware subscription, made by ``make(node, msg_type, topic, fan_out, qos)``."""
        if self._opened:
            raise IntraProcessError(f"subscription to {topic!r} after the bus was opened")
        resolved = node.resolve_topic_name(topic)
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
        # Local or not is decided here, by resolved names: a subscription whose topic a
        # composed node publishes (after remapping, if any) is handed over; any other gets
        # the process's middleware subscription.
        for resolved, inbound in self._inbound.items():
            if resolved in self._local:
                self._local[resolved].extend(inbound.callbacks)
                continue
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

    def post(self, resolved: str, msg: Any, guard: Any) -> None:
        """Hand ``msg`` over on the executor's next turn (``guard`` wakes it)."""
        self._posted.append((resolved, msg))
        guard.trigger()

    def _run_posted(self) -> None:
        # One turn takes what was posted before it; what its hand-offs post waits for the next.
        for _ in range(len(self._posted)):
            resolved, msg = self._posted.popleft()
            self.deliver(resolved, msg)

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
