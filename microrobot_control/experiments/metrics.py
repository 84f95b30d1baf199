"""Tracking metrics of a closed-loop run (in-process simulation or recorded session)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

#: A run whose 3D tracking error ever exceeds this has run away [m].
RUNAWAY_M = 5e-3
#: The window of ``rms_error_last_10s_m`` [s].
LAST_WINDOW_S = 10.0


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
        Fraction of the whole run's commands (a recorded session: samples) with at least one
        axis at the gradient limit.
    settle_time_s, duration_s : float
    rms_error_last_10s_m : float
        RMS 3D tracking error over the last 10 s of the run (all of it if shorter) [m].
    runaway : bool
        Whether the 3D tracking error ever exceeded :data:`RUNAWAY_M` (5 mm), from the start.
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
    rms_error_last_10s_m: float = float("nan")
    runaway: bool = False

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
    """Compute :class:`TrackingMetrics` from logged arrays of shape (n, 3) (``saturated``: (n,)),
    with the sample times ``t`` [s] increasing."""
    t = np.asarray(t, dtype=float)
    # Samples are in time order: the ones after the settle time are a slice (a view, no copy).
    first = int(np.searchsorted(t, t[0] + settle_time, side="left"))
    if first >= len(t):
        raise ValueError("no samples after the settle time")
    after = slice(first, None)
    err = position[after] - p_d[after]
    dist2 = np.einsum("ij,ij->i", err, err)
    d = position_estimate[after] - position[after]
    est2 = np.einsum("ij,ij->i", d, d)
    d = velocity_estimate[after] - velocity[after]
    vest2 = np.einsum("ij,ij->i", d, d)
    peak_u = float(np.max(np.abs(gradient))) if len(gradient) else 0.0
    last = int(np.searchsorted(t, t[-1] - LAST_WINDOW_S, side="right"))
    whole = position - p_d
    whole2 = np.einsum("ij,ij->i", whole, whole)
    return TrackingMetrics(
        rms_error_m=float(np.sqrt(np.mean(dist2))),
        max_error_m=float(np.sqrt(dist2.max())),
        rms_error_axis_m=[float(v) for v in np.sqrt(np.mean(err * err, axis=0))],
        rms_estimation_error_m=float(np.sqrt(np.mean(est2))),
        rms_velocity_estimation_error_mps=float(np.sqrt(np.mean(vest2))),
        peak_gradient_Tpm=peak_u,
        peak_force_N=peak_u * force_per_gradient,
        saturated_fraction=float(np.mean(saturated)) if len(saturated) else 0.0,
        settle_time_s=float(settle_time),
        duration_s=float(t[-1] - t[0]),
        rms_error_last_10s_m=float(np.sqrt(np.mean(whole2[last:]))),
        runaway=bool(whole2.max() > RUNAWAY_M**2),
    )


#: A robot whose surface is within this of the wall counts as touching it [m]: the contact model
#: leaves it at zero clearance up to rounding.
CONTACT_TOLERANCE_M = 1e-9


@dataclass(frozen=True)
class WallMetrics:
    """How close the robot came to the vessel wall over a whole run.

    Attributes
    ----------
    min_clearance_m : float
        Smallest gap between the robot's surface and the wall [m] (0 in contact, negative if
        the robot overlapped the wall, which the contact model prevents).
    wall_contacts : int
        Number of contacts: runs of consecutive samples within ``contact_tolerance_m``.
    contact_time_s : float
        Time spent in contact [s].
    contact_fraction : float
        Fraction of the run in contact.
    contact_tolerance_m : float
    """

    min_clearance_m: float
    wall_contacts: int
    contact_time_s: float
    contact_fraction: float
    contact_tolerance_m: float

    def as_dict(self) -> dict:
        return asdict(self)


def wall_metrics(
    clearance: np.ndarray, dt: float, *, contact_tolerance: float = CONTACT_TOLERANCE_M
) -> WallMetrics:
    """:class:`WallMetrics` from the clearance [m] logged every ``dt`` seconds, shape (n,)."""
    clearance = np.asarray(clearance, dtype=float).reshape(-1)
    if clearance.size == 0:
        raise ValueError("no clearance samples")
    touching = clearance <= contact_tolerance
    onsets = int(touching[0]) + int(np.count_nonzero(touching[1:] & ~touching[:-1]))
    return WallMetrics(
        min_clearance_m=float(clearance.min()),
        wall_contacts=onsets,
        contact_time_s=float(np.count_nonzero(touching) * dt),
        contact_fraction=float(np.mean(touching)),
        contact_tolerance_m=float(contact_tolerance),
    )


class ContactCounter:
    """:func:`wall_metrics`' contact rule one sample at a time, for a loop that cannot keep the
    whole clearance log (the plant node): a contact is a run of consecutive samples within
    ``contact_tolerance`` of the wall.

    Parameters
    ----------
    clearance0 : float
        The clearance before the first sample [m] (counts for the minimum only).
    contact_tolerance : float, keyword-only
        [m]
    """

    def __init__(self, clearance0: float, *, contact_tolerance: float = CONTACT_TOLERANCE_M):
        self.contact_tolerance = float(contact_tolerance)
        self.min_clearance = float(clearance0)
        self.contacts = 0
        self.contact_steps = 0
        self.touching = False

    def add(self, clearance: float) -> None:
        """One sample's clearance [m]."""
        self.min_clearance = min(self.min_clearance, clearance)
        touching = clearance <= self.contact_tolerance
        if touching:
            self.contact_steps += 1
            self.contacts += 0 if self.touching else 1
        self.touching = touching
