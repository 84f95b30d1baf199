"""Third-order reference filter: smooth p_d, p_d', p_d'' from noisy sampled desired positions.

The operator's desired point arrives at 1 kHz with physiological tremor (8-12 Hz) and
quantisation; the controller needs a position, velocity and acceleration that are smooth and
whose feed-forward ``a p_d' + p_d''`` stays inside the force limit. This module filters it.

Linear core
-----------
Per axis, the critically damped third-order low-pass ``omega^3 / (s + omega)^3``: state
(p, v, a) and ::

    jerk = omega^3 (x - p) - 3 omega^2 v - 3 omega a

discretised exactly at the sample period dt with a zero-order hold on the input x (matrix
exponential of the augmented system, `discretize`). Its unit step response, sampled, is exactly
``1 - e^{-omega t} (1 + omega t + (omega t)^2 / 2)``; a ramp of slope r is followed with the
lag ``3 / omega`` in time, ``3 r / omega`` in position (the state after sample k, at
``(k + 1) dt``, lags that sample by ``3 / omega - dt / 2``: the hold costs half a period);
there is no overshoot to a step from rest. With the default
``omega = 2 pi 1.5 Hz = 9.42 rad/s`` the gain is ``(1 + (2 pi f / omega)^2)^(-3/2)``:
0.354 (-9.0 dB) at 1.5 Hz, 1/160 (-44.1 dB) at 8 Hz, **1/306 (-49.7 dB) at 10 Hz** and
1/524 (-54.4 dB) at 12 Hz; the discrete filter at dt = 1 ms agrees to 0.02 %. So 0.1 mm of
tremor at the grip, 20 um after a 0.2 motion scale, leaves about 0.07 um on p_d. The price
is the lag: 3 / omega = 0.32 s, and -3 dB at 0.51 omega (0.76 Hz).

Bounds
------
Limits on the **norm** of the velocity and of the acceleration (`v_max` [m/s], `a_max`
[m/s^2]), not per axis: a per-axis clamp bends a diagonal move toward the diagonal while one
axis saturates and the other does not, which in a 0.5 mm vessel can push the desired point
into the wall, whereas a clamp on the norm keeps the direction of a move from rest. A norm
bound also bounds every axis, so the per-axis feed-forward budget of
`bounds_from_force_limit` holds.

Method (a rate-limited filter, enforced every step): the exact linear step is taken if its
result is admissible, i.e. ``|a'| <= a_max``, ``|v'| <= v_max`` and
``|v' + a' dt / 2| <= v_max`` (the last one says the next step can still bring a to zero,
linearly, without v leaving its ball; it makes the set of admissible states invariant).
Otherwise the step is integrated with a constant jerk ``j = j_b + lambda (j_lin - j_b)``,
where ``j_lin = (a'_lin - a) / dt`` is the jerk of the linear step and ``j_b = -a / dt`` the
"braking" jerk that zeroes the acceleration (always admissible from an admissible state), and
lambda in [0, 1] is the largest value that keeps the three conditions: then ``a' = lambda
a'_lin``, and with ``c = v + a dt / 2`` (inside the ball), ``v' = c + lambda a'_lin dt / 2``
and ``v' + a' dt / 2 = c + lambda a'_lin dt``, so the last condition implies the second and
lambda is the closed-form root of one quadratic. So the jerk is the linear filter's whenever
possible and is reduced as little as needed otherwise; p, v, a stay continuous (v and a are
integrals of a bounded jerk), the bounds hold at every sample (and the acceleration bound in
between), and the state is always the filter's own, so nothing winds up. On a long move the
velocity saturates at v_max and the linear law brakes from there; its approach from
``(e, v, 0)`` with ``e = 3 v / omega`` is monotone, so there is no overshoot unless `a_max`
is too small to brake (below about omega v_max).

Hold
----
`hold` (when the device is lost) latches the target ``p + 3 v / omega + 3 a / omega^2``,
at which the linear law's jerk is zero at that instant (no jerk step), and then steps toward
it: from a cruising state the approach is monotone and v, a decay to 0 smoothly.

Pure numpy/scipy; no ROS. The 1 kHz path (`step`) is plain Python floats.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from math import ceil, inf, isfinite, pi, sqrt
from typing import Any

import numpy as np

DEFAULT_BANDWIDTH = 2.0 * pi * 1.5  # [rad/s] omega, the triple pole
DEFAULT_DT = 1e-3  # [s] the Falcon loop's period
DEFAULT_DISTURBANCE = 10.0  # [m/s^2] the paper's disturbance bound per axis (amplitude + D)
DEFAULT_FRACTION = 0.5  # share of the acceleration headroom given to the feed-forward
#: Sub-steps of one `ReferenceFilter.step` at most (10 s at 1 kHz, some 36 ms of CPU): a longer
#: gap is taken in fewer, longer sub-steps; by then the filter has long settled on the sample.
MAX_SUBSTEPS = 10_000


def discretize(bandwidth: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of the ``(s + omega)^3`` filter.

    Parameters
    ----------
    bandwidth : float
        omega [rad/s].
    dt : float
        Sample period [s].

    Returns
    -------
    ad : numpy.ndarray, shape (3, 3)
        State transition over dt, state (p, v, a).
    bd : numpy.ndarray, shape (3,)
        Input gain over dt (x held constant).
    """
    from scipy.linalg import expm

    w = float(bandwidth)
    m = np.zeros((4, 4))
    m[0, 1] = 1.0
    m[1, 2] = 1.0
    m[2, :3] = (-(w**3), -3.0 * w**2, -3.0 * w)
    m[2, 3] = w**3
    e = expm(m * float(dt))
    return e[:3, :3].copy(), e[:3, 3].copy()


def step_response(t: Any, bandwidth: float) -> np.ndarray:
    """Analytic unit step response ``1 - e^{-omega t} (1 + omega t + (omega t)^2 / 2)``."""
    wt = float(bandwidth) * np.asarray(t, dtype=float)
    return 1.0 - np.exp(-wt) * (1.0 + wt + 0.5 * wt * wt)


def gain(frequency_hz: Any, bandwidth: float, dt: float | None = None) -> np.ndarray:
    """Magnitude of the position response to a sinusoid.

    Parameters
    ----------
    frequency_hz : array_like
        Frequencies [Hz].
    bandwidth : float
        omega [rad/s].
    dt : float, optional
        With a sample period [s], the discrete filter's ``|C (zI - Ad)^-1 Bd|`` at
        ``z = exp(2 pi j f dt)``; without, the continuous ``(1 + (2 pi f / omega)^2)^(-3/2)``.
    """
    f = np.asarray(frequency_hz, dtype=float)
    if dt is None:
        return (1.0 + (2.0 * pi * f / float(bandwidth)) ** 2) ** -1.5
    ad, bd = discretize(bandwidth, dt)
    z = np.exp(2j * pi * f * float(dt))
    out = np.empty(f.shape)
    for index, zi in np.ndenumerate(z):
        out[index] = abs(np.linalg.solve(zi * np.eye(3) - ad, bd)[0])
    return out


@dataclass(frozen=True)
class MotionBounds:
    """Velocity and acceleration limits of the reference, with their derivation.

    Attributes
    ----------
    v_max : float
        Bound on |p_d'| [m/s].
    a_max : float
        Bound on |p_d''| [m/s^2].
    headroom : float
        ``b u_max - |g| - w_bound`` [m/s^2]: the magnetic acceleration left per axis after
        gravity and the disturbance bound.
    budget : float
        ``fraction * headroom`` [m/s^2], the bound on the feed-forward ``a |v| + |a|``.
    drag : float
        The robot's drag coefficient a [1/s].
    """

    v_max: float
    a_max: float
    headroom: float
    budget: float
    drag: float

    @property
    def feedforward_peak(self) -> float:
        """``a v_max + a_max`` [m/s^2], the largest feed-forward per axis (equals `budget`)."""
        return self.drag * self.v_max + self.a_max


def bounds_from_force_limit(
    robot: Any,
    *,
    gravity: float | Sequence[float] = 9.81,
    disturbance: float | Sequence[float] = DEFAULT_DISTURBANCE,
    fraction: float = DEFAULT_FRACTION,
    bandwidth: float = DEFAULT_BANDWIDTH,
) -> MotionBounds:
    """v_max and a_max such that the reference's feed-forward leaves room for the feedback.

    The controller's input per axis is bounded by ``b u_max`` (`Robot.accel_max`); gravity
    (known, fed forward) and the disturbance (bounded by `disturbance`, cancelled by the
    observer's estimate) take ``|g| + w_bound`` of it. The reference's feed-forward
    ``a p_d' + p_d''`` per axis is at most ``a v_max + a_max`` (norm bounds bound every axis),
    which is set to ``fraction`` of the headroom; the rest is left to the feedback.

    The split between v and a: ``a_max = omega v_max``, with omega the filter's bandwidth,
    so that a move from rest can reach v_max in about ``1 / omega`` (the filter's own time
    scale) and the acceleration limit does not prevent braking from v_max (see the module
    docstring). Hence ``v_max = budget / (a + omega)``. Since a = 153.6 1/s >> omega, the
    velocity takes about 94 % of the budget: drag, not inertia, is what the coils pay for.

    Parameters
    ----------
    robot : Robot
        Uses `a` [1/s] and `accel_max` = b u_max [m/s^2].
    gravity : float or sequence of 3 float
        Gravity [m/s^2]: a magnitude subtracted on every axis (default 9.81: the phantom may
        be tilted), or a vector whose per-axis magnitudes are used.
    disturbance : float or sequence of 3 float
        Bound on the unknown disturbance per axis [m/s^2] (default 10, the paper's
        amplitude 9 plus D's bound 1 on x; `Scenario.disturbance_bound`).
    fraction : float
        Share of the headroom given to the feed-forward, in (0, 1].
    bandwidth : float
        omega [rad/s] used to split the budget.

    Returns
    -------
    MotionBounds
        With the bundled robot and the defaults: headroom 0.56 m/s^2, v_max 1.72 mm/s,
        a_max 16.2 mm/s^2.

    Raises
    ------
    ValueError
        If a parameter is invalid or gravity and the disturbance use up the force limit.
    """
    fraction = float(fraction)
    if not (isfinite(fraction) and 0.0 < fraction <= 1.0):
        raise ValueError(f"fraction must be in (0, 1], got {fraction!r}")
    bandwidth = float(bandwidth)
    if not (isfinite(bandwidth) and bandwidth > 0.0):
        raise ValueError(f"bandwidth must be positive and finite, got {bandwidth!r}")
    g = np.abs(np.broadcast_to(np.asarray(gravity, dtype=float), (3,)))
    w = np.broadcast_to(np.asarray(disturbance, dtype=float), (3,))
    if not np.all(np.isfinite(g)):
        raise ValueError(f"gravity must be finite, got {gravity!r}")
    if not (np.all(np.isfinite(w)) and np.all(w >= 0.0)):
        raise ValueError(f"disturbance must be finite and non-negative, got {disturbance!r}")
    drag = float(robot.a)
    headroom = float(np.min(float(robot.accel_max) - g - w))
    if headroom <= 0.0:
        raise ValueError(
            f"the force limit (b u_max = {float(robot.accel_max):.4g} m/s^2) is used up by "
            f"gravity {g.tolist()} and the disturbance bound {w.tolist()} m/s^2: no "
            "acceleration is left for the reference"
        )
    budget = fraction * headroom
    v_max = budget / (drag + bandwidth)
    return MotionBounds(
        v_max=v_max, a_max=bandwidth * v_max, headroom=headroom, budget=budget, drag=drag
    )


def _limit(value: float | None, name: str) -> float:
    if value is None:
        return inf
    value = float(value)
    if value != value or value <= 0.0:
        raise ValueError(f"{name} must be positive (or inf / None for no limit), got {value!r}")
    return value


class ReferenceFilter:
    """Third-order reference filter with norm bounds on velocity and acceleration.

    See the module docstring for the model, the bounds and their enforcement.

    Parameters
    ----------
    dt : float
        Sample period [s] (default 1 ms).
    bandwidth : float
        omega [rad/s], the triple pole (default 2 pi 1.5 Hz).
    v_max : float or None
        Bound on |v| [m/s]; None or inf: none.
    a_max : float or None
        Bound on |a| [m/s^2]; None or inf: none.
    initial : sequence of float
        Initial position [m] (at rest); its length sets the dimension (default 3 zeros).

    Raises
    ------
    ValueError
        Naming the invalid parameter.
    """

    def __init__(
        self,
        *,
        dt: float = DEFAULT_DT,
        bandwidth: float = DEFAULT_BANDWIDTH,
        v_max: float | None = None,
        a_max: float | None = None,
        initial: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        dt = float(dt)
        if not (isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be positive and finite, got {dt!r}")
        bandwidth = float(bandwidth)
        if not (isfinite(bandwidth) and bandwidth > 0.0):
            raise ValueError(f"bandwidth must be positive and finite, got {bandwidth!r}")
        self.dt = dt
        self.bandwidth = bandwidth
        self.v_max = _limit(v_max, "v_max")
        self.a_max = _limit(a_max, "a_max")
        self._bounded = isfinite(self.v_max) or isfinite(self.a_max)
        ad, bd = discretize(bandwidth, dt)
        self.ad, self.bd = ad, bd
        self._ad = tuple(tuple(float(v) for v in row) for row in ad)
        self._bd = tuple(float(v) for v in bd)
        start = self._check_point(initial, "initial", len(initial))
        self.dim = len(start)
        if self.dim < 1:
            raise ValueError("initial must have at least one component")
        self._p = start
        self._v = [0.0] * self.dim
        self._a = [0.0] * self.dim
        self._hold: list[float] | None = None
        self._by_dt: dict[float, tuple[tuple, tuple]] = {}  # discretisations of other steps
        self.limited_steps = 0  # steps where the bounds reduced the jerk (diagnostics)

    def __repr__(self) -> str:
        return (
            f"ReferenceFilter(dt={self.dt:g}, bandwidth={self.bandwidth:.4g}, "
            f"v_max={self.v_max:g}, a_max={self.a_max:g}, dim={self.dim})"
        )

    # -- properties ----------------------------------------------------------------------------

    @property
    def lag(self) -> float:
        """Time lag of a ramp in steady state, 3 / omega [s]."""
        return 3.0 / self.bandwidth

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Current position [m], velocity [m/s] and acceleration [m/s^2] (copies)."""
        return np.array(self._p), np.array(self._v), np.array(self._a)

    @property
    def holding(self) -> bool:
        """Whether the filter is coming to rest after `hold`."""
        return self._hold is not None

    def at_rest(self, *, v_tol: float = 1e-9, a_tol: float = 1e-9) -> bool:
        """Whether |v| <= v_tol [m/s] and |a| <= a_tol [m/s^2]."""
        vv = sum(x * x for x in self._v)
        aa = sum(x * x for x in self._a)
        return vv <= v_tol * v_tol and aa <= a_tol * a_tol

    def attenuation(self, frequency_hz: float) -> float:
        """1 / gain of this (discrete) filter at a frequency [Hz]: e.g. 306 at 10 Hz."""
        return float(1.0 / gain(frequency_hz, self.bandwidth, self.dt))

    # -- operation -----------------------------------------------------------------------------

    def _check_point(self, x: Sequence[float], name: str, dim: int) -> list[float]:
        try:
            n = len(x)
        except TypeError:
            raise ValueError(f"{name} must be a sequence of {dim} numbers, got {x!r}") from None
        if n != dim:
            raise ValueError(f"{name} must have {dim} components, got {n}")
        out = [float(v) for v in x]
        for v in out:
            if not isfinite(v):
                raise ValueError(f"{name} is not finite: {out} (NaN or inf in the reference)")
        return out

    def reset(self, p: Sequence[float]) -> None:
        """Put the filter at rest at `p` [m] (same dimension); ends a `hold`."""
        self._p = self._check_point(p, "reset position", self.dim)
        self._v = [0.0] * self.dim
        self._a = [0.0] * self.dim
        self._hold = None

    def step(
        self, x: Sequence[float], dt: float | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance by ``dt`` with the sample `x` [m] held over it; ends a `hold`.

        Parameters
        ----------
        x : sequence of float
            The desired position [m].
        dt : float, optional
            The time this step covers [s], default the filter's `dt`. A host loop that missed
            cycles passes the true elapsed time: a late cycle is a longer step, not a lost
            one, so p, v and a stay consistent with the times they are stamped with. A step
            longer than the filter's `dt` is taken as ``ceil(dt / self.dt)`` equal sub-steps
            with `x` held: the same as one exact step while no bound acts (the linear core is
            exact for any length), and the bounds keep their invariance argument, which holds
            for steps of at most `dt` (one long constant-jerk step could leave the velocity
            ball by ``a dt / 2``). Beyond `MAX_SUBSTEPS` periods the sub-steps get longer.

        Returns
        -------
        p, v, a : numpy.ndarray, shape (dim,)
            State at the end of the step: position [m], velocity [m/s], acceleration [m/s^2].

        Raises
        ------
        ValueError
            If `x` has the wrong length or is not finite, or `dt` is not positive (the state
            is left unchanged).
        """
        target = self._check_point(x, "reference sample", self.dim)
        steps, matrices = self._matrices(dt)
        self._hold = None
        for _ in range(steps):
            self._advance(target, matrices)
        return np.array(self._p), np.array(self._v), np.array(self._a)

    def hold(self, dt: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance by ``dt`` (default the filter's `dt`) toward rest, without a new sample
        (e.g. the device was lost).

        The first call latches the target ``p + 3 v / omega + 3 a / omega^2`` (the linear law's
        jerk is zero there at that instant); later calls keep stepping toward it until `step`
        or `reset`. Returns the state like `step`.
        """
        steps, matrices = self._matrices(dt)
        if self._hold is None:
            w = self.bandwidth
            self._hold = [
                p + 3.0 * v / w + 3.0 * a / (w * w)
                for p, v, a in zip(self._p, self._v, self._a, strict=True)
            ]
        for _ in range(steps):
            self._advance(self._hold, matrices)
        return np.array(self._p), np.array(self._v), np.array(self._a)

    def _matrices(self, dt: float | None) -> tuple[int, tuple[float, tuple, tuple]]:
        """How many equal sub-steps of at most the filter's `dt` make a step of ``dt`` [s]
        (None: the filter's own), and (length, Ad, Bd) of one, as plain floats."""
        if dt is None or dt == self.dt:
            return 1, (self.dt, self._ad, self._bd)
        dt = float(dt)
        if not (isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be positive and finite, got {dt!r}")
        steps = min(max(1, ceil(dt / self.dt - 1e-9)), MAX_SUBSTEPS)
        sub = dt / steps
        if abs(sub - self.dt) <= 1e-9 * self.dt:  # whole periods, up to rounding
            return steps, (self.dt, self._ad, self._bd)
        cached = self._by_dt.get(sub)
        if cached is None:
            if len(self._by_dt) >= 256:  # a host loop's steps are few distinct lengths
                self._by_dt.clear()
            ad, bd = discretize(self.bandwidth, sub)
            cached = (tuple(tuple(float(v) for v in row) for row in ad), tuple(map(float, bd)))
            self._by_dt[sub] = cached
        return steps, (sub, *cached)

    def _advance(self, x: list[float], matrices: tuple[float, tuple, tuple] | None = None) -> None:
        dt, ad, bd = matrices if matrices is not None else (self.dt, self._ad, self._bd)
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = ad
        b0, b1, b2 = bd
        p_old, v_old, a_old = self._p, self._v, self._a
        pn, vn, an = [], [], []
        for p, v, a, xi in zip(p_old, v_old, a_old, x, strict=True):
            pn.append(a00 * p + a01 * v + a02 * a + b0 * xi)
            vn.append(a10 * p + a11 * v + a12 * a + b1 * xi)
            an.append(a20 * p + a21 * v + a22 * a + b2 * xi)
        if self._bounded and not self._admissible(vn, an, dt):
            pn, vn, an = self._limited(p_old, v_old, a_old, an, dt)
            self.limited_steps += 1
        self._p, self._v, self._a = pn, vn, an

    def _admissible(self, v: list[float], a: list[float], dt: float) -> bool:
        h = 0.5 * dt
        vv = aa = bb = 0.0
        for vi, ai in zip(v, a, strict=True):
            vv += vi * vi
            aa += ai * ai
            bi = vi + h * ai
            bb += bi * bi
        vm2 = self.v_max * self.v_max
        return aa <= self.a_max * self.a_max and vv <= vm2 and bb <= vm2

    def _limited(
        self, p: list[float], v: list[float], a: list[float], a_lin: list[float], dt: float
    ) -> tuple[list[float], list[float], list[float]]:
        # j = j_b + lam (j_lin - j_b) with j_b = -a/dt, i.e. a' = lam a_lin, and with
        # c = v + a dt/2: v' = c + lam a_lin dt/2, v' + a' dt/2 = c + lam a_lin dt. The ball
        # |v| <= v_max is convex and holds c, so the second bounds the first.
        uu = cu = cc = 0.0
        c = []
        for vi, ai, ui in zip(v, a, a_lin, strict=True):
            ci = vi + 0.5 * dt * ai
            c.append(ci)
            uu += ui * ui
            cu += ci * ui
            cc += ci * ci
        lam = 1.0
        if uu > 0.0:
            if uu > self.a_max * self.a_max:
                lam = self.a_max / sqrt(uu)
            if isfinite(self.v_max):
                disc = cu * cu - uu * (cc - self.v_max * self.v_max)
                mu = max(0.0, (sqrt(disc) - cu) / uu) if disc > 0.0 else 0.0
                lam = min(lam, mu / dt)
        pn, vn, an = [], [], []
        h2, h3 = dt * dt / 2.0, dt * dt * dt / 6.0
        for pi_, vi, ai, ui in zip(p, v, a, a_lin, strict=True):
            j = (lam * ui - ai) / dt
            pn.append(pi_ + vi * dt + ai * h2 + j * h3)
            vn.append(vi + ai * dt + j * h2)
            an.append(ai + j * dt)
        return pn, vn, an

    def filter(self, samples: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Filter a whole array of samples from the current state (which it advances).

        Parameters
        ----------
        samples : array_like, shape (n, dim) (or (n,) when dim is 1)
            Desired positions [m] at the sample period.

        Returns
        -------
        p, v, a : numpy.ndarray, shape (n, dim)
            Row k is the state after sample k, i.e. at time ``(k + 1) dt`` if sample k is at
            ``k dt``.

        Raises
        ------
        ValueError
            If the shape is wrong or a sample is not finite (nothing is advanced).
        """
        x = np.asarray(samples, dtype=float)
        if x.ndim == 1 and self.dim == 1:
            x = x[:, None]
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"samples must have shape (n, {self.dim}), got {x.shape}")
        bad = ~np.isfinite(x).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise ValueError(
                f"reference sample {k} is not finite: {x[k].tolist()} "
                f"({int(bad.sum())} non-finite sample(s) in all)"
            )
        out = np.empty((3, len(x), self.dim))
        self._hold = None
        for k, row in enumerate(x.tolist()):
            self._advance(row)
            out[0, k], out[1, k], out[2, k] = self._p, self._v, self._a
        return out[0], out[1], out[2]
