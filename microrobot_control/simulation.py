"""In-process closed loop: plant, vision, observer, controller and gradient saturation.

The same observer and controller classes as the ROS nodes, stepped in one process. Useful to
evaluate a design in well under a second and as the reference the node graph is compared with.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import Robot, Scenario
from .controller import TrackingController
from .gains import Gains
from .kernels import closed_loop
from .metrics import TrackingMetrics, tracking_metrics
from .observer import LuenbergerObserver
from .plant import MicrorobotPlant, ScenarioSignals
from .reference import LissajousReference


@dataclass
class SimulationLog:
    """Arrays of one run, each of shape (n, 3) except ``t`` and ``saturated`` (n,)."""

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    measured_position: np.ndarray
    position_estimate: np.ndarray
    velocity_estimate: np.ndarray
    p_d: np.ndarray
    v_d: np.ndarray
    gradient: np.ndarray
    saturated: np.ndarray

    def save(self, path: str | Path) -> None:
        """Write the log as a compressed NPZ file."""
        np.savez_compressed(path, **{k: getattr(self, k) for k in self.__dataclass_fields__})


@dataclass
class SimulationResult:
    log: SimulationLog
    metrics: TrackingMetrics


def default_reference(scenario: Scenario) -> LissajousReference:
    """The built-in 3D reference: starts at rest at the robot's injection point."""
    return LissajousReference(scenario.position0)


def simulate(
    robot: Robot,
    scenario: Scenario,
    gains: Gains,
    *,
    duration: float | None = None,
    reference: LissajousReference | None = None,
    seed: int | None = None,
    integrate_measurement: bool = True,
) -> SimulationResult:
    """Run the 3D closed loop of ``scenario`` with ``gains`` on the true robot ``robot``.

    Parameters
    ----------
    robot : Robot
        The simulated robot (its a and b may differ from the ones in ``gains``).
    scenario : Scenario
    gains : Gains
    duration : float, optional
        Overrides the scenario's duration [s].
    reference : LissajousReference, optional
        Defaults to :func:`default_reference`.
    seed : int, optional
        Overrides the scenario's seed.
    integrate_measurement : bool
        See :class:`~microrobot_control.controller.TrackingController`.
    """
    dt = scenario.dt
    duration = scenario.duration if duration is None else float(duration)
    if duration <= scenario.settle_time:
        raise ValueError(
            f"duration {duration:g} s must exceed settle_time {scenario.settle_time:g} s"
        )
    n = int(round(duration / dt))
    reference = default_reference(scenario) if reference is None else reference
    t = np.arange(n) * dt
    p_d, v_d, a_d = reference.sample(t)
    w, noise = ScenarioSignals(scenario, seed=seed).window(0, n)

    plant = MicrorobotPlant(
        robot.a, robot.b, dt, position0=scenario.position0, velocity0=scenario.velocity0
    )
    observer = LuenbergerObserver(
        gains.a,
        gains.b,
        gains.L,
        dt,
        gravity=scenario.gravity,
        position0=scenario.observer_position0,
        velocity0=scenario.observer_velocity0,
    )
    controller = TrackingController(
        gains.a,
        gains.b,
        gains.K,
        gains.u_max,
        dt,
        gravity=scenario.gravity,
        feed_gravity=gains.feed_gravity,
        integrate_measurement=integrate_measurement,
    )
    u_limit = min(gains.u_max, robot.u_max)

    log_x = np.empty((n, 3, 2))
    log_xh = np.empty((n, 3, 2))
    meas = np.empty((n, 3))
    grad = np.empty((n, 3))
    sat = np.empty(n, dtype=np.bool_)
    closed_loop(
        plant.coef,
        plant.b,
        plant.state,
        observer.phi,
        observer.gu,
        observer.gy,
        observer.b,
        observer.gravity,
        observer.state,
        controller.K,
        controller.a,
        controller.b,
        controller.g_ff,
        controller.u_max,
        u_limit,
        dt,
        controller.integrate_measurement,
        controller.integral,
        p_d,
        v_d,
        a_d,
        w,
        noise,
        log_x,
        meas,
        log_xh,
        grad,
        sat,
    )
    pos, vel = log_x[:, :, 0], log_x[:, :, 1]
    pos_hat, vel_hat = log_xh[:, :, 0], log_xh[:, :, 1]

    log = SimulationLog(t, pos, vel, meas, pos_hat, vel_hat, p_d, v_d, grad, sat)
    metrics = tracking_metrics(
        t,
        pos,
        vel,
        pos_hat,
        vel_hat,
        p_d,
        grad,
        sat,
        settle_time=scenario.settle_time,
        force_per_gradient=robot.volume * robot.magnetization,
    )
    return SimulationResult(log=log, metrics=metrics)
