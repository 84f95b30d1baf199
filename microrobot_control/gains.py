"""The gains file: a ROS 2 parameter file shared by the controller and observer nodes.

Layout (SI, matrices row-major)::

    controller:
      ros__parameters: {K_x, K_y, K_z, lambda_x.., Xc_x.., Cz_x.., X0_x.., u_bar_max_x..,
                        alpha_x.., u_max, a, b, feed_gravity, formulation}
    observer:
      ros__parameters: {L_x.., mu_x.., Po_x.., a, b, sample_period}

It loads with ``--ros-args --params-file FILE`` and with :func:`read_gains`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .config import AXES, _Reader, load_yaml
from .errors import ConfigError


@dataclass(frozen=True)
class AxisGains:
    """Observer and controller data of one axis (see :mod:`microrobot_control.synthesis`)."""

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
    """

    axes: tuple[AxisGains, AxisGains, AxisGains]
    a: float
    b: float
    u_max: float
    sample_period: float
    feed_gravity: bool = True
    formulation: str = "weighted"
    source: str = "<memory>"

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


def gains_from_dict(data: dict[str, Any], *, source: str = "<memory>") -> Gains:
    """Validate a parameter-file mapping into :class:`Gains` (errors name the key)."""
    top = _Reader(data, source)
    ctl = top.section("controller").section("ros__parameters")
    obs = top.section("observer").section("ros__parameters")
    a = ctl.number("a", positive=True)
    b = ctl.number("b", positive=True)
    if not np.isclose(obs.number("a", positive=True), a, rtol=1e-9):
        raise ConfigError(
            "differs from controller.ros__parameters.a",
            path=source,
            key="observer.ros__parameters.a",
        )
    if not np.isclose(obs.number("b", positive=True), b, rtol=1e-9):
        raise ConfigError(
            "differs from controller.ros__parameters.b",
            path=source,
            key="observer.ros__parameters.b",
        )
    axes = []
    for name in AXES:
        X0 = _matrix(ctl, f"X0_{name}", (3,)) if ctl.has(f"X0_{name}") else None
        u_bar_max = (
            ctl.number(f"u_bar_max_{name}", positive=True) if ctl.has(f"u_bar_max_{name}") else None
        )
        axes.append(
            AxisGains(
                K=_matrix(ctl, f"K_{name}", (3,)),
                lambda_=ctl.number(f"lambda_{name}", positive=True),
                Xc=_matrix(ctl, f"Xc_{name}", (3, 3)),
                Cz=_matrix(ctl, f"Cz_{name}", (3, 3)),
                X0=X0,
                u_bar_max=u_bar_max,
                alpha=ctl.number(f"alpha_{name}", 0.0, nonnegative=True),
                L=_matrix(obs, f"L_{name}", (2,)),
                mu=obs.number(f"mu_{name}", positive=True),
                Po=_matrix(obs, f"Po_{name}", (2, 2)),
            )
        )
    feed_gravity = ctl.raw("feed_gravity", True)
    if not isinstance(feed_gravity, bool):
        raise ConfigError(
            "expected true or false", path=source, key="controller.ros__parameters.feed_gravity"
        )
    formulation = ctl.raw("formulation", "weighted")
    if formulation not in ("weighted", "paper"):
        raise ConfigError(
            f"must be 'weighted' or 'paper', got {formulation!r}",
            path=source,
            key="controller.ros__parameters.formulation",
        )
    return Gains(
        axes=tuple(axes),
        a=a,
        b=b,
        u_max=ctl.number("u_max", positive=True),
        sample_period=obs.number("sample_period", 1.0e-3, positive=True),
        feed_gravity=feed_gravity,
        formulation=formulation,
        source=source,
    )


def read_gains(path: str | Path) -> Gains:
    """Read and validate a gains file (shapes and signs; certificates: see certificates.py)."""
    return gains_from_dict(load_yaml(path), source=str(path))
