"""Metrics and figures of a recorded graph session (``microrobot report BAG``).

Topics are aligned by header stamp, which every message of the chain inherits from the
measurement it descends from: the reference is interpolated (linearly) at the ground-truth
stamps, the ground truth at the estimate stamps, and the gradient command and the applied
gradient are paired on equal stamps. The latency from measurement to actuation is, per stamp,
the log time of ``applied_gradient`` minus that of ``measured_position``: in a bag of this
project's recorder the log time is the publisher's DDS source timestamp, so this is the loop's
own latency (the recorder's lag, which it stores in ``custom_data``, is reported apart). In a
bag whose log times are receive times (``log_time_is: receive``, or another recorder) the
figure includes the recorder's lag, and the report says so.

Tracking and estimation errors count from ``settle`` seconds after the first ground truth on
(as :func:`microrobot_control.experiments.metrics.tracking_metrics` does); the gradient peak, the
saturated fraction and the latency cover the whole run.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..bags import BagError, Session
from .metrics import CONTACT_TOLERANCE_M, wall_metrics

#: An applied gradient this close to the command [T/m] counts as the command (1e-6 of u_max).
SATURATION_TOLERANCE_TPM = 1e-7

#: The topics a report needs.
REQUIRED = (
    "ground_truth",
    "state_estimate",
    "measured_position",
    "reference",
    "gradient_command",
    "applied_gradient",
)

_LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


@dataclass(frozen=True)
class SessionMetrics:
    """The numbers of a session; lengths [m], velocities [m/s], gradients [T/m], times [s].

    Attributes
    ----------
    rms_error_m, max_error_m : float
        RMS and largest 3D distance of the ground truth from the reference, after settling.
    rms_error_axis_m : list of float
        RMS tracking error per axis, after settling.
    rms_velocity_error_mps : float
        RMS 3D velocity tracking error, after settling.
    rms_estimation_error_m, rms_velocity_estimation_error_mps : float
        RMS 3D error of the state estimate against the ground truth, after settling.
    peak_gradient_Tpm : float
        Largest |component| of ``gradient_command`` over the run.
    saturated_fraction : float
        Fraction of the paired command/applied steps where they differ on any axis.
    saturated_steps, paired_steps : int
        The counts behind that fraction.
    latency_p50_s, latency_p99_s, latency_max_s : float
        Measurement-to-applied-gradient latency percentiles (wall clock).
    latency_samples : int
        Stamps present on both ``measured_position`` and ``applied_gradient``.
    latency_clock : str
        ``source`` (the publishers' send times: the loop's latency) or ``receive`` (the
        recorder's receive times: the loop's latency plus the recorder's lag).
    recorder_lag_p50_s, recorder_lag_p99_s, recorder_lag_max_s : float or None
        How far behind the publishers the recorder received (from the bag's custom data).
    steps : int
        Distinct ground-truth stamps (plant steps).
    duration_s : float
        Simulated time from the first to the last ground truth.
    settle_time_s : float
        The settle time used.
    u_max_Tpm : float or None
        The gradient limit, when the session (diagnostics) or the caller told it.
    wall : dict or None
        :class:`~microrobot_control.experiments.metrics.WallMetrics` of the robot against a vessel
        phantom over the whole run (see :func:`with_wall_metrics`), when the session ran inside one.
    coils : dict or None
        Energy, peak current and temperature, time derated (:func:`coil_summary`), when the
        session recorded ``coil_currents``.
    """

    rms_error_m: float
    max_error_m: float
    rms_error_axis_m: list[float]
    rms_velocity_error_mps: float
    rms_estimation_error_m: float
    rms_velocity_estimation_error_mps: float
    peak_gradient_Tpm: float
    saturated_fraction: float
    saturated_steps: int
    paired_steps: int
    latency_p50_s: float
    latency_p99_s: float
    latency_max_s: float
    latency_samples: int
    latency_clock: str
    recorder_lag_p50_s: float | None
    recorder_lag_p99_s: float | None
    recorder_lag_max_s: float | None
    steps: int
    duration_s: float
    settle_time_s: float
    u_max_Tpm: float | None
    wall: dict | None = None
    coils: dict | None = None

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class DiagnosticsSummary:
    """What one diagnostics source (status name) said over the session."""

    name: str
    worst_level: int
    last_level: int
    last_message: str
    warnings: int
    errors: int
    last_values: dict[str, str]


@dataclass(frozen=True)
class SessionReport:
    """Metrics plus the aligned series the figures draw (times [s] from the first truth)."""

    path: Path
    metrics: SessionMetrics
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    p_d: np.ndarray
    v_d: np.ndarray
    t_est: np.ndarray
    estimation_error: np.ndarray
    velocity_estimation_error: np.ndarray
    t_grad: np.ndarray
    command: np.ndarray
    applied: np.ndarray
    diagnostics: list[DiagnosticsSummary]


def _unique(stamps: np.ndarray, *values: np.ndarray) -> tuple[np.ndarray, ...]:
    """Sorted distinct stamps with the values of each one's first message."""
    stamps, first = np.unique(stamps, return_index=True)
    return (stamps, *(v[first] for v in values))


def _interp(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Column-wise linear interpolation of fp (m, 3) at x (n,)."""
    return np.column_stack([np.interp(x, xp, fp[:, i]) for i in range(fp.shape[1])])


def _float_or_none(text: str | None) -> float | None:
    try:
        return float(text) if text is not None else None
    except ValueError:
        return None


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")


def _diagnostics_summary(session: Session) -> list[DiagnosticsSummary]:
    by_name: dict[str, list] = {}
    for record in session.diagnostics:
        for status in record.status:
            by_name.setdefault(status.name, []).append(status)
    out = []
    for name, statuses in sorted(by_name.items()):
        levels = [s.level for s in statuses]
        out.append(
            DiagnosticsSummary(
                name=name,
                worst_level=max(levels),
                last_level=levels[-1],
                last_message=statuses[-1].message,
                warnings=sum(1 for x in levels if x == 1),
                errors=sum(1 for x in levels if x >= 2),
                last_values=dict(statuses[-1].values),
            )
        )
    return out


def _u_max_from(summaries: list[DiagnosticsSummary]) -> float | None:
    for summary in summaries:
        for key in ("u_max_Tpm", "u_max"):
            if key in summary.last_values:
                try:
                    value = float(summary.last_values[key])
                except ValueError:
                    continue
                if np.isfinite(value) and value > 0:
                    return value
    return None


def analyze(
    session: Session, *, settle_s: float = 1.0, u_max: float | None = None
) -> SessionReport:
    """Compute the report of a session.

    Parameters
    ----------
    session : Session
        From :func:`microrobot_control.bags.read_session`.
    settle_s : float
        Tracking and estimation errors count from this long after the first ground truth [s].
    u_max : float, optional
        Gradient limit [T/m] for the figure; default: ``u_max_Tpm`` from the diagnostics.

    Raises
    ------
    BagError
        A needed topic is missing or empty, or the topics do not overlap in time.
    """
    if not (np.isfinite(settle_s) and settle_s >= 0):
        raise BagError(f"settle time {settle_s!r} must be a non-negative number of seconds")
    session.require(*REQUIRED)
    where = session.path
    gt_ns, gt_p, gt_v = _unique(
        session.ground_truth.stamp_ns,
        session.ground_truth["position"],
        session.ground_truth["velocity"],
    )
    ref_ns, ref_p, ref_v = _unique(
        session.reference.stamp_ns, session.reference["p"], session.reference["v"]
    )
    t0 = int(gt_ns[0])
    settle_ns = round(settle_s * 1e9)

    def rel(ns: np.ndarray) -> np.ndarray:
        return (ns - t0).astype(float) * 1e-9

    inside = (gt_ns >= ref_ns[0]) & (gt_ns <= ref_ns[-1])
    if not np.any(inside):
        raise BagError(f"{where}: no ground_truth stamp lies within the reference's time span")
    t_gt = gt_ns[inside]
    position, velocity = gt_p[inside], gt_v[inside]
    p_d = _interp(rel(t_gt), rel(ref_ns), ref_p)
    v_d = _interp(rel(t_gt), rel(ref_ns), ref_v)
    after = t_gt >= t0 + settle_ns
    if not np.any(after):
        raise BagError(f"{where}: no ground_truth sample after the settle time {settle_s:g} s")
    err = position[after] - p_d[after]
    dist = np.linalg.norm(err, axis=1)
    verr = np.linalg.norm(velocity[after] - v_d[after], axis=1)

    est_ns, est_p, est_v = _unique(
        session.state_estimate.stamp_ns,
        session.state_estimate["position"],
        session.state_estimate["velocity"],
    )
    est_in = (est_ns >= gt_ns[0]) & (est_ns <= gt_ns[-1])
    if not np.any(est_in):
        raise BagError(f"{where}: no state_estimate stamp lies within the ground truth's span")
    est_ns, est_p, est_v = est_ns[est_in], est_p[est_in], est_v[est_in]
    est_err = est_p - _interp(rel(est_ns), rel(gt_ns), gt_p)
    est_verr = est_v - _interp(rel(est_ns), rel(gt_ns), gt_v)
    est_after = est_ns >= t0 + settle_ns

    cmd_ns, cmd = _unique(session.gradient_command.stamp_ns, session.gradient_command["vector"])
    app_ns, app = _unique(session.applied_gradient.stamp_ns, session.applied_gradient["vector"])
    pair_ns, i_cmd, i_app = np.intersect1d(cmd_ns, app_ns, return_indices=True)
    if len(pair_ns) == 0:
        raise BagError(f"{where}: gradient_command and applied_gradient share no stamp")
    command, applied = cmd[i_cmd], app[i_app]
    diagnostics = _diagnostics_summary(session)
    if u_max is None:
        u_max = _u_max_from(diagnostics)
    # Saturated: the coil driver changed the command (beyond the rounding of a coil
    # allocation, whose currents reproduce the command to about 1e-12 T/m), or the command sits
    # at the limit (the controller clips its own output to the same u_max).
    saturated = np.any(np.abs(applied - command) > SATURATION_TOLERANCE_TPM, axis=1)
    if u_max is not None:
        saturated |= np.any(np.abs(command) >= u_max * (1.0 - 1e-12), axis=1)

    meas_ns, meas_log = _unique(
        session.measured_position.stamp_ns, session.measured_position.log_ns
    )
    app_log = _unique(session.applied_gradient.stamp_ns, session.applied_gradient.log_ns)[1]
    _, i_meas, i_app2 = np.intersect1d(meas_ns, app_ns, return_indices=True)
    if len(i_meas) == 0:
        raise BagError(f"{where}: measured_position and applied_gradient share no stamp")
    latency = (app_log[i_app2] - meas_log[i_meas]).astype(float) * 1e-9
    custom = session.custom_data

    metrics = SessionMetrics(
        rms_error_m=_rms(dist),
        max_error_m=float(dist.max()),
        rms_error_axis_m=[float(x) for x in np.sqrt(np.mean(err**2, axis=0))],
        rms_velocity_error_mps=_rms(verr),
        rms_estimation_error_m=_rms(np.linalg.norm(est_err[est_after], axis=1)),
        rms_velocity_estimation_error_mps=_rms(np.linalg.norm(est_verr[est_after], axis=1)),
        peak_gradient_Tpm=float(np.max(np.abs(cmd))),
        saturated_fraction=float(np.mean(saturated)),
        saturated_steps=int(np.sum(saturated)),
        paired_steps=len(pair_ns),
        latency_p50_s=float(np.percentile(latency, 50)),
        latency_p99_s=float(np.percentile(latency, 99)),
        latency_max_s=float(latency.max()),
        latency_samples=len(latency),
        latency_clock=("source" if custom.get("log_time_is") == "source" else "receive"),
        recorder_lag_p50_s=_float_or_none(custom.get("recorder_lag_p50_s")),
        recorder_lag_p99_s=_float_or_none(custom.get("recorder_lag_p99_s")),
        recorder_lag_max_s=_float_or_none(custom.get("recorder_lag_max_s")),
        steps=len(gt_ns),
        duration_s=float(gt_ns[-1] - gt_ns[0]) * 1e-9,
        settle_time_s=float(settle_s),
        u_max_Tpm=u_max,
    )
    return SessionReport(
        path=Path(where),
        metrics=metrics,
        t=rel(t_gt),
        position=position,
        velocity=velocity,
        p_d=p_d,
        v_d=v_d,
        t_est=rel(est_ns),
        estimation_error=est_err,
        velocity_estimation_error=est_verr,
        t_grad=rel(pair_ns),
        command=command,
        applied=applied,
        diagnostics=diagnostics,
    )


def with_wall_metrics(report: SessionReport, phantom, robot_radius: float) -> SessionReport:
    """The report with wall metrics (clearance, contacts) of a robot of ``robot_radius`` [m]
    against ``phantom``, from the recorded ground truth, if the robot started inside the
    phantom's lumen (a session in the vessel); unchanged otherwise (a free-space session)."""
    clearance = -np.asarray(phantom.signed_distance(report.position)) - robot_radius
    if clearance[0] < -CONTACT_TOLERANCE_M:
        return report
    dt = float(np.median(np.diff(report.t))) if len(report.t) > 1 else 0.0
    wall = wall_metrics(clearance, dt).as_dict()
    return replace(report, metrics=replace(report.metrics, wall=wall))


def coil_summary(currents, coils) -> tuple[dict, np.ndarray]:
    """Energy, temperatures and derating of a session's recorded coil currents.

    The currents (:class:`~microrobot_control.bags.CoilCurrents`) are replayed through the
    coils' thermal model (:class:`~microrobot_control.actuation.thermal.ThermalModel`), each held
    for the median interval between them. Returns the summary (JSON-ready) and the temperatures over
    time, shape (n, k) [C].
    """
    from ..actuation.thermal import ThermalModel

    if tuple(currents.names) != tuple(coils.names):
        raise BagError(
            f"coil_currents names {list(currents.names)} are not those of {coils.source} "
            f"({list(coils.names)})"
        )
    stamps = currents.stamp_ns
    dt = float(np.median(np.diff(stamps))) * 1e-9 if len(stamps) > 1 else 1e-3
    model = ThermalModel(coils, dt=dt)
    temperatures = np.array([model.step(i) for i in currents.current])
    summary = {
        "coils": list(coils.names),
        "energy_J": model.total_energy,
        "energy_per_coil_J": model.energy.tolist(),
        "peak_temperature_C": float(model.peak_temperatures.max()),
        "peak_temperature_per_coil_C": model.peak_temperatures.tolist(),
        "time_derated_s": float(model.time_derated.max()),
        "peak_current_A": float(np.max(np.abs(currents.current))) if len(stamps) else 0.0,
        "rms_current_per_coil_A": np.sqrt(np.mean(currents.current**2, axis=0)).tolist(),
        "samples": int(len(stamps)),
    }
    return summary, temperatures


def write_coil_figure(currents, temperatures: np.ndarray, out: str | Path, *, dpi: int = 120):
    """``OUT/coils.png``: the coil currents and copper temperatures over the session."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = (currents.stamp_ns - currents.stamp_ns[0]) * 1e-9
    fig, (ax_i, ax_t) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for k, name in enumerate(currents.names):
        ax_i.plot(t, currents.current[:, k], lw=0.7, label=name)
        ax_t.plot(t, temperatures[:, k], lw=0.7, label=name)
    ax_i.set_ylabel("current [A]")
    ax_t.set_ylabel("copper temperature [C]")
    ax_t.set_xlabel("time [s]")
    ax_i.legend(fontsize=6, ncol=4)
    for ax in (ax_i, ax_t):
        ax.grid(True, alpha=0.3)
    fig.suptitle("coil currents and temperatures")
    path = Path(out) / "coils.png"
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------
# text


def _length(x: float) -> str:
    """A length for people: micrometres, or millimetres from 1 mm on."""
    if not np.isfinite(x):
        return "n/a"
    return f"{x * 1e3:.2f} mm" if abs(x) >= 1e-3 else f"{x * 1e6:.2f} um"


def _ms(x: float) -> str:
    return f"{x * 1e3:.3f} ms"


def format_report(report: SessionReport) -> str:
    """The metrics table printed by ``microrobot report``."""
    m = report.metrics
    limit = f" (limit {m.u_max_Tpm:.5g})" if m.u_max_Tpm is not None else ""
    clock = (
        "the publishers' send times"
        if m.latency_clock == "source"
        else "the recorder's receive times: includes its lag"
    )
    lines = [
        f"session {report.path}: {m.steps} steps, {m.duration_s:.3f} s of simulated time",
        f"  after {m.settle_time_s:g} s:",
        f"    RMS 3D tracking error         {_length(m.rms_error_m)}  "
        f"(x {_length(m.rms_error_axis_m[0])}, y {_length(m.rms_error_axis_m[1])}, "
        f"z {_length(m.rms_error_axis_m[2])})",
        f"    max 3D tracking error         {_length(m.max_error_m)}",
        f"    RMS 3D velocity error         {m.rms_velocity_error_mps * 1e3:.4f} mm/s",
        f"    RMS estimation error          {_length(m.rms_estimation_error_m)} (position), "
        f"{m.rms_velocity_estimation_error_mps * 1e3:.4f} mm/s (velocity)",
        f"  whole run: peak |u| {m.peak_gradient_Tpm:.5g} T/m{limit}, saturated "
        f"{m.saturated_fraction * 100:.3f} % of steps ({m.saturated_steps} of {m.paired_steps})",
        f"  latency measured_position -> applied_gradient ({clock}, {m.latency_samples} "
        f"steps): p50 {_ms(m.latency_p50_s)}, p99 {_ms(m.latency_p99_s)}, "
        f"max {_ms(m.latency_max_s)}",
    ]
    lag_p50, lag_p99, lag_max = m.recorder_lag_p50_s, m.recorder_lag_p99_s, m.recorder_lag_max_s
    if lag_p50 is not None and lag_p99 is not None and lag_max is not None:
        lines.append(
            f"  recorder lag (its receive minus the publishers' send times, not the loop's): "
            f"p50 {_ms(lag_p50)}, p99 {_ms(lag_p99)}, max {_ms(lag_max)}"
        )
    if m.coils is not None:
        c = m.coils
        lines.append(
            f"  coils ({len(c['coils'])}): energy {c['energy_J']:.4g} J, peak current "
            f"{c['peak_current_A']:.3g} A, peak temperature {c['peak_temperature_C']:.2f} C, "
            f"derated {c['time_derated_s']:.3f} s"
        )
    if m.wall is not None:
        w = m.wall
        lines.append(
            f"  vessel wall: min clearance {_length(w['min_clearance_m'])}, "
            f"{w['wall_contacts']} contacts, {w['contact_time_s']:.3f} s in contact "
            f"({w['contact_fraction'] * 100:.2f} % of the run)"
        )
    if report.diagnostics:
        lines.append("  diagnostics (worst level over the run; last message):")
        width = max(len(d.name) for d in report.diagnostics)
        for d in report.diagnostics:
            lines.append(
                f"    {d.name:<{width}}  {_LEVELS.get(d.worst_level, str(d.worst_level)):<5}  "
                f"{d.warnings} warn, {d.errors} error; {d.last_message!r}"
            )
    else:
        lines.append("  diagnostics: none recorded")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# figures

AXIS_NAMES = ("x", "y", "z")

#: File names of :func:`write_figures`, in the order of the paper's Figs. 8-14.
FIGURES = (
    "tracking_3d.png",
    "tracking_2d.png",
    "position_error.png",
    "velocity_error.png",
    "estimation_error_position.png",
    "estimation_error_velocity.png",
    "gradients.png",
)


def _axes_per_axis(fig, title: str, ylabel: str):
    axes = fig.subplots(3, 1, sharex=True)
    fig.suptitle(title)
    for ax, name in zip(axes, AXIS_NAMES, strict=True):
        ax.set_ylabel(f"{name}: {ylabel}")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    return axes


def _lumen_discs(phantom, step: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step`` [m] along every centerline, with the lumen radius there."""
    centers, radii = [], []
    for name in phantom.branches:
        branch = phantom.branch(name)
        for (a, b), (ra, rb) in zip(
            zip(branch.points[:-1], branch.points[1:], strict=True),
            zip(branch.radii[:-1], branch.radii[1:], strict=True),
            strict=True,
        ):
            n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
            w = np.linspace(0.0, 1.0, n)[:, None]
            centers.append(a + w * (b - a))
            radii.append(ra + w[:, 0] * (rb - ra))
    return np.concatenate(centers), np.concatenate(radii)


def write_figures(
    report: SessionReport, out: str | Path, *, dpi: int = 120, phantom=None
) -> list[Path]:
    """Write the PNG figures (matplotlib, Agg) into ``out``; return their paths.

    3D tracking, xy and xz tracking, position and velocity tracking errors per axis, position
    and velocity estimation errors per axis, and the gradients (command and applied, with the
    limit when known). With a ``phantom`` (:class:`microrobot_control.world.vessel.Phantom`) the
    tracking figures show the vessel: centerlines in 3D, the projected lumen in 2D.
    """
    from matplotlib.figure import Figure

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    mm, um = 1e3, 1e6
    written: list[Path] = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=dpi)
        written.append(path)

    r = report
    discs = _lumen_discs(phantom) if phantom is not None else None
    fig = Figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    if phantom is not None:
        for k, name in enumerate(phantom.branches):
            branch = phantom.branch(name)
            ax.plot(
                *(branch.points * mm).T,
                color="0.6",
                lw=1.0 + 4e3 * float(branch.radii.mean()),
                alpha=0.5,
                label="vessel (centerlines)" if k == 0 else None,
            )
    ax.plot(*(r.p_d * mm).T, label="reference", lw=1.2)
    ax.plot(*(r.position * mm).T, label="microrobot", lw=0.8, ls="--")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.set_title("3D trajectory tracking")
    ax.legend()
    save(fig, FIGURES[0])

    fig = Figure(figsize=(10, 4.5))
    for k, (i, j) in enumerate(((0, 1), (0, 2))):
        ax = fig.add_subplot(1, 2, k + 1)
        if discs is not None:
            from matplotlib.collections import PatchCollection
            from matplotlib.patches import Circle

            centers, radii = discs
            lumen = [
                Circle((c[i] * mm, c[j] * mm), rad * mm)
                for c, rad in zip(centers, radii, strict=True)
            ]
            ax.add_collection(
                PatchCollection(
                    lumen, facecolor="0.85", edgecolor="none", label="vessel lumen (projected)"
                )
            )
            ax.autoscale_view()
            ax.set_aspect("equal", adjustable="datalim")
        ax.plot(r.p_d[:, i] * mm, r.p_d[:, j] * mm, label="reference", lw=1.2)
        ax.plot(r.position[:, i] * mm, r.position[:, j] * mm, label="microrobot", lw=0.8, ls="--")
        ax.set_xlabel(f"{AXIS_NAMES[i]} [mm]")
        ax.set_ylabel(f"{AXIS_NAMES[j]} [mm]")
        ax.set_title(f"{AXIS_NAMES[i]}{AXIS_NAMES[j]} plane")
        ax.grid(True, alpha=0.3)
        ax.legend()
    save(fig, FIGURES[1])

    series = (
        (FIGURES[2], "position tracking error", "e [um]", r.t, (r.position - r.p_d) * um),
        (FIGURES[3], "velocity tracking error", "e' [mm/s]", r.t, (r.velocity - r.v_d) * mm),
        (FIGURES[4], "position estimation error", "p^ - p [um]", r.t_est, r.estimation_error * um),
        (
            FIGURES[5],
            "velocity estimation error",
            "v^ - v [mm/s]",
            r.t_est,
            r.velocity_estimation_error * mm,
        ),
    )
    for name, title, ylabel, t, values in series:
        fig = Figure(figsize=(8, 6.5))
        for i, ax in enumerate(_axes_per_axis(fig, title, ylabel)):
            ax.plot(t, values[:, i], lw=0.6)
            if r.metrics.settle_time_s > 0:
                ax.axvline(r.metrics.settle_time_s, color="grey", lw=0.6, ls=":")
        save(fig, name)

    fig = Figure(figsize=(8, 6.5))
    for i, ax in enumerate(_axes_per_axis(fig, "magnetic field gradient", "u [T/m]")):
        ax.plot(r.t_grad, r.command[:, i], lw=0.8, label="command")
        ax.plot(r.t_grad, r.applied[:, i], lw=0.8, ls="--", label="applied")
        if r.metrics.u_max_Tpm is not None:
            for sign in (1.0, -1.0):
                ax.axhline(sign * r.metrics.u_max_Tpm, color="red", lw=0.6, ls=":")
        if i == 0:
            ax.legend(loc="upper right")
    save(fig, FIGURES[6])
    return written
