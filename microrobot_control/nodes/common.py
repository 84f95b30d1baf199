"""What every node of the graph shares: topic names, QoS profiles, stamps, parameters, main().

Nothing here holds control math; see the package's core modules for that.

QoS choices (documented in the README):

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

import gc
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from ..errors import MicrorobotError
from ..security import security_check
from .executor import LeanExecutor
from .intra import IntraProcessBus

# Topic names, relative so that a namespace or a remap places several robots side by side.
REFERENCE = "reference"
MEASURED_POSITION = "measured_position"
GROUND_TRUTH = "ground_truth"
STATE_ESTIMATE = "state_estimate"
GRADIENT_COMMAND = "gradient_command"
APPLIED_GRADIENT = "applied_gradient"
COIL_CURRENTS = "coil_currents"
CLOCK = "/clock"
DIAGNOSTICS = "diagnostics"
FALCON_POSE = "falcon/pose"
FALCON_BUTTONS = "falcon/buttons"
FALCON_FORCE_COMMAND = "falcon/force_command"
#: The Falcon's operating state, CRTK-style (diagnostic_msgs/DiagnosticStatus, latched).
FALCON_STATE = "falcon/state"
#: The vessel phantom for RViz (plant_simulator with a phantom); not recorded: the phantom file
#: is the record.
VESSEL_MARKERS = "vessel/markers"

#: Every topic of docs/design.md's table with its message type, as rosbag2 spells it.
TOPIC_TYPES: dict[str, str] = {
    REFERENCE: "trajectory_msgs/msg/MultiDOFJointTrajectory",
    FALCON_POSE: "geometry_msgs/msg/PoseStamped",
    FALCON_BUTTONS: "sensor_msgs/msg/Joy",
    FALCON_FORCE_COMMAND: "geometry_msgs/msg/WrenchStamped",
    MEASURED_POSITION: "geometry_msgs/msg/PointStamped",
    GROUND_TRUTH: "nav_msgs/msg/Odometry",
    STATE_ESTIMATE: "nav_msgs/msg/Odometry",
    GRADIENT_COMMAND: "geometry_msgs/msg/Vector3Stamped",
    APPLIED_GRADIENT: "geometry_msgs/msg/Vector3Stamped",
    COIL_CURRENTS: "sensor_msgs/msg/JointState",
    CLOCK: "rosgraph_msgs/msg/Clock",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    FALCON_STATE: "diagnostic_msgs/msg/DiagnosticStatus",
}

VESSEL_FRAME = "vessel"
FALCON_FRAME = "falcon"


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
#: (the subscriber's message info) numbers it; the deadline contract is in the README. As deep
#: as the chain's topics: a reliable reader that falls behind (the recorder, in a loaded
#: lock-step run with steps published again) must still get every setpoint; with 100, such a
#: run lost 14. Volatile, the depth replays nothing to a late subscriber.
ACTUATION_QOS = _reliable(1000, transient_local=False)
#: A state that holds until it changes (the Falcon's operating state): the last one, latched.
LATCHED_QOS = _reliable(1, transient_local=True)
DIAGNOSTICS_QOS = _reliable(10, transient_local=False)

EXIT_CONFIG = 2


class NodeConfigError(MicrorobotError):
    """A parameter, gains file or bag a node was given cannot be used."""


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


class FaultLog:
    """A node's faults logged as errors, without flooding the log at the loop's rate.

    A fault of another kind than the last one logged is logged at once (at most ten a second);
    the same kind again at most once per ``period_s``, with the number of repeats not logged.
    Keeping the rclpy logger out of the 1 kHz path matters: each call inspects the caller's
    frame, about 0.2 ms on a small machine, even when the message is then filtered out.

    Parameters
    ----------
    logger : rclpy logger
    prefix : str, keyword-only
        Put before every message (e.g. ``"zero gradient: "``).
    period_s : float, keyword-only
        Minimum time between two messages of the same kind [s].
    """

    def __init__(self, logger: Any, *, prefix: str = "", period_s: float = 1.0) -> None:
        self._logger = logger
        self._prefix = prefix
        self._period_s = float(period_s)
        self._kind: str | None = None
        self._logged_at = -math.inf
        self.repeats = 0

    def __call__(self, kind: str, detail: str = "") -> str:
        """Note fault ``kind`` (a fixed text) with ``detail`` (what varies); return the full
        message, for the node's diagnostics."""
        message = f"{kind}: {detail}" if detail else kind
        now = time.monotonic()
        since = now - self._logged_at
        if since >= self._period_s or (kind != self._kind and since >= 0.1 * self._period_s):
            repeats = f" ({self.repeats} more not logged)" if self.repeats else ""
            self._logger.error(f"{self._prefix}{message}{repeats}")
            self._kind, self._logged_at, self.repeats = kind, now, 0
        else:
            self.repeats += 1
        return message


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


# ---------------------------------------------------------------------------------------------
# parameters


def _declare(node: Node, name: str, default: Any, descriptor: ParameterDescriptor) -> Any:
    # Read once, at start, by every node: a set at run time is refused (rclpy answers
    # "read-only"), never accepted and ignored.
    descriptor.read_only = True
    try:
        return node.declare_parameter(name, default, descriptor).value
    except rclpy.exceptions.InvalidParameterTypeException:
        kind = type(default).__name__.replace("str", "string").replace("float", "double")
        raise NodeConfigError(f"parameter {name}: expected a {kind}") from None
    except rclpy.exceptions.InvalidParameterValueException as exc:
        raise NodeConfigError(f"parameter {name}: {exc}") from None


def declare_float(
    node: Node,
    name: str,
    default: float,
    description: str,
    *,
    low: float = -1e300,
    high: float = 1e300,
) -> float:
    """Declare a double parameter with a range; return its value, checked against the range.

    An integer (``-p duration:=3``) is accepted as the same double.
    """
    descriptor = ParameterDescriptor(
        description=f"{description} [range {low:g} to {high:g}]", dynamic_typing=True
    )
    value = _declare(node, name, float(default), descriptor)
    if isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, float) or not math.isfinite(value) or not low <= value <= high:
        raise NodeConfigError(
            f"parameter {name} = {value!r} must be a number in [{low:g}, {high:g}]"
        )
    return value


def declare_duration_ns(
    node: Node,
    name: str,
    default: float,
    description: str,
    *,
    low: float = 0.0,
    high: float = 60.0,
) -> int:
    """Declare a duration parameter in seconds, as :func:`declare_float`; return it in integer
    nanoseconds, the unit of the stamps it is compared with."""
    return round(declare_float(node, name, default, description, low=low, high=high) * 1e9)


def declare_future_tolerance(node: Node) -> int:
    """``future_tolerance`` [s], the same in every node that reads stamps on wall time; return
    it in ns. An input stamped further ahead of the node's clock is dropped, not obeyed."""
    return declare_duration_ns(
        node,
        "future_tolerance",
        0.05,
        "wall time: an input stamped further ahead of this node's clock than this [s] is not "
        "obeyed: a frame is dropped, a command refused with zero (one bad stamp must not make "
        "every real frame look old)",
        high=10.0,
    )


def declare_int(
    node: Node, name: str, default: int, description: str, *, low: int = 0, high: int = 2**31 - 1
) -> int:
    descriptor = ParameterDescriptor(
        description=description,
        integer_range=[IntegerRange(from_value=low, to_value=high, step=1)],
    )
    value = _declare(node, name, int(default), descriptor)
    if not isinstance(value, int) or not low <= value <= high:
        raise NodeConfigError(f"parameter {name} = {value!r} must be in [{low}, {high}]")
    return value


def declare_str(
    node: Node, name: str, default: str, description: str, choices: Sequence[str] | None = None
) -> str:
    extra = f" (one of: {', '.join(choices)})" if choices else ""
    value = _declare(node, name, default, ParameterDescriptor(description=description + extra))
    if not isinstance(value, str):
        raise NodeConfigError(f"parameter {name} = {value!r} must be a string")
    if choices is not None and value not in choices:
        raise NodeConfigError(f"parameter {name} = {value!r} must be one of {', '.join(choices)}")
    return value


def declare_bool(node: Node, name: str, default: bool, description: str) -> bool:
    value = _declare(node, name, bool(default), ParameterDescriptor(description=description))
    if not isinstance(value, bool):
        raise NodeConfigError(f"parameter {name} = {value!r} must be true or false")
    return value


def declare_vector(
    node: Node, name: str, default: Sequence[float], description: str, length: int = 3
) -> np.ndarray:
    """Declare a double-array parameter of fixed length (finite entries)."""
    value = _declare(
        node, name, [float(v) for v in default], ParameterDescriptor(description=description)
    )
    try:
        array = np.asarray(list(value), dtype=float)
    except (TypeError, ValueError):
        raise NodeConfigError(f"parameter {name} = {value!r} must be {length} numbers") from None
    if array.shape != (length,) or not np.all(np.isfinite(array)):
        raise NodeConfigError(f"parameter {name} = {value!r} must be {length} finite numbers")
    return array


def declare_gains_section(node: Node, keys: Sequence[tuple[str, int]]) -> dict[str, Any]:
    """Declare the gains-file parameters of this node's section (no defaults: they must come
    from ``--params-file``) and return them as a mapping for
    :func:`microrobot_control.gains.gains_from_dict`.

    ``keys`` lists (name, length) with length 0 for a scalar double, -1 for a bool, -2 for a
    string.
    """
    from rclpy.parameter import Parameter

    out: dict[str, Any] = {}
    missing = []
    for name, length in keys:
        kind = {0: Parameter.Type.DOUBLE, -1: Parameter.Type.BOOL, -2: Parameter.Type.STRING}.get(
            length, Parameter.Type.DOUBLE_ARRAY
        )
        try:
            param = node.declare_parameter(
                name, kind, ParameterDescriptor(description=f"gains file: {name}")
            )
        except rclpy.exceptions.InvalidParameterTypeException as exc:
            raise NodeConfigError(f"gains parameter {name}: wrong type ({exc})") from None
        value = param.value
        if value is None:
            missing.append(name)
            continue
        out[name] = list(value) if length > 0 else value
    if missing:
        raise NodeConfigError(
            "no gains: missing parameters "
            + ", ".join(missing)
            + " (pass the gains file with --ros-args --params-file FILE)"
        )
    return out


def verified_gains(
    node: Node, what: str, keys, parse: Callable, checks_of: Callable, scenario_file: str
) -> tuple[Any, Any]:
    """Declare this node's gains parameters, validate them with ``parse``, load the scenario
    and refuse (NodeConfigError) unless every check of ``checks_of(gains)`` holds."""
    from ..config import config_path, load_scenario

    params = declare_gains_section(node, keys)
    try:
        gains = parse(params, source="parameters", prefix="")
        scenario = load_scenario(scenario_file or config_path("scenario_paper.yaml"))
    except MicrorobotError as exc:
        raise NodeConfigError(str(exc)) from None
    refuse_unverified(what, checks_of(gains))
    return gains, scenario


def declare_frame_timing(node: Node, what: str) -> tuple[float, float, float]:
    """The frame timing parameters of the observer and the controller: ``actuation_latency``
    [s] (the description is the node's ``what``), ``coast_time`` [s] and ``camera_rate`` [Hz],
    validated (a latency past the coast time would never act)."""
    from ..timing import DEFAULT_COAST_TIME

    latency = declare_float(node, "actuation_latency", 0.0, what, low=0.0, high=1.0)
    coast_time = declare_float(
        node,
        "coast_time",
        DEFAULT_COAST_TIME,
        "lock-step: a gradient acts at most this long after its measurement's stamp [s] (the "
        "coils' deadline)",
        low=1e-4,
        high=10.0,
    )
    camera_rate = declare_float(
        node,
        "camera_rate",
        0.0,
        "frames per second of the camera; the gains must be for this period (0: the "
        "scenario's sample rate)",
        low=0.0,
        high=1e6,
    )
    if round(latency * 1e9) >= round(coast_time * 1e9):
        raise NodeConfigError(
            f"parameter actuation_latency = {latency:g} s must be shorter than coast_time = "
            f"{coast_time:g} s (a gradient would never act)"
        )
    return latency, coast_time, camera_rate


def refuse_other_period(sample_period: float, camera_rate: float) -> None:
    """Raise NodeConfigError unless the gains' sample period is the camera's frame period."""
    if abs(sample_period * camera_rate - 1.0) > 1e-9:
        raise NodeConfigError(
            f"the gains are for a sample period of {sample_period:g} s, the camera runs at "
            f"{camera_rate:g} Hz ({1.0 / camera_rate:g} s): synthesize gains for it "
            f"(microrobot synthesize --camera-rate {camera_rate:g})"
        )


def refuse_unverified(what: str, checks: Any) -> None:
    """Raise NodeConfigError listing every failed certificate check (no gains, no actuation)."""
    failing = [f"{c.name} on {c.axis}" for c in checks if not c.ok]
    if failing:
        raise NodeConfigError(f"{what} gains fail verification: " + ", ".join(failing))


# ---------------------------------------------------------------------------------------------
# diagnostics


def diagnostics_message(
    node: Node, level: int, message: str, values: dict[str, Any]
) -> DiagnosticArray:
    """One ``DiagnosticStatus`` named after the node, with ``values`` as key-value pairs, plus
    ``cpu_s``: the process's CPU time so far (user + system) [s], and ``pid``, for the
    benchmarks (nodes composed in one process share both); with the node's ``telemetry``, its
    window (:mod:`microrobot_control.telemetry`)."""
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


# ---------------------------------------------------------------------------------------------
# main


def make_executor(*, context: Any = None):
    """The executor of every node, chosen by ``MICROROBOT_EXECUTOR``: ``lean`` (default,
    :class:`~microrobot_control.nodes.executor.LeanExecutor`), ``single`` (rclpy's
    SingleThreadedExecutor) or ``events`` (rclpy's experimental EventsExecutor). The README's
    performance table has the measured difference."""
    kind = os.environ.get("MICROROBOT_EXECUTOR", "lean")
    if kind == "lean":
        return LeanExecutor(context=context)
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if kind == "single":
        return SingleThreadedExecutor(context=context)
    raise NodeConfigError(f"MICROROBOT_EXECUTOR={kind!r}: must be 'lean', 'single' or 'events'")


def flush_publishers(nodes: Sequence[Node], *, timeout_s: float = 2.0) -> bool:
    """Wait until every reliable sample the nodes published is acknowledged by every matched
    subscription (in its history), for at most ``timeout_s`` [s] in all; True if it was.

    A process that exits right after publishing loses what DDS has not delivered yet: the coil
    driver's last zero, or the end of a session a recorder that lags under load still has to
    receive (in lock-step a missing step in the bag reads as a missing step of the run).
    """
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    acked = True
    for node in nodes:
        for publisher in node.publishers:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return False
            try:
                done = publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
            except (_rclpy.InvalidHandle, _rclpy.RCLError):  # gone, or the RMW cannot tell
                continue
            acked = acked and done
    return acked


def drain(executor: Any, nodes: Sequence[Node], *, timeout_s: float, quiet_s: float = 0.3) -> int:
    """Keep taking what the subscriptions already hold after a stop was asked for, until
    nothing new came for ``quiet_s`` [s] or ``timeout_s`` [s] passed; the messages taken.

    A recorder that lags under load (nice 10, 7 processes on 2 cores) still held the last 6 s
    of a 15 s Falcon session in its DDS history when SIGINT came; stopping there lost them.
    Progress is each node's ``received`` count.
    """

    def received() -> int:
        return sum(int(getattr(node, "received", 0)) for node in nodes)

    start = received()
    deadline = time.monotonic() + timeout_s
    last, quiet_since = start, time.monotonic()
    while executor.context.ok() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        now, count = time.monotonic(), received()
        if count != last:
            last, quiet_since = count, now
        elif now - quiet_since >= quiet_s:
            break
    return last - start


def _cpu_list(text: str) -> set[int]:
    """``0,1`` or ``0-3`` or a mix, as taskset takes them."""
    cpus: set[int] = set()
    for part in text.split(","):
        lo, _, hi = part.strip().partition("-")
        first, last = int(lo), int(hi or lo)
        if first < 0 or last < first:
            raise ValueError(part)
        cpus.update(range(first, last + 1))
    return cpus


def apply_scheduling() -> list[str]:
    """Real-time priority and CPU affinity of this process, from ``MICROROBOT_RT_PRIORITY``
    (SCHED_FIFO, 1-99) and ``MICROROBOT_CPUS`` (``0,1``, ``0-1``), set before rclpy starts its
    threads so that the middleware's inherit them. Where the OS refuses, a warning and the
    normal scheduling: the returned lines say what was applied or refused (the node logs
    them). A malformed value is a :class:`NodeConfigError`.
    """
    said: list[str] = []
    priority = os.environ.get("MICROROBOT_RT_PRIORITY", "").strip()
    if priority:
        try:
            level = int(priority)
            if not 1 <= level <= 99:
                raise ValueError
        except ValueError:
            raise NodeConfigError(
                f"MICROROBOT_RT_PRIORITY = {priority!r} must be a priority from 1 to 99"
            ) from None
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(level))
            said.append(f"scheduling: SCHED_FIFO priority {level}")
        except (PermissionError, OSError) as exc:
            said.append(
                f"warning: SCHED_FIFO priority {level} not permitted ({exc.strerror}): "
                "normal scheduling"
            )
    cpus = os.environ.get("MICROROBOT_CPUS", "").strip()
    if cpus:
        try:
            wanted = _cpu_list(cpus)
        except ValueError:
            raise NodeConfigError(
                f"MICROROBOT_CPUS = {cpus!r} must be CPUs like 0,1 or 0-1"
            ) from None
        try:
            os.sched_setaffinity(0, wanted)
            said.append(f"scheduling: CPUs {sorted(wanted)}")
        except OSError as exc:
            said.append(f"warning: CPUs {sorted(wanted)} not permitted ({exc.strerror}): all CPUs")
    return said


def run(
    node_factory: Callable[[], Node | list[Node]], name: str, args: list[str] | None = None
) -> int:
    """Init, build the node (or nodes: composed in one process, one executor), spin until
    SIGINT/SIGTERM or a node is done, then clean up.

    rclpy's own signal handlers are replaced by ours: they only ask the loop to stop, so the
    context is still valid when the node's ``on_shutdown`` runs (the coil driver publishes its
    zero gradient there). A bad parameter, gains file or bag prints one line and returns 2.
    A node sets ``done = True`` to end by itself and ``exit_status`` to fail.
    """
    stop = threading.Event()

    def request_stop(signum: int, frame: Any) -> None:
        stop.set()

    try:
        scheduling = apply_scheduling()
    except NodeConfigError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    for line in scheduling:
        print(f"{name}: {line}", file=sys.stderr if line.startswith("warning") else sys.stdout)

    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except rclpy._rclpy_pybind11.RCLError as exc:
        # A malformed --ros-args or parameter file: rcl's message, first line only; or security
        # asked of a middleware without it (rcl says only "error not set").
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "bad --ros-args"
        line, _ = security_check()
        print(f"{name}: error: {line or first}", file=sys.stderr)
        return EXIT_CONFIG
    line, go_on = security_check()
    if line:
        print(f"{name}: {'warning' if go_on else 'error'}: {line}", file=sys.stderr)
        if not go_on:
            rclpy.try_shutdown()
            return EXIT_CONFIG
    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    nodes: list[Node] = []
    status = 0
    try:
        built = node_factory()
        nodes = list(built) if isinstance(built, list) else [built]
        if os.environ.get("MICROROBOT_GC_FREEZE", "1") != "0":
            # What start-up made (modules, numba, magpylib, the field cache) goes to the
            # permanent generation, so the collector's full passes in the 1 kHz loop do not
            # walk it: they stalled the loop for tens of milliseconds.
            gc.collect()
            gc.freeze()
        executor = make_executor()
        for node in nodes:
            executor.add_node(node)
        while (
            not stop.is_set()
            and rclpy.ok()
            and not any(getattr(node, "done", False) for node in nodes)
        ):
            executor.spin_once(timeout_sec=0.05)
        drain_s = max((float(getattr(node, "drain_s", 0.0)) for node in nodes), default=0.0)
        if drain_s > 0.0 and rclpy.ok():
            drain(executor, nodes, timeout_s=drain_s)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except MicrorobotError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        status = EXIT_CONFIG
    except rclpy.exceptions.ParameterException as exc:
        # rclpy's own parameters (use_sim_time:=maybe) are declared before ours can say so.
        print(f"{name}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        status = EXIT_CONFIG
    finally:
        # Every node's last words first (the coil driver's zero gradient reaches a composed
        # observer that still exists), then the nodes go.
        for node in nodes:
            finisher = getattr(node, "on_shutdown", None)
            if finisher is not None and rclpy.ok():
                finisher()
        if rclpy.ok():
            flush_s = max((float(getattr(node, "flush_s", 2.0)) for node in nodes), default=2.0)
            flush_publishers(nodes, timeout_s=flush_s)
        for node in nodes:
            status = status or int(getattr(node, "exit_status", 0))
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return status
