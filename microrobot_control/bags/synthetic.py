"""A synthetic smooth 3D reference, written as a bag (the joystick's stand-in)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from ..world.reference import minimum_jerk

# ---------------------------------------------------------------------------------------------
# synthetic reference


def synthetic_reference(
    duration_s: float = 60.0,
    rate_hz: float = 1000.0,
    start: ArrayLike = (1e-3, 1e-3, 2.5e-3),
    seed: int = 0,
    *,
    box_m: ArrayLike = (4e-3, 4e-3, 2e-3),
    max_speed_mps: float = 1e-3,
    ramp_s: float = 8.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A smooth generated 3D reference that starts at rest at ``start``.

    Per axis, a sum of three sinusoids with random amplitudes, frequencies (0.05 to 0.3
    rad/s) and phases, each shifted to be zero at t = 0, faded in by a quintic ramp over
    ``ramp_s``: ``p(t) = start + w(t) f(t)`` with ``w(0) = w'(0) = w''(0) = 0``. Position,
    velocity and acceleration are exact (analytic) and continuous; the whole excursion is
    scaled so that it stays within 90 % of ``box_m`` around ``start`` and the 3D speed peaks
    at ``max_speed_mps`` or less. With the defaults |a| stays below 1e-3 m/s^2, and the
    feed-forward ``a |v| + |a|`` (a = 153.6 1/s) below 0.2 m/s^2 per axis. Not
    :class:`microrobot_control.world.reference.LissajousReference`, so a graph run on it tracks
    something other than the built-in reference.

    Parameters
    ----------
    duration_s : float
        Length [s]; samples at ``k / rate_hz`` for ``k = 0 .. n-1``, ``t < duration_s``.
    rate_hz : float
        Sample rate [Hz].
    start : sequence of 3 float
        Starting point [m] (the robot's injection point by default).
    seed : int
        Seed of the amplitudes, frequencies and phases (same seed, same track).
    box_m : sequence of 3 float
        Half-widths of the allowed box around ``start`` [m].
    max_speed_mps : float
        Cap on the peak 3D speed [m/s].
    ramp_s : float
        Fade-in time [s].

    Returns
    -------
    t_ns : ndarray of int64, shape (n,)
        Sample times [ns].
    p, v, a : ndarray, shape (n, 3)
        Position [m], velocity [m/s], acceleration [m/s^2].
    """
    if not (duration_s > 0 and rate_hz > 0 and max_speed_mps > 0 and ramp_s > 0):
        raise ValueError("duration_s, rate_hz, max_speed_mps and ramp_s must be positive")
    start = np.asarray(start, dtype=float).reshape(3)
    box = np.asarray(box_m, dtype=float).reshape(3)
    n = int(math.ceil(duration_s * rate_hz - 1e-9))
    k = np.arange(n, dtype=np.int64)
    t_ns = np.round(k * (1e9 / rate_hz)).astype(np.int64)
    t = (t_ns * 1e-9)[:, None]

    rng = np.random.default_rng(seed)
    terms = 3
    amplitude = rng.uniform(0.4, 1.0, (terms, 3)) * box / terms
    omega = rng.uniform(0.05, 0.3, (terms, 3))
    phase = rng.uniform(0.0, 2.0 * np.pi, (terms, 3))
    f = np.zeros((n, 3))
    df = np.zeros((n, 3))
    ddf = np.zeros((n, 3))
    for j in range(terms):
        arg = omega[j] * t + phase[j]
        f += amplitude[j] * (np.sin(arg) - np.sin(phase[j]))
        df += amplitude[j] * omega[j] * np.cos(arg)
        ddf -= amplitude[j] * omega[j] ** 2 * np.sin(arg)
    tau = t[:, 0] / ramp_s
    w, dw, ddw = minimum_jerk(tau)
    # the derivatives exactly +0.0 outside the move (the profile gives -0.0 at its end)
    inside = (tau > 0.0) & (tau < 1.0)
    dw, ddw = np.where(inside, dw, 0.0), np.where(inside, ddw, 0.0)
    w, dw, ddw = w[:, None], dw[:, None] / ramp_s, ddw[:, None] / ramp_s**2  # d/dt, not d/dtau
    dp = w * f
    v = dw * f + w * df
    a = ddw * f + 2.0 * dw * df + w * ddf

    scale = min(
        1.0,
        float(np.min(0.9 * box / np.maximum(np.max(np.abs(dp), axis=0), 1e-300))),
        max_speed_mps / max(float(np.max(np.linalg.norm(v, axis=1))), 1e-300),
    )
    return t_ns, start + scale * dp, scale * v, scale * a
