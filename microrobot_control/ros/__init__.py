"""The ROS 2 adapter layer: what every node of the graph shares (rclpy from here on).

- ``qos``: the QoS profiles of the graph's topics and their incompatibility events.
- ``messages``: stamps, stamped vectors, diagnostics.
- ``parameters``: parameters declared with descriptors and ranges, gains sections, timing.
- ``graph_node``: ``GraphNode``, the nodes' base: their endpoints and their process's contract.
- ``endpoints``: publishers and subscriptions, through DDS or the intra-process bus (``intra``).
- ``runtime``: the executor (``executor``), scheduling, flushing, ``main()`` and its exit status.
- ``raw_messages``: messages published as pre-serialised CDR templates.
- ``vessel_markers``: the phantom as an RViz ``MarkerArray``.
- ``security``: whether the middleware can honour SROS2.

Topic names, message types and frames are in ``microrobot_control.interface`` (no rclpy).
"""

from __future__ import annotations

from .endpoints import compose, make_publisher, make_subscription
from .graph_node import GraphNode
from .messages import (
    ERROR,
    OK,
    WARN,
    diagnostics_message,
    finite,
    ns_to_stamp,
    stamp_to_ns,
    vector3_stamped,
)
from .parameters import (
    EXIT_CONFIG,
    NodeConfigError,
    declare_bool,
    declare_duration_ns,
    declare_float,
    declare_frame_timing,
    declare_future_tolerance,
    declare_gains_section,
    declare_int,
    declare_str,
    declare_vector,
    refuse_other_period,
    refuse_unverified,
    verified_gains,
)
from .qos import (
    ACTUATION_QOS,
    CHAIN_QOS,
    CLOCK_QOS,
    DIAGNOSTICS_QOS,
    INPUT_QOS,
    LATCHED_QOS,
    LATEST_QOS,
    MARKERS_QOS,
    REFERENCE_INPUT_QOS,
    REFERENCE_QOS,
    publisher_events,
    subscription_events,
)
from .runtime import apply_scheduling, drain, flush_publishers, make_executor, run

__all__ = [
    "CHAIN_QOS",
    "REFERENCE_QOS",
    "INPUT_QOS",
    "REFERENCE_INPUT_QOS",
    "LATEST_QOS",
    "CLOCK_QOS",
    "MARKERS_QOS",
    "ACTUATION_QOS",
    "LATCHED_QOS",
    "DIAGNOSTICS_QOS",
    "publisher_events",
    "subscription_events",
    "stamp_to_ns",
    "ns_to_stamp",
    "vector3_stamped",
    "finite",
    "diagnostics_message",
    "OK",
    "WARN",
    "ERROR",
    "EXIT_CONFIG",
    "NodeConfigError",
    "declare_float",
    "declare_duration_ns",
    "declare_future_tolerance",
    "declare_int",
    "declare_str",
    "declare_bool",
    "declare_vector",
    "declare_gains_section",
    "verified_gains",
    "declare_frame_timing",
    "refuse_other_period",
    "refuse_unverified",
    "compose",
    "GraphNode",
    "make_publisher",
    "make_subscription",
    "make_executor",
    "flush_publishers",
    "drain",
    "apply_scheduling",
    "run",
]
