"""Robustness of the comparison's controllers: a Monte Carlo campaign, controller by controller.

:mod:`~microrobot_control.experiments.compare` tunes five controllers at the nominal point and
shows that there they all sit at the noise floor. This module runs each of them, unchanged, on
the same ``N`` perturbed cases, and says where each one breaks.

A case
------
Case ``i`` of a campaign draws, from a generator seeded by ``SeedSequence([seed, i])`` only
(so a case is the same whatever the number of workers), one value on each axis of
:data:`AXES`, uniformly within its range (:data:`DEFAULT_RANGES`, settable), and a run seed:

* the true robot: viscosity, magnetisation and radius each scaled by a factor (the mass with
  ``r^3``, the density kept); the controllers keep the nominal model;
* the disturbance of the x axis ``w = A sin(omega t) + D`` (compare's): its sinusoid's amplitude
  scaled, and the bound of ``D`` scaled from the design's (1 m/s^2) upwards;
* the timing (:class:`~microrobot_control.world.timing.TimingModel`, 1 kHz camera): latency,
  jitter, frames lost in bursts (drop rate and burst length) and one stall at a uniform instant
  after the settle time;
* the run seed: the realisation of ``D``, of the vision noise (5 um), of the jitter and of the
  losses. The draws of ``D`` and of the noise are the nominal ones scaled, so the case's
  *nominal run* (every axis at its nominal value, the same run seed) differs only by the
  perturbation.

Every controller runs each case on the same robot, the same signals and the same frames, in the
same loop (:func:`microrobot_control.kernels.closed_loop` for the observer-based designs, as
``simulate`` runs them; :func:`microrobot_control.kernels.baseline_loop` for GPC and PID, the
same robot, frames and actuation). What each controller does with the timing is its own: the
observer-based designs (the LMI designs and LQG) predict their estimate to the instant their
command acts and coast on their observer across lost frames; GPC and PID take the measurement
as it comes and the reference where their command acts, GPC steps on its model's prediction
across lost frames, PID holds its command. Every command acts at most ``coast_time`` (0.1 s)
after its frame; then the coils go to zero.

The controllers are those of ``compare`` (:data:`compare.CONTROLLERS`), plus the real-time
LMI design (config/design_realtime.yaml as ``microrobot synthesize`` makes it, at the file's
attenuation: at its minimum attenuation it fails verification on z) and any design file given.

Statistics per controller (:func:`summarize`)
---------------------------------------------
RMS error of x after the settle time, over the ``N`` cases: median, p95, worst;
``within_2x_fraction``: share of cases whose RMS is at most twice the controller's *nominal RMS*
(the median over the same cases' nominal runs); ``saturating_fraction``: share of cases in which
more than 1 % of the commands saturated; ``runaway_fraction``: share of cases in which the error
ever exceeded :data:`~microrobot_control.experiments.metrics.RUNAWAY_M` (5 mm, beyond the
2 mm move); ``runaway_controllable_fraction``: the same among the cases with a positive
:func:`authority_margin` (where the coils can out-push the worst instant of the disturbance).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Robot, Scenario, config_path, load_robot, load_scenario
from ..control.gains import Gains
from ..errors import MicrorobotError
from ..world.timing import DEFAULT_COAST_TIME, DEFAULT_MAX_GAP, Stall, TimingModel
from . import compare
from .pool import run_chunks

#: The controllers of the campaign, in the order they are reported.
CONTROLLERS = (*compare.CONTROLLERS, "lmi_realtime")

#: Perturbation axes: name -> (nominal value, unit, what it scales or sets).
AXES: dict[str, tuple[float, str, str]] = {
    "viscosity_factor": (1.0, "", "true viscosity / nominal"),
    "magnetization_factor": (1.0, "", "true magnetisation / nominal"),
    "radius_factor": (1.0, "", "true radius / nominal (mass with r^3)"),
    "amplitude_factor": (1.0, "", "sinusoid amplitude / the scenario's (9 m/s^2)"),
    "uncertainty_factor": (1.0, "", "bound of D / the design's (1 m/s^2)"),
    "latency_s": (0.0, "s", "exposure-to-actuation latency"),
    "jitter_s": (0.0, "s", "extra latency, uniform in [0, jitter]"),
    "drop_rate": (0.0, "", "share of frames lost"),
    "drop_burst": (1.0, "frames", "frames lost in a row"),
    "stall_s": (0.0, "s", "one stall: nothing arrives for this long"),
}

#: Default ranges, each drawn uniformly (``drop_burst``: whole numbers). Our stated choices, by
#: what a lab meets and what a controller can be asked to ride through:
#:
#: * +/-30 % on eta, M and r: blood's viscosity varies with haematocrit and shear by about that,
#:   a magnetised particle's moment and a fabricated radius by less.
#: * The sinusoid up to 2x (18 m/s^2): beyond about 2.2x it exceeds what the force limit can
#:   push (F_max / m = 20.4 m/s^2) and no controller can hold the robot (measured: at 3x every
#:   controller's RMS is 44 mm), a bound of physics, not of a design.
#: * D up to 4x the design's bound (the H-infinity attenuation is certified for 1 m/s^2).
#: * Latency to 10 ms: beyond the 6.4 ms p99 the live graph measured, short of the 16 ms the
#:   default design is certified for with its prediction (3 ms without). Jitter to 2 ms.
#: * Up to 20 % of the frames lost, in bursts of 1 to 5.
#: * One stall up to the coast time (0.1 s). Beyond it the coils are at zero by design (the
#:   actuator's deadline) and the robot drifts with the disturbance whatever the controller:
#:   a question of the safe state (docs/timing.md), not of a design (measured: a 0.3 s stall
#:   costs 0.7 to 2 mm RMS for every controller).
DEFAULT_RANGES: dict[str, tuple[float, float]] = {
    "viscosity_factor": (0.7, 1.3),
    "magnetization_factor": (0.7, 1.3),
    "radius_factor": (0.7, 1.3),
    "amplitude_factor": (0.0, 2.0),
    "uncertainty_factor": (1.0, 4.0),
    "latency_s": (0.0, 0.010),
    "jitter_s": (0.0, 0.002),
    "drop_rate": (0.0, 0.2),
    "drop_burst": (1.0, 5.0),
    "stall_s": (0.0, DEFAULT_COAST_TIME),
}

#: The statistics written per controller (``--json``), SI units and fractions.
STATISTICS = (
    "nominal_rms_error_m",
    "median_rms_error_m",
    "p95_rms_error_m",
    "worst_rms_error_m",
    "within_2x_fraction",
    "saturating_fraction",
    "runaway_fraction",
    "runaway_controllable_fraction",
)
SATURATING = 0.01  #: a case "saturates" when more than this share of its commands saturated
#: Per-run values of each controller, in the order of the workers' result rows.
RUN_VALUES = ("rms_error_m", "max_error_m", "saturated_fraction", "runaway")


class RobustnessError(MicrorobotError):
    """A campaign that cannot be run (a bad range, a bad number of runs)."""


@dataclass(frozen=True)
class Case:
    """What case ``index`` of a campaign draws: one value per axis of :data:`AXES`, the stall's
    start [s], the run seed, and which draw of the case it is (:func:`sample_case`)."""

    index: int
    values: Mapping[str, float]
    stall_start_s: float
    run_seed: int
    attempt: int = 0

    def nominal(self) -> Case:
        """The same case with every axis at its nominal value (same run seed)."""
        nominal = {k: v[0] for k, v in AXES.items()}
        return Case(self.index, nominal, 0.0, self.run_seed, self.attempt)


def check_ranges(ranges: Mapping[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
    """The campaign's ranges: :data:`DEFAULT_RANGES` with ``ranges`` over them, checked."""
    out = dict(DEFAULT_RANGES)
    for name, bounds in ranges.items():
        if name not in AXES:
            raise RobustnessError(f"unknown perturbation {name!r} (known: {', '.join(AXES)})")
        lo, hi = (float(b) for b in bounds)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise RobustnessError(f"range of {name}: need finite low <= high, got {lo:g}, {hi:g}")
        out[name] = (lo, hi)
    for name in ("viscosity_factor", "magnetization_factor", "radius_factor"):
        if out[name][0] <= 0.0:
            raise RobustnessError(f"range of {name}: factors must be > 0, got {out[name][0]:g}")
    for name in ("amplitude_factor", "uncertainty_factor", "latency_s", "jitter_s", "stall_s"):
        if out[name][0] < 0.0:
            raise RobustnessError(f"range of {name}: must be >= 0, got {out[name][0]:g}")
    if not (0.0 <= out["drop_rate"][0] and out["drop_rate"][1] < 1.0):
        raise RobustnessError(f"range of drop_rate: must lie in [0, 1), got {out['drop_rate']}")
    lo, hi = out["drop_burst"]
    if lo < 1.0 or lo != int(lo) or hi != int(hi):
        raise RobustnessError(f"range of drop_burst: whole numbers >= 1, got {lo:g}, {hi:g}")
    late = out["latency_s"][1] + out["jitter_s"][1]
    if late + 1e-3 >= DEFAULT_COAST_TIME:  # a 1 ms frame: a command would expire unapplied
        raise RobustnessError(
            f"ranges of latency_s and jitter_s: their highs ({late:g} s together) plus a frame "
            f"must stay under the coast time {DEFAULT_COAST_TIME:g} s"
        )
    return out


def draw_case(
    seed: int,
    index: int,
    ranges: Mapping[str, tuple[float, float]],
    duration: float,
    settle: float,
    *,
    attempt: int = 0,
) -> Case:
    """Draw ``attempt`` of case ``index`` of the campaign ``seed``, from
    ``SeedSequence([seed, index])`` (attempt 0) or ``SeedSequence([seed, index, attempt])``
    only."""
    entropy = [int(seed), int(index)] + ([int(attempt)] if attempt else [])
    rng = np.random.default_rng(np.random.SeedSequence(entropy))
    run_seed = int(rng.integers(0, 2**63 - 1))
    u = rng.random(len(AXES) + 1)
    values: dict[str, float] = {}
    for j, name in enumerate(AXES):
        lo, hi = ranges[name]
        if name == "drop_burst":
            values[name] = float(min(math.floor(lo + u[j] * (hi - lo + 1.0)), hi))
        else:
            values[name] = float(lo + u[j] * (hi - lo))
    latest = max(settle, duration - values["stall_s"])
    stall_start = float(settle + u[-1] * (latest - settle))
    return Case(int(index), values, stall_start, run_seed, int(attempt))


#: Draws of a case before :func:`sample_case` gives up finding a controllable one.
MAX_ATTEMPTS = 1000


def sample_case(
    seed: int,
    index: int,
    ranges: Mapping[str, tuple[float, float]],
    robot: Robot,
    scenario: Scenario,
    duration: float,
    *,
    controllable_only: bool = True,
) -> Case:
    """Case ``index`` of the campaign: its first draw (:func:`draw_case`) with a positive
    :func:`authority_margin`, or the first draw at all without ``controllable_only``.

    A case whose worst instant the coils cannot out-push says nothing about a controller (every
    one of them lets the robot go), so by default such draws are replaced by the next attempt:
    the cases are the ranges' box with its beyond-physics corners cut off.
    """
    for attempt in range(MAX_ATTEMPTS if controllable_only else 1):
        case = draw_case(seed, index, ranges, duration, scenario.settle_time, attempt=attempt)
        if not controllable_only or authority_margin(robot, scenario, case) > 0.0:
            return case
    raise RobustnessError(
        f"case {index}: no draw of {MAX_ATTEMPTS} is within the coils' authority; narrow the "
        "ranges of the robot's factors or of the disturbance"
    )


def case_robot(robot: Robot, case: Case) -> Robot:
    """The true robot of ``case``: eta, M, r scaled; the mass with r^3 (same density)."""
    v = case.values
    return dataclasses.replace(
        robot,
        viscosity=robot.viscosity * v["viscosity_factor"],
        magnetization=robot.magnetization * v["magnetization_factor"],
        radius=robot.radius * v["radius_factor"],
        mass=robot.mass * v["radius_factor"] ** 3,
    )


def case_timing(case: Case) -> TimingModel:
    """The timing of ``case`` (a frame every physics step), its draws from the run seed."""
    v = case.values
    stall = v["stall_s"]
    return TimingModel(
        latency_s=v["latency_s"],
        jitter_s=v["jitter_s"],
        drop_rate=v["drop_rate"],
        drop_burst=int(v["drop_burst"]),
        stalls=(Stall(case.stall_start_s, stall),) if stall > 0.0 else (),
        seed=case.run_seed,
    )


def case_signals(scenario: Scenario, n: int, case: Case) -> tuple[np.ndarray, np.ndarray]:
    """Disturbance [m/s^2] and noise [m] of ``case``, each (n, 3), on the x axis only:
    :func:`compare.signals_1d` of the run seed with the sinusoid and D scaled."""
    v = case.values
    scaled = dataclasses.replace(
        scenario,
        amplitude=np.asarray(scenario.amplitude, float) * v["amplitude_factor"],
        uncertainty_bound=np.asarray(scenario.uncertainty_bound, float) * v["uncertainty_factor"],
    )
    w1, noise1 = compare.signals_1d(scaled, n, case.run_seed)
    w = np.zeros((n, 3))
    noise = np.zeros((n, 3))
    w[:, 0], noise[:, 0] = w1, noise1
    return w, noise


def authority_margin(robot: Robot, scenario: Scenario, case: Case) -> float:
    """What the coils can push beyond what the case asks, on x [m/s^2].

    The largest acceleration the gradient can give the true robot, ``b`` times the smaller of
    the controllers' limit (the nominal robot's u_max) and the true robot's, less the largest
    the case can demand: the sinusoid's amplitude, the bound of D and the reference's
    feed-forward ``a p_d' + p_d''`` of the true drag. Negative: no controller can hold the robot
    against the worst instant (a case beyond physics, not beyond a design).
    """
    true = case_robot(robot, case)
    v = case.values
    t = np.arange(int(round(compare.DURATION / scenario.dt))) * scenario.dt
    _, v_d, a_d = compare.reference_1d(t)
    demand = (
        abs(float(scenario.amplitude[0])) * v["amplitude_factor"]
        + float(scenario.uncertainty_bound[0]) * v["uncertainty_factor"]
        + float(np.max(np.abs(true.a * v_d + a_d)))
    )
    return true.b * min(robot.u_max, true.u_max) - demand


def scenario_1d(scenario: Scenario) -> Scenario:
    """The comparison's setting of ``scenario``: robot and estimate at rest at 0, no gravity
    (the x axis of the paper has none); the controllers see only x."""
    zero = np.zeros(3)
    return dataclasses.replace(
        scenario,
        gravity=zero,
        position0=zero,
        velocity0=zero,
        observer_position0=zero,
        observer_velocity0=zero,
    )


# ---------------------------------------------------------------------------------------------
# The controllers, tuned once at the nominal point


@dataclass(frozen=True)
class Baseline:
    """GPC or PID packed for :func:`kernels.baseline_loop`."""

    use_gpc: bool
    pid_params: np.ndarray
    gpc_gain: np.ndarray
    gpc_gain_f: np.ndarray
    gpc_A_tilde: np.ndarray
    gpc_B: np.ndarray
    gpc_n1: int
    u_max: float


def design_name(path: str | Path) -> str:
    """The campaign's name of an extra design file: ``lmi_`` and its stem without ``design_``."""
    return "lmi_" + Path(path).stem.removeprefix("design_")


def tuned_controllers(
    robot: Robot, scenario: Scenario, designs: tuple[str | Path, ...] = ()
) -> dict[str, Gains | Baseline]:
    """Every controller of :data:`CONTROLLERS`, tuned at the nominal point by compare's rules
    (the LMI syntheses, :data:`compare.GPC_SETTINGS`, :data:`compare.PID_SETTINGS`,
    :data:`compare.LQR_SETTINGS` with the observer of ``lmi_min_lambda``), ``lmi_realtime``
    and one LMI design per file of ``designs`` (named by :func:`design_name`), each as
    :func:`shipped_design` makes it."""

    lmi = compare.design_lmi(robot, scenario)
    lmi["lmi_realtime"] = shipped_design(robot, scenario, config_path("design_realtime.yaml"))
    base: Gains = lmi["lmi_min_lambda"]
    K_lqr = compare.lqr_gain(robot.a, compare.LQR_SETTINGS)
    x, y, z = (dataclasses.replace(ax, K=K_lqr.copy()) for ax in base.axes)
    lqg = dataclasses.replace(base, axes=(x, y, z))
    pid = compare.tuned_pid(robot, scenario.dt)
    gpc = compare.tuned_gpc(robot, scenario.dt)

    def baseline(use_gpc: bool) -> Baseline:
        return Baseline(
            use_gpc=use_gpc,
            pid_params=pid.params.copy(),
            gpc_gain=gpc.gain.copy() if use_gpc else np.zeros(1),
            gpc_gain_f=gpc.gain_f.copy() if use_gpc else np.zeros(4),
            gpc_A_tilde=gpc.A_tilde.copy() if use_gpc else np.zeros(4),
            gpc_B=gpc.B.copy() if use_gpc else np.zeros(2),
            gpc_n1=gpc.N1 if use_gpc else 0,
            u_max=float(robot.u_max),
        )

    out: dict[str, Gains | Baseline] = {
        "lmi_paper_lambda": lmi["lmi_paper_lambda"],
        "lmi_min_lambda": lmi["lmi_min_lambda"],
        "gpc": baseline(True),
        "pid": baseline(False),
        "lqg": lqg,
        "lmi_realtime": lmi["lmi_realtime"],
    }
    ordered: dict[str, Gains | Baseline] = {name: out[name] for name in CONTROLLERS}
    for path in designs:
        name = design_name(path)
        if name in ordered:
            raise RobustnessError(f"{path}: a controller named {name} is already in the campaign")
        ordered[name] = shipped_design(robot, scenario, path)
    return ordered


def shipped_design(robot: Robot, scenario: Scenario, path: str | Path) -> Gains:
    """The gains ``microrobot synthesize --design PATH`` writes: the file's attenuation, the
    certified delay recorded, every certificate verified (:class:`RobustnessError` naming the
    file if one fails, as ``synthesize`` would refuse to write it)."""
    from ..control.certificates import certified_delay, summarize, verify_gains
    from ..control.design import load_design, synthesize

    gains = synthesize(robot, scenario, load_design(path, scenario))[0]
    gains = dataclasses.replace(gains, certified_delay=certified_delay(gains))
    failing = [k for k, ok in summarize(verify_gains(gains)).items() if not ok]
    if failing:
        raise RobustnessError(f"{path}: the design fails verification ({', '.join(failing)})")
    return gains


# ---------------------------------------------------------------------------------------------
# One run


def run_baseline(
    controller: Baseline,
    robot: Robot,
    scenario: Scenario,
    *,
    signals: tuple[np.ndarray, np.ndarray],
    reference_x: tuple[np.ndarray, np.ndarray, np.ndarray],
    timing: TimingModel,
    coast_time: float = DEFAULT_COAST_TIME,
    max_gap: float = DEFAULT_MAX_GAP,
    summary: np.ndarray | None = None,
):
    """GPC or PID on the x axis of the true robot ``robot``, under ``timing``.

    ``signals`` are (w, noise), each (n, 3); ``reference_x`` the x reference (p, v, a) sampled
    at every step and at least GPC's horizon beyond the end; ``summary`` (SUMMARY_SIZE,), if
    given, receives the kernel's running summary (its counts of commands). Returns the
    :class:`~microrobot_control.experiments.metrics.TrackingMetrics` of the run (defined as
    ``simulate``'s).
    """
    from ..kernels import (
        GPC_STATE,
        PID_STATE,
        SUMMARY_SIZE,
        TIMELINE_CAPACITY,
        baseline_loop,
        timeline_buffers,
    )
    from ..world.timing import TimingError
    from .simulation import error_windows, metrics_from_summary

    w, noise = signals
    n = w.shape[0]
    dt = scenario.dt
    p_x, v_x, a_x = (np.ascontiguousarray(r, dtype=float) for r in reference_x)
    horizon = controller.gpc_n1 + controller.gpc_gain.shape[0]
    if p_x.shape[0] < n + horizon:
        raise ValueError(f"the reference must reach {horizon} samples beyond the run")
    p_d = np.zeros((n, 3))
    p_d[:, 0] = p_x[:n]
    schedule = timing.frames(n, scenario.sample_rate)
    t = np.arange(n) * dt
    first, last = error_windows(t, scenario.settle_time)
    x = np.column_stack([scenario.position0, scenario.velocity0]).astype(float)
    summary = np.zeros(SUMMARY_SIZE) if summary is None else summary
    capacity = TIMELINE_CAPACITY
    status = baseline_loop(
        robot.a,
        robot.b,
        x,
        controller.use_gpc,
        controller.pid_params,
        np.zeros(PID_STATE),
        controller.gpc_gain,
        controller.gpc_gain_f,
        controller.gpc_A_tilde,
        controller.gpc_B,
        controller.gpc_n1,
        np.zeros(GPC_STATE),
        controller.u_max,
        min(controller.u_max, robot.u_max),
        round(schedule.period_steps * dt * 1e9),
        round(timing.latency_s * 1e9),
        round(max_gap * 1e9),
        round(coast_time * 1e9),
        p_d,
        p_x,
        v_x,
        a_x,
        w,
        noise,
        round(dt * 1e9),
        schedule.exposure_step,
        schedule.delivered,
        np.round(schedule.act_s * 1e9).astype(np.int64),
        first,
        last,
        *timeline_buffers(capacity),
        summary,
    )
    if status != 0:
        raise TimingError(f"more than {capacity} commands on their way at once")
    metrics, _ = metrics_from_summary(
        summary,
        n=n,
        first=first,
        last=last,
        dt=dt,
        duration_s=float(t[-1] - t[0]),
        settle_time=scenario.settle_time,
        force_per_gradient=robot.volume * robot.magnetization,
        vessel=False,
    )
    return metrics


# Campaign settings of this process (set once per worker by _init_worker).
_CTX: dict[str, Any] = {}


def _init_worker(robot, scenario, controllers, ranges, seed, duration, controllable_only) -> None:
    from threadpoolctl import threadpool_limits

    # One BLAS thread per worker, as in the montecarlo campaign (small LAPACK calls).
    _CTX["blas_limit"] = threadpool_limits(limits=1)
    scenario_in, scenario = scenario, scenario_1d(scenario)
    n = int(round(duration / scenario.dt))
    extra = int(compare.GPC_SETTINGS["N2"]) + 1 + int(math.ceil(0.02 / scenario.dt))
    p_x, v_x, a_x = compare.reference_1d(np.arange(n + extra) * scenario.dt)
    p3, v3, a3 = (np.zeros((n, 3)) for _ in range(3))
    p3[:, 0], v3[:, 0], a3[:, 0] = p_x[:n], v_x[:n], a_x[:n]
    _CTX.update(
        robot=robot,
        nominal_scenario=scenario_in,
        scenario=scenario,
        controllable_only=controllable_only,
        controllers=controllers,
        ranges=ranges,
        seed=seed,
        duration=duration,
        n=n,
        reference_x=(p_x, v_x, a_x),
        reference_3d=(p3, v3, a3),
    )
    # compile (or load from numba's cache) both loops before the first case
    case = draw_case(seed, 0, ranges, duration, scenario.settle_time).nominal()
    for name in ("lmi_min_lambda", "pid"):
        _run_controller(name, case, short=True)


def _run_controller(name: str, case: Case, *, short: bool = False) -> tuple[float, ...]:
    from .simulation import simulate

    c = _CTX
    scenario: Scenario = c["scenario"]
    n = int(round((scenario.settle_time + 0.01) / scenario.dt)) if short else c["n"]
    robot = case_robot(c["robot"], case)
    timing = case_timing(case)
    w, noise = case_signals(scenario, n, case)
    controller = c["controllers"][name]
    if isinstance(controller, Baseline):
        m = run_baseline(
            controller,
            robot,
            scenario,
            signals=(w, noise),
            reference_x=c["reference_x"],
            timing=timing,
        )
    else:
        m = simulate(
            robot,
            scenario,
            controller,
            duration=n * scenario.dt,
            signals=(w, noise),
            reference_samples=c["reference_3d"],
            logs=False,
            timing=timing,
        ).metrics
    return (m.rms_error_m, m.max_error_m, m.saturated_fraction, float(m.runaway))


def _run_case(item: tuple[int, bool]) -> tuple[int, bool, np.ndarray]:
    index, nominal = item
    c = _CTX
    case = sample_case(
        c["seed"],
        index,
        c["ranges"],
        c["robot"],
        c["nominal_scenario"],
        c["duration"],
        controllable_only=c["controllable_only"],
    )
    if nominal:
        case = case.nominal()
    rows = np.array([_run_controller(name, case) for name in c["controllers"]])
    return index, nominal, rows


def _run_chunk(items: list[tuple[int, bool]]) -> list[tuple[int, bool, np.ndarray]]:
    return [_run_case(item) for item in items]


# ---------------------------------------------------------------------------------------------
# The campaign


@dataclass
class RobustnessResult:
    """A campaign: the cases' draws and, per controller, its per-case values.

    ``draws[axis]`` (runs,); ``run_seed`` and ``stall_start_s`` (runs,), with the draws
    enough to run a case again (:class:`Case`); ``attempts`` (runs,) the draws each case took
    (:func:`sample_case`); ``authority_margin_mps2`` (runs,) of :func:`authority_margin`;
    ``perturbed[name][value]`` and ``nominal[name][value]`` (runs,) for each value of
    :data:`RUN_VALUES`; ``summary[name]`` the statistics of :data:`STATISTICS`.
    """

    runs: int
    seed: int
    duration_s: float
    workers: int
    ranges: dict[str, tuple[float, float]]
    draws: dict[str, np.ndarray]
    run_seed: np.ndarray
    stall_start_s: np.ndarray
    attempts: np.ndarray
    authority_margin_mps2: np.ndarray
    perturbed: dict[str, dict[str, np.ndarray]]
    nominal: dict[str, dict[str, np.ndarray]]
    wall_s: float = 0.0
    summary: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def controllable_share(self) -> float:
        """Share of all the draws made that were within the coils' authority (1 when every first
        draw was kept)."""
        kept = float(np.sum(self.authority_margin_mps2 > 0.0))
        return kept / float(np.sum(self.attempts))

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: settings, per-controller statistics, per-case values."""
        return {
            "settings": {
                "runs": self.runs,
                "seed": self.seed,
                "duration_s": self.duration_s,
                "workers": self.workers,
                "ranges": {k: list(v) for k, v in self.ranges.items()},
                "wall_s": self.wall_s,
                "controllable_share_of_draws": self.controllable_share,
            },
            "controllers": {
                name: {k: (None if math.isnan(v) else v) for k, v in stats.items()}
                for name, stats in self.summary.items()
            },
            "runs": {
                "draws": {k: v.tolist() for k, v in self.draws.items()},
                "run_seed": self.run_seed.tolist(),
                "stall_start_s": self.stall_start_s.tolist(),
                "attempts": self.attempts.tolist(),
                "authority_margin_mps2": self.authority_margin_mps2.tolist(),
                "perturbed": {
                    name: {k: v.tolist() for k, v in values.items()}
                    for name, values in self.perturbed.items()
                },
                "nominal": {
                    name: {k: v.tolist() for k, v in values.items()}
                    for name, values in self.nominal.items()
                },
            },
        }


def summarize(result: RobustnessResult) -> dict[str, dict[str, float]]:
    """The statistics of :data:`STATISTICS` per controller (see the module docstring)."""
    out: dict[str, dict[str, float]] = {}
    controllable = result.authority_margin_mps2 > 0.0
    for name, values in result.perturbed.items():
        rms = values["rms_error_m"]
        nominal_rms = float(np.median(result.nominal[name]["rms_error_m"]))
        out[name] = {
            "nominal_rms_error_m": nominal_rms,
            "median_rms_error_m": float(np.median(rms)),
            "p95_rms_error_m": float(np.percentile(rms, 95)),
            "worst_rms_error_m": float(np.max(rms)),
            "within_2x_fraction": float(np.mean(rms <= 2.0 * nominal_rms)),
            "saturating_fraction": float(np.mean(values["saturated_fraction"] > SATURATING)),
            "runaway_fraction": float(np.mean(values["runaway"] > 0.0)),
            "runaway_controllable_fraction": (
                float(np.mean(values["runaway"][controllable] > 0.0))
                if controllable.any()
                else math.nan  # no controllable case: nothing to count (None in the JSON)
            ),
        }
    return out


def run_robustness(
    *,
    runs: int,
    seed: int = 0,
    robot: Robot | None = None,
    scenario: Scenario | None = None,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    duration: float = compare.DURATION,
    workers: int = 2,
    progress: Callable[[int, int], None] | None = None,
    chunk_size: int | None = None,
    designs: tuple[str | Path, ...] = (),
    controllable_only: bool = True,
) -> RobustnessResult:
    """Run every controller of :data:`CONTROLLERS` on ``runs`` perturbed cases and on their
    nominal runs.

    Parameters
    ----------
    runs : int
        Number of cases (>= 1).
    seed : int
        Campaign seed: case ``i`` depends only on ``(seed, i)``.
    robot, scenario : optional
        Default config/robot.yaml and config/scenario_paper.yaml (x axis, as ``compare``).
    ranges : mapping, optional
        Ranges over :data:`DEFAULT_RANGES`, ``{axis: (low, high)}``.
    duration : float
        Seconds per run (compare's 20 s).
    workers : int
        Worker processes (:func:`pool.run_chunks`: never forked, so safe in a process that
        holds DDS threads); 1 runs in this process.
    progress : callable, optional
        ``progress(done, total)`` after each finished chunk, total ``2 * runs`` (perturbed and
        nominal).
    chunk_size : int, optional
        Runs handed to a worker at once (default: about 16 chunks per worker, at most 10).
    designs : tuple of path
        Extra LMI design files, each run as one more controller (:func:`tuned_controllers`).
    controllable_only : bool
        Replace the draws beyond the coils' authority (:func:`sample_case`); without it every
        first draw is run.
    """
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise RobustnessError(f"runs must be an integer >= 1, got {runs!r}")
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise RobustnessError(f"workers must be an integer >= 1, got {workers!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise RobustnessError(f"seed must be an integer >= 0, got {seed!r}")
    robot = load_robot(config_path("robot.yaml")) if robot is None else robot
    scenario = load_scenario(config_path("scenario_paper.yaml")) if scenario is None else scenario
    if not (math.isfinite(duration) and duration > scenario.settle_time):
        raise RobustnessError(
            f"duration {duration:g} s must exceed the settle time {scenario.settle_time:g} s"
        )
    checked = check_ranges(ranges or {})
    runs, workers = int(runs), int(workers)
    controllers = tuned_controllers(robot, scenario, tuple(designs))
    items = [(i, nominal) for i in range(runs) for nominal in (False, True)]
    if chunk_size is None:
        chunk_size = max(1, min(10, math.ceil(len(items) / (8 * workers))))
    chunks = [items[i : i + chunk_size] for i in range(0, len(items), chunk_size)]
    init = (robot, scenario, controllers, checked, int(seed), float(duration), controllable_only)
    rows: dict[tuple[int, bool], np.ndarray] = {}
    start = time.perf_counter()

    def collect(results: list[tuple[int, bool, np.ndarray]]) -> None:
        for index, nominal, values in results:
            rows[(index, nominal)] = values

    run_chunks(
        chunks,
        _run_chunk,
        workers=workers,
        initializer=_init_worker,
        initargs=init,
        collect=collect,
        progress=progress,
    )
    wall = time.perf_counter() - start

    def table(nominal: bool) -> dict[str, dict[str, np.ndarray]]:
        stacked = np.stack([rows[(i, nominal)] for i in range(runs)])  # (runs, controllers, 4)
        return {
            name: {value: stacked[:, j, v].copy() for v, value in enumerate(RUN_VALUES)}
            for j, name in enumerate(controllers)
        }

    cases = [
        sample_case(
            seed, i, checked, robot, scenario, duration, controllable_only=controllable_only
        )
        for i in range(runs)
    ]
    result = RobustnessResult(
        runs=runs,
        seed=int(seed),
        duration_s=float(duration),
        workers=workers,
        ranges=checked,
        draws={axis: np.array([c.values[axis] for c in cases]) for axis in AXES},
        run_seed=np.array([c.run_seed for c in cases], dtype=np.int64),
        stall_start_s=np.array([c.stall_start_s for c in cases]),
        attempts=np.array([c.attempt + 1 for c in cases]),
        authority_margin_mps2=np.array([authority_margin(robot, scenario, c) for c in cases]),
        perturbed=table(False),
        nominal=table(True),
        wall_s=wall,
    )
    result.summary = summarize(result)
    return result


# ---------------------------------------------------------------------------------------------
# Reports


def format_table(result: RobustnessResult) -> str:
    """The statistics as a text table (um, percent)."""
    head = (
        f"{'controller':<18} {'nominal um':>10} {'median um':>10} {'p95 um':>10} "
        f"{'worst um':>10} {'within 2x':>10} {'saturating':>11} {'runaway':>8} "
        f"{'(controllable)':>14}"
    )
    lines = [head, "-" * len(head)]
    for name, s in result.summary.items():
        lines.append(
            f"{name:<18} {s['nominal_rms_error_m'] * 1e6:>10.2f} "
            f"{s['median_rms_error_m'] * 1e6:>10.2f} {s['p95_rms_error_m'] * 1e6:>10.2f} "
            f"{s['worst_rms_error_m'] * 1e6:>10.4g} {s['within_2x_fraction'] * 100:>9.1f}% "
            f"{s['saturating_fraction'] * 100:>10.1f}% {s['runaway_fraction'] * 100:>7.1f}% "
            + (
                f"{'-':>14}"
                if math.isnan(s["runaway_controllable_fraction"])
                else f"{s['runaway_controllable_fraction'] * 100:>13.1f}%"
            )
        )
    return "\n".join(lines)


#: Bins per axis of the figure (equal counts of cases).
FIGURE_BINS = 8


def write_figure(result: RobustnessResult, out: str | Path) -> Path:
    """``OUT/robustness.png``: median RMS error against each perturbation axis, one panel per
    axis, one line per controller (cases binned by the axis into :data:`FIGURE_BINS` bins of
    equal count; the median of each bin at the bin's median value)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    axes_names = list(AXES)
    cols = 5
    rows = math.ceil(len(axes_names) / cols)
    fig, grid = plt.subplots(rows, cols, figsize=(3.4 * cols, 3.0 * rows), squeeze=False)
    bins = max(1, min(FIGURE_BINS, result.runs // 4))
    for ax, axis in zip(grid.ravel(), axes_names, strict=False):
        x = result.draws[axis]
        order = np.argsort(x, kind="stable")
        groups = [g for g in np.array_split(order, bins) if g.size]
        scale, unit = (1e3, "ms") if AXES[axis][1] == "s" else (1.0, AXES[axis][1])
        for name in result.perturbed:
            rms = result.perturbed[name]["rms_error_m"]
            ax.plot(
                [float(np.median(x[g])) * scale for g in groups],
                [float(np.median(rms[g])) * 1e6 for g in groups],
                marker="o",
                ms=3,
                lw=1,
                label=name,
            )
        ax.set_yscale("log")
        ax.set_xlabel(f"{axis.removesuffix('_s')}" + (f" [{unit}]" if unit else ""))
        ax.grid(True, alpha=0.3)
    for ax in grid.ravel()[len(axes_names) :]:
        ax.set_visible(False)
    for ax in grid[:, 0]:
        ax.set_ylabel("median RMS error [um]")
    grid[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(
        f"Robustness: {result.runs} cases, seed {result.seed}, {result.duration_s:g} s each "
        "(median RMS per bin of each axis)"
    )
    fig.tight_layout()
    path = out / "robustness.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_json(result: RobustnessResult, path: str | Path) -> Path:
    """Write :meth:`RobustnessResult.as_dict` to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result.as_dict(), indent=1) + "\n")
    return path


# ---------------------------------------------------------------------------------------------
# The command


def parse_range(text: str) -> tuple[str, tuple[float, float]]:
    """``AXIS=LOW:HIGH`` as ``(axis, (low, high))``; :class:`RobustnessError` naming the text."""
    name, sep, bounds = text.partition("=")
    low, sep2, high = bounds.partition(":")
    try:
        if not (sep and sep2):
            raise ValueError
        return name.strip(), (float(low), float(high))
    except ValueError:
        raise RobustnessError(
            f"--range {text!r}: expected AXIS=LOW:HIGH, e.g. latency_s=0:0.005"
        ) from None


def args_controllable(args: Any) -> bool:
    """Whether the command keeps only the controllable draws (no ``--all-cases``)."""
    return not getattr(args, "all_cases", False)


def cmd_robustness(args: Any, robot: Robot, scenario: Scenario) -> int:
    """``microrobot compare --montecarlo N``: run the campaign, print the table, write
    ``--json`` and the ``--out`` figure. Returns the exit status 0."""
    from .montecarlo import ProgressBar

    ranges = dict(parse_range(t) for t in getattr(args, "range", None) or ())
    designs = tuple(getattr(args, "design", None) or ())
    for path in designs:
        if not Path(path).is_file():
            raise RobustnessError(f"--design {path}: no such file")
    seed = int(getattr(args, "seed", 0) or 0)
    result = run_robustness(
        runs=args.montecarlo,
        seed=seed,
        robot=robot,
        scenario=scenario,
        ranges=check_ranges(ranges),
        workers=getattr(args, "workers", 2),
        progress=ProgressBar(unit="runs"),
        designs=designs,
        controllable_only=args_controllable(args),
    )
    print(
        f"Robustness: {result.runs} cases x {len(result.summary)} controllers, each case also "
        f"run nominal; {result.duration_s:g} s per run, seed {seed}, {result.workers} workers, "
        f"{result.wall_s:.1f} s wall"
    )
    print(
        f"  cases within the coils' authority: {np.mean(result.authority_margin_mps2 > 0.0):.1%}"
        f" (of all draws: {result.controllable_share:.1%}"
        + ("; the others were drawn again)" if args_controllable(args) else ")")
    )
    print(format_table(result))
    print("  ranges: " + ", ".join(f"{k} {lo:g}..{hi:g}" for k, (lo, hi) in result.ranges.items()))
    if getattr(args, "json", None):
        print(f"  wrote {write_json(result, args.json)}")
    if getattr(args, "out", None):
        print(f"  wrote {write_figure(result, args.out)}")
    return 0
