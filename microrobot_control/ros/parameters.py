"""Node parameters: declared with descriptors and ranges, validated before anything publishes."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor
from rclpy.node import Node

from ..control.gains import GainsKey
from ..errors import MicrorobotError

EXIT_CONFIG = 2


class NodeConfigError(MicrorobotError):
    """A parameter, gains file or bag a node was given cannot be used."""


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


def declare_gains_section(node: Node, keys: Sequence[GainsKey]) -> dict[str, Any]:
    """Declare the gains-file parameters of this node's section (no defaults: they must come
    from ``--params-file``) and return them as a mapping for the section's validator.

    ``keys`` are the section's :class:`~microrobot_control.control.gains.GainsKey` entries
    (:func:`~microrobot_control.control.gains.section_keys`).
    """
    from rclpy.parameter import Parameter

    types = {
        "double": Parameter.Type.DOUBLE,
        "doubles": Parameter.Type.DOUBLE_ARRAY,
        "bool": Parameter.Type.BOOL,
        "string": Parameter.Type.STRING,
    }
    out: dict[str, Any] = {}
    missing = []
    for key in keys:
        try:
            param = node.declare_parameter(
                key.name,
                types[key.kind],
                ParameterDescriptor(description=f"gains file: {key.name}"),
            )
        except rclpy.exceptions.InvalidParameterTypeException as exc:
            raise NodeConfigError(f"gains parameter {key.name}: wrong type ({exc})") from None
        value = param.value
        if value is None:
            missing.append(key.name)
            continue
        out[key.name] = list(value) if key.kind == "doubles" else value
    if missing:
        raise NodeConfigError(
            "no gains: missing parameters "
            + ", ".join(missing)
            + " (pass the gains file with --ros-args --params-file FILE)"
        )
    return out


def verified_gains(
    node: Node,
    what: str,
    keys: Sequence[GainsKey],
    parse: Callable,
    checks_of: Callable,
    scenario_file: str,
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
    from ..world.timing import DEFAULT_COAST_TIME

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
