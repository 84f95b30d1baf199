"""Offline LMI synthesis of the observer (Theorem 1) and the controller (Theorem 2, LMIs 51-52).

The LMIs are solved per axis with cvxpy and Clarabel in rescaled units: positions in mm, time in
units of 10 ms, so that the entries are of order one (in SI they span twelve decades). Results
are mapped back to SI. Only an ``optimal`` solver status is accepted; ``optimal_inaccurate`` is
an error. The caller must still verify the SI result with
:mod:`microrobot_control.control.certificates`.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

from ..errors import SynthesisError
from ..model import error_model, plant_model

__all__ = [
    "ControllerDesign",
    "ObserverDesign",
    "Scaling",
    "design_controller",
    "design_observer",
]


@dataclass(frozen=True)
class Scaling:
    """Units the LMIs are solved in: position ``p_s`` [m] and time ``t_s`` [s]."""

    p_s: float = 1.0e-3
    t_s: float = 1.0e-2

    @property
    def v_s(self) -> float:
        return self.p_s / self.t_s

    @property
    def i_s(self) -> float:
        return self.p_s * self.t_s

    @property
    def acc_s(self) -> float:
        return self.v_s / self.t_s

    def observer_state(self) -> np.ndarray:
        """``S`` with scaled state ``S @ [p, v]``."""
        return np.diag([1.0 / self.p_s, 1.0 / self.v_s])

    def controller_state(self) -> np.ndarray:
        """``S`` with scaled state ``S @ [e, e', integral of e]``."""
        return np.diag([1.0 / self.p_s, 1.0 / self.v_s, 1.0 / self.i_s])


SCALING = Scaling()

#: Strictness margin of every strict LMI, in the scaled units. A weak design (the paper's) has a
#: large Xc in which this margin drowns; :func:`design_controller` is then retried with larger
#: margins by the caller until the SI result verifies.
MARGIN = 1.0e-7


@dataclass(frozen=True)
class ObserverDesign:
    """Luenberger observer gain for one axis (SI)."""

    L: np.ndarray  # (2,) [1/s, 1/s^2]
    Po: np.ndarray  # (2, 2) Lyapunov matrix of the estimation error
    mu: float  # decay rate of V_o [1/s]
    solve_time: float  # [s]


@dataclass(frozen=True)
class ControllerDesign:
    """State-feedback gain with integral action for one axis (SI).

    ``u_bar = -K X~`` with ``X~ = [e, e', integral of e]``.
    """

    K: np.ndarray  # (3,) [1/s^2, 1/s, 1/s^3]
    Xc: np.ndarray  # (3, 3) inverse Lyapunov matrix
    lambda_: float  # attenuation, z per (m/s^2)
    Cz: np.ndarray  # (3, 3)
    X0: np.ndarray  # (3,) initial error of LMI 51
    u_bar_max: float  # [m/s^2]
    alpha: float  # [1/s]
    minimized: bool
    solve_time: float  # [s]


def _solve(problem: cp.Problem, what: str) -> float:
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            # cvxpy warns on inaccurate solutions; we refuse them below, with our own message.
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        raise SynthesisError(f"{what}: Clarabel failed ({exc})") from None
    elapsed = time.perf_counter() - start
    if problem.status != cp.OPTIMAL:
        raise SynthesisError(f"{what}: solver status {problem.status}")
    stats = problem.solver_stats
    if stats is not None and stats.solve_time is not None:
        return float(stats.solve_time)
    return elapsed


def _sym(M: cp.Expression) -> cp.Expression:
    return (M + M.T) / 2


def design_observer(
    a: float,
    mu: float,
    *,
    pole_limit: float | None = None,
    scaling: Scaling = SCALING,
    axis: str = "",
) -> ObserverDesign:
    """Theorem 1: observer gain ``L`` with decay rate ``mu`` (LMI 25).

    Solves ``A^T Po + Po A - C^T Mo^T - Mo C + mu Po < 0``, ``Po > 0``, ``L = Po^-1 Mo``, and
    with ``pole_limit`` also ``(A - L C)^T Po + Po (A - L C) + 2 pole_limit Po > 0`` (no pole
    faster than ``-pole_limit``). Among the solutions it takes the smallest ``|Mo|``, i.e. the
    gentlest observer with the required decay.

    Parameters
    ----------
    a : float
        Drag coefficient [1/s].
    mu : float
        Decay rate of ``V_o = e^T Po e`` [1/s]; the poles have real parts below ``-mu/2``.
    pole_limit : float, optional
        Largest allowed pole magnitude of the real part [1/s].

    Returns
    -------
    ObserverDesign
    """
    label = f"observer{(' ' + axis) if axis else ''}"
    if not np.isfinite(mu) or mu <= 0.0:
        raise SynthesisError(f"{label}: decay rate mu must be positive, got {mu!r}")
    if pole_limit is not None and pole_limit <= mu / 2.0:
        raise SynthesisError(
            f"{label}: LMI 25 with pole limit is infeasible: pole_limit {pole_limit:g} must "
            f"exceed mu/2 = {mu / 2.0:g}"
        )
    A, _, C = plant_model(a)
    S = scaling.observer_state()
    Si = np.linalg.inv(S)
    As = scaling.t_s * S @ A @ Si
    Cs = C @ Si / scaling.p_s
    mu_s = mu * scaling.t_s

    Po = cp.Variable((2, 2), symmetric=True, name="Po")
    Mo = cp.Variable((2, 1), name="Mo")
    lyap = As.T @ Po + Po @ As - Cs.T @ Mo.T - Mo @ Cs
    constraints = [
        Po >> np.eye(2),
        _sym(lyap + mu_s * Po) << -MARGIN * np.eye(2),
    ]
    if pole_limit is not None:
        constraints.append(_sym(lyap + 2.0 * pole_limit * scaling.t_s * Po) >> MARGIN * np.eye(2))
    problem = cp.Problem(cp.Minimize(cp.norm(Mo)), constraints)
    solve_time = _solve(problem, f"{label}: LMI 25 (Theorem 1, mu = {mu:g})")
    Po_s, Mo_s = Po.value, Mo.value
    # _solve returned, so the status is OPTIMAL and cvxpy has set both variables' values
    assert Po_s is not None and Mo_s is not None
    L_s = np.linalg.solve(Po_s, Mo_s)
    L = (Si @ L_s).ravel() / (scaling.t_s * scaling.p_s)
    Po_si = S @ Po_s @ S
    return ObserverDesign(L=L, Po=Po_si, mu=float(mu), solve_time=solve_time)


def _controller_problem(
    a: float,
    *,
    lambda_: float | None,
    Cz: np.ndarray,
    X0: np.ndarray,
    u_bar_max: float | None,
    alpha: float,
    pole_limit: float | None,
    scaling: Scaling,
    margin: float,
    gain: np.ndarray | None = None,
):
    A, B, E = error_model(a)
    S = scaling.controller_state()
    Si = np.linalg.inv(S)
    As = scaling.t_s * S @ A @ Si
    Bs = scaling.t_s * scaling.acc_s * S @ B
    Es = scaling.t_s * scaling.acc_s * S @ E
    # LMI 38 times t_s is a congruence of the SI one when the output row carries sqrt(t_s) and
    # lambda^2 the factor t_s acc_s^2: then Xc = S^-1 X S^-1 exactly, in SI.
    Czs = np.sqrt(scaling.t_s) * Cz @ Si
    nz = Czs.shape[0]
    lambda_scale = np.sqrt(scaling.t_s) * scaling.acc_s

    Xc = cp.Variable((3, 3), symmetric=True, name="Xc")
    if gain is None:
        Mc = cp.Variable((1, 3), name="Mc")
    else:  # analysis of a given K: Mc = K Xc is affine in Xc (scaled: K_s = K S^-1 / acc_s)
        Mc = (np.asarray(gain, dtype=float).reshape(1, 3) @ Si / scaling.acc_s) @ Xc
    gamma = cp.Variable(name="lambda_sq") if lambda_ is None else (lambda_ * lambda_scale) ** 2
    AX = As @ Xc - Bs @ Mc
    lmi38 = cp.bmat(
        [
            [AX + AX.T + 2.0 * alpha * scaling.t_s * Xc, Es, Xc @ Czs.T],
            [Es.T, -gamma * np.eye(1), np.zeros((1, nz))],
            [Czs @ Xc, np.zeros((nz, 1)), -np.eye(nz)],
        ]
    )
    constraints = {
        "Xc > 0": Xc >> margin * np.eye(3),
        "LMI 38": _sym(lmi38) << -margin * np.eye(4 + nz),
    }
    if pole_limit is not None:
        constraints["pole limit"] = _sym(AX + AX.T + 2.0 * pole_limit * scaling.t_s * Xc) >> (
            margin * np.eye(3)
        )
    x0 = (S @ X0)[:, None]
    peak = None
    if u_bar_max is not None:
        ub = u_bar_max / scaling.acc_s
        constraints["LMI 51"] = _sym(cp.bmat([[np.eye(1), x0.T], [x0, Xc]])) >> 0
        if lambda_ is None:
            constraints["LMI 52"] = _sym(cp.bmat([[Xc, Mc.T / ub], [Mc / ub, np.eye(1)]])) >> 0
        else:
            # At a fixed lambda, take the gentlest gain: the smallest peak of |u_bar| over the
            # invariant ellipsoid, itself within the bound of LMI 52.
            peak = cp.Variable(name="peak_sq")
            constraints["LMI 52"] = (
                _sym(cp.bmat([[Xc, Mc.T], [Mc, cp.reshape(peak, (1, 1), order="C")]])) >> 0
            )
            constraints["LMI 52 bound"] = peak <= ub**2
    if lambda_ is None:
        objective = cp.Minimize(gamma)
    elif peak is not None:
        objective = cp.Minimize(peak)
    else:
        objective = cp.Minimize(cp.trace(Xc))
    problem = cp.Problem(objective, list(constraints.values()))
    return problem, Xc, Mc, gamma, S, Si, lambda_scale


def design_controller(
    a: float,
    *,
    Cz: np.ndarray,
    X0: np.ndarray,
    u_bar_max: float,
    lambda_: float | None = None,
    alpha: float = 0.0,
    pole_limit: float | None = None,
    scaling: Scaling = SCALING,
    margin: float = MARGIN,
    axis: str = "",
) -> ControllerDesign:
    """Theorem 2 with the input bound: gain ``K`` of ``u_bar = -K X~``.

    Solves LMI 38 with the performance output ``z = Cz X~`` (``Cz = I`` is the paper's
    criterion), the decay rate ``alpha`` (closed-loop poles left of ``-alpha``), an optional pole
    limit, and LMIs 51-52 (``|u_bar| <= u_bar_max`` from ``X~(0) = X0``). With ``lambda_=None``
    the attenuation is minimised; otherwise it is imposed and the gentlest gain is taken.

    Parameters
    ----------
    a : float
        Drag coefficient [1/s].
    Cz : array_like, shape (nz, 3)
        Performance output.
    X0 : array_like, shape (3,)
        Initial augmented error (m, m/s, m s).
    u_bar_max : float
        Bound on the auxiliary control [m/s^2].
    lambda_ : float, optional
        Attenuation level, z per (m/s^2); None to minimise it.
    alpha : float
        Decay rate [1/s].
    pole_limit : float, optional
        Largest pole magnitude [1/s].
    margin : float
        Strictness margin of the strict LMIs, in scaled units.

    Returns
    -------
    ControllerDesign

    Raises
    ------
    SynthesisError
        Infeasible or inaccurate; the message says which LMI fails and, at a fixed lambda that
        is too small, the smallest feasible one.
    """
    label = f"controller{(' ' + axis) if axis else ''}"
    Cz = np.atleast_2d(np.asarray(Cz, dtype=float))
    X0 = np.asarray(X0, dtype=float).reshape(3)
    if Cz.shape[1] != 3:
        raise SynthesisError(f"{label}: Cz must have 3 columns, got shape {Cz.shape}")
    if not np.isfinite(u_bar_max) or u_bar_max <= 0.0:
        raise SynthesisError(f"{label}: u_bar_max must be positive, got {u_bar_max!r}")
    if pole_limit is not None and pole_limit <= alpha:
        raise SynthesisError(
            f"{label}: pole_limit {pole_limit:g} must exceed the decay rate alpha {alpha:g}"
        )
    kwargs: dict[str, Any] = dict(
        Cz=Cz, X0=X0, alpha=alpha, pole_limit=pole_limit, scaling=scaling, margin=margin
    )
    problem, Xc, Mc, gamma, S, Si, lambda_scale = _controller_problem(
        a, lambda_=lambda_, u_bar_max=u_bar_max, **kwargs
    )
    what = f"{label}: LMIs 38, 51-52" + (f" at lambda = {lambda_:g}" if lambda_ else "")
    try:
        solve_time = _solve(problem, what)
    except SynthesisError as exc:
        raise SynthesisError(_diagnose(a, lambda_, u_bar_max, kwargs, label, str(exc))) from None
    Xs = Xc.value
    Ks = np.linalg.solve(Xs.T, Mc.value.T).T  # Mc Xc^-1
    K = (scaling.acc_s * Ks @ S).ravel()
    Xc_si = Si @ Xs @ Si
    lam = float(np.sqrt(gamma.value) / lambda_scale) if lambda_ is None else float(lambda_)
    return ControllerDesign(
        K=K,
        Xc=Xc_si,
        lambda_=lam,
        Cz=Cz,
        X0=X0,
        u_bar_max=float(u_bar_max),
        alpha=float(alpha),
        minimized=lambda_ is None,
        solve_time=solve_time,
    )


def analyse_observer(a: float, L: np.ndarray, *, mu: float) -> np.ndarray:
    """Theorem 1's certificate for a *given* observer gain ``L`` (2,): ``Po`` with LMI 25,
    ``(A - L C)^T Po + Po (A - L C) + mu Po < 0``.

    It is the Lyapunov solution of ``(A - L C + mu/2 I)^T Po + Po (A - L C + mu/2 I) = -I``,
    positive definite exactly when every pole of ``A - L C`` lies left of ``-mu / 2``
    (SynthesisError otherwise, also on that line to within 1e-6 of the poles' size), scaled to
    a largest entry of 1.
    """
    from scipy.linalg import solve_continuous_lyapunov

    A, _, C = plant_model(a)
    closed = A - np.asarray(L, dtype=float).reshape(2, 1) @ C
    shifted = closed + 0.5 * mu * np.eye(2)
    # strictly, with a margin relative to the poles: on the edge the Lyapunov solution is not
    # a certificate but rounding
    if np.linalg.eigvals(shifted).real.max() >= -1e-6 * np.abs(np.linalg.eigvals(closed)).max():
        raise SynthesisError(f"observer: a pole of A - L C is not left of -mu/2 = {-mu / 2:g}")
    Po = solve_continuous_lyapunov(shifted.T, -np.eye(2))
    Po = (Po + Po.T) / 2.0
    return Po / np.abs(Po).max()


#: Relative margin of the input bound in :func:`analyse_controller`.
BOUND_MARGIN = 1.0e-6


def analyse_controller(
    a: float,
    K: np.ndarray,
    *,
    Cz: np.ndarray,
    X0: np.ndarray,
    u_bar_max: float,
    alpha: float,
    scaling: Scaling = SCALING,
    margin: float = MARGIN,
    axis: str = "",
) -> ControllerDesign:
    """Theorem 2's certificates for a *given* gain ``K`` (3,) of ``u_bar = -K X~``.

    The same LMIs as :func:`design_controller` (LMI 38 with the decay rate ``alpha``, LMIs
    51-52 from ``X0`` within ``u_bar_max``) with ``Mc = K Xc`` instead of a free ``Mc``: an
    analysis, not a synthesis. Finds the smallest attenuation ``lambda`` the gain is certified
    for and its ``Xc``, so that a gain made another way (an LQR, say) carries certificates
    ``microrobot verify`` and the nodes check like any other. Raises SynthesisError naming the
    LMI that no ``Xc`` satisfies (a decay rate the gain does not have, an input bound it can
    exceed from ``X0``). LMI 52 is solved for ``u_bar_max`` less :data:`BOUND_MARGIN`
    (relative), so that the bound recorded holds with room for rounding rather than on its edge.
    """
    label = f"controller{(' ' + axis) if axis else ''}"
    Cz = np.atleast_2d(np.asarray(Cz, dtype=float))
    X0 = np.asarray(X0, dtype=float).reshape(3)
    K = np.asarray(K, dtype=float).reshape(3)
    problem, Xc, _, gamma, S, Si, lambda_scale = _controller_problem(
        a,
        lambda_=None,
        Cz=Cz,
        X0=X0,
        u_bar_max=u_bar_max * (1.0 - BOUND_MARGIN),
        alpha=alpha,
        pole_limit=None,
        scaling=scaling,
        margin=margin,
        gain=K,
    )
    solve_time = _solve(problem, f"{label}: LMIs 38, 51-52 for the given gain")
    return ControllerDesign(
        K=K.copy(),
        Xc=Si @ Xc.value @ Si,
        lambda_=float(np.sqrt(gamma.value) / lambda_scale),
        Cz=Cz,
        X0=X0,
        u_bar_max=float(u_bar_max),
        alpha=float(alpha),
        minimized=True,
        solve_time=solve_time,
    )


def _feasible(problem: cp.Problem) -> bool:
    try:
        _solve(problem, "feasibility probe")
    except SynthesisError:
        return False
    return True


def _diagnose(a, lambda_, u_bar_max, kwargs, label, first_error) -> str:
    """Say which group of LMIs makes the controller problem infeasible."""
    if lambda_ is not None:
        problem, _, _, gamma, _, _, lambda_scale = _controller_problem(
            a, lambda_=None, u_bar_max=u_bar_max, **kwargs
        )
        if _feasible(problem):
            smallest = np.sqrt(gamma.value) / lambda_scale
            return (
                f"{label}: LMI 38 is infeasible at lambda = {lambda_:g} under the input bound "
                f"u_bar_max = {u_bar_max:g} m/s^2; the smallest feasible lambda is "
                f"{smallest:.6g} (use it or larger, or --minimize-lambda)"
            )
    problem, *_ = _controller_problem(a, lambda_=None, u_bar_max=None, **kwargs)
    if _feasible(problem):
        return (
            f"{label}: the input-bound LMIs 51-52 are infeasible: u_bar_max = {u_bar_max:g} m/s^2 "
            f"cannot be kept from X~(0) = {kwargs['X0'].tolist()} with decay rate alpha = "
            f"{kwargs['alpha']:g}; lower alpha or the design's initial error ({first_error})"
        )
    return (
        f"{label}: LMI 38 with decay rate alpha = {kwargs['alpha']:g} and pole limit "
        f"{kwargs['pole_limit']} is infeasible ({first_error})"
    )
