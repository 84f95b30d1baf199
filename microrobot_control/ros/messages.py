"""Message helpers shared by the nodes: stamps, stamped vectors and diagnostics."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node

from ..interface import VESSEL_FRAME

# ---------------------------------------------------------------------------------------------
# stamps


def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` to integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds to ``builtin_interfaces/Time``."""
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def vector3_stamped(stamp_ns: int, u: Sequence[float]) -> Any:
    """A ``geometry_msgs/Vector3Stamped`` in frame ``vessel`` (a gradient [T/m])."""
    msg = Vector3Stamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = VESSEL_FRAME
    msg.vector.x, msg.vector.y, msg.vector.z = (float(v) for v in u)
    return msg


def finite(values: Sequence[float]) -> bool:
    """All finite (no NaN, no infinity)."""
    return all(math.isfinite(v) for v in values)


# ---------------------------------------------------------------------------------------------
# diagnostics


def diagnostics_message(
    node: Node, level: int, message: str, values: dict[str, Any]
) -> DiagnosticArray:
    """One ``DiagnosticStatus`` named after the node, with ``values`` as key-value pairs, plus
    ``cpu_s``: the process's CPU time so far (user + system) [s], and ``pid``, for the
    benchmarks (nodes composed in one process share both); with the node's ``telemetry``, its
    window (:mod:`microrobot_control.live.telemetry`)."""
    telemetry = getattr(node, "telemetry", None)
    if telemetry is not None:  # the node's own values win a name they share
        values = {**telemetry.window(time.monotonic()), **values}
    values = {**values, "cpu_s": round(time.process_time(), 4), "pid": os.getpid()}
    status = DiagnosticStatus(
        level=bytes([level]) if isinstance(level, int) else level,
        name=node.get_fully_qualified_name(),
        message=message,
        hardware_id="microrobot_control",
        values=[KeyValue(key=k, value=str(v)) for k, v in values.items()],
    )
    array = DiagnosticArray(status=[status])
    array.header.stamp = node.get_clock().now().to_msg()
    return array


OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
