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
from .kernels import (
    CONTACT_STEPS,
    CONTACTS,
    MAX_E2,
    MIN_CLEARANCE,
    PEAK_U,
    SAT_STEPS,
    SUM_E2,
    SUM_EST2,
    SUM_EX2,
    SUM_VEST2,
    SUMMARY_SIZE,
    WALL_PARAMS,
    closed_loop,
)
from .metrics import (
    CONTACT_TOLERANCE_M,
    TrackingMetrics,
    WallMetrics,
    tracking_metrics,
    wall_metrics,
)
from .observer import LuenbergerObserver
from .plant import MicrorobotPlant, ScenarioSignals
from .reference import LissajousReference
from .vessel import Phantom
from .wall import WallModel, segment_table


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
    clearance: np.ndarray | None = None
    wall_contact: np.ndarray | None = None

    def save(self, path: str | Path) -> None:
        """Write the log as a compressed NPZ file."""
        arrays = {k: getattr(self, k) for k in self.__dataclass_fields__}
        np.savez_compressed(path, **{k: v for k, v in arrays.items() if v is not None})


@dataclass
class SimulationResult:
    """The logs and metrics of a run; ``wall`` only when a vessel phantom was simulated, ``log``
    None when the run was made without logs."""

    log: SimulationLog | None
    metrics: TrackingMetrics
    wall: WallMetrics | None = None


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
    phantom: Phantom | None = None,
    signals: tuple[np.ndarray, np.ndarray] | None = None,
    reference_samples: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    logs: bool = True,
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
    phantom : Phantom, optional
        Simulate the robot inside this vessel: the wall contact and, if the scenario's ``wall``
        settings say so, the near-wall forces (:mod:`microrobot_control.wall`). The robot must
        fit in the lumen at its start (ValueError otherwise).
    signals : (w, noise), optional
        Precomputed disturbance [m/s^2] and noise [m], each (n, 3), instead of drawing them
        from the seed (Monte Carlo reuses its buffers).
    reference_samples : (p_d, v_d, a_d), optional
        Precomputed reference samples, each (n, 3), instead of sampling ``reference``.
    logs : bool
        Keep the per-step logs (the default). Without, the metrics come from running sums in
        the kernel and ``result.log`` is None: about half the time of a run (Monte Carlo).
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
    if reference_samples is None:
        p_d, v_d, a_d = reference.sample(t)
    else:
        p_d, v_d, a_d = (np.asarray(x, dtype=float)[:n] for x in reference_samples)
    if signals is None:
        w, noise = ScenarioSignals(scenario, seed=seed).window(0, n)
    else:
        w, noise = (np.asarray(x, dtype=float)[:n] for x in signals)
    if phantom is not None:
        wall = WallModel(phantom, robot, scenario.wall)
        wall.check_start(scenario.position0)
        seg, wall_params = wall.segments, wall.params
    else:
        seg, wall_params = segment_table(None), np.zeros(WALL_PARAMS)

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

    m = n if logs else 0
    log_x = np.empty((m, 3, 2))
    log_xh = np.empty((m, 3, 2))
    meas = np.empty((m, 3))
    grad = np.empty((m, 3))
    sat = np.empty(m, dtype=np.bool_)
    clearance = np.empty(m)
    contact = np.empty(m, dtype=np.bool_)
    first = int(np.searchsorted(t, t[0] + scenario.settle_time, side="left"))
    summary = np.zeros(SUMMARY_SIZE)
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
        seg,
        wall_params,
        logs,
        log_x,
        meas,
        log_xh,
        grad,
        sat,
        clearance,
        contact,
        first,
        CONTACT_TOLERANCE_M,
        summary,
    )
    force_per_gradient = robot.volume * robot.magnetization
    if not logs:
        metrics, wall_result = _summary_metrics(
            summary,
            n=n,
            first=first,
            dt=dt,
            duration_s=float(t[-1] - t[0]),
            settle_time=scenario.settle_time,
            force_per_gradient=force_per_gradient,
            vessel=phantom is not None,
        )
        return SimulationResult(log=None, metrics=metrics, wall=wall_result)
    pos, vel = log_x[:, :, 0], log_x[:, :, 1]
    pos_hat, vel_hat = log_xh[:, :, 0], log_xh[:, :, 1]

    log = SimulationLog(t, pos, vel, meas, pos_hat, vel_hat, p_d, v_d, grad, sat)
    wall_result = None
    if phantom is not None:
        log.clearance, log.wall_contact = clearance, contact
        wall_result = wall_metrics(clearance, dt)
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
        force_per_gradient=force_per_gradient,
    )
    return SimulationResult(log=log, metrics=metrics, wall=wall_result)


def _summary_metrics(
    summary: np.ndarray,
    *,
    n: int,
    first: int,
    dt: float,
    duration_s: float,
    settle_time: float,
    force_per_gradient: float,
    vessel: bool,
) -> tuple[TrackingMetrics, WallMetrics | None]:
    """The metrics of a run from the kernel's running summary (see ``kernels.SUM_E2``...):
    the same definitions as :func:`tracking_metrics` and :func:`wall_metrics`."""
    if first >= n:
        raise ValueError("no samples after the settle time")
    after = n - first
    peak_u = float(summary[PEAK_U])
    metrics = TrackingMetrics(
        rms_error_m=float(np.sqrt(summary[SUM_E2] / after)),
        max_error_m=float(np.sqrt(summary[MAX_E2])),
        rms_error_axis_m=[float(np.sqrt(summary[SUM_EX2 + i] / after)) for i in range(3)],
        rms_estimation_error_m=float(np.sqrt(summary[SUM_EST2] / after)),
        rms_velocity_estimation_error_mps=float(np.sqrt(summary[SUM_VEST2] / after)),
        peak_gradient_Tpm=peak_u,
        peak_force_N=peak_u * force_per_gradient,
        saturated_fraction=float(summary[SAT_STEPS] / n),
        settle_time_s=float(settle_time),
        duration_s=duration_s,
    )
    if not vessel:
        return metrics, None
    steps = int(summary[CONTACT_STEPS])
    wall = WallMetrics(
        min_clearance_m=float(summary[MIN_CLEARANCE]),
        wall_contacts=int(summary[CONTACTS]),
        contact_time_s=float(steps * dt),
        contact_fraction=float(steps / n),
        contact_tolerance_m=CONTACT_TOLERANCE_M,
    )
    return metrics, wall
