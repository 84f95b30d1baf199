"""QoS profiles of the graph's topics, and the events that report an incompatible one.

The choices (docs/design.md, Topics):

* control chain (``measured_position``, ``ground_truth``, ``state_estimate``,
  ``gradient_command``, ``applied_gradient``): reliable, transient local, keep last 1000.
  Lock-step must not lose a sample; on loopback a reliable sample costs no more than a
  best-effort one unless it is lost, and the depth absorbs a slow subscriber, or one matched
  late (the recorder, while six processes start), for 1 s at 1 kHz. Transient local because
  discovery is not simultaneous: a subscription matched late (the observer to the coil
  driver, the recorder to the controller) still gets the first samples.
  A volatile subscriber (a user's tool) is compatible and just gets no history.
* ``reference``: the same with keep last 2000, since the bag player publishes a look-ahead
  burst.
* on wall time (real-time mode) the chain's subscriptions keep only the newest sample
  (LATEST_QOS, depth 1): a node that falls behind skips ahead instead of adding latency.
* subscriptions to ``measured_position`` and ``reference``, which a lab may feed from its own
  vision system or planner: reliable and *volatile* (INPUT_QOS, REFERENCE_INPUT_QOS), which any
  reliable publisher satisfies. A best-effort publisher there is reported as incompatible.
  Exception: in lock-step the controller subscribes to ``reference`` transient local
  (REFERENCE_QOS), so that samples sent before it matched the source are not lost.
* ``coil_currents`` (for a hardware bridge): reliable and volatile (ACTUATION_QOS), no
  history replayed to a late subscriber.
* ``/clock``: reliable publisher, keep last 10 (rclpy's own time source subscribes best effort,
  which is compatible).
* ``diagnostics``: reliable, keep last 10.

Every publisher and subscription logs an incompatible-QoS event as an error.
"""

from __future__ import annotations

from typing import Any

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def _reliable(depth: int, *, transient_local: bool) -> QoSProfile:
    """Every profile of the graph is reliable keep-last; they differ in depth and durability."""
    durability = DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=durability,
    )


CHAIN_QOS = _reliable(1000, transient_local=True)
REFERENCE_QOS = _reliable(2000, transient_local=True)
#: Subscriptions to inputs that may come from outside the graph (a lab's vision system, its own
#: reference source): reliable and volatile, which any reliable publisher satisfies, transient
#: local or not. The graph's own publishers stay transient local.
INPUT_QOS = _reliable(100, transient_local=False)
REFERENCE_INPUT_QOS = _reliable(2000, transient_local=False)
#: Wall-time (real-time) subscriptions of the chain: only the newest sample matters. A node
#: that falls behind skips to the latest instead of working through a backlog (which only adds
#: latency); compatible with every reliable publisher.
LATEST_QOS = _reliable(1, transient_local=False)
CLOCK_QOS = _reliable(10, transient_local=False)
#: Latched: RViz started at any time gets the phantom.
MARKERS_QOS = _reliable(1, transient_local=True)
#: Actuation outputs for a hardware bridge (``coil_currents``): reliable and volatile, no
#: history replayed to a subscriber matched late. Each sample's DDS publication sequence number
#: (the subscriber's message info) numbers it; the deadline contract is in docs/design.md. As deep
#: as the chain's topics: a reliable reader that falls behind (the recorder, in a loaded
#: lock-step run with steps published again) must still get every setpoint; with 100, such a
#: run lost 14. Volatile, the depth replays nothing to a late subscriber.
ACTUATION_QOS = _reliable(1000, transient_local=False)
#: A state that holds until it changes (the Falcon's operating state): the last one, latched.
LATCHED_QOS = _reliable(1, transient_local=True)
DIAGNOSTICS_QOS = _reliable(10, transient_local=False)


# ---------------------------------------------------------------------------------------------
# QoS events


def publisher_events(node: Node, topic: str) -> PublisherEventCallbacks:
    """Callbacks that log an incompatible-QoS event on a publisher."""

    def incompatible(event: Any) -> None:
        node.get_logger().error(
            f"incompatible QoS on '{topic}': a subscription asks for "
            f"{event.last_policy_kind} this publisher does not offer"
        )

    return PublisherEventCallbacks(incompatible_qos=incompatible)


def subscription_events(node: Node, topic: str) -> SubscriptionEventCallbacks:
    """Callbacks that log an incompatible-QoS event on a subscription."""

    def incompatible(event: Any) -> None:
        node.get_logger().error(
            f"incompatible QoS on '{topic}': a publisher does not offer {event.last_policy_kind}"
        )

    return SubscriptionEventCallbacks(incompatible_qos=incompatible)
