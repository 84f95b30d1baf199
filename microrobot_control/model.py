"""Per-axis linear models of the microrobot (paper Eq. 7-16 and 33-35).

Each axis obeys ``p' = v``, ``v' = -a v + b u + w`` with the gradient ``u`` [T/m] and the
disturbance acceleration ``w`` [m/s^2]. With the feed-forward ``u = (u_bar + a p_d' + p_d'')/b``
the tracking error ``e = p - p_d`` obeys ``e'' = -a e' + u_bar + w``; the controller works on the
augmented error ``X~ = [e, e', integral of e]``.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import cont2discrete

__all__ = [
    "error_model",
    "plant_model",
    "zoh",
]


def _check_a(a: float) -> float:
    a = float(a)
    if not np.isfinite(a) or a <= 0.0:
        raise ValueError(f"drag coefficient a must be positive and finite, got {a!r}")
    return a


def plant_model(a: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position-velocity model of one axis driven by an acceleration.

    Parameters
    ----------
    a : float
        Drag coefficient [1/s].

    Returns
    -------
    A : ndarray, shape (2, 2)
        ``[[0, 1], [0, -a]]`` on the state ``[p, v]`` (m, m/s).
    B : ndarray, shape (2, 1)
        ``[[0], [1]]``: input is an acceleration [m/s^2] (``b u`` or ``w``).
    C : ndarray, shape (1, 2)
        ``[[1, 0]]``: the position is measured.
    """
    a = _check_a(a)
    A = np.array([[0.0, 1.0], [0.0, -a]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    return A, B, C


def error_model(a: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Augmented tracking-error model with integral action (paper Eq. 34-35).

    Parameters
    ----------
    a : float
        Drag coefficient [1/s].

    Returns
    -------
    A : ndarray, shape (3, 3)
        ``A~`` on ``X~ = [e, e', integral of e]`` (m, m/s, m s).
    B : ndarray, shape (3, 1)
        ``B~``: the auxiliary control ``u_bar`` [m/s^2] enters the velocity error.
    E : ndarray, shape (3, 1)
        ``E~``: the disturbance ``w`` [m/s^2] enters the velocity error.
    """
    a = _check_a(a)
    A = np.array([[0.0, 1.0, 0.0], [0.0, -a, 0.0], [1.0, 0.0, 0.0]])
    B = np.array([[0.0], [1.0], [0.0]])
    return A, B, B.copy()


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ``x' = A x + B u``.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    dt : float
        Sample period [s].

    Returns
    -------
    Ad, Bd : ndarray
        ``x[k+1] = Ad x[k] + Bd u[k]`` with ``u`` held over each period.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float)
    if B.ndim == 1:
        B = B[:, None]
    n, m = A.shape[0], B.shape[1]
    if A.shape != (n, n) or B.shape[0] != n:
        raise ValueError(f"incompatible shapes A {A.shape} and B {B.shape}")
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"sample period must be positive, got {dt!r}")
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(n), np.zeros((n, m))), dt, method="zoh")
    return Ad, Bd
