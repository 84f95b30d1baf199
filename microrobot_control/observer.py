"""Discrete-time Luenberger observer (paper Eq. 18-19), one per axis, run on three axes at once.

The continuous observer ``x_hat' = A x_hat + B (b u + g) + L (y - C x_hat)`` (Theorem 1) is
implemented on the exactly discretised plant with the same poles mapped by ``z = exp(s dt)``:
stable for any stable design, which an explicit Euler step is not (observer poles near
-3000 1/s diverge with Euler at 1 kHz), and without bias on a moving robot.
It is driven by the gradient actually applied and by the known part of the disturbance (gravity)
only: the rest of w is unknown in practice.
"""

from __future__ import annotations

import numpy as np

from .kernels import observer_step
from .model import plant_model, zoh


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
        gravity: np.ndarray = (0.0, 0.0, 0.0),
        position0: np.ndarray = (0.0, 0.0, 0.0),
        velocity0: np.ndarray = (0.0, 0.0, 0.0),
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

    def reset(self, position: np.ndarray, velocity: np.ndarray = (0.0, 0.0, 0.0)) -> None:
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
