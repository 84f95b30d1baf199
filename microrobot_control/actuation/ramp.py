"""Soft start, ramp down and slew limits of the actuation stage (no rclpy).

* :class:`ArmingLevel`: the coil driver's level s in [0, 1], which scales the bias field and the
  gradient limit. It moves toward its target (1 armed, 0 disarmed or faulted) at 1/``ramp_time``
  per second of the times it is given (stamps: the same in lock-step and in wall time), so that
  activation brings the currents up and a fault or a deactivation brings them down, never as a
  step.
* :func:`slew_limit`: each coil's current moves by at most what its supply can drive through its
  inductance in the interval, dI/dt <= (V - R |I|) / L (the voltage left once the resistive drop
  is paid). A coil without an inductance in its file is not limited.
* :func:`limit_rate`: the same for a vector (the gradient-only stage), at a fixed rate.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import MicrorobotError


class RampError(MicrorobotError):
    """A ramp time or slew rate that is not a positive finite number."""


class ArmingLevel:
    """A level in [0, 1] that follows its target at a bounded rate, on stamps [ns].

    Parameters
    ----------
    ramp_time : float
        Seconds from 0 to 1 (or back). 0: the level jumps to its target.
    level : float, keyword-only
        Start level (default 0: disarmed).
    """

    def __init__(self, ramp_time: float, *, level: float = 0.0) -> None:
        if not (math.isfinite(ramp_time) and ramp_time >= 0.0):
            raise RampError(f"ramp_time must be >= 0 [s], got {ramp_time!r}")
        self.ramp_time = float(ramp_time)
        self.level = float(level)
        self.target = float(level)
        self._at: int | None = None

    def aim(self, target: float, stamp: int) -> None:
        """Move toward ``target`` (0 or 1) from ``stamp`` [ns] on."""
        self.advance(stamp)
        self.target = float(target)

    def jump(self, level: float, stamp: int | None = None) -> None:
        """Set the level at once (a session that starts armed)."""
        self.level = self.target = float(level)
        self._at = stamp

    def advance(self, stamp: int) -> float:
        """The level at ``stamp`` [ns]; times before the last one given do not move it."""
        if self._at is None or self.ramp_time == 0.0:
            if self.ramp_time == 0.0:
                self.level = self.target
            self._at = stamp
            return self.level
        dt = (stamp - self._at) * 1e-9
        if dt > 0.0:
            step = dt / self.ramp_time
            if self.level < self.target:
                self.level = min(self.target, self.level + step)
            else:
                self.level = max(self.target, self.level - step)
            self._at = stamp
        return self.level

    @property
    def settled(self) -> bool:
        return self.level == self.target


def slew_limit(
    previous: np.ndarray,
    wanted: np.ndarray,
    dt_s: float,
    *,
    inductance: np.ndarray,
    supply_voltage: np.ndarray,
    resistance: np.ndarray,
) -> tuple[np.ndarray, bool]:
    """Currents [A] reachable from ``previous`` toward ``wanted`` in ``dt_s`` [s].

    Each coil moves by at most (V - R |I|) dt / L (at least 0); a coil with inductance 0 or
    NaN moves freely. Returns the currents and whether any coil was held back.
    """
    if dt_s <= 0.0:
        return previous.copy(), bool((previous != wanted).any())
    headroom = np.maximum(supply_voltage - resistance * np.abs(previous), 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        step = np.where(inductance > 0.0, headroom * dt_s / inductance, np.inf)
    limited = np.clip(wanted, previous - step, previous + step)
    return limited, bool((limited != wanted).any())


def limit_rate(
    previous: np.ndarray, wanted: np.ndarray, dt_s: float, rate: float
) -> tuple[np.ndarray, bool]:
    """``wanted`` moved from ``previous`` by at most ``rate * dt_s`` per component (rate 0 or
    inf: no limit). Returns the vector and whether it was held back."""
    if rate <= 0.0 or math.isinf(rate):
        return wanted.copy(), False
    step = rate * max(dt_s, 0.0)
    limited = np.clip(wanted, previous - step, previous + step)
    return limited, bool((limited != wanted).any())
