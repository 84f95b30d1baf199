"""Tracking metrics of a closed-loop run (in-process simulation or recorded session)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class TrackingMetrics:
    """Metrics after convergence (from ``settle_time``) unless the name says otherwise.

    Attributes
    ----------
    rms_error_m, max_error_m : float
        RMS and largest 3D distance between the true and the desired position [m].
    rms_error_axis_m : list of float
        RMS tracking error per axis [m].
    rms_estimation_error_m : float
        RMS 3D distance between estimated and true position [m].
    rms_velocity_estimation_error_mps : float
        RMS 3D velocity estimation error [m/s].
    peak_gradient_Tpm : float
        Largest requested gradient magnitude on any axis over the whole run [T/m].
    peak_force_N : float
        Largest magnetic force on any axis over the whole run [N].
    saturated_fraction : float
        Fraction of the whole run with at least one axis at the gradient limit.
    settle_time_s, duration_s : float
    """

    rms_error_m: float
    max_error_m: float
    rms_error_axis_m: list[float]
    rms_estimation_error_m: float
    rms_velocity_estimation_error_mps: float
    peak_gradient_Tpm: float
    peak_force_N: float
    saturated_fraction: float
    settle_time_s: float
    duration_s: float

    def as_dict(self) -> dict:
        return asdict(self)


def tracking_metrics(
    t: np.ndarray,
    position: np.ndarray,
    velocity: np.ndarray,
    position_estimate: np.ndarray,
    velocity_estimate: np.ndarray,
    p_d: np.ndarray,
    gradient: np.ndarray,
    saturated: np.ndarray,
    *,
    settle_time: float,
    force_per_gradient: float,
) -> TrackingMetrics:
    """Compute :class:`TrackingMetrics` from logged arrays of shape (n, 3) (``saturated``: (n,))."""
    t = np.asarray(t, dtype=float)
    after = t >= t[0] + settle_time
    if not np.any(after):
        raise ValueError("no samples after the settle time")
    err = position[after] - p_d[after]
    dist = np.linalg.norm(err, axis=1)
    est = np.linalg.norm(position_estimate[after] - position[after], axis=1)
    vest = np.linalg.norm(velocity_estimate[after] - velocity[after], axis=1)
    peak_u = float(np.max(np.abs(gradient))) if len(gradient) else 0.0
    return TrackingMetrics(
        rms_error_m=float(np.sqrt(np.mean(dist**2))),
        max_error_m=float(dist.max()),
        rms_error_axis_m=[float(v) for v in np.sqrt(np.mean(err**2, axis=0))],
        rms_estimation_error_m=float(np.sqrt(np.mean(est**2))),
        rms_velocity_estimation_error_mps=float(np.sqrt(np.mean(vest**2))),
        peak_gradient_Tpm=peak_u,
        peak_force_N=peak_u * force_per_gradient,
        saturated_fraction=float(np.mean(saturated)) if len(saturated) else 0.0,
        settle_time_s=float(settle_time),
        duration_s=float(t[-1] - t[0]),
    )
