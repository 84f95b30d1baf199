"""The gains file: a ROS 2 parameter file shared by the controller and observer nodes.

Layout (SI, matrices row-major)::

    controller:
      ros__parameters: {K_x, K_y, K_z, lambda_x.., Xc_x.., Cz_x.., X0_x.., u_bar_max_x..,
                        alpha_x.., u_max, a, b, feed_gravity, formulation, sample_period,
                        certified_delay}
    observer:
      ros__parameters: {L_x.., mu_x.., Po_x.., a, b, sample_period}

It loads with ``--ros-args --params-file FILE`` and with :func:`read_gains`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..config import AXES, _Reader, load_yaml
from ..errors import ConfigError


@dataclass(frozen=True)
class GainsKey:
    """One parameter of a gains-file section, as a node declares it.

    ``kind`` is ``"double"``, ``"doubles"`` (an array of ``length``, a matrix row-major),
    ``"bool"`` or ``"string"``. Per-axis keys have ``{axis}`` in their name.
    """

    name: str
    kind: str
    length: int = 0


#: The gains-file schema: the keys of each section, from which the nodes declare their
#: parameters and against which :func:`gains_to_dict` is tested. Per axis first, in AXES order.
GAINS_SCHEMA: dict[str, tuple[GainsKey, ...]] = {
    "controller": (
        GainsKey("K_{axis}", "doubles", 3),
        GainsKey("lambda_{axis}", "double"),
        GainsKey("Xc_{axis}", "doubles", 9),
        GainsKey("Cz_{axis}", "doubles", 9),
        GainsKey("X0_{axis}", "doubles", 3),
        GainsKey("u_bar_max_{axis}", "double"),
        GainsKey("alpha_{axis}", "double"),
        GainsKey("u_max", "double"),
        GainsKey("a", "double"),
        GainsKey("b", "double"),
        GainsKey("feed_gravity", "bool"),
        GainsKey("formulation", "string"),
        GainsKey("sample_period", "double"),
        GainsKey("certified_delay", "double"),
    ),
    "observer": (
        GainsKey("L_{axis}", "doubles", 2),
        GainsKey("mu_{axis}", "double"),
        GainsKey("Po_{axis}", "doubles", 4),
        GainsKey("a", "double"),
        GainsKey("b", "double"),
        GainsKey("sample_period", "double"),
    ),
}


def section_keys(section: str) -> list[GainsKey]:
    """The keys of gains-file ``section`` (``"controller"`` or ``"observer"``), per-axis keys
    expanded (axis by axis, in the schema's order within an axis)."""
    schema = GAINS_SCHEMA[section]
    per_axis = [k for k in schema if "{axis}" in k.name]
    shared = [k for k in schema if "{axis}" not in k.name]
    expanded = [
        GainsKey(k.name.format(axis=axis), k.kind, k.length) for axis in AXES for k in per_axis
    ]
    return expanded + shared


@dataclass(frozen=True)
class AxisGains:
    """Observer and controller data of one axis (see
    :mod:`microrobot_control.control.synthesis`)."""

    K: np.ndarray  # (3,)
    lambda_: float
    Xc: np.ndarray  # (3, 3)
    Cz: np.ndarray  # (3, 3)
    X0: np.ndarray | None  # (3,)
    u_bar_max: float | None
    alpha: float
    L: np.ndarray  # (2,)
    mu: float
    Po: np.ndarray  # (2, 2)


@dataclass(frozen=True)
class Gains:
    """A complete design: three axes plus the model it was made for.

    Attributes
    ----------
    axes : tuple of AxisGains
        x, y, z.
    a, b : float
        Drag [1/s] and gradient-to-acceleration [(m/s^2)/(T/m)] coefficients.
    u_max : float
        Gradient limit per axis [T/m].
    sample_period : float
        Control period the discrete observer and loop were checked for [s].
    feed_gravity : bool
        The controller feeds the known gravity forward.
    formulation : str
        ``weighted`` or ``paper``.
    certified_delay : float
        Measurement-to-actuation latency the sampled loop is certified stable with [s]
        (:func:`microrobot_control.control.certificates.certified_delay`, checked by ``verify``);
        the controller and the coil driver refuse commands later than it. 0: not recorded.
    """

    axes: tuple[AxisGains, AxisGains, AxisGains]
    a: float
    b: float
    u_max: float
    sample_period: float
    feed_gravity: bool = True
    formulation: str = "weighted"
    source: str = "<memory>"
    certified_delay: float = 0.0

    @property
    def K(self) -> np.ndarray:
        """Controller gains, shape (3 axes, 3)."""
        return np.stack([ax.K for ax in self.axes])

    @property
    def L(self) -> np.ndarray:
        """Observer gains, shape (3 axes, 2)."""
        return np.stack([ax.L for ax in self.axes])


def _floats(values: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=float).ravel()]


def gains_to_dict(gains: Gains) -> dict[str, Any]:
    """The parameter-file mapping of ``gains``."""
    ctl: dict[str, Any] = {}
    obs: dict[str, Any] = {}
    for name, ax in zip(AXES, gains.axes, strict=True):
        ctl[f"K_{name}"] = _floats(ax.K)
        ctl[f"lambda_{name}"] = float(ax.lambda_)
        ctl[f"Xc_{name}"] = _floats(ax.Xc)
        ctl[f"Cz_{name}"] = _floats(ax.Cz)
        if ax.X0 is not None:
            ctl[f"X0_{name}"] = _floats(ax.X0)
        if ax.u_bar_max is not None:
            ctl[f"u_bar_max_{name}"] = float(ax.u_bar_max)
        ctl[f"alpha_{name}"] = float(ax.alpha)
        obs[f"L_{name}"] = _floats(ax.L)
        obs[f"mu_{name}"] = float(ax.mu)
        obs[f"Po_{name}"] = _floats(ax.Po)
    for section in (ctl, obs):
        section["a"] = float(gains.a)
        section["b"] = float(gains.b)
    ctl["u_max"] = float(gains.u_max)
    ctl["feed_gravity"] = bool(gains.feed_gravity)
    ctl["formulation"] = gains.formulation
    ctl["sample_period"] = float(gains.sample_period)
    ctl["certified_delay"] = float(gains.certified_delay)
    obs["sample_period"] = float(gains.sample_period)
    return {"controller": {"ros__parameters": ctl}, "observer": {"ros__parameters": obs}}


def write_gains(path: str | Path, gains: Gains, *, header: str = "") -> None:
    """Write ``gains`` as a ROS 2 parameter file (floats with full precision)."""
    text = yaml.safe_dump(gains_to_dict(gains), sort_keys=False, default_flow_style=None, width=200)
    if header:
        text = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines()) + text
    Path(path).write_text(text, encoding="utf-8")


def _matrix(r: _Reader, key: str, shape: tuple[int, ...]) -> np.ndarray:
    return r.vector(key, int(np.prod(shape))).reshape(shape)


@dataclass(frozen=True)
class ObserverAxis:
    """The observer part of one axis."""

    L: np.ndarray  # (2,)
    mu: float
    Po: np.ndarray  # (2, 2)


@dataclass(frozen=True)
class ControllerAxis:
    """The controller part of one axis."""

    K: np.ndarray  # (3,)
    lambda_: float
    Xc: np.ndarray  # (3, 3)
    Cz: np.ndarray  # (3, 3)
    X0: np.ndarray | None
    u_bar_max: float | None
    alpha: float


@dataclass(frozen=True)
class ObserverSection:
    """``observer.ros__parameters`` of a gains file, validated."""

    axes: tuple[ObserverAxis, ObserverAxis, ObserverAxis]
    a: float
    b: float
    sample_period: float
    source: str = "<memory>"

    @property
    def L(self) -> np.ndarray:
        return np.stack([ax.L for ax in self.axes])


@dataclass(frozen=True)
class ControllerSection:
    """``controller.ros__parameters`` of a gains file, validated."""

    axes: tuple[ControllerAxis, ControllerAxis, ControllerAxis]
    a: float
    b: float
    u_max: float
    feed_gravity: bool
    formulation: str
    source: str = "<memory>"
    sample_period: float | None = None  # [s] (files before the certified delay: absent)
    certified_delay: float = 0.0  # [s] 0: not recorded

    @property
    def K(self) -> np.ndarray:
        return np.stack([ax.K for ax in self.axes])


def observer_section(
    params: Mapping[str, Any],
    *,
    source: str = "<memory>",
    prefix: str = "observer.ros__parameters.",
) -> ObserverSection:
    """Validate the observer's parameters (a flat mapping, as a node receives them)."""
    r = _Reader(params, source, prefix)
    x, y, z = (
        ObserverAxis(
            L=_matrix(r, f"L_{name}", (2,)),
            mu=r.number(f"mu_{name}", positive=True),
            Po=_matrix(r, f"Po_{name}", (2, 2)),
        )
        for name in AXES
    )
    return ObserverSection(
        axes=(x, y, z),
        a=r.number("a", positive=True),
        b=r.number("b", positive=True),
        sample_period=r.number("sample_period", 1.0e-3, positive=True),
        source=source,
    )


def controller_section(
    params: Mapping[str, Any],
    *,
    source: str = "<memory>",
    prefix: str = "controller.ros__parameters.",
) -> ControllerSection:
    """Validate the controller's parameters (a flat mapping, as a node receives them)."""
    r = _Reader(params, source, prefix)
    axes = []
    for name in AXES:
        X0 = _matrix(r, f"X0_{name}", (3,)) if r.has(f"X0_{name}") else None
        u_bar_max = (
            r.number(f"u_bar_max_{name}", positive=True) if r.has(f"u_bar_max_{name}") else None
        )
        axes.append(
            ControllerAxis(
                K=_matrix(r, f"K_{name}", (3,)),
                lambda_=r.number(f"lambda_{name}", positive=True),
                Xc=_matrix(r, f"Xc_{name}", (3, 3)),
                Cz=_matrix(r, f"Cz_{name}", (3, 3)),
                X0=X0,
                u_bar_max=u_bar_max,
                alpha=r.number(f"alpha_{name}", 0.0, nonnegative=True),
            )
        )
    feed_gravity = r.raw("feed_gravity", True)
    if not isinstance(feed_gravity, bool):
        raise ConfigError("expected true or false", path=source, key=prefix + "feed_gravity")
    formulation = r.raw("formulation", "weighted")
    if formulation not in ("weighted", "paper"):
        raise ConfigError(
            f"must be 'weighted' or 'paper', got {formulation!r}",
            path=source,
            key=prefix + "formulation",
        )
    x, y, z = axes
    return ControllerSection(
        axes=(x, y, z),
        a=r.number("a", positive=True),
        b=r.number("b", positive=True),
        u_max=r.number("u_max", positive=True),
        feed_gravity=feed_gravity,
        formulation=formulation,
        source=source,
        sample_period=r.number("sample_period", positive=True) if r.has("sample_period") else None,
        certified_delay=r.number("certified_delay", 0.0, nonnegative=True),
    )


def gains_from_dict(data: dict[str, Any], *, source: str = "<memory>") -> Gains:
    """Validate a parameter-file mapping into :class:`Gains` (errors name the key)."""
    top = _Reader(data, source)
    ctl = controller_section(
        top.section("controller").section("ros__parameters").data, source=source
    )
    obs = observer_section(top.section("observer").section("ros__parameters").data, source=source)
    for name in ("a", "b", "sample_period"):
        if name == "sample_period" and ctl.sample_period is None:
            continue
        if not np.isclose(getattr(obs, name), getattr(ctl, name), rtol=1e-9):
            raise ConfigError(
                f"differs from controller.ros__parameters.{name}",
                path=source,
                key=f"observer.ros__parameters.{name}",
            )
    x, y, z = (
        AxisGains(
            K=c.K,
            lambda_=c.lambda_,
            Xc=c.Xc,
            Cz=c.Cz,
            X0=c.X0,
            u_bar_max=c.u_bar_max,
            alpha=c.alpha,
            L=o.L,
            mu=o.mu,
            Po=o.Po,
        )
        for c, o in zip(ctl.axes, obs.axes, strict=True)
    )
    return Gains(
        axes=(x, y, z),
        a=ctl.a,
        b=ctl.b,
        u_max=ctl.u_max,
        sample_period=obs.sample_period,
        feed_gravity=ctl.feed_gravity,
        formulation=ctl.formulation,
        source=source,
        certified_delay=ctl.certified_delay,
    )


def read_gains(path: str | Path) -> Gains:
    """Read and validate a gains file (shapes and signs; certificates: see certificates.py)."""
    return gains_from_dict(load_yaml(path), source=str(path))
