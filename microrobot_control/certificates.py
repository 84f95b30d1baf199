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

from .config import AXES
from .gains import AxisGains, Gains
from .model import error_model, plant_model

#: A non-strict LMI (51, 52) passes down to this equilibrated eigenvalue (rounding of the file).
NONSTRICT_TOL = 1.0e-9


@dataclass(frozen=True)
class Check:
    """One verified condition.

    ``value`` is the quantity that must be negative (largest eigenvalue, largest real part of
    a pole, spectral radius minus one); ``margin`` is its equilibrated, dimensionless form.
    """

    axis: str
    group: str  # "observer", "controller" or "loop"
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


def sampled_loop_matrix(ax: AxisGains, a: float, dt: float, *, delay: int = 0) -> np.ndarray:
    """Linear map of one axis of the implemented discrete loop (reference and w at zero).

    State ``[p, v, p_hat(k-1), v_hat(k-1), integral, u_bar(k-1), ..., u_bar(k-1-delay)]``: the
    plant held over each period, the sampled observer fed the current measurement and told the
    gradient that acted, the integral of the measured error, ``u_bar = -K [p_hat, v_hat,
    integral]``. With ``delay`` d > 0 the gradient computed at step k acts from step k + d
    (measurement-to-actuation latency of d periods).
    """
    from .observer import observer_matrices

    A, B, C = plant_model(a)
    Ad, Bd = _zoh(A, B, dt)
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
    U = -Kp @ Xh
    U[0, 4] -= Ki
    if delay == 0:
        M[0:2] = np.hstack([Ad, np.zeros((2, n - 2))]) + Bd @ U
    else:
        M[0:2, 0:2] = Ad
        M[0:2, 4 + delay : 5 + delay] = Bd  # computed d - 1 steps ago, acts now
    M[2:4] = Xh
    M[4, 4] = 1.0
    M[4, 0] = dt
    M[5:6] = U
    for j in range(1, 1 + delay):
        M[5 + j, 4 + j] = 1.0
    return M


def delay_margin(ax: AxisGains, a: float, dt: float, *, longest: int = 100) -> int:
    """Largest measurement-to-actuation delay, in whole periods, the sampled loop survives."""
    for d in range(longest + 1):
        if np.abs(np.linalg.eigvals(sampled_loop_matrix(ax, a, dt, delay=d))).max() >= 1.0:
            return d - 1
    return longest


def _zoh(A, B, dt):
    from .model import zoh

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


def verify_gains(gains: Gains) -> list[Check]:
    """Every check of every axis of ``gains``."""
    checks: list[Check] = []
    for name, ax in zip(AXES, gains.axes, strict=True):
        checks += observer_checks(name, ax, gains.a, gains.sample_period)
        checks += controller_checks(name, ax, gains.a)
        checks.append(loop_check(name, ax, gains.a, gains.sample_period))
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
