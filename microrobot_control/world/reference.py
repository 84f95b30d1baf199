"""Built-in smooth 3D reference trajectories (desired position and its two derivatives)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike


class LissajousReference:
    """``p_d(t) = start + amplitude (1 - cos(omega t + 0))`` per axis, at rest at ``t = 0``.

    Smooth (all derivatives exist), bounded in ``[start, start + 2 amplitude]``, and slow enough
    that its feed-forward ``a p_d' + p_d''`` stays far inside the force limit.

    Parameters
    ----------
    start : array_like, shape (3,)
        Starting point [m], normally the robot's injection point.
    amplitude : array_like, shape (3,)
        Half the excursion per axis [m].
    omega : array_like, shape (3,)
        Angular frequency per axis [rad/s].
    """

    def __init__(
        self,
        start: ArrayLike,
        *,
        amplitude: ArrayLike = (2.0e-3, 1.5e-3, 1.0e-3),
        omega: ArrayLike = (0.31, 0.43, 0.23),
    ) -> None:
        self.start = np.asarray(start, dtype=float).reshape(3)
        self.amplitude = np.asarray(amplitude, dtype=float).reshape(3)
        self.omega = np.asarray(omega, dtype=float).reshape(3)

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position [m], velocity [m/s] and acceleration [m/s^2] at times ``t``, shape (n, 3)."""
        t = np.asarray(t, dtype=float).reshape(-1, 1)
        phase = self.omega * t
        p = self.start + self.amplitude * (1.0 - np.cos(phase))
        v = self.amplitude * self.omega * np.sin(phase)
        a = self.amplitude * self.omega**2 * np.cos(phase)
        return p, v, a

    def peak_feedforward(self, drag: float) -> float:
        """Largest ``|a p_d' + p_d''|`` on any axis [m/s^2]."""
        return float(np.max(self.amplitude * self.omega * np.hypot(drag, self.omega)))


def minimum_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The minimum-jerk profile: the quintic 10 tau^3 - 15 tau^4 + 6 tau^5 from 0 to 1 on
    [0, 1], zero velocity and acceleration at both ends, and its two derivatives in tau.

    The one implementation of the project's smooth moves (the centerline references, the 1D
    comparison's reference, the synthetic reference bag).

    Parameters
    ----------
    tau : array_like
        Normalised time [-]; clipped to [0, 1] (before 0 the profile is 0, after 1 it is 1).

    Returns
    -------
    s, ds, dds : ndarray
        The profile [-] and its first and second derivatives in tau [-].
    """
    tau = np.clip(tau, 0.0, 1.0)
    s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    ds = 30.0 * tau**2 * (1.0 - tau) ** 2
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return s, ds, dds


def centerline_reference(
    points: np.ndarray,
    *,
    duration_s: float = 60.0,
    rate_hz: float = 1000.0,
    pause_s: float = 5.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Out and back along a vessel centerline, smooth, at rest at both ends.

    The centerline (for example ``Phantom.path_to(branch).points``) is interpolated by a cubic
    spline in its arc length, so the path is twice differentiable through the polyline's
    corners; the arc length follows a minimum-jerk profile out (over half the time left by the
    pauses), a pause at the far end, the same back, and a final pause.

    Parameters
    ----------
    points : array_like, shape (m, 3)
        Centerline points [m], from the start (the robot's injection point) outwards.
    duration_s, rate_hz : float
        Length [s] and sample rate [Hz] of the session.
    pause_s : float
        Rest at the far end and at the end [s].

    Returns
    -------
    t_ns, p, v, a : ndarray
        Sample times [ns] (n,), position [m], velocity [m/s], acceleration [m/s^2] (n, 3).
    """
    from scipy.interpolate import CubicSpline

    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 2:
        raise ValueError(f"points must be (m >= 2, 3), got shape {points.shape}")
    move = (duration_s - 2.0 * pause_s) / 2.0
    if move <= 0.0:
        raise ValueError(
            f"duration {duration_s:g} s leaves no time to move with {pause_s:g} s pauses"
        )
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(arc) > 0.0])
    spline = CubicSpline(arc[keep], points[keep], bc_type="natural")
    length = float(arc[-1])
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    s = np.zeros(n)
    ds = np.zeros(n)
    dds = np.zeros(n)
    out = t < move
    hold = (t >= move) & (t < move + pause_s)
    back = (t >= move + pause_s) & (t < 2.0 * move + pause_s)
    f, df, ddf = minimum_jerk(t[out] / move)
    s[out], ds[out], dds[out] = length * f, length * df / move, length * ddf / move**2
    s[hold] = length
    f, df, ddf = minimum_jerk((t[back] - move - pause_s) / move)
    s[back], ds[back], dds[back] = length * (1 - f), -length * df / move, -length * ddf / move**2
    p = spline(s)
    d1 = spline(s, 1)
    d2 = spline(s, 2)
    v = d1 * ds[:, None]
    a = d2 * ds[:, None] ** 2 + d1 * dds[:, None]
    t_ns = np.round(t * 1e9).astype(np.int64)
    return t_ns, p, v, a


class TrajectoryReference:
    """A sampled reference (for example :func:`centerline_reference`) with the interface of
    :class:`LissajousReference`: linear interpolation between samples, held at the ends.

    Parameters
    ----------
    t_ns : array_like, shape (n,)
        Sample times [ns], increasing.
    p, v, a : array_like, shape (n, 3)
        Position [m], velocity [m/s], acceleration [m/s^2].
    """

    def __init__(self, t_ns: np.ndarray, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> None:
        self.t = np.asarray(t_ns, dtype=float) * 1e-9
        self.p, self.v, self.a = (np.asarray(x, dtype=float) for x in (p, v, a))

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at times ``t`` [s], shape (n, 3)."""
        t = np.asarray(t, dtype=float).reshape(-1)
        p, v, a = (
            np.stack([np.interp(t, self.t, x[:, i]) for i in range(3)], axis=1)
            for x in (self.p, self.v, self.a)
        )
        return p, v, a


def fitting_path(
    points: np.ndarray,
    radii: np.ndarray,
    *,
    robot_radius: float = 0.0,
    clearance: float = 0.0,
    spacing: float = 50e-6,
    depth: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """The part of a centerline where a robot fits, resampled densely.

    The polyline is first resampled every ``spacing`` or less, so that a spline through it
    stays within a few micrometres of the polyline at its corners instead of cutting them (with
    only the polyline's vertices a natural spline cut the 0.3 mm branch's corner by 67 um, and
    the desired point left the region where the robot fits). The path then stops where the
    lumen's radius first drops below ``robot_radius + clearance`` (at the last sample before),
    since an operator does not drive a robot into a vessel narrower than itself.

    The lumen's radius along the path is ``depth(points)`` when given (for a phantom,
    ``lambda p: -phantom.signed_distance(p)``: exact, also just past a bifurcation, where the
    path's own ``radii`` carry the parent's radius onto the child's first segment), else the
    ``radii`` interpolated linearly.

    Parameters
    ----------
    points : array_like, shape (m, 3)
        Centerline [m], from the start outwards.
    radii : array_like, shape (m,)
        Lumen radius at each point [m].
    robot_radius, clearance : float
        The robot's radius and the gap to keep from the wall [m].
    spacing : float
        Largest distance between output points [m].
    depth : callable, optional
        Lumen radius [m] at points (k, 3) -> (k,).

    Returns
    -------
    ndarray, shape (k, 3)
    """
    points = np.asarray(points, dtype=float)
    radii = np.asarray(radii, dtype=float)
    dense, dense_r = [points[:1]], [radii[:1]]
    for i in range(len(points) - 1):
        pieces = max(1, int(np.ceil(np.linalg.norm(points[i + 1] - points[i]) / spacing)))
        f = np.arange(1, pieces + 1)[:, None] / pieces
        dense.append(points[i] + f * (points[i + 1] - points[i]))
        dense_r.append(radii[i] + f[:, 0] * (radii[i + 1] - radii[i]))
    path = np.concatenate(dense)
    room = (depth(path) if depth is not None else np.concatenate(dense_r)) - (
        robot_radius + clearance
    )
    if room[0] < 0.0:
        raise ValueError(
            f"the path starts in a lumen of radius {room[0] + robot_radius + clearance:g} m, "
            f"narrower than the robot's {robot_radius:g} m plus {clearance:g} m clearance"
        )
    short = np.flatnonzero(room < 0.0)
    if len(short) == 0:
        return path
    # End on the last sample with room (within a spacing of the limit), not on an interpolated
    # point: the radius is not linear along the path past a bifurcation.
    return path[: int(short[0])]


def vessel_reference(
    phantom,
    branch: str,
    *,
    duration_s: float,
    rate_hz: float,
    robot_radius: float = 0.0,
    clearance: float = 0.0,
):
    """:class:`TrajectoryReference` out and back along ``phantom`` toward the end of
    ``branch``, as far as a robot of ``robot_radius`` fits with ``clearance`` (see
    :func:`fitting_path`)."""
    pause = min(5.0, duration_s / 6.0)
    path = phantom.path_to(branch)
    points = fitting_path(path.points, path.radii, robot_radius=robot_radius, clearance=clearance)
    t_ns, p, v, a = centerline_reference(
        points, duration_s=duration_s, rate_hz=rate_hz, pause_s=pause
    )
    return TrajectoryReference(t_ns, p, v, a)


@dataclass(frozen=True)
class DerivativeConsistency:
    """How well sampled p, v, a agree with the times they are stamped with.

    Attributes
    ----------
    position : float
        RMS over the intervals of ``dp / dt - v_mean``, relative to the RMS of v, where
        ``v_mean = (v0 + v1) / 2 + dt (a0 - a1) / 12`` is the mean velocity over the interval
        by the corrected trapezoid rule (exact for a constant jerk).
    velocity : float
        RMS of ``dv / dt - (a0 + a1) / 2``, relative to the RMS of a (trapezoid rule).
    intervals : int
        Number of intervals compared.
    longest_s : float
        The longest interval [s].
    """

    position: float
    velocity: float
    intervals: int
    longest_s: float


def derivative_consistency(
    t_ns: np.ndarray,
    p: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
    *,
    max_interval_s: float | None = None,
) -> DerivativeConsistency:
    """Compare the derivative of position over the stamps with the velocity, and of velocity
    with the acceleration.

    A reference whose values advance on another time base than its stamps (a filter stepped by
    a fixed period while the samples are stamped with irregular wall times) disagrees by
    order 100 %; one stamped on the time base it was computed on agrees up to the quadrature
    rules' own error, about 1e-4 (position) and a few 1e-2 (velocity) over 55 ms gaps of the
    Falcon's reference filter, far less over its regular 1 ms steps.

    Parameters
    ----------
    t_ns : array_like of int, shape (n,)
        Stamps [ns], increasing.
    p, v, a : array_like, shape (n, k)
        Position [m], velocity [m/s], acceleration [m/s^2].
    max_interval_s : float, keyword-only, optional
        Compare only the intervals up to this long [s]: the quadrature rules' own error grows
        with the square of the interval, so a stall of a host loop dominates an RMS otherwise.

    Raises
    ------
    ValueError
        Fewer than two samples, shapes that differ or not (n, k), stamps that do not increase,
        or no interval short enough.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    p, v, a = (np.asarray(x, dtype=float) for x in (p, v, a))
    if len(t) < 2 or p.ndim != 2 or not (p.shape == v.shape == a.shape and len(p) == len(t)):
        raise ValueError("need two or more samples: t (n,), and p, v, a all (n, k)")
    h = (np.diff(t) * 1e-9)[:, None]
    if np.any(h <= 0.0):
        raise ValueError("stamps must increase")
    mean_v = (v[1:] + v[:-1]) / 2 + h * (a[:-1] - a[1:]) / 12
    mean_a = (a[1:] + a[:-1]) / 2
    dp, dv = np.diff(p, axis=0) / h, np.diff(v, axis=0) / h
    if max_interval_s is not None:
        short = h[:, 0] <= max_interval_s
        if not short.any():
            raise ValueError(f"no interval is {max_interval_s:g} s or shorter")
        h, mean_v, mean_a, dp, dv = h[short], mean_v[short], mean_a[short], dp[short], dv[short]

    def relative(error: np.ndarray, scale: np.ndarray) -> float:
        norm = float(np.sqrt(np.mean(scale**2)))
        rms = float(np.sqrt(np.mean(error**2)))
        if norm == 0.0:
            return 0.0 if rms == 0.0 else float("inf")
        return rms / norm

    return DerivativeConsistency(
        position=relative(dp - mean_v, v),
        velocity=relative(dv - mean_a, a),
        intervals=len(h),
        longest_s=float(h.max()),
    )
