"""Built-in smooth 3D reference trajectories (desired position and its two derivatives)."""

from __future__ import annotations

import numpy as np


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
        start: np.ndarray,
        *,
        amplitude: np.ndarray = (2.0e-3, 1.5e-3, 1.0e-3),
        omega: np.ndarray = (0.31, 0.43, 0.23),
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
