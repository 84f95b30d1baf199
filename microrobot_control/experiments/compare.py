"""One-axis comparison of the LMI designs against GPC, PID and LQG (paper Sec. 4.1).

The paper compares its observer-based LMI controller with a generalized predictive controller
(GPC) on a predefined 1D trajectory with white Gaussian measurement noise, both tuned to the
force limit ``|F_m| <= 1e-5 N``, and reports only that the LMI controller converges fast without
overshoot while the GPC is slow with a large overshoot. This module makes that comparison
reproducible, with numbers, and adds two classical baselines.

The experiment (our documented choices where the paper is silent)
------------------------------------------------------------------
* One axis: the x axis of the paper's robot (config/robot.yaml), ``p' = v``,
  ``v' = -a v + b u + w``, simulated exactly (zero-order hold of ``u`` and ``w`` over each
  period) at the scenario's sample rate (1 kHz).
* Reference (:func:`reference_1d`): at rest at 0 until 2 s, a minimum-jerk move of
  ``+2 mm`` over 2-5 s, a hold until 12 s, a minimum-jerk move back to 0 over 12-15 s, a hold
  until the end (20 s). Peak reference velocity 1.25 mm/s, so the feed-forward
  ``a p_d' + p_d''`` stays below 0.2 m/s^2, inside the force limit.
* The robot and every estimate start at rest at 0 (the reference's start).
* Disturbance, the paper's x axis (config/scenario_paper.yaml):
  ``w = g_x + 9 sin(0.5 t) + D`` [m/s^2] with ``g_x = 0`` and ``D`` uniform in ``[-1, 1]``,
  drawn afresh every sample.
* Vision: white Gaussian noise of 5 um standard deviation on every measurement.
* ``D`` and the noise come from two streams spawned from ``seed``; every controller sees the
  same realisation.
* Every controller saturates its gradient to ``|u| <= u_max = F_max / (V M)`` (0.0784 T/m).

The controllers
---------------
``lmi_paper_lambda``
    The paper's unweighted formulation (config/design_paper.yaml: ``Cz = I``, Table 3's
    observer decay rate, the input bound from Table 2) at the attenuation ``lambda = 1.0354``
    printed in Sec. 4.1. Run with the package's :class:`LuenbergerObserver` and
    :class:`TrackingController`.
``lmi_min_lambda``
    The default weighted design (config/design.yaml) at the smallest feasible attenuation
    (``minimize_lambda=True``), with the same two classes. Its weights and pole targets were
    chosen by the baselines' rule (lowest RMS here, seed 0, without saturation, over a small
    grid; see config/design.yaml).
``gpc``
    Textbook GPC (Clarke, Mohtadi, Tuffs 1987), :class:`GPC`: CARIMA model
    ``A(q^-1) y(t) = B(q^-1) u(t-1) + xi(t) / Delta`` from the zero-order-hold discretisation
    of ``b / (s (s + a))`` (``C = 1``), known future reference, receding horizon, settings in
    :data:`GPC_SETTINGS`.
``pid``
    PID on the measured position with a filtered derivative, conditional-integration
    anti-windup and the feed-forward ``a p_d' + p_d''`` (:class:`PID`, :data:`PID_SETTINGS`).
``lqg``
    Continuous-time LQR on the augmented error model ``[e, e', integral of e]`` (weights in
    :data:`LQR_SETTINGS`), run with the same observer as ``lmi_min_lambda`` and the same
    :class:`TrackingController` (only ``K`` differs).

Metrics (:func:`metrics_1d`)
----------------------------
With ``e = p - p_d`` the true tracking error:

* ``rms_error_m``: RMS of ``e`` over the whole run after the scenario's ``settle_time`` (1 s).
* For each move, its window runs from the move's start to the next move's start (or the end).
  The reference is *reached* at the first sample of the window with ``|e| <= 2 %`` of the
  move's amplitude (40 um); if never, the whole window counts.
* ``max_error_m``: largest ``|e|`` from the reaching to the end of the window, over the moves.
* ``overshoot_m``: largest excursion beyond the move's target, in the move's direction, from
  the reaching to the end of the window (0 if none), over the moves, of the position averaged
  over a centred 50 ms window (:data:`OVERSHOOT_AVERAGE`). The average removes the noise-driven
  jitter at the loop bandwidth (a few um, shown in full by ``max_error_m``); what remains is the
  transient and the slow residual of the disturbance.
* ``settling_time_s``: time from the end of the reference move (the reference is at its target
  from then on) until ``|e|`` stays within 2 % of the amplitude for the rest of the window;
  0 if it never leaves the band; the whole remaining window if it never settles. Largest over
  the moves.
* ``peak_force_N``: largest applied ``|u|`` times ``V M`` over the whole run.
* ``saturated_fraction``: fraction of the steps whose requested gradient exceeded ``u_max``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.linalg import solve_continuous_are

from ..config import Robot, Scenario, config_path, load_robot, load_scenario
from ..control.controller import TrackingController
from ..control.observer import LuenbergerObserver
from ..kernels import (
    GPC_DU1,
    GPC_STATE,
    GPC_U,
    GPC_Y0,
    GPC_Y2,
    PID_A,
    PID_B,
    PID_G,
    PID_INTEGRAL,
    PID_KD,
    PID_KI,
    PID_KP,
    PID_PARAMS,
    PID_STATE,
    PID_TF,
    PID_UMAX,
    gpc_step,
    pid_step,
)
from ..model import error_model, plant_model, zoh
from ..world.reference import minimum_jerk

#: Controllers in the order they are reported.
CONTROLLERS = ("lmi_paper_lambda", "lmi_min_lambda", "gpc", "pid", "lqg")

#: Metric names, in the JSON shape ``{"controllers": {name: {metric: float}}}``.
METRICS = (
    "rms_error_m",
    "max_error_m",
    "overshoot_m",
    "settling_time_s",
    "peak_force_N",
    "saturated_fraction",
)

#: The attenuation printed in the paper's Sec. 4.1 (z per (m/s^2), z = X~ in SI).
PAPER_LAMBDA = 1.0354

DURATION = 20.0  #: [s] length of the experiment
MOVE_AMPLITUDE = 2.0e-3  #: [m] size of each move
#: The moves of the reference: (start [s], end [s], from [m], to [m]).
MOVES = ((2.0, 5.0, 0.0, MOVE_AMPLITUDE), (12.0, 15.0, MOVE_AMPLITUDE, 0.0))
BAND = 0.02  #: reaching and settling band, as a fraction of the move's amplitude
OVERSHOOT_AVERAGE = 0.05  #: [s] centred moving average of the position for the overshoot

#: GPC settings (our choice). Horizons in samples of 1 ms; ``rho`` in (m / (T/m))^2, the weight
#: of ``sum du^2`` against ``sum (y - p_d)^2`` with y in m and u in T/m. The same rule as for
#: PID and LQR: the lowest RMS error on this trajectory (seed 0) among the settings of a small
#: grid (N2 in {50, 100, 200}, Nu in {1, 3, 10}, rho in 1e-5..1 by decades, N1 = 1) whose
#: requested gradient never exceeds u_max. N2 = 50 ms is 8 drag time constants.
GPC_SETTINGS: dict[str, float] = {"N1": 1, "N2": 50, "Nu": 10, "rho": 1.0e-3}

#: PID settings (our choice): the gains place the closed loop of e'' = -a e' + u_bar (without
#: the derivative filter) at a triple pole -p, i.e. Kp = 3 p^2, Ki = p^3, Kd = 3 p - a; the
#: derivative is filtered by a first-order low pass of time constant Tf [s]. Chosen as the lowest
#: RMS error on this trajectory (seed 0) without saturation over p in {60, 100, 150, 200, 300}
#: 1/s and Tf in {0.5, 1, 2, 5} ms (p = 300 saturates).
PID_SETTINGS: dict[str, float] = {"p": 150.0, "Tf": 5.0e-4}

#: LQR settings (our choice): Bryson's rule on X~ = [e, e', integral of e] and u_bar:
#: Q = diag(1 / e_max^2, 0, 1 / i_max^2), R = 1 / u_bar_max^2 (m, m s, m/s^2), u_bar_max the
#: default design's budget; e_max in {0.1, 0.2, 0.5} mm and i_max in {1, 4, 10} um s, the lowest
#: RMS error on this trajectory (seed 0) without saturation.
LQR_SETTINGS: dict[str, float] = {"e_max": 2.0e-4, "i_max": 4.0e-6, "u_bar_max": 19.37}


# ---------------------------------------------------------------------------------------------
# The experiment


def reference_1d(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The predefined 1D reference (see :data:`MOVES`).

    Parameters
    ----------
    t : array_like
        Times [s].

    Returns
    -------
    p_d, v_d, a_d : ndarray
        Desired position [m], velocity [m/s] and acceleration [m/s^2] at ``t``.
    """
    t = np.asarray(t, dtype=float)
    p = np.zeros_like(t)
    v = np.zeros_like(t)
    acc = np.zeros_like(t)
    for t0, t1, start, stop in MOVES:
        span, amp = t1 - t0, stop - start
        s, ds, dds = minimum_jerk((t - t0) / span)
        inside = (t > t0) & (t < t1)
        p += amp * s
        v += np.where(inside, amp * ds / span, 0.0)
        acc += np.where(inside, amp * dds / span**2, 0.0)
    return p, v, acc


def signals_1d(scenario: Scenario, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Disturbance and vision noise of the x axis for ``n`` steps.

    Parameters
    ----------
    scenario : Scenario
        Gives the disturbance's sinusoid, the bound of ``D``, the noise level and ``dt``.
    n : int
        Number of steps.
    seed : int
        Seed of the two streams (``D``, noise).

    Returns
    -------
    w : ndarray, shape (n,)
        ``g_x + A_x sin(omega_x t + phase_x) + D`` [m/s^2].
    noise : ndarray, shape (n,)
        Measurement noise [m].
    """
    rng_d, rng_n = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    t = np.arange(n) * scenario.dt
    d = rng_d.uniform(-1.0, 1.0, n) * scenario.uncertainty_bound[0]
    w = (
        scenario.gravity[0]
        + scenario.amplitude[0] * np.sin(scenario.omega[0] * t + scenario.phase[0])
        + d
    )
    return w, rng_n.standard_normal(n) * scenario.noise_std


@dataclass
class Run1D:
    """Arrays of one 1D run, each of shape (n,).

    Attributes
    ----------
    t : time [s]; p_d : reference [m]; position : true position [m];
    gradient : applied gradient [T/m]; saturated : requested gradient beyond ``u_max``.
    """

    t: np.ndarray
    p_d: np.ndarray
    position: np.ndarray
    gradient: np.ndarray
    saturated: np.ndarray

    @property
    def error(self) -> np.ndarray:
        """Tracking error ``p - p_d`` [m]."""
        return self.position - self.p_d


#: A controller step: (k, measured position [m]) -> (requested, applied) gradient [T/m].
Step = Callable[[int, float], tuple[float, float]]


def simulate_1d(
    step: Step, robot: Robot, scenario: Scenario, w: np.ndarray, noise: np.ndarray
) -> Run1D:
    """Closed loop on the x axis: measure, command, apply, advance the exact ZOH plant.

    Parameters
    ----------
    step : callable
        ``step(k, y)`` returns the requested and the applied gradient [T/m] of step ``k``.
    robot : Robot
    scenario : Scenario
        Gives ``dt``.
    w, noise : ndarray, shape (n,)
        Disturbance [m/s^2] and measurement noise [m] (:func:`signals_1d`).
    """
    n = len(w)
    dt = scenario.dt
    A, B, _ = plant_model(robot.a)
    Ad, Bd = zoh(A, B, dt)
    c00, c01, c11 = float(Ad[0, 0]), float(Ad[0, 1]), float(Ad[1, 1])
    d0, d1 = float(Bd[0, 0]), float(Bd[1, 0])
    b = robot.b
    t = np.arange(n) * dt
    pos = np.empty(n)
    grad = np.empty(n)
    sat = np.zeros(n, dtype=bool)
    p = v = 0.0
    for k in range(n):
        pos[k] = p
        requested, applied = step(k, p + float(noise[k]))
        if abs(applied) > robot.u_max:
            raise AssertionError(f"controller applied {applied!r} T/m beyond u_max")
        grad[k] = applied
        sat[k] = abs(requested) > robot.u_max
        acc = b * applied + float(w[k])
        p, v = c00 * p + c01 * v + d0 * acc, c11 * v + d1 * acc
    return Run1D(t=t, p_d=reference_1d(t)[0], position=pos, gradient=grad, saturated=sat)


# ---------------------------------------------------------------------------------------------
# Controllers


def lmi_loop(
    K: np.ndarray,
    L: np.ndarray,
    robot: Robot,
    scenario: Scenario,
    ref: tuple[np.ndarray, np.ndarray, np.ndarray],
    *,
    feed_gravity: bool = True,
) -> Step:
    """Observer plus state feedback, the package's own classes, driven on the x axis only.

    Parameters
    ----------
    K : array_like, shape (3, 3)
        Controller gains per axis (only x is used) on ``[e, e', integral of e]``.
    L : array_like, shape (3, 2)
        Continuous observer gains per axis [1/s, 1/s^2].
    robot, scenario : Robot, Scenario
    ref : tuple of ndarray
        ``p_d, v_d, a_d`` sampled at the steps [m, m/s, m/s^2].
    feed_gravity : bool
        Passed to :class:`TrackingController`.
    """
    dt = scenario.dt
    observer = LuenbergerObserver(robot.a, robot.b, L, dt, gravity=scenario.gravity)
    controller = TrackingController(
        robot.a,
        robot.b,
        K,
        robot.u_max,
        dt,
        gravity=scenario.gravity,
        feed_gravity=feed_gravity,
    )
    p_d, v_d, a_d = ref
    y3 = np.zeros(3)
    r3 = np.zeros((3, 3))
    u3 = np.zeros(3)

    def step(k: int, y: float) -> tuple[float, float]:
        y3[0] = y
        r3[:, 0] = p_d[k], v_d[k], a_d[k]
        p_hat, v_hat = observer.update(y3)
        u = controller.update(p_hat, v_hat, y3, r3[0], r3[1], r3[2])
        u3[0] = u[0]
        observer.apply(u3)
        requested = (controller.u_bar[0] + robot.a * v_d[k] + a_d[k] - controller.g_ff[0]) / robot.b
        return float(requested), float(u[0])

    return step


class GPC:
    """Textbook GPC (Clarke, Mohtadi, Tuffs 1987) for one axis, in gradient units.

    CARIMA model (``C = 1``, the noise integrated so that constant disturbances are rejected)::

        A(q^-1) y(t) = B(q^-1) u(t-1) + xi(t) / Delta,   Delta = 1 - q^-1

    with ``B / A`` the zero-order-hold discretisation of ``b / (s (s + a))`` (u in T/m,
    y in m). With ``A~ = Delta A`` the j-step prediction is
    ``y(t+j) = sum_i g_i du(t+j-i) + f_j``: ``g`` is the step response and ``f`` the free
    response (future ``du = 0``) of the incremental model from the past measurements and
    increments. The increments over the control horizon minimise
    ``sum_{j=N1..N2} (y(t+j) - r(t+j))^2 + rho sum_{j<Nu} du(t+j)^2``:
    ``du = (G^T G + rho I)^-1 G^T (r - f)``, of which the first is applied (receding horizon).
    The bound is enforced by clipping the applied input ``u(t-1) + du(t)`` to ``+/- u_max``,
    and the increment stored in the model's memory is the one actually applied, so the
    predictions stay consistent with the plant input (no windup).

    Parameters
    ----------
    a, b : float
        Drag [1/s] and gain [(m/s^2)/(T/m)].
    dt : float
        Sample period [s].
    u_max : float
        Gradient limit [T/m].
    N1, N2, Nu : int
        First and last predicted sample, control horizon.
    rho : float
        Move suppression weight [(m / (T/m))^2].
    """

    def __init__(
        self,
        a: float,
        b: float,
        dt: float,
        u_max: float,
        *,
        N1: int = 1,
        N2: int = 50,
        Nu: int = 10,
        rho: float = 1.0e-3,
    ) -> None:
        if not 1 <= N1 <= N2 or not 1 <= Nu <= N2 - N1 + 1 or rho < 0.0:
            raise ValueError(f"bad GPC settings N1={N1}, N2={N2}, Nu={Nu}, rho={rho}")
        A, B, C = plant_model(a)
        Ad, Bd = zoh(A, B * b, dt)
        tr = float(np.trace(Ad))
        # C (zI - Ad)^-1 Bd = (C Bd z + C (Ad - tr I) Bd) / (z^2 - tr z + det): exact for 2x2.
        self.B = np.array(
            [float((C @ Bd)[0, 0]), float((C @ (Ad - tr * np.eye(2)) @ Bd)[0, 0])]
        )  # B(q^-1) = B[0] + B[1] q^-1
        self.A = np.array([1.0, -tr, float(np.linalg.det(Ad))])  # A(q^-1) = 1 + A1 q^-1 + A2 q^-2
        self.A_tilde = np.convolve(self.A, [1.0, -1.0])  # Delta A, degree 3
        self.N1, self.N2, self.Nu, self.rho = int(N1), int(N2), int(Nu), float(rho)
        self.u_max = float(u_max)
        g = self.free_response(np.zeros(3), 1.0, past=False)  # step response g_1..g_N2
        self.g = g
        rows = np.arange(self.N1, self.N2 + 1)[:, None]
        cols = np.arange(self.Nu)[None, :]
        idx = rows - cols  # G[i, j] = g_{N1 + i - j}, zero for a non-positive index
        G = np.where(idx >= 1, g[np.clip(idx, 1, None) - 1], 0.0)
        self.G = G
        self.gain = np.linalg.solve(G.T @ G + self.rho * np.eye(self.Nu), G.T)[0]
        # The free response is linear in [y(t), y(t-1), y(t-2), du(t-1)]: F has the
        # Diophantine coefficients (F_j, H_j) as its rows, made by the recursion itself.
        basis = np.eye(4)
        self.F = np.stack([self.free_response(e[:3], e[3]) for e in basis], axis=1)
        self._gain_f = self.gain @ self.F[self.N1 - 1 :]
        self.state = np.zeros(GPC_STATE)
        self._out = np.zeros(2)

    def reset(self) -> None:
        """Forget the past: the robot at rest, zero input."""
        self.state[:] = 0.0

    @property
    def y_past(self) -> np.ndarray:
        """``y(t), y(t-1), y(t-2)`` [m] once the newest measurement is in."""
        return self.state[GPC_Y0 : GPC_Y2 + 1].copy()

    @property
    def du_past(self) -> float:
        """The increment applied at the last step [T/m]."""
        return float(self.state[GPC_DU1])

    @property
    def u(self) -> float:
        """The input applied at the last step [T/m]."""
        return float(self.state[GPC_U])

    @property
    def gain_f(self) -> np.ndarray:
        """The receding-horizon row applied to ``[y(t), y(t-1), y(t-2), du(t-1)]``."""
        return self._gain_f

    def free_response(self, y_past: np.ndarray, du_past: float, *, past: bool = True) -> np.ndarray:
        """Predictions ``y(t+1..t+N2)`` of the CARIMA model with no noise.

        Parameters
        ----------
        y_past : array_like, shape (3,)
            ``y(t), y(t-1), y(t-2)`` [m].
        du_past : float
            With ``past`` (the free response), ``du(t-1)`` [T/m] and every future increment
            zero; without it, the increment ``du(t)`` applied now, with zero past (then, from
            zero ``y_past``, the step response ``g_1..g_N2``).
        """
        a1, a2, a3 = self.A_tilde[1:]
        b0, b1 = self.B
        y = [float(v) for v in y_past]  # y[0] newest
        out = np.empty(self.N2)
        du_now, du_prev = (0.0, du_past) if past else (du_past, 0.0)
        for j in range(self.N2):
            nxt = -a1 * y[0] - a2 * y[1] - a3 * y[2] + b0 * du_now + b1 * du_prev
            out[j] = nxt
            y = [nxt, y[0], y[1]]
            du_now, du_prev = 0.0, du_now
        return out

    def predict_free(self, y_past: np.ndarray, du_past: float) -> np.ndarray:
        """The free response ``y(t+1..t+N2)`` [m] as the controller computes it, ``F @ [y, du]``.

        Same inputs as :meth:`free_response`; equal to it up to rounding.
        """
        return self.F @ np.append(np.asarray(y_past, dtype=float), du_past)

    def step(self, y: float, future_reference: np.ndarray) -> tuple[float, float]:
        """One period: new measurement ``y`` [m] and ``r(t+N1..t+N2)`` [m].

        Returns the requested and the applied gradient [T/m] (:func:`kernels.gpc_step`).
        """
        reference = np.ascontiguousarray(future_reference, dtype=float)
        gpc_step(self.gain, self._gain_f, self.state, float(y), reference, self.u_max, self._out)
        return float(self._out[0]), float(self._out[1])


def tuned_gpc(robot: Robot, dt: float, settings: dict[str, float] | None = None) -> GPC:
    """The comparison's GPC for ``robot`` at the period ``dt`` [s] (:data:`GPC_SETTINGS`)."""
    s = GPC_SETTINGS if settings is None else settings
    return GPC(
        robot.a,
        robot.b,
        dt,
        robot.u_max,
        N1=int(s["N1"]),
        N2=int(s["N2"]),
        Nu=int(s["Nu"]),
        rho=float(s["rho"]),
    )


def gpc_loop(
    robot: Robot, scenario: Scenario, p_d_ext: np.ndarray, settings: dict[str, float]
) -> Step:
    """Step function of a :class:`GPC` that sees the reference ``N2`` samples ahead.

    ``p_d_ext`` is the reference sampled at every step and ``N2`` steps beyond the end [m].
    """
    gpc = tuned_gpc(robot, scenario.dt, settings)

    def step(k: int, y: float) -> tuple[float, float]:
        return gpc.step(y, p_d_ext[k + gpc.N1 : k + gpc.N2 + 1])

    return step


class PID:
    """PID on the measured position with the reference feed-forward, one axis.

    ``u_bar = -(Kp e + Ki integral(e) + Kd d)`` with ``e = y - p_d`` and ``d`` the derivative of
    ``e`` through ``1 / (Tf s + 1)`` (backward Euler);
    ``u = (u_bar + a p_d' + p_d'' - g) / b`` clipped to ``+/- u_max``. Anti-windup by
    conditional integration, as in :class:`TrackingController`: the integral stops while it
    would deepen the saturation.

    Parameters
    ----------
    a, b : float
        Model coefficients [1/s], [(m/s^2)/(T/m)].
    Kp, Ki, Kd : float
        Gains [1/s^2], [1/s^3], [1/s].
    Tf : float
        Derivative filter time constant [s].
    u_max : float
        Gradient limit [T/m].
    dt : float
        Sample period [s].
    gravity : float
        Known disturbance fed forward [m/s^2].
    """

    def __init__(
        self,
        a: float,
        b: float,
        Kp: float,
        Ki: float,
        Kd: float,
        Tf: float,
        u_max: float,
        dt: float,
        gravity: float = 0.0,
    ) -> None:
        self.params = np.zeros(PID_PARAMS)
        self.params[[PID_KP, PID_KI, PID_KD, PID_TF]] = Kp, Ki, Kd, Tf
        self.params[[PID_A, PID_B, PID_G, PID_UMAX]] = a, b, gravity, u_max
        self.dt = float(dt)
        self.state = np.zeros(PID_STATE)
        self._out = np.zeros(2)

    @property
    def integral(self) -> float:
        """The integral of the error [m s]."""
        return float(self.state[PID_INTEGRAL])

    def step(self, y: float, p_d: float, v_d: float, a_d: float) -> tuple[float, float]:
        """One period; returns the requested and the applied gradient [T/m]
        (:func:`kernels.pid_step`)."""
        pid_step(self.params, self.state, y, p_d, v_d, a_d, self.dt, self.dt, self._out)
        return float(self._out[0]), float(self._out[1])


def pid_gains(a: float, p: float) -> tuple[float, float, float]:
    """``Kp, Ki, Kd`` placing ``s^3 + (a + Kd) s^2 + Kp s + Ki`` at ``(s + p)^3``."""
    return 3.0 * p**2, p**3, 3.0 * p - a


def tuned_pid(robot: Robot, dt: float, gravity: float = 0.0) -> PID:
    """The comparison's PID for ``robot`` at the period ``dt`` [s] (:data:`PID_SETTINGS`),
    feeding ``gravity`` [m/s^2] forward."""
    Kp, Ki, Kd = pid_gains(robot.a, PID_SETTINGS["p"])
    return PID(robot.a, robot.b, Kp, Ki, Kd, PID_SETTINGS["Tf"], robot.u_max, dt, gravity)


def lqr_gain(a: float, settings: dict[str, float]) -> np.ndarray:
    """Continuous LQR gain on the augmented error model (paper Eq. 34-35).

    Returns ``K`` (3,) on ``[e, e', integral of e]`` with ``u_bar = -K X~``, minimising
    ``integral(X~^T Q X~ + R u_bar^2)`` for :data:`LQR_SETTINGS`-like ``settings``.
    """
    A, B, _ = error_model(a)
    Q = np.diag([1.0 / settings["e_max"] ** 2, 0.0, 1.0 / settings["i_max"] ** 2])
    R = np.array([[1.0 / settings["u_bar_max"] ** 2]])
    P = solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)[0]


def design_lmi(robot: Robot, scenario: Scenario) -> dict[str, Any]:
    """Synthesise the two LMI designs of the comparison.

    Returns ``{"lmi_paper_lambda": Gains, "lmi_min_lambda": Gains}``: the paper's formulation
    (config/design_paper.yaml) with ``lambda = 1.0354`` on x, and the default weighted design
    (config/design.yaml) at its smallest feasible attenuation.
    """
    from ..control.design import load_design, synthesize

    paper = load_design(config_path("design_paper.yaml"), scenario)
    lam = paper.lambda_.copy()
    lam[0] = PAPER_LAMBDA
    paper = dataclasses.replace(paper, lambda_=lam)
    default = load_design(config_path("design.yaml"), scenario)
    return {
        "lmi_paper_lambda": synthesize(robot, scenario, paper)[0],
        "lmi_min_lambda": synthesize(robot, scenario, default, minimize_lambda=True)[0],
    }


# ---------------------------------------------------------------------------------------------
# Metrics and the comparison


def metrics_1d(run: Run1D, robot: Robot, *, settle_time: float = 1.0) -> dict[str, float]:
    """The comparison's metrics of one run (definitions in the module docstring).

    Parameters
    ----------
    run : Run1D
    robot : Robot
        Gives ``u_max`` and the force per gradient ``V M`` [N/(T/m)].
    settle_time : float
        The RMS error counts from this time [s].
    """
    t, e, p = run.t, run.error, run.position
    n = len(t)
    dt = float(t[1] - t[0])
    max_err = overshoot = settling = 0.0
    width = max(1, int(round(OVERSHOOT_AVERAGE / dt)) | 1)  # odd, centred
    ones = np.ones(width)
    smooth = np.convolve(p, ones, mode="same") / np.convolve(np.ones(n), ones, mode="same")
    starts = [m[0] for m in MOVES]
    for j, (t0, t1, start, stop) in enumerate(MOVES):
        k0 = int(np.searchsorted(t, t0 - 0.5 * dt))
        k_end = int(np.searchsorted(t, starts[j + 1] - 0.5 * dt)) if j + 1 < len(MOVES) else n
        k1 = int(np.searchsorted(t, t1 - 0.5 * dt))
        band = BAND * abs(stop - start)
        direction = np.sign(stop - start)
        inside = np.flatnonzero(np.abs(e[k0:k_end]) <= band)
        kr = k0 + int(inside[0]) if inside.size else k0
        max_err = max(max_err, float(np.max(np.abs(e[kr:k_end]))))
        overshoot = max(overshoot, float(np.max(direction * (smooth[kr:k_end] - stop))))
        outside = np.flatnonzero(np.abs(e[k1:k_end]) > band)
        if outside.size:
            settling = max(settling, (int(outside[-1]) + 1) * dt)
    after = t >= settle_time
    return {
        "rms_error_m": float(np.sqrt(np.mean(e[after] ** 2))),
        "max_error_m": max_err,
        "overshoot_m": max(overshoot, 0.0),
        "settling_time_s": settling,
        "peak_force_N": float(np.max(np.abs(run.gradient)) * robot.volume * robot.magnetization),
        "saturated_fraction": float(np.mean(run.saturated)),
    }


def _load(robot: Robot | None, scenario: Scenario | None) -> tuple[Robot, Scenario]:
    robot = load_robot(config_path("robot.yaml")) if robot is None else robot
    scenario = load_scenario(config_path("scenario_paper.yaml")) if scenario is None else scenario
    return robot, scenario


def compare_runs(
    *,
    seed: int = 0,
    robot: Robot | None = None,
    scenario: Scenario | None = None,
    duration: float = DURATION,
) -> tuple[dict[str, Run1D], dict[str, Any]]:
    """Run the five controllers on the same realisation.

    Returns the runs by controller name and ``{"gains": {name: K (3,)}, "L": {name: L (2,)}}``
    (the feedback and observer gains used, x axis) for reports.
    """
    robot, scenario = _load(robot, scenario)
    dt = scenario.dt
    n = int(round(duration / dt))
    w, noise = signals_1d(scenario, n, seed)
    n2 = int(GPC_SETTINGS["N2"])
    t_ext = np.arange(n + n2 + 1) * dt
    ref_ext = reference_1d(t_ext)
    p_ext, v_ext, a_ext = ref_ext
    ref = (p_ext[:n], v_ext[:n], a_ext[:n])
    lmi = design_lmi(robot, scenario)
    pid = tuned_pid(robot, dt, scenario.gravity[0])
    K_lqr = lqr_gain(robot.a, LQR_SETTINGS)
    L_min = lmi["lmi_min_lambda"].L
    steps: dict[str, Step] = {
        "lmi_paper_lambda": lmi_loop(
            lmi["lmi_paper_lambda"].K,
            lmi["lmi_paper_lambda"].L,
            robot,
            scenario,
            ref,
            feed_gravity=lmi["lmi_paper_lambda"].feed_gravity,
        ),
        "lmi_min_lambda": lmi_loop(lmi["lmi_min_lambda"].K, L_min, robot, scenario, ref),
        "gpc": gpc_loop(robot, scenario, ref_ext[0], GPC_SETTINGS),
        "pid": lambda k, y: pid.step(y, ref[0][k], ref[1][k], ref[2][k]),
        "lqg": lmi_loop(np.tile(K_lqr, (3, 1)), L_min, robot, scenario, ref),
    }
    runs = {name: simulate_1d(steps[name], robot, scenario, w, noise) for name in CONTROLLERS}
    info = {
        "K": {
            "lmi_paper_lambda": lmi["lmi_paper_lambda"].K[0],
            "lmi_min_lambda": lmi["lmi_min_lambda"].K[0],
            "pid": pid.params[[PID_KP, PID_KD, PID_KI]].copy(),
            "lqg": K_lqr,
        },
        "lambda": {
            "lmi_paper_lambda": lmi["lmi_paper_lambda"].axes[0].lambda_,
            "lmi_min_lambda": lmi["lmi_min_lambda"].axes[0].lambda_,
        },
    }
    return runs, info


def run_comparison(
    *,
    seed: int = 0,
    robot: Robot | None = None,
    scenario: Scenario | None = None,
    duration: float = DURATION,
) -> dict[str, Any]:
    """The 1D comparison of Sec. 4.1: every controller on the same trajectory and realisation.

    Parameters
    ----------
    seed : int
        Seed of the disturbance ``D`` and of the vision noise.
    robot : Robot, optional
        Defaults to config/robot.yaml.
    scenario : Scenario, optional
        Defaults to config/scenario_paper.yaml (x axis: disturbance, noise, sample rate).
    duration : float
        Length of the run [s].

    Returns
    -------
    dict
        ``{"controllers": {name: {metric: float}}}`` with the names of :data:`CONTROLLERS` and
        the metrics of :data:`METRICS` (SI: m, s, N, fraction).
    """
    robot, scenario = _load(robot, scenario)
    runs, _ = compare_runs(seed=seed, robot=robot, scenario=scenario, duration=duration)
    return {
        "controllers": {
            name: metrics_1d(run, robot, settle_time=scenario.settle_time)
            for name, run in runs.items()
        }
    }


def format_table(result: dict[str, Any]) -> str:
    """The metrics as a text table (um, ms, uN, percent)."""
    head = (
        f"{'controller':<18} {'RMS err um':>11} {'max err um':>11} {'overshoot um':>13} "
        f"{'settling s':>11} {'peak F uN':>10} {'saturated':>10}"
    )
    lines = [head, "-" * len(head)]
    for name, m in result["controllers"].items():
        lines.append(
            f"{name:<18} {m['rms_error_m'] * 1e6:>11.2f} {m['max_error_m'] * 1e6:>11.2f} "
            f"{m['overshoot_m'] * 1e6:>13.2f} {m['settling_time_s']:>11.3f} "
            f"{m['peak_force_N'] * 1e6:>10.3f} {m['saturated_fraction'] * 100:>9.3f}%"
        )
    return "\n".join(lines)


def write_figures(runs: dict[str, Run1D], out: str | Path) -> list[Path]:
    """Fig. 5 and Fig. 6 equivalents as PNG: positions against the reference, tracking errors.

    Returns the paths written (``compare_positions.png``, ``compare_errors.png``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    first = next(iter(runs.values()))
    paths = []
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.plot(first.t, first.p_d * 1e3, "k--", lw=1.5, label="reference")
    for name, run in runs.items():
        ax.plot(run.t, run.position * 1e3, lw=1, label=name)
    ax.set(xlabel="t [s]", ylabel="x [mm]", title="1D tracking, x axis (Fig. 5 equivalent)")
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, alpha=0.3)
    paths.append(out / "compare_positions.png")
    fig.savefig(paths[-1], dpi=120, bbox_inches="tight")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for name, run in runs.items():
        ax.plot(run.t, run.error * 1e6, lw=1, label=name)
    ax.set(xlabel="t [s]", ylabel="x - x_d [um]", title="Tracking error (Fig. 6 equivalent)")
    ax.set_yscale("symlog", linthresh=10.0)
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, alpha=0.3)
    paths.append(out / "compare_errors.png")
    fig.savefig(paths[-1], dpi=120, bbox_inches="tight")
    plt.close(fig)
    return paths


def cmd_compare(args: Any) -> int:
    """``microrobot compare``: print the table, optionally write ``--json`` and ``--out`` figures.

    ``args`` needs ``robot``, ``scenario`` (paths or None), ``seed`` (int), ``json`` and
    ``out`` (paths or None). With ``montecarlo`` (an int) it runs the robustness campaign of
    :mod:`microrobot_control.experiments.robustness` instead. Returns the exit status 0.
    """
    robot, scenario = _load(
        load_robot(args.robot) if getattr(args, "robot", None) else None,
        load_scenario(args.scenario) if getattr(args, "scenario", None) else None,
    )
    if getattr(args, "montecarlo", None) is not None:
        from .robustness import cmd_robustness

        return cmd_robustness(args, robot, scenario)
    seed = int(getattr(args, "seed", 0) or 0)
    runs, info = compare_runs(seed=seed, robot=robot, scenario=scenario)
    result = {
        "controllers": {
            name: metrics_1d(run, robot, settle_time=scenario.settle_time)
            for name, run in runs.items()
        }
    }
    print(
        f"1D comparison (x axis, {DURATION:g} s at {scenario.sample_rate:g} Hz, seed {seed}, "
        f"force limit {robot.max_force:g} N, vision noise {scenario.noise_std * 1e6:g} um)"
    )
    print(format_table(result))
    for name, K in info["K"].items():
        lam = info["lambda"].get(name)
        extra = f"  lambda = {lam:.6g}" if lam is not None else ""
        print(f"  {name}: K = [{K[0]:.6g}, {K[1]:.6g}, {K[2]:.6g}]{extra}")
    print("  gpc: N1 = {N1:g}, N2 = {N2:g}, Nu = {Nu:g}, rho = {rho:g}".format(**GPC_SETTINGS))
    if getattr(args, "json", None):
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2) + "\n")
        print(f"  wrote {path}")
    if getattr(args, "out", None):
        paths = write_figures(runs, args.out)
        print(f"  wrote {', '.join(str(p) for p in paths)}")
    return 0
