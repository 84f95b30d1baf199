"""Discrete state-feedback tracking controller with integral action (paper Eq. 33, 55-57).

Per axis::

    u_bar = -K [e_hat, e_hat', integral of e]
    u     = (u_bar + a p_d' + p_d'' - g) / b        clipped to |u| <= u_max

with ``e_hat = p_hat - p_d`` from the observer. Two documented departures from the paper:

* the integral is taken of the *measured* error ``y - p_d``. The observer cannot see the unknown
  part of w, so its estimate is biased under a sustained disturbance; integrating the
  measurement makes the mean of the true position, not of the estimate, converge to p_d.
* the known gravity ``g`` is fed forward (``feed_gravity``), so the feedback need not carry it.

Anti-windup by conditional integration: while an axis is saturated, the integral does not move
in the direction that pushes further into saturation.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..kernels import controller_step


class TrackingController:
    """Gradient command on three axes from the state estimate and the reference.

    Parameters
    ----------
    a, b : float
        Model coefficients [1/s], [(m/s^2)/(T/m)].
    K : array_like, shape (3, 3)
        Gains per axis, order [e, e', integral of e].
    u_max : float
        Gradient limit per axis [T/m].
    dt : float
        Sample period [s].
    gravity : array_like, shape (3,)
        Known disturbance acceleration [m/s^2], fed forward when ``feed_gravity``.
    feed_gravity : bool
    integrate_measurement : bool
        Integrate ``y - p_d`` (default) instead of ``p_hat - p_d``.
    """

    def __init__(
        self,
        a: float,
        b: float,
        K: np.ndarray,
        u_max: float,
        dt: float,
        *,
        gravity: ArrayLike = (0.0, 0.0, 0.0),
        feed_gravity: bool = True,
        integrate_measurement: bool = True,
    ) -> None:
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ValueError(f"K must be a finite (3, 3) array, got shape {K.shape}")
        if not (np.isfinite(u_max) and u_max > 0.0):
            raise ValueError(f"u_max must be positive, got {u_max!r}")
        self.a = float(a)
        self.b = float(b)
        self.K = K
        self.u_max = float(u_max)
        self.dt = float(dt)
        g = np.asarray(gravity, dtype=float).reshape(3)
        self.g_ff = g.copy() if feed_gravity else np.zeros(3)
        self.integrate_measurement = bool(integrate_measurement)
        self.integral = np.zeros(3)
        self.saturated = np.zeros(3, dtype=bool)
        self.u_bar = np.zeros(3)
        self._u = np.zeros(3)

    def reset(self) -> None:
        """Forget the integral (for example after a fault)."""
        self.integral[:] = 0.0
        self.saturated[:] = False

    def update(
        self,
        position_estimate: np.ndarray,
        velocity_estimate: np.ndarray,
        measured_position: np.ndarray,
        p_d: np.ndarray,
        v_d: np.ndarray,
        a_d: np.ndarray,
        *,
        dt: float | None = None,
        p_d_measured: np.ndarray | None = None,
    ) -> np.ndarray:
        """Gradient command [T/m] for this period (within ``u_max``); advances the integral.

        ``dt`` [s] overrides the sample period for the integral (the time the measurement
        stands for when frames were missed). The estimate and ``p_d``, ``v_d``, ``a_d`` are
        taken at the instant the command acts; ``p_d_measured`` (default ``p_d``) is the
        reference at the measurement's exposure, which the integrated error compares with.
        """

        def vec(x):
            return np.asarray(x, dtype=float).reshape(3)

        controller_step(
            self.K,
            self.a,
            self.b,
            self.g_ff,
            self.u_max,
            self.dt if dt is None else float(dt),
            self.integrate_measurement,
            self.integral,
            vec(position_estimate),
            vec(velocity_estimate),
            vec(measured_position),
            vec(p_d),
            vec(v_d),
            vec(a_d),
            vec(p_d if p_d_measured is None else p_d_measured),
            self._u,
            self.u_bar,
            self.saturated,
        )
        return self._u.copy()
