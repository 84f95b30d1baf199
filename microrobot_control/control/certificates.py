"""Numpy re-check of every certificate in a gains file (no cvxpy).

Each LMI is rebuilt in SI from the stored matrices and tested by its eigenvalues. SI entries
span many decades, so definiteness is decided on the diagonally equilibrated matrix
``D M D`` (``D = diag(|M_ii|^-1/2)``), a congruence that keeps the signs of the eigenvalues
(Sylvester's law of inertia); the table shows both the SI eigenvalue and the equilibrated one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from ..config import AXES
from ..model import error_model, plant_model
from .gains import AxisGains, Gains

#: A non-strict LMI (51, 52) passes down to this equilibrated eigenvalue (rounding of the file).
NONSTRICT_TOL = 1.0e-9


@dataclass(frozen=True)
class Check:
    """One verified condition.

    ``value`` is the quantity that must be negative (largest eigenvalue, largest real part of
    a pole, spectral radius minus one); ``margin`` is its equilibrated, dimensionless form.
    """

    axis: str
    group: str  # "observer", "controller", "loop" (with the certified delay) or "gaps"
    name: str
    value: float
    margin: float
    ok: bool
    note: str = ""


def _equilibrated_max_eig(M: np.ndarray) -> tuple[float, float]:
    M = (M + M.T) / 2.0
    d = np.sqrt(np.abs(np.diag(M)))
    d[d == 0.0] = 1.0
    D = np.diag(1.0 / d)
    return float(np.linalg.eigvalsh(M).max()), float(np.linalg.eigvalsh(D @ M @ D).max())


def _neg_def(axis, group, name, M, note="") -> Check:
    raw, eq = _equilibrated_max_eig(M)
    return Check(axis, group, name, raw, eq, eq < 0.0, note)


def _pos_semidef(axis, group, name, M, note="") -> Check:
    raw, eq = _equilibrated_max_eig(-M)
    return Check(axis, group, name, raw, eq, eq <= NONSTRICT_TOL, note)


def _symmetric(axis: str, group: str, name: str, M: np.ndarray) -> Check:
    """A Lyapunov matrix must be symmetric (up to the rounding of the file)."""
    asym = float(np.abs(M - M.T).max())
    scale = float(np.abs(M).max()) or 1.0
    return Check(axis, group, f"{name} symmetric", asym, asym / scale, asym <= 1e-9 * scale)


def observer_checks(axis: str, ax: AxisGains, a: float, dt: float) -> list[Check]:
    """Theorem 1 for one axis: ``Po > 0``, LMI 25 at ``mu``, pole locations, discrete decay.

    ``ax`` is anything with ``L``, ``Po`` and ``mu`` (an AxisGains or an ObserverAxis).
    """
    A, _, C = plant_model(a)
    L = ax.L.reshape(2, 1)
    Po = (ax.Po + ax.Po.T) / 2.0
    Mo = Po @ L
    lmi25 = A.T @ Po + Po @ A - C.T @ Mo.T - Mo @ C + ax.mu * Po
    poles = np.linalg.eigvals(A - L @ C)
    rho = float(np.abs(np.linalg.eigvals(expm((A - L @ C) * dt))).max())
    slowest = float(poles.real.max())
    return [
        _symmetric(axis, "observer", "Po", ax.Po),
        _neg_def(axis, "observer", "Po > 0", -Po),
        _neg_def(axis, "observer", "LMI 25 (decay mu)", lmi25, f"mu = {ax.mu:g} 1/s"),
        Check(
            axis,
            "observer",
            "poles left of -mu/2",
            slowest + ax.mu / 2.0,
            (slowest + ax.mu / 2.0) / max(ax.mu / 2.0, 1e-300),
            slowest + ax.mu / 2.0 < 0.0,
            f"slowest pole {slowest:.4g} 1/s",
        ),
        Check(
            axis,
            "observer",
            "discrete observer decays",
            rho - 1.0,
            rho - 1.0,
            rho < 1.0,
            f"spectral radius {rho:.6f} at dt = {dt:g} s",
        ),
    ]


def controller_checks(axis: str, ax: AxisGains, a: float, lambda_scale: float = 1.0) -> list[Check]:
    """Theorem 2 and LMIs 51-52 for one axis, plus the closed-loop poles and decay rate.

    ``ax`` is anything with ``K``, ``Xc``, ``Cz``, ``lambda_``, ``alpha``, ``X0`` and
    ``u_bar_max`` (an AxisGains or a ControllerAxis).
    """
    A, B, E = error_model(a)
    K = ax.K.reshape(1, 3)
    Xc = (ax.Xc + ax.Xc.T) / 2.0
    Mc = K @ Xc
    Cz = ax.Cz
    nz = Cz.shape[0]
    AX = A @ Xc - B @ Mc
    lam = ax.lambda_ * lambda_scale
    lmi38 = np.block(
        [
            [AX + AX.T, E, Xc @ Cz.T],
            [E.T, -(lam**2) * np.eye(1), np.zeros((1, nz))],
            [Cz @ Xc, np.zeros((nz, 1)), -np.eye(nz)],
        ]
    )
    checks = [
        _symmetric(axis, "controller", "Xc", ax.Xc),
        _neg_def(axis, "controller", "Xc > 0", -Xc),
        _neg_def(axis, "controller", "LMI 38 (H-inf lambda)", lmi38, f"lambda = {lam:g}"),
    ]
    if ax.alpha > 0.0:
        checks.append(
            _neg_def(
                axis,
                "controller",
                "decay rate alpha",
                AX + AX.T + 2.0 * ax.alpha * Xc,
                f"alpha = {ax.alpha:g} 1/s",
            )
        )
    if ax.X0 is not None:
        x0 = ax.X0.reshape(3, 1)
        checks.append(
            _pos_semidef(
                axis,
                "controller",
                "LMI 51 (X~(0) in ellipsoid)",
                np.block([[np.eye(1), x0.T], [x0, Xc]]),
            )
        )
    if ax.u_bar_max is not None:
        checks.append(
            _pos_semidef(
                axis,
                "controller",
                "LMI 52 (|u_bar| bound)",
                np.block([[Xc, Mc.T], [Mc, np.eye(1) * ax.u_bar_max**2]]),
                f"u_bar_max = {ax.u_bar_max:.4g} m/s^2",
            )
        )
    poles = np.linalg.eigvals(A - B @ K)
    slowest = float(poles.real.max())
    checks.append(
        Check(
            axis,
            "controller",
            "closed-loop poles stable",
            slowest,
            slowest / max(abs(poles).max(), 1e-300),
            slowest < 0.0,
            f"slowest pole {slowest:.4g} 1/s",
        )
    )
    return checks


def sampled_loop_matrix(
    ax: AxisGains,
    a: float,
    dt: float,
    *,
    delay: int = 0,
    predict: bool = False,
    a_true: float | None = None,
    b_ratio: float = 1.0,
) -> np.ndarray:
    """Linear map of one axis of the implemented discrete loop (reference and w at zero).

    State ``[p, v, p_hat(k-1), v_hat(k-1), integral, u_bar(k-1), ..., u_bar(k-1-delay)]``: the
    plant held over each period, the sampled observer fed the current measurement and told the
    gradient that acted, the integral of the measured error, ``u_bar = -K [p_hat, v_hat,
    integral]``. With ``delay`` d > 0 the gradient computed at step k acts from step k + d
    (measurement-to-actuation latency of d periods). With ``predict`` the controller feeds back
    the estimate predicted over those d periods through the gradients already on their way (as
    the nodes and the simulation do). ``a_true`` and ``b_ratio`` make the plant differ from the
    model the observer and the prediction use (drag ``a_true``, gain ``b_ratio`` times the
    model's).
    """
    from .observer import observer_matrices

    A, B, C = plant_model(a)
    Ad, Bd = _zoh(A, B, dt)
    At, Bt = _zoh(*plant_model(a if a_true is None else a_true)[:2], dt)
    Bt = Bt * b_ratio
    Phi, Gu, Gy = observer_matrices(a, ax.L, dt)
    Kp = ax.K[:2].reshape(1, 2)
    Ki = float(ax.K[2])
    n = 6 + delay
    acting_prev = 5 + delay  # the gradient that acted over the last period
    M = np.zeros((n, n))
    # x_hat(k) = Phi x_hat(k-1) + Gu u_acting(k-1) + Gy C x(k)
    Xh = np.zeros((2, n))
    Xh[:, 0:2] = Gy @ C
    Xh[:, 2:4] = Phi
    Xh[:, acting_prev : acting_prev + 1] += Gu
    Xp = Xh
    if predict and delay > 0:
        # x_p = Ad^d x_hat(k) + sum_j Ad^(d-1-j) Bd u_bar(k+j-d): the commands on their way
        Xp = np.linalg.matrix_power(Ad, delay) @ Xh
        for j in range(delay):
            col = 4 + delay - j  # u_bar(k + j - d)
            Xp[:, col : col + 1] += np.linalg.matrix_power(Ad, delay - 1 - j) @ Bd
    U = -Kp @ Xp
    U[0, 4] -= Ki
    if delay == 0:
        M[0:2] = np.hstack([At, np.zeros((2, n - 2))]) + Bt @ U
    else:
        M[0:2, 0:2] = At
        M[0:2, 4 + delay : 5 + delay] = Bt  # computed d steps ago, acts now
    M[2:4] = Xh
    M[4, 4] = 1.0
    M[4, 0] = dt
    M[5:6] = U
    for j in range(1, 1 + delay):
        M[5 + j, 4 + j] = 1.0
    return M


#: Model mismatch the certified delay holds for: drag and gradient gain each within this
#: relative spread of the model's (the Monte Carlo campaign's default mismatch).
DELAY_MISMATCH = 0.2


def delay_margin(
    ax: AxisGains,
    a: float,
    dt: float,
    *,
    longest: int = 100,
    predict: bool = False,
    mismatch: float = 0.0,
) -> int:
    """Largest measurement-to-actuation delay, in whole periods, the sampled loop survives
    (with ``predict``: the controller that predicts over it; with ``mismatch`` m: the plants
    with drag and gain at the corners of ``[1 - m, 1 + m]`` times the model's, and the model
    itself, each stable: a check at five points of the box, not a proof over all of it).
    Constant whole-period delays only: a fraction of a period, or a delay that varies, is not
    covered (the simulation measures those)."""
    corners = [(a, 1.0)]
    if mismatch > 0.0:
        spread = (1.0 - mismatch, 1.0 + mismatch)
        corners += [(a * fa, fb) for fa in spread for fb in spread]
    for d in range(longest + 1):
        for a_true, b_ratio in corners:
            M = sampled_loop_matrix(
                ax, a, dt, delay=d, predict=predict, a_true=a_true, b_ratio=b_ratio
            )
            if np.abs(np.linalg.eigvals(M)).max() >= 1.0:
                return d - 1
    return longest


def delay_check(axis: str, ax: AxisGains, gains: Gains) -> Check:
    """The latency the file says it is certified for is within this axis's delay margin (with
    prediction, robust to :data:`DELAY_MISMATCH`, as :func:`certified_delay`)."""
    periods = delay_margin(ax, gains.a, gains.sample_period, predict=True, mismatch=DELAY_MISMATCH)
    margin = max(periods, 0) * gains.sample_period
    claimed = float(gains.certified_delay)
    slack = 1e-12
    return Check(
        axis,
        "loop",
        "certified delay within the margin",
        claimed - margin,
        (claimed - margin) / gains.sample_period,
        claimed <= margin + slack,
        f"file: {claimed * 1e3:g} ms; the predicting loop is stable up to {margin * 1e3:g} ms "
        f"for drag and gain within +/-{DELAY_MISMATCH * 100:g} %"
        + (" (no delay recorded: commands are refused at any latency)" if not claimed else ""),
    )


def certified_delay(gains: Gains) -> float:
    """The latency [s] the implemented sampled loop of ``gains`` is certified stable with: the
    smallest :func:`delay_margin` of the three axes, for the controller that predicts its
    estimate over the latency, robust to :data:`DELAY_MISMATCH` of drag and gain, in seconds
    (0 if an axis has none)."""
    periods = min(
        delay_margin(ax, gains.a, gains.sample_period, predict=True, mismatch=DELAY_MISMATCH)
        for ax in gains.axes
    )
    return max(periods, 0) * gains.sample_period


def _zoh(A, B, dt):
    from ..model import zoh

    return zoh(A, B, dt)


def loop_check(axis: str, ax: AxisGains, a: float, dt: float) -> Check:
    rho = float(np.abs(np.linalg.eigvals(sampled_loop_matrix(ax, a, dt))).max())
    return Check(
        axis,
        "loop",
        "sampled loop stable",
        rho - 1.0,
        rho - 1.0,
        rho < 1.0,
        f"spectral radius {rho:.6f} at dt = {dt:g} s",
    )


#: Gaps between measurements are checked on a grid of this fraction of the sample period.
GAP_GRID = 0.1


def gap_maps(ax: AxisGains, a: float, dt: float, max_gap: float) -> tuple[np.ndarray, list]:
    """The estimate-error maps of one axis of the observer on stamps (``TimedObserver``).

    For every gap ``h`` from ``dt`` to ``max_gap`` on a grid of ``GAP_GRID * dt``: the exact
    prediction then the gap's correction, ``(I - Ld(h) C) Ad(h)``; and for any longer gap the
    restart (position from the measurement, velocity predicted), ``diag(0, 1) Ad(max_gap)``,
    the worst of them since the velocity error decays as ``exp(-a h)``. Returns the gaps [s]
    and the maps (the restart last).
    """
    from ..kernels import gap_gain
    from .observer import observer_poles

    _, _, C = plant_model(a)
    poles = observer_poles(a, np.tile(np.asarray(ax.L, dtype=float).reshape(1, 2), (3, 1)))

    def Ad(h: float) -> np.ndarray:  # exp(A h) of [[0, 1], [0, -a]], in closed form
        g = -np.expm1(-a * h) / a
        return np.array([[1.0, g], [0.0, 1.0 - a * g]])

    step = GAP_GRID * dt
    gaps = dt + step * np.arange(int(round((max_gap - dt) / step)) + 1)
    gain = np.zeros((3, 2))
    maps = []
    for h in gaps:
        gap_gain(a, poles, float(h), gain)
        maps.append((np.eye(2) - gain[0].reshape(2, 1) @ C) @ Ad(float(h)))
    maps.append(np.diag([0.0, 1.0]) @ Ad(max_gap))
    return gaps, maps


def gap_certificate(maps: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """A common quadratic Lyapunov function of every gap map, and its worst contraction.

    ``P = diag(1, r)`` (position in m, velocity in m/s), ``r`` the value on a log grid from
    1e-10 to 1 s^2 that minimises ``max_h lambda_max(P^-1 M_h^T P M_h)``: if that is below one,
    ``e^T P e`` shrinks at every correction whatever the sequence of gaps, so the estimate
    error of the observer on stamps converges for any pattern of lost frames. ``maps`` as
    :func:`gap_maps` returns them.
    """
    stacked = np.stack(maps)
    best = (np.inf, 1.0)
    for r in np.logspace(-10, 0, 201):
        d = np.array([1.0, r])
        scaled = stacked * np.sqrt(d)[None, :, None] / np.sqrt(d)[None, None, :]
        # P^-1/2 M^T P M P^-1/2 = N^T N with N = P^1/2 M P^-1/2
        worst = float(np.linalg.eigvalsh(np.einsum("nki,nkj->nij", scaled, scaled)).max())
        best = min(best, (worst, float(r)))
    return np.diag([1.0, best[1]]), best[0]


def gap_check(axis: str, ax: AxisGains, a: float, dt: float, max_gap: float) -> Check:
    """Check the common Lyapunov function of :func:`gap_certificate` by its eigenvalues."""
    _, maps = gap_maps(ax, a, dt, max_gap)
    P, _ = gap_certificate(maps)
    margins = [_equilibrated_max_eig(M.T @ P @ M - P) for M in maps]
    raw = max(m[0] for m in margins)
    eq = max(m[1] for m in margins)
    frames = int(round(max_gap / dt))
    return Check(
        axis,
        "gaps",
        "observer on stamps, any gap",
        raw,
        eq,
        eq < 0.0,
        f"M' P M < P for gaps of 1 to {frames} periods (grid {GAP_GRID:g} period), restart "
        f"beyond; P = diag(1, {P[1, 1]:.3g} s^2)",
    )


def verify_gains(gains: Gains, *, max_gap: float | None = None) -> list[Check]:
    """Every check of every axis of ``gains`` (``max_gap`` [s]: the observer's restart gap,
    default :data:`microrobot_control.world.timing.DEFAULT_MAX_GAP`)."""
    from ..world.timing import DEFAULT_MAX_GAP

    gap = DEFAULT_MAX_GAP if max_gap is None else float(max_gap)
    checks: list[Check] = []
    for name, ax in zip(AXES, gains.axes, strict=True):
        checks += observer_checks(name, ax, gains.a, gains.sample_period)
        checks += controller_checks(name, ax, gains.a)
        checks.append(loop_check(name, ax, gains.a, gains.sample_period))
        checks.append(delay_check(name, ax, gains))
        checks.append(
            gap_check(name, ax, gains.a, gains.sample_period, max(gap, gains.sample_period))
        )
    return checks


def summarize(checks: list[Check]) -> dict[str, bool]:
    """Whether each certificate group (observer, controller, loop) holds on every axis."""
    groups: dict[str, bool] = {}
    for c in checks:
        groups[c.group] = groups.get(c.group, True) and c.ok
    return groups


def format_table(checks: list[Check]) -> str:
    """A fixed-width table of ``checks``."""
    rows = [("axis", "check", "SI value", "margin", "result", "note")]
    for c in checks:
        rows.append(
            (c.axis, c.name, f"{c.value:.4g}", f"{c.margin:.3g}", "ok" if c.ok else "FAIL", c.note)
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]) - 1)]
    lines = []
    for r in rows:
        lines.append(
            "  ".join(v.ljust(w) for v, w in zip(r[:-1], widths, strict=True)) + "  " + r[-1]
        )
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)
