"""Design settings: what the LMI synthesis is asked to achieve.

Two bundled settings files: ``config/design.yaml`` (our default, a weighted performance output
with a controller decay rate, tuned for real tracking under the force limit and vision noise) and
``config/design_paper.yaml`` (the paper's unweighted formulation with Table 3's lambda and mu).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import AXES, Robot, Scenario, _Reader, load_yaml
from ..errors import ConfigError, SynthesisError
from .gains import AxisGains, Gains


@dataclass(frozen=True)
class DesignSettings:
    """Targets and weights of the per-axis LMI designs (vectors are per axis x, y, z).

    Attributes
    ----------
    formulation : str
        ``"weighted"`` (z = Cz X~) or ``"paper"`` (Cz = I, the paper's criterion 37).
    mu : ndarray
        Observer decay rate of ``V_o = e^T Po e`` [1/s] (Theorem 1); every observer pole then has
        a real part below ``-mu/2``.
    observer_pole_limit : ndarray or None
        No observer pole faster than this [1/s] (keeps the gain, and the noise it passes, finite).
    lambda_ : ndarray
        H-infinity attenuation level (Theorem 2), in units of z per (m/s^2).
    Cz : ndarray, shape (3, 3, 3)
        Performance output matrix per axis.
    alpha : ndarray
        Controller decay rate [1/s]: closed-loop poles left of ``-alpha`` (0: none imposed).
    controller_pole_limit : ndarray or None
        No controller pole faster than this [1/s].
    initial_error : ndarray, shape (3, 3)
        ``X~(0)`` per axis for the input-bound LMI 51 (m, m/s, m s).
    feedforward_headroom : float
        Acceleration kept free of the feedback for the reference feed-forward [m/s^2].
    feed_gravity : bool
        Whether the controller feeds the known gravity forward (then ``u_bar`` need not carry it).
    """

    formulation: str
    mu: np.ndarray
    observer_pole_limit: np.ndarray | None
    lambda_: np.ndarray
    Cz: np.ndarray
    alpha: np.ndarray
    controller_pole_limit: np.ndarray | None
    initial_error: np.ndarray
    feedforward_headroom: float
    feed_gravity: bool
    source: str = "<memory>"

    def u_bar_max(self, robot: Robot, scenario: Scenario) -> np.ndarray:
        """Bound on the auxiliary control per axis for LMI 52 [m/s^2].

        What the force limit leaves once the known gravity (when fed forward) and the reference
        feed-forward headroom are set aside.
        """
        budget = np.full(3, robot.accel_max)
        if self.feed_gravity:
            budget = budget - np.abs(scenario.gravity)
        budget = budget - self.feedforward_headroom
        if np.any(budget <= 0.0):
            axis = AXES[int(np.argmin(budget))]
            raise ConfigError(
                f"the force limit leaves no control authority on axis {axis} "
                f"({robot.accel_max:.3g} m/s^2 against gravity and headroom)",
                path=self.source,
                key="controller.feedforward_headroom",
            )
        return budget


def _optional_limit(r: _Reader, key: str) -> np.ndarray | None:
    if not r.has(key) or r.raw(key) is None:
        return None
    return r.per_axis(key, positive=True)


def load_design(path: str | Path, scenario: Scenario | None = None) -> DesignSettings:
    """Load a design settings file.

    ``controller.initial_error`` may be ``table2`` (then ``X~(0)`` is the scenario's initial
    position against a reference starting at the origin, the paper's reading) or a per-axis
    position error [m].
    """
    path = str(path)
    r = _Reader(load_yaml(path), path)
    formulation = r.raw("formulation")
    if formulation not in ("weighted", "paper"):
        raise ConfigError(
            f"must be 'weighted' or 'paper', got {formulation!r}", path=path, key="formulation"
        )
    obs = r.section("observer")
    ctl = r.section("controller")
    if formulation == "paper":
        Cz = np.tile(np.eye(3), (3, 1, 1))
    else:
        weights = ctl.section("performance_weights")
        w = np.stack(
            [
                weights.per_axis("position", nonnegative=True),
                weights.per_axis("velocity", nonnegative=True),
                weights.per_axis("integral", nonnegative=True),
            ],
            axis=1,
        )
        if np.any(w.sum(axis=1) <= 0.0):
            raise ConfigError(
                "at least one weight must be positive",
                path=path,
                key="controller.performance_weights",
            )
        Cz = np.stack([np.diag(row) for row in w])
    raw_x0 = ctl.raw("initial_error")
    if raw_x0 == "table2":
        if scenario is None:
            raise ConfigError(
                "'table2' needs a scenario", path=path, key="controller.initial_error"
            )
        e0 = scenario.position0.copy()
        v0 = scenario.velocity0.copy()
    else:
        e0 = ctl.per_axis("initial_error", positive=True)
        v0 = np.zeros(3)
    initial_error = np.stack([e0, v0, np.zeros(3)], axis=1)
    feed_gravity = ctl.raw("feed_gravity", True)
    if not isinstance(feed_gravity, bool):
        raise ConfigError("expected true or false", path=path, key="controller.feed_gravity")
    return DesignSettings(
        formulation=formulation,
        mu=obs.per_axis("mu", positive=True),
        observer_pole_limit=_optional_limit(obs, "pole_limit"),
        lambda_=ctl.per_axis("lambda_", positive=True),
        Cz=Cz,
        alpha=ctl.per_axis("alpha", 0.0, nonnegative=True),
        controller_pole_limit=_optional_limit(ctl, "pole_limit"),
        initial_error=initial_error,
        feedforward_headroom=ctl.number("feedforward_headroom", 0.0, nonnegative=True),
        feed_gravity=feed_gravity,
        source=path,
    )


@dataclass(frozen=True)
class SynthesisReport:
    """What the synthesis found, per axis, for the command line."""

    lambda_: np.ndarray
    lambda_min: np.ndarray | None
    solve_time: float
    u_bar_max: np.ndarray


_SMALLEST = re.compile(r"smallest feasible lambda is [0-9.eE+-]+")


def _design_axis(
    robot: Robot, settings: DesignSettings, u_bar_max: np.ndarray, i: int, obs: Any, lambda_
) -> tuple[Any, AxisGains, float]:
    """Controller of axis ``i`` (``lambda_`` None: minimised), retried with larger strictness
    margins until the SI result passes the numpy check: solver tolerances can eat a small
    margin where Xc is large (weak designs). Returns the design, its gains and solver time."""
    from .certificates import controller_checks
    from .synthesis import design_controller

    name = AXES[i]
    spent = 0.0
    for margin in (1.0e-7, 1.0e-5, 1.0e-3, 1.0e-1):
        ctl = design_controller(
            robot.a,
            Cz=settings.Cz[i],
            X0=settings.initial_error[i],
            u_bar_max=float(u_bar_max[i]),
            lambda_=None if lambda_ is None else float(lambda_),
            alpha=float(settings.alpha[i]),
            pole_limit=None
            if settings.controller_pole_limit is None
            else float(settings.controller_pole_limit[i]),
            margin=margin,
            axis=name,
        )
        spent += ctl.solve_time
        axis_gains = AxisGains(
            K=ctl.K,
            lambda_=ctl.lambda_,
            Xc=ctl.Xc,
            Cz=ctl.Cz,
            X0=ctl.X0,
            u_bar_max=ctl.u_bar_max,
            alpha=ctl.alpha,
            L=obs.L,
            mu=obs.mu,
            Po=obs.Po,
        )
        if all(c.ok for c in controller_checks(name, axis_gains, robot.a)):
            break
    return ctl, axis_gains, spent


def synthesize(
    robot: Robot,
    scenario: Scenario,
    settings: DesignSettings,
    *,
    minimize_lambda: bool = False,
) -> tuple[Gains, SynthesisReport]:
    """Solve Theorem 1, Theorem 2 and LMIs 51-52 on every axis; return SI gains.

    With ``minimize_lambda`` the attenuation is minimised under the input bound instead of
    imposed. The result is not yet verified: see :func:`certificates.verify_gains`.
    """
    from .synthesis import design_observer

    u_bar_max = settings.u_bar_max(robot, scenario)
    axes = []
    lam_min = []
    solve_time = 0.0
    for i, name in enumerate(AXES):
        obs = design_observer(
            robot.a,
            float(settings.mu[i]),
            pole_limit=None
            if settings.observer_pole_limit is None
            else float(settings.observer_pole_limit[i]),
            axis=name,
        )

        try:
            ctl, axis_gains, spent = _design_axis(
                robot, settings, u_bar_max, i, obs, None if minimize_lambda else settings.lambda_[i]
            )
        except SynthesisError as exc:
            found = _SMALLEST.search(str(exc))
            if found is None:
                raise
            # The solver's smallest lambda at the first margin may not pass the numpy check;
            # quote the one the retries (as --minimize-lambda) make good, rounded up.
            verified = _design_axis(robot, settings, u_bar_max, i, obs, None)[1].lambda_
            digits = 6 - int(math.floor(math.log10(abs(verified)))) - 1
            up = math.ceil(verified * 10**digits) / 10**digits
            message = _SMALLEST.sub(f"smallest feasible lambda is {up:.6g}", str(exc))
            raise SynthesisError(message) from None
        solve_time += spent
        solve_time += obs.solve_time
        if minimize_lambda:
            lam_min.append(ctl.lambda_)
        axes.append(axis_gains)
    x, y, z = axes
    gains = Gains(
        axes=(x, y, z),
        a=robot.a,
        b=robot.b,
        u_max=robot.u_max,
        sample_period=scenario.dt,
        feed_gravity=settings.feed_gravity,
        formulation=settings.formulation,
    )
    report = SynthesisReport(
        lambda_=np.array([ax.lambda_ for ax in axes]),
        lambda_min=np.array(lam_min) if minimize_lambda else None,
        solve_time=solve_time,
        u_bar_max=u_bar_max,
    )
    return gains, report
