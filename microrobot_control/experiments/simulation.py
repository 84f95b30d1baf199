"""In-process closed loop: plant, vision, observer, controller and gradient saturation.

The same observer and controller classes as the ROS nodes, stepped in one process. Useful to
evaluate a design in well under a second and as the reference the node graph is compared with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..actuation.saturation import POLICIES
from ..config import Robot, Scenario
from ..control.controller import TrackingController
from ..control.gains import Gains
from ..control.observer import observer_poles
from ..kernels import (
    COMMANDS,
    CONTACT_STEPS,
    CONTACTS,
    EST_FRAMES,
    MAX_E2,
    MAX_E2_ALL,
    MIN_CLEARANCE,
    PEAK_U,
    SAT_STEPS,
    SUM_E2,
    SUM_E2_LAST,
    SUM_EST2,
    SUM_EX2,
    SUM_VEST2,
    SUMMARY_SIZE,
    TIMELINE_CAPACITY,
    WALL_PARAMS,
    closed_loop,
    timeline_buffers,
)
from ..world.plant import ScenarioSignals
from ..world.reference import LissajousReference
from ..world.timing import DEFAULT_COAST_TIME, DEFAULT_MAX_GAP, TimingError, TimingModel
from ..world.vessel import Phantom
from ..world.wall import WallModel, segment_table
from .metrics import CONTACT_TOLERANCE_M, LAST_WINDOW_S, RUNAWAY_M, TrackingMetrics, WallMetrics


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
    timing: TimingModel | None = None,
    coast_time: float = DEFAULT_COAST_TIME,
    max_gap: float | None = None,
    coast: str = "predict",
    saturation: str = "clip",
) -> SimulationResult:
    """Run the 3D closed loop of ``scenario`` with ``gains`` on the true robot ``robot``.

    Parameters
    ----------
    robot : Robot
        The simulated robot (its a and b may differ from the ones in ``gains``).
    scenario : Scenario
        Its ``sample_rate`` is the physics step (the disturbance is held over each step).
    gains : Gains
    duration : float, optional
        Overrides the scenario's duration [s].
    reference : LissajousReference, optional
        Defaults to :func:`default_reference`.
    seed : int, optional
        Overrides the scenario's seed.
    integrate_measurement : bool
        See :class:`~microrobot_control.control.controller.TrackingController`.
    phantom : Phantom, optional
        Simulate the robot inside this vessel: the wall contact and, if the scenario's ``wall``
        settings say so, the near-wall forces (:mod:`microrobot_control.world.wall`). The robot must
        fit in the lumen at its start (ValueError otherwise).
    signals : (w, noise), optional
        Precomputed disturbance [m/s^2] and noise [m], each (n, 3), instead of drawing them
        from the seed (Monte Carlo reuses its buffers).
    reference_samples : (p_d, v_d, a_d), optional
        Precomputed reference samples, each (n, 3), instead of sampling ``reference``.
    logs : bool
        Keep the per-step logs (the default). The metrics come from running sums in the kernel
        either way; without logs ``result.log`` is None (about half the time of a run).
    timing : TimingModel, optional
        Camera rate, latency, jitter, lost frames and stalls
        (:mod:`microrobot_control.world.timing`); default: a frame every physics step, no latency.
        Its seed defaults to the run's.
    coast_time : float
        A command acts at most this long after its frame's exposure [s], then zero.
    max_gap : float, optional
        Longest interval without a frame [s] after which the observer still corrects; beyond,
        it restarts at the measurement (default ``DEFAULT_MAX_GAP``).
    coast : {"predict", "hold"}
        At a frame that never came, within ``coast_time`` of the last one: command on the
        observer's prediction (``predict``), or leave the last command acting (``hold``, what
        the lock-step graph does).
    saturation : {"clip", "scale"}
        How the coils' limit min(u_max of the gains, of the robot) applies to a command: per
        axis (``clip``, the paper's) or to the whole vector, its direction kept (``scale``);
        the coil driver's ``saturation`` parameter (:mod:`microrobot_control.actuation.
        saturation`). The controller's own per-axis limit u_max comes first either way.

    Raises
    ------
    TimingError
        The timing cannot be run (a camera rate that does not divide the physics rate, a coast
        time shorter than a frame period plus the latency and jitter).
    """
    dt = scenario.dt
    duration = scenario.duration if duration is None else float(duration)
    if duration <= scenario.settle_time:
        raise ValueError(
            f"duration {duration:g} s must exceed settle_time {scenario.settle_time:g} s"
        )
    n = int(round(duration / dt))
    if not (math.isfinite(coast_time) and coast_time > 0.0):
        raise TimingError(f"coast time must be a positive number of seconds, got {coast_time!r}")
    if max_gap is not None and not (math.isfinite(max_gap) and max_gap > 0.0):
        raise TimingError(f"max gap must be a positive number of seconds, got {max_gap!r}")
    if coast not in ("predict", "hold"):
        raise ValueError(f"coast must be 'predict' or 'hold', got {coast!r}")
    if saturation not in POLICIES:
        raise ValueError(f"saturation must be one of {', '.join(POLICIES)}, got {saturation!r}")
    if timing is None:
        timing = TimingModel(seed=scenario.seed if seed is None else seed)
    schedule = timing.frames(n, scenario.sample_rate)
    frame_period = schedule.period_steps * dt
    if coast_time < frame_period + timing.latency_s + timing.jitter_s:
        raise TimingError(
            f"coast time {coast_time:g} s must exceed a frame period plus the latency and jitter "
            f"({frame_period + timing.latency_s + timing.jitter_s:g} s)"
        )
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

    x = np.column_stack([scenario.position0, scenario.velocity0]).astype(float)
    xh = np.column_stack([scenario.observer_position0, scenario.observer_velocity0]).astype(float)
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
    gap = DEFAULT_MAX_GAP if max_gap is None else float(max_gap)
    dt_ns = round(dt * 1e9)

    m = n if logs else 0
    log_x = np.empty((m, 3, 2))
    log_xh = np.empty((m, 3, 2))
    meas = np.empty((m, 3))
    grad = np.empty((m, 3))
    sat = np.empty(m, dtype=np.bool_)
    clearance = np.empty(m)
    contact = np.empty(m, dtype=np.bool_)
    first, last = error_windows(t, scenario.settle_time)
    summary = np.zeros(SUMMARY_SIZE)
    capacity = TIMELINE_CAPACITY
    status = closed_loop(
        robot.a,
        robot.b,
        x,
        gains.a,
        gains.b,
        observer_poles(gains.a, gains.L),
        np.asarray(scenario.gravity, dtype=float),
        xh,
        round(gap * 1e9),
        controller.K,
        controller.g_ff,
        controller.u_max,
        u_limit,
        saturation == "scale",
        round(frame_period * 1e9),
        round(timing.latency_s * 1e9),
        round(coast_time * 1e9),
        coast == "predict",
        controller.integrate_measurement,
        controller.integral,
        p_d,
        v_d,
        a_d,
        w,
        noise,
        dt_ns,
        schedule.exposure_step,
        schedule.delivered,
        np.round(schedule.act_s * 1e9).astype(np.int64),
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
        last,
        CONTACT_TOLERANCE_M,
        *timeline_buffers(capacity),
        summary,
    )
    if status != 0:
        raise TimingError(
            f"more than {capacity} commands on their way at once: latency "
            f"{timing.latency_s:g} s is too long for frames every {frame_period:g} s"
        )
    metrics, wall_result = metrics_from_summary(
        summary,
        n=n,
        first=first,
        last=last,
        dt=dt,
        duration_s=float(t[-1] - t[0]),
        settle_time=scenario.settle_time,
        force_per_gradient=robot.volume * robot.magnetization,
        vessel=phantom is not None,
    )
    if not logs:
        return SimulationResult(log=None, metrics=metrics, wall=wall_result)
    pos, vel = log_x[:, :, 0], log_x[:, :, 1]
    pos_hat, vel_hat = log_xh[:, :, 0], log_xh[:, :, 1]
    log = SimulationLog(t, pos, vel, meas, pos_hat, vel_hat, p_d, v_d, grad, sat)
    if phantom is not None:
        log.clearance, log.wall_contact = clearance, contact
    return SimulationResult(log=log, metrics=metrics, wall=wall_result)


def error_windows(t: np.ndarray, settle_time: float) -> tuple[int, int]:
    """The steps the kernels' error sums start from: the first at or after ``settle_time``, and
    the first of the last :data:`LAST_WINDOW_S` seconds, of the step times ``t`` [s]."""
    first = int(np.searchsorted(t, t[0] + settle_time, side="left"))
    last = int(np.searchsorted(t, t[-1] - LAST_WINDOW_S, side="right"))
    return first, last


def metrics_from_summary(
    summary: np.ndarray,
    *,
    n: int,
    first: int,
    last: int,
    dt: float,
    duration_s: float,
    settle_time: float,
    force_per_gradient: float,
    vessel: bool,
) -> tuple[TrackingMetrics, WallMetrics | None]:
    """The metrics of a run from the kernel's running summary (see ``kernels.SUM_E2``...):
    the definitions of :func:`tracking_metrics` and :func:`wall_metrics`, but the estimation
    error, taken at the delivered frames only, and the saturated fraction, of the commands."""
    if first >= n:
        raise ValueError("no samples after the settle time")
    after = n - first
    peak_u = float(summary[PEAK_U])
    frames = max(summary[EST_FRAMES], 1.0)
    metrics = TrackingMetrics(
        rms_error_m=float(np.sqrt(summary[SUM_E2] / after)),
        max_error_m=float(np.sqrt(summary[MAX_E2])),
        rms_error_axis_m=[float(np.sqrt(summary[SUM_EX2 + i] / after)) for i in range(3)],
        rms_estimation_error_m=float(np.sqrt(summary[SUM_EST2] / frames)),
        rms_velocity_estimation_error_mps=float(np.sqrt(summary[SUM_VEST2] / frames)),
        peak_gradient_Tpm=peak_u,
        peak_force_N=peak_u * force_per_gradient,
        saturated_fraction=float(summary[SAT_STEPS] / max(summary[COMMANDS], 1.0)),
        settle_time_s=float(settle_time),
        duration_s=duration_s,
        rms_error_last_10s_m=float(np.sqrt(summary[SUM_E2_LAST] / max(n - last, 1))),
        runaway=bool(summary[MAX_E2_ALL] > RUNAWAY_M**2),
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
