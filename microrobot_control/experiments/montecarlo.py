"""Monte Carlo robustness runs of the in-process closed loop.

Each run ``i`` draws, from a generator seeded by ``SeedSequence([seed, i])``: the scenario seed
(disturbance uncertainty D and vision noise), the *true* robot's mismatch (viscosity, magnetisation
and radius each scaled by a factor uniform in ``[1 - mismatch, 1 + mismatch]``, the mass scaled
with ``r^3`` so the density is kept) and the robot's start offset (uniform within +/- 50 um per
axis). The gains stay the nominal design, the observer starts as in the scenario and the
reference starts at the scenario's injection point. A run depends only on ``(seed, i)``, so the
results are the same whatever the number of worker processes.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Robot, Scenario, config_path
from ..errors import MicrorobotError
from .metrics import CONTACT_TOLERANCE_M
from .pool import run_chunks

START_OFFSET_M = 50e-6  # [m] robot start offset bound per axis
REFERENCE_CLEARANCE_M = 20e-6  # [m] the reference keeps the nominal robot this far from the wall
FORCE_TOLERANCE = 1e-9  # relative tolerance of the force-limit check

# Per-run arrays, in the order of the worker's result tuples.
RUN_FIELDS = (
    "run_seed",
    "eta_factor",
    "magnetization_factor",
    "radius_factor",
    "offset_m",
    "rms_error_m",
    "max_error_m",
    "peak_gradient_Tpm",
    "saturated_fraction",
    "clearance_m",
    "wall_contacts",
    "contact_time_s",
)


@dataclass
class MonteCarloResult:
    """Per-run arrays (shape (runs,), ``offset_m`` (runs, 3)) and the settings of a campaign.

    The robot moves inside the vessel phantom with the scenario's wall model
    (:mod:`microrobot_control.world.wall`). ``clearance_m`` is the smallest gap between the robot's
    surface and the wall over the run (0 in contact); ``wall_contacts`` counts the contacts and
    ``contact_time_s`` is the time spent touching the wall.
    """

    runs: int
    seed: int
    mismatch: float
    duration_s: float
    workers: int
    u_max: float
    run_seed: np.ndarray
    eta_factor: np.ndarray
    magnetization_factor: np.ndarray
    radius_factor: np.ndarray
    offset_m: np.ndarray
    rms_error_m: np.ndarray
    max_error_m: np.ndarray
    peak_gradient_Tpm: np.ndarray
    saturated_fraction: np.ndarray
    clearance_m: np.ndarray
    wall_contacts: np.ndarray
    contact_time_s: np.ndarray
    wall_s: float = 0.0
    summary: dict = field(default_factory=dict)
    timing: str = "nominal"  # the timing model of every run, for people

    @property
    def within_force_limit(self) -> np.ndarray:
        """Peak commanded gradient within the design's u_max (true by construction: clipped)."""
        return self.peak_gradient_Tpm <= self.u_max * (1.0 + FORCE_TOLERANCE)

    @property
    def in_lumen(self) -> np.ndarray:
        """The robot never overlapped the wall (the contact model ensures it when enabled)."""
        return self.clearance_m >= -CONTACT_TOLERANCE_M

    @property
    def without_contact(self) -> np.ndarray:
        """The robot never touched the wall."""
        return self.wall_contacts == 0

    def per_run(self) -> dict[str, list]:
        """Per-run values as JSON-ready lists."""
        out = {name: getattr(self, name).tolist() for name in RUN_FIELDS}
        out["within_force_limit"] = self.within_force_limit.tolist()
        out["in_lumen"] = self.in_lumen.tolist()
        out["without_contact"] = self.without_contact.tolist()
        return out

    def as_dict(self) -> dict:
        return {"summary": self.summary, "runs": self.per_run()}


def summarize(result: MonteCarloResult) -> dict:
    """Summary statistics of the per-run values (``wall_s`` only enters the throughput)."""
    rms = result.rms_error_m
    return {
        "runs": result.runs,
        "seed": result.seed,
        "mismatch": result.mismatch,
        "duration_s": result.duration_s,
        "workers": result.workers,
        "timing": result.timing,
        "rms_error_mean_m": float(np.mean(rms)),
        "rms_error_p95_m": float(np.percentile(rms, 95)),
        "rms_error_worst_m": float(np.max(rms)),
        "max_error_worst_m": float(np.max(result.max_error_m)),
        "peak_gradient_worst_Tpm": float(np.max(result.peak_gradient_Tpm)),
        "u_max_Tpm": result.u_max,
        "saturated_fraction_mean": float(np.mean(result.saturated_fraction)),
        "fraction_within_force_limit": float(np.mean(result.within_force_limit)),
        "fraction_in_lumen": float(np.mean(result.in_lumen)),
        "fraction_without_contact": float(np.mean(result.without_contact)),
        "clearance_min_m": float(np.min(result.clearance_m)),
        "contact_time_mean_s": float(np.mean(result.contact_time_s)),
        "wall_s": result.wall_s,
        "runs_per_minute": result.runs * 60.0 / result.wall_s if result.wall_s > 0 else math.inf,
    }


@dataclass(frozen=True)
class RunDraw:
    """What run ``index`` of a campaign draws."""

    run_seed: int
    eta_factor: float
    magnetization_factor: float
    radius_factor: float
    offset_m: np.ndarray


def draw_run(seed: int, index: int, mismatch: float, start_offset: float) -> RunDraw:
    """The random draws of run ``index``, from ``SeedSequence([seed, index])`` only."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
    run_seed = int(rng.integers(0, 2**63 - 1))
    f = rng.uniform(1.0 - mismatch, 1.0 + mismatch, 3)
    offset = rng.uniform(-start_offset, start_offset, 3)
    return RunDraw(run_seed, float(f[0]), float(f[1]), float(f[2]), offset)


def true_robot(robot: Robot, draw: RunDraw) -> Robot:
    """The simulated robot of a run: eta, M, r scaled; mass with r^3 (same density)."""
    return replace(
        robot,
        viscosity=robot.viscosity * draw.eta_factor,
        magnetization=robot.magnetization * draw.magnetization_factor,
        radius=robot.radius * draw.radius_factor,
        mass=robot.mass * draw.radius_factor**3,
    )


def run_scenario(scenario: Scenario, draw: RunDraw) -> Scenario:
    """The scenario of a run: the robot starts offset; the observer as in the scenario."""
    return replace(scenario, position0=np.asarray(scenario.position0, float) + draw.offset_m)


#: The branch the runs' reference goes to and back from (the demo's bundled session too).
VESSEL_BRANCH = "left_up_b"

# Campaign settings of this process (set once per worker by _init_worker).
_CTX: dict = {}


def _init_worker(
    robot, scenario, gains, phantom, duration, mismatch, seed, start_offset, timing=None
) -> None:
    from threadpoolctl import threadpool_limits

    from ..world.reference import vessel_reference
    from .simulation import simulate

    # One BLAS thread per worker: the runs' small LAPACK calls (discretisation, Ackermann) on
    # OpenBLAS's default pool of one spinning thread per core made two workers slower than one.
    _CTX["blas_limit"] = threadpool_limits(limits=1)

    duration_s = duration or scenario.duration
    # Out and back along the phantom from the injection point (not the offset start), as far as
    # the nominal robot fits; the runs' robots differ in size.
    reference = vessel_reference(
        phantom,
        VESSEL_BRANCH,
        duration_s=duration_s,
        rate_hz=scenario.sample_rate,
        robot_radius=robot.radius,
        clearance=REFERENCE_CLEARANCE_M,
    )
    n = int(round(duration_s * scenario.sample_rate))
    _CTX.update(
        robot=robot,
        scenario=scenario,
        gains=gains,
        phantom=phantom,
        duration=duration,
        mismatch=mismatch,
        seed=seed,
        start_offset=start_offset,
        timing=timing,
        reference=reference,
        # Every run follows the same reference: sample it once per process.
        reference_samples=reference.sample(np.arange(n) * scenario.dt),
    )
    # Compile (or load from numba's cache) the kernel once per process, before the first run.
    simulate(robot, scenario, gains, duration=scenario.settle_time + 10 * scenario.dt)


def _run_one(index: int) -> tuple:
    from .simulation import simulate

    c = _CTX
    draw = draw_run(c["seed"], index, c["mismatch"], c["start_offset"])
    robot = true_robot(c["robot"], draw)
    timing = c["timing"]
    if timing is not None:  # the same timing model, its draws seeded by the run
        timing = replace(timing, seed=draw.run_seed)
    result = simulate(
        robot,
        run_scenario(c["scenario"], draw),
        c["gains"],
        duration=c["duration"],
        reference=c["reference"],
        reference_samples=c["reference_samples"],
        seed=draw.run_seed,
        phantom=c["phantom"],
        logs=False,
        timing=timing,
    )
    m, wall = result.metrics, result.wall
    # every campaign has a phantom (run_montecarlo loads the default one, and the reference
    # above is built along it), so every run has wall metrics
    assert wall is not None
    return (
        draw.run_seed,
        draw.eta_factor,
        draw.magnetization_factor,
        draw.radius_factor,
        draw.offset_m,
        m.rms_error_m,
        m.max_error_m,
        m.peak_gradient_Tpm,
        m.saturated_fraction,
        wall.min_clearance_m,
        wall.wall_contacts,
        wall.contact_time_s,
    )


def _run_chunk(indices: list[int]) -> list[tuple[int, tuple]]:
    return [(i, _run_one(i)) for i in indices]


def _check(runs, workers, mismatch, duration, scenario: Scenario) -> float:
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise MicrorobotError(f"runs must be an integer >= 1, got {runs!r}")
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise MicrorobotError(f"workers must be an integer >= 1, got {workers!r}")
    if not (math.isfinite(mismatch) and 0.0 <= mismatch < 1.0):
        raise MicrorobotError(f"mismatch must be in [0, 1), got {mismatch:g}")
    duration = scenario.duration if duration is None else float(duration)
    if not (math.isfinite(duration) and duration > scenario.settle_time):
        raise MicrorobotError(
            f"duration {duration:g} s must exceed the scenario's settle_time "
            f"{scenario.settle_time:g} s"
        )
    return duration


def run_montecarlo(
    *,
    runs: int,
    seed: int = 0,
    robot: Robot,
    scenario: Scenario,
    gains,
    duration: float | None = None,
    workers: int = 2,
    mismatch: float = 0.2,
    progress: Callable[[int, int], None] | None = None,
    phantom=None,
    start_offset: float = START_OFFSET_M,
    chunk_size: int | None = None,
    timing=None,
) -> MonteCarloResult:
    """Run ``runs`` closed-loop simulations with random mismatch, seeds and start offsets.

    ``progress(done, total)`` is called after each finished chunk. ``phantom`` defaults to the
    bundled ``config/vessel_phantom.yaml``. ``workers == 1`` runs in this process; more use a
    pool (:func:`pool.run_chunks`: forkserver, never fork) whose workers each load the kernel
    once.
    ``timing`` (:class:`~microrobot_control.world.timing.TimingModel`) applies to every run, its
    jitter and losses drawn from the run's own seed.
    """
    duration = _check(runs, workers, float(mismatch), duration, scenario)
    if not (math.isfinite(start_offset) and start_offset >= 0.0):
        raise MicrorobotError(f"start offset must be non-negative, got {start_offset:g}")
    if phantom is None:
        from ..world.vessel import load_phantom

        phantom = load_phantom(config_path("vessel_phantom.yaml"))
    runs, workers = int(runs), int(workers)
    if chunk_size is None:
        chunk_size = max(1, min(25, math.ceil(runs / (4 * workers))))
    chunks = [list(range(i, min(i + chunk_size, runs))) for i in range(0, runs, chunk_size)]
    init = (
        robot,
        scenario,
        gains,
        phantom,
        duration,
        float(mismatch),
        int(seed),
        start_offset,
        timing,
    )
    rows: dict[int, tuple] = {}
    start = time.perf_counter()
    run_chunks(
        chunks,
        _run_chunk,
        workers=workers,
        initializer=_init_worker,
        initargs=init,
        collect=rows.update,
        progress=progress,
    )
    wall = time.perf_counter() - start
    columns = list(zip(*(rows[i] for i in range(runs)), strict=True))
    # Any: they go as ** into MonteCarloResult, whose other fields are not arrays
    arrays: dict[str, Any] = {
        name: np.array(col, dtype=np.int64 if name in ("run_seed", "wall_contacts") else float)
        for name, col in zip(RUN_FIELDS, columns, strict=True)
    }
    result = MonteCarloResult(
        runs=runs,
        seed=int(seed),
        mismatch=float(mismatch),
        duration_s=duration,
        workers=workers,
        u_max=float(gains.u_max),
        wall_s=wall,
        **arrays,
    )
    from ..world.timing import TimingModel, describe

    result.timing = describe(timing or TimingModel(), scenario.sample_rate)
    result.summary = summarize(result)
    return result


def _um(x: float) -> str:
    return f"{x * 1e3:.2f} mm" if abs(x) >= 1e-3 else f"{x * 1e6:.2f} um"


def format_summary(result: MonteCarloResult) -> str:
    s = result.summary
    return "\n".join(
        [
            f"Monte Carlo: {s['runs']} runs of {s['duration_s']:g} s, seed {s['seed']}, "
            f"mismatch +/-{s['mismatch'] * 100:g} % (eta, M, r), start offset +/-50 um, "
            f"{s['workers']} workers",
            f"  timing                       {s.get('timing', 'nominal')}",
            f"  RMS 3D error (after settle)  mean {_um(s['rms_error_mean_m'])}, "
            f"p95 {_um(s['rms_error_p95_m'])}, worst {_um(s['rms_error_worst_m'])}",
            f"  max 3D error (after settle)  worst {_um(s['max_error_worst_m'])}",
            f"  peak |u|                     worst {s['peak_gradient_worst_Tpm']:.5f} T/m of "
            f"{s['u_max_Tpm']:.5f}; saturated {s['saturated_fraction_mean'] * 100:.3f} % "
            "of steps (mean)",
            f"  within the force limit       {s['fraction_within_force_limit'] * 100:.1f} % "
            "of runs (by construction: the controller clips at u_max, the coils at the true "
            "robot's F_max)",
            f"  stayed in the lumen          {s['fraction_in_lumen'] * 100:.1f} % of runs; "
            f"never touched the wall {s['fraction_without_contact'] * 100:.1f} % "
            f"(min clearance {_um(s['clearance_min_m'])}, "
            f"mean contact time {s['contact_time_mean_s']:.2f} s)",
            f"  throughput                   {s['runs_per_minute']:.0f} runs/minute "
            f"({s['wall_s']:.1f} s wall)",
        ]
    )


def write_histogram(result: MonteCarloResult, out: str | Path) -> Path:
    """Histogram of the per-run RMS errors as ``OUT/montecarlo_rms.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.hist(result.rms_error_m * 1e6, bins=min(40, max(5, result.runs // 5)))
    ax.axvline(result.summary["rms_error_p95_m"] * 1e6, color="k", ls="--", label="p95")
    ax.set_xlabel("RMS 3D tracking error after settle [um]")
    ax.set_ylabel("runs")
    ax.set_title(
        f"{result.runs} runs, mismatch +/-{result.mismatch * 100:g} %, {result.duration_s:g} s"
    )
    ax.legend()
    fig.tight_layout()
    path = out / "montecarlo_rms.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


class ProgressBar:
    """A one-line progress bar on a stream (stderr), redrawn per call."""

    def __init__(self, stream=None, width: int = 30, unit: str = "runs") -> None:
        self.stream = sys.stderr if stream is None else stream
        self.width = width
        self.unit = unit

    def __call__(self, done: int, total: int) -> None:
        filled = self.width * done // total
        bar = "#" * filled + "." * (self.width - filled)
        end = "\n" if done >= total else ""
        self.stream.write(f"\r[{bar}] {done}/{total} {self.unit}{end}")
        self.stream.flush()


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``montecarlo`` subcommand's arguments."""
    p.add_argument("--runs", type=int, required=True, help="number of runs (>= 1)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        help="seconds per run (default: the scenario's, 60 s)",
    )
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument(
        "--mismatch", type=float, default=0.2, help="relative spread of eta, M, r (default 0.2)"
    )
    p.add_argument("--robot", default=None, help="robot file (default: config/robot.yaml)")
    p.add_argument(
        "--scenario", default=None, help="scenario file (default: config/scenario_paper.yaml)"
    )
    p.add_argument("--gains", default=None, help="gains file (default: config/gains.yaml)")
    p.add_argument("--json", default=None, help="write the summary and per-run values here")
    p.add_argument("--out", default=None, help="folder for the RMS-error histogram PNG")
    from ..world.timing import add_timing_arguments

    add_timing_arguments(p)


def cmd_montecarlo(args) -> int:
    from ..config import load_robot, load_scenario
    from ..control.gains import read_gains

    robot = load_robot(args.robot or config_path("robot.yaml"))
    scenario = load_scenario(args.scenario or config_path("scenario_paper.yaml"))
    from ..world.timing import timing_from_arguments

    gains = read_gains(args.gains or config_path("gains.yaml"))
    timing = timing_from_arguments(args, seed=0)
    timing.period_steps(scenario.sample_rate)  # a camera rate that cannot run: say so now
    result = run_montecarlo(
        runs=args.runs,
        seed=args.seed,
        robot=robot,
        scenario=scenario,
        gains=gains,
        duration=args.duration,
        workers=args.workers,
        mismatch=args.mismatch,
        progress=ProgressBar(),
        timing=None if timing.nominal and timing.camera_rate_hz is None else timing,
    )
    print(format_summary(result))
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result.as_dict(), indent=2) + "\n")
        print(f"  wrote {path}")
    if args.out:
        print(f"  wrote {write_histogram(result, args.out)}")
    return 0
