"""Discrete-time Luenberger observer (paper Eq. 18-19), one per axis, run on three axes at once.

The continuous observer ``x_hat' = A x_hat + B (b u + g) + L (y - C x_hat)`` (Theorem 1) is
implemented on the exactly discretised plant with the same poles mapped by ``z = exp(s dt)``:
stable for any stable design, which an explicit Euler step is not (observer poles near
-3000 1/s diverge with Euler at 1 kHz), and without bias on a moving robot.
It is driven by the gradient actually applied and by the known part of the disturbance (gravity)
only: the rest of w is unknown in practice.
"""

from __future__ import annotations

import bisect

import numpy as np
from numpy.typing import ArrayLike

from ..kernels import correct, gap_gain, observer_step, propagate
from ..model import plant_model, zoh


def observer_matrices(a: float, L: np.ndarray, dt: float) -> tuple[np.ndarray, ...]:
    """Sampled observer of one axis with the continuous design's poles.

    A predictor-corrector on the exactly discretised plant: predict
    ``x- = Ad x_hat[k-1] + Bd acc[k-1]``, correct ``x_hat[k] = x- + Ld (y[k] - C x-)``, with
    ``Ld`` placing the poles of the error map ``(I - Ld C) Ad`` at ``exp(s_i dt)``, ``s_i`` the
    poles of the certified continuous observer ``A - L C``. Unlike a discretisation of the
    continuous observer with ``y`` held, it has no error on a moving robot once converged.

    Returns ``Phi`` (2, 2), ``Gu`` (2, 1) and ``Gy`` (2, 1) with
    ``x_hat[k] = Phi x_hat[k-1] + Gu acc[k-1] + Gy y[k]``, where ``acc`` is the known
    acceleration held over the period (``b u + g``) [m/s^2] and ``y`` the measured position [m].
    """
    A, B, C = plant_model(a)
    L = np.asarray(L, dtype=float).reshape(2, 1)
    Ad, Bd = zoh(A, B, dt)
    poles = np.exp(np.linalg.eigvals(A - L @ C) * dt)
    # Ackermann's formula for the pair (Ad, C Ad): Ld = phi(Ad) O^-1 [0, 1]^T.
    c1 = -float(np.real(poles.sum()))
    c0 = float(np.real(poles.prod()))
    phi = Ad @ Ad + c1 * Ad + c0 * np.eye(2)
    Co = C @ Ad
    observability = np.vstack([Co, Co @ Ad])
    Ld = phi @ np.linalg.solve(observability, np.array([[0.0], [1.0]]))
    correct = np.eye(2) - Ld @ C
    return correct @ Ad, correct @ Bd, Ld


def observer_poles(a: float, L: np.ndarray) -> np.ndarray:
    """The poles of the continuous observer ``A - L C`` per axis, as :func:`gap_gain` takes
    them: rows ``[re1, re2, im]`` (two real poles with ``im = 0``, or ``re1 +/- j im``).

    Parameters
    ----------
    a : float
        Drag coefficient [1/s].
    L : array_like, shape (3, 2)
        Continuous observer gain per axis [1/s, 1/s^2].

    Returns
    -------
    numpy.ndarray, shape (3, 3)
    """
    A, _, C = plant_model(a)
    L = np.asarray(L, dtype=float).reshape(3, 2)
    out = np.zeros((3, 3))
    for i in range(3):
        s1, s2 = np.linalg.eigvals(A - L[i].reshape(2, 1) @ C)
        if abs(s1.imag) > 0.0:
            out[i] = (s1.real, s1.real, abs(s1.imag))
        else:
            out[i] = (s1.real, s2.real, 0.0)
    return out


class LuenbergerObserver:
    """Position and velocity estimate of the robot on the three axes.

    Parameters
    ----------
    a, b : float
        Model coefficients [1/s], [(m/s^2)/(T/m)].
    L : array_like, shape (3, 2)
        Continuous observer gain per axis [1/s, 1/s^2].
    dt : float
        Sample period [s].
    gravity : array_like, shape (3,)
        Known part of the disturbance [m/s^2].
    position0, velocity0 : array_like, shape (3,)
        Initial estimate [m], [m/s].
    """

    def __init__(
        self,
        a: float,
        b: float,
        L: np.ndarray,
        dt: float,
        *,
        gravity: ArrayLike = (0.0, 0.0, 0.0),
        position0: ArrayLike = (0.0, 0.0, 0.0),
        velocity0: ArrayLike = (0.0, 0.0, 0.0),
    ) -> None:
        L = np.asarray(L, dtype=float)
        if L.shape != (3, 2) or not np.all(np.isfinite(L)):
            raise ValueError(f"L must be a finite (3, 2) array, got shape {L.shape}")
        mats = [observer_matrices(a, L[i], dt) for i in range(3)]
        A, B, _ = plant_model(a)
        Ad, Bd = zoh(A, B, dt)
        # Prediction without a measurement (a period whose measurement never came): the same
        # kernel with the plant's own matrices and no correction.
        self._ad = np.stack([Ad] * 3)
        self._bd = np.stack([Bd[:, 0]] * 3)
        self._no_gain = np.zeros((3, 2))
        self._no_y = np.zeros(3)
        self.phi = np.stack([m[0] for m in mats])
        self.gu = np.stack([m[1][:, 0] for m in mats])
        self.gy = np.stack([m[2][:, 0] for m in mats])
        self.b = float(b)
        self.dt = float(dt)
        self.gravity = np.asarray(gravity, dtype=float).reshape(3)
        self.state = np.zeros((3, 2))
        self.acc = self.gravity.copy()
        self.reset(position0, velocity0)

    @property
    def position(self) -> np.ndarray:
        """Estimated position [m] (a copy)."""
        return self.state[:, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        """Estimated velocity [m/s] (a copy)."""
        return self.state[:, 1].copy()

    def reset(self, position: ArrayLike, velocity: ArrayLike = (0.0, 0.0, 0.0)) -> None:
        """Restart the estimate at ``position`` [m] and ``velocity`` [m/s]."""
        self.state[:, 0] = np.asarray(position, dtype=float).reshape(3)
        self.state[:, 1] = np.asarray(velocity, dtype=float).reshape(3)
        self.acc[:] = self.gravity

    def update(self, measured_position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance one period with the new measurement; returns (position, velocity) estimates."""
        y = np.asarray(measured_position, dtype=float).reshape(3)
        observer_step(self.phi, self.gu, self.gy, self.state, self.acc, y)
        return self.position, self.velocity

    def predict(self) -> None:
        """Advance one period without a measurement (open loop on the model)."""
        observer_step(self._ad, self._bd, self._no_gain, self.state, self.acc, self._no_y)

    def apply(self, applied_gradient: np.ndarray) -> None:
        """Record the gradient [T/m] that acts from now until the next measurement."""
        self.acc[:] = self.b * np.asarray(applied_gradient, dtype=float).reshape(3) + self.gravity


class InputTimeline:
    """The gradients that acted (or will act), each from its switch instant until the next
    one or its deadline, whichever comes first (then zero).

    Times are integers in nanoseconds (message stamps). Before the first entry the gradient is
    zero. A recorded entry at an instant already held replaces it (a step answered again).
    """

    def __init__(self) -> None:
        self._t: list[int] = []
        self._u: list[np.ndarray] = []
        self._until: list[int] = []

    def __len__(self) -> int:
        return len(self._t)

    def record(self, t_ns: int, gradient: np.ndarray, *, until: int | None = None) -> None:
        """The gradient [T/m] acts from ``t_ns`` until the next recorded instant or ``until``
        [ns] (none: no deadline)."""
        u = np.asarray(gradient, dtype=float).reshape(3).copy()
        deadline = _NO_DEADLINE if until is None else int(until)
        i = bisect.bisect_left(self._t, t_ns)
        if i < len(self._t) and self._t[i] == t_ns:
            self._u[i], self._until[i] = u, deadline
        else:
            self._t.insert(i, int(t_ns))
            self._u.insert(i, u)
            self._until.insert(i, deadline)

    def at(self, t_ns: int) -> np.ndarray:
        """The gradient acting at ``t_ns`` [T/m] (zero before the first entry, after the
        deadline of the one in force)."""
        i = bisect.bisect_right(self._t, t_ns) - 1
        if i < 0 or t_ns >= self._until[i]:
            return np.zeros(3)
        return self._u[i].copy()

    def forget_before(self, t_ns: int) -> None:
        """Drop entries replaced by ``t_ns`` (the one in force then is kept)."""
        i = bisect.bisect_right(self._t, t_ns) - 1
        if i > 0:
            del self._t[:i]
            del self._u[:i]
            del self._until[:i]

    def propagate(
        self, state: np.ndarray, t0_ns: int, t1_ns: int, a: float, b: float, base: np.ndarray
    ) -> None:
        """Move ``state`` (3, 2) [m, m/s] exactly from ``t0_ns`` to ``t1_ns`` in place, under the
        acceleration ``b u(t) + base`` [m/s^2], piece by piece between the switch instants and
        deadlines."""
        t = t0_ns
        zero = np.zeros(3)
        while t < t1_ns:
            i = bisect.bisect_right(self._t, t) - 1
            end = self._t[i + 1] if i + 1 < len(self._t) else t1_ns
            if i >= 0 and t < self._until[i]:
                u = self._u[i]
                end = min(end, self._until[i])
            else:
                u = zero
            end = min(end, t1_ns)
            propagate(a, state, b * u + base, (end - t) * 1e-9)
            t = end


_NO_DEADLINE = 2**62


class TimedObserver:
    """The observer of the three axes on the measurement's stamp, for any interval.

    Between two measurements the estimate is predicted exactly (the plant's zero-order-hold
    motion over the interval that really passed, through the gradients recorded in
    :attr:`inputs` as they switched); the correction then uses the gain of that interval
    (:func:`microrobot_control.kernels.gap_gain`), which places the error map's eigenvalues
    at ``exp(s_i h)``, ``s_i`` the certified continuous poles: stable whatever the gap. After
    more than ``max_gap`` seconds without a measurement the position restarts at the
    measurement (the velocity keeps its prediction), since a correction from a model
    predicted that far is no better than the measurement itself. For one nominal period the
    update is the one of :class:`LuenbergerObserver`.

    Parameters
    ----------
    a, b : float
        Model coefficients [1/s], [(m/s^2)/(T/m)].
    L : array_like, shape (3, 2)
        Continuous observer gain per axis [1/s, 1/s^2].
    period : float
        The nominal interval [s]: the initial estimate stands this long before the first
        measurement.
    max_gap : float
        Longest interval [s] after which the observer still corrects rather than restarts.
    gravity, position0, velocity0 : array_like, shape (3,)
        Known acceleration [m/s^2] and the initial estimate [m], [m/s].
    """

    def __init__(
        self,
        a: float,
        b: float,
        L: np.ndarray,
        period: float,
        *,
        max_gap: float,
        gravity: ArrayLike = (0.0, 0.0, 0.0),
        position0: ArrayLike = (0.0, 0.0, 0.0),
        velocity0: ArrayLike = (0.0, 0.0, 0.0),
    ) -> None:
        L = np.asarray(L, dtype=float)
        if L.shape != (3, 2) or not np.all(np.isfinite(L)):
            raise ValueError(f"L must be a finite (3, 2) array, got shape {L.shape}")
        if not (np.isfinite(period) and period > 0.0):
            raise ValueError(f"period must be positive, got {period!r}")
        if not (np.isfinite(max_gap) and max_gap >= period):
            raise ValueError(f"max_gap must be at least the period, got {max_gap!r}")
        self.a = float(a)
        self.b = float(b)
        self.poles = observer_poles(a, L)
        self.period_ns = round(period * 1e9)
        self.max_gap_ns = round(max_gap * 1e9)
        self.gravity = np.asarray(gravity, dtype=float).reshape(3)
        self.state = np.zeros((3, 2))
        self.inputs = InputTimeline()
        self.t_ns: int | None = None
        self.restarts = 0
        self._gain = np.zeros((3, 2))
        self.reset(position0, velocity0)

    def reset(self, position: ArrayLike, velocity: ArrayLike = (0.0, 0.0, 0.0)) -> None:
        """Restart the estimate at ``position`` [m], ``velocity`` [m/s], before any stamp."""
        self.state[:, 0] = np.asarray(position, dtype=float).reshape(3)
        self.state[:, 1] = np.asarray(velocity, dtype=float).reshape(3)
        self.t_ns = None

    @property
    def position(self) -> np.ndarray:
        return self.state[:, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.state[:, 1].copy()

    def apply(self, t_ns: int, gradient: np.ndarray, *, until: int | None = None) -> None:
        """Record that ``gradient`` [T/m] acts from ``t_ns`` on (until the next one, or the
        deadline ``until`` [ns], then zero)."""
        self.inputs.record(int(t_ns), gradient, until=until)

    def predicted(self, t_ns: int) -> np.ndarray:
        """The estimate predicted to ``t_ns`` (not before the last measurement), (3, 2)."""
        state = self.state.copy()
        start = self._start(t_ns)
        if t_ns < start:
            raise ValueError(f"cannot predict to {t_ns} ns, before the estimate's {start} ns")
        self.inputs.propagate(state, start, t_ns, self.a, self.b, self.gravity)
        return state

    def update(self, t_ns: int, measured_position: np.ndarray) -> float:
        """Correct with the measurement exposed at ``t_ns``; returns the gap that passed [s].

        Raises ValueError for a stamp not after the last one.
        """
        y = np.asarray(measured_position, dtype=float).reshape(3)
        start = self._start(t_ns)
        if t_ns <= start:
            raise ValueError(f"measurement at {t_ns} ns is not after the estimate's {start} ns")
        self.inputs.propagate(self.state, start, t_ns, self.a, self.b, self.gravity)
        gap = t_ns - start
        if gap > self.max_gap_ns:
            self.state[:, 0] = y
            self.restarts += 1
        else:
            gap_gain(self.a, self.poles, gap * 1e-9, self._gain)
            correct(self.state, self._gain, y)
        self.t_ns = int(t_ns)
        self.inputs.forget_before(self.t_ns)
        return gap * 1e-9

    def _start(self, t_ns: int) -> int:
        return self.t_ns if self.t_ns is not None else int(t_ns) - self.period_ns
