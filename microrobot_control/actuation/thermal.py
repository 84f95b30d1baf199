"""Coil heating: a first-order thermal model per coil and the current derating it implies.

Pure numpy (no ROS). Temperatures in degrees Celsius [C], currents [A], power [W], energy [J].

Model
    Each coil is one lumped copper mass: ``C dT/dt = I^2 R - (T - T_amb) / R_th`` with heat
    capacity C [J/K], resistance R [Ohm] (held constant: the coil file quotes it warm) and
    thermal resistance to ambient R_th [K/W]. With the current held over a step dt (a
    zero-order hold, as the amplifiers do between commands) the update is exact:

        T+ = T_ss + (T - T_ss) exp(-dt / tau),   T_ss = T_amb + I^2 R R_th,   tau = R_th C,

    computed as ``T + (T_ss - T) * (-expm1(-dt / tau))`` so that a 1 ms step of a 20-minute time
    constant keeps its digits. From T_amb, a held current gives the analytic step response
    T(t) = T_amb + I^2 R R_th (1 - exp(-t / tau)) to round-off (test/test_thermal.py: 1e-9).

Derating
    The current limit of coil k is ``I_max,k * clamp((T_max - T) / (T_max - T_derate), 0, 1)``:
    full up to `derate_start`, falling linearly to zero at `max_temperature`. Linear in T, so
    the allowed heating I^2 R falls quadratically and the coil settles below T_max under any
    request. `status` is ``ok`` below every coil's derate_start, ``warn`` once any coil derates
    (T > derate_start) and ``error`` once any coil reaches its max_temperature (limit zero).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .coils import CoilSystem

STATUS_OK = "ok"
STATUS_WARN = "warn"
STATUS_ERROR = "error"


class ThermalModel:
    """Copper temperatures of a coil set under the currents actually driven.

    Parameters
    ----------
    coils : CoilSystem
        Resistances, thermal resistances, heat capacities, temperatures and current ratings.
    dt : float
        Step [s]: every `step` holds its currents for dt.
    temperatures : array_like, shape (k,), optional
        Initial temperatures [C] (default: each coil's ambient temperature).

    Raises
    ------
    ValueError
        Non-positive dt or bad initial temperatures.
    """

    def __init__(self, coils: CoilSystem, *, dt: float, temperatures: Any = None) -> None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be positive, got {dt!r}")
        self.coils = coils
        self.names = coils.names
        self.dt = float(dt)
        cs = coils.coils
        self.n = len(cs)
        self.resistance = np.array([c.resistance for c in cs])
        self.thermal_resistance = np.array([c.thermal_resistance for c in cs])
        self.heat_capacity = np.array([c.heat_capacity for c in cs])
        self.ambient = np.array([c.ambient_temperature for c in cs])
        self.max_temperature = np.array([c.max_temperature for c in cs])
        self.derate_start = np.array([c.derate_start for c in cs])
        self.rated_limits = np.array([c.current_limit for c in cs])
        tau = self.thermal_resistance * self.heat_capacity
        self.time_constant = tau
        # T+ = T + g (T_amb - T) + g R R_th I^2, g = 1 - exp(-dt / tau) (expm1: no cancellation).
        self._gain = -np.expm1(-self.dt / tau)
        self._heat_gain = self._gain * self.resistance * self.thermal_resistance
        self._joule = self.resistance * self.dt
        self._span = self.max_temperature - self.derate_start
        self._limit_slope = self.rated_limits / self._span
        self._limit_top = self._limit_slope * self.max_temperature
        self.reset(temperatures)

    def reset(self, temperatures: Any = None) -> None:
        """Restart from `temperatures` [C] (default ambient), clearing energy, peaks and times."""
        if temperatures is None:
            t = self.ambient.copy()
        else:
            t = np.array(temperatures, dtype=float)
            if t.shape != (self.n,) or not np.all(np.isfinite(t)):
                raise ValueError(f"temperatures must be {self.n} finite numbers, got {t.tolist()}")
        self._t = t
        self._energy = np.zeros(self.n)
        self._peak = t.copy()
        self._derated = np.zeros(self.n)
        self.elapsed = 0.0
        self.steps = 0

    # -- stepping --------------------------------------------------------------------------------

    def step(self, currents: Any) -> np.ndarray:
        """Hold `currents` for one dt and return the temperatures at its end.

        Parameters
        ----------
        currents : array_like, shape (k,)
            Coil currents [A] (the allocator's output, what the amplifiers drive).

        Returns
        -------
        numpy.ndarray
            Temperatures (k,) [C] (a copy).

        Raises
        ------
        ValueError
            Mis-shaped or non-finite currents.
        """
        i = np.asarray(currents, dtype=float)
        if i.shape != (self.n,):
            raise ValueError(f"currents must have shape ({self.n},), got {i.shape}")
        # One dot product checks them all (a NaN or an inf poisons it); it also rejects
        # currents beyond 1e154 A, which are no less wrong.
        if not math.isfinite(float(np.dot(i, i))):
            raise ValueError(f"currents must be finite, got {i.tolist()}")
        i2 = i * i
        t = self._t
        t += self._gain * (self.ambient - t) + self._heat_gain * i2
        self._energy += self._joule * i2
        np.maximum(self._peak, t, out=self._peak)
        np.add(self._derated, self.dt, out=self._derated, where=t > self.derate_start)
        self.elapsed += self.dt
        self.steps += 1
        return t.copy()

    def steady_state(self, currents: Any) -> np.ndarray:
        """Temperatures (k,) [C] the coils settle at under held `currents` (k,) [A]."""
        i = np.asarray(currents, dtype=float).reshape(self.n)
        return self.ambient + i * i * self.resistance * self.thermal_resistance

    # -- state -----------------------------------------------------------------------------------

    @property
    def temperatures(self) -> np.ndarray:
        """Present temperatures (k,) [C]."""
        return self._t.copy()

    @property
    def peak_temperatures(self) -> np.ndarray:
        """Highest temperature of each coil since the last reset (k,) [C]."""
        return self._peak.copy()

    @property
    def energy(self) -> np.ndarray:
        """Joule heat of each coil since the last reset, sum of I^2 R dt (k,) [J]."""
        return self._energy.copy()

    @property
    def total_energy(self) -> float:
        """Joule heat of all coils since the last reset [J]."""
        return float(self._energy.sum())

    @property
    def time_derated(self) -> np.ndarray:
        """Time each coil ended a step above its derate_start (k,) [s]."""
        return self._derated.copy()

    def derating(self) -> np.ndarray:
        """Fraction of the rated current each coil may carry now (k,), in [0, 1]."""
        return np.minimum(np.maximum((self.max_temperature - self._t) / self._span, 0.0), 1.0)

    def current_limits(self) -> np.ndarray:
        """Current limits for the next step (k,) [A]: rating x `derating` (pass to allocate)."""
        # rating (T_max - T) / span, clamped to [0, rating]: four numpy calls, not six.
        limits = self._limit_slope * self._t
        np.subtract(self._limit_top, limits, out=limits)
        np.maximum(limits, 0.0, out=limits)
        return np.minimum(limits, self.rated_limits, out=limits)

    def status(self) -> str:
        """``ok``, ``warn`` (a coil derates: T > derate_start) or ``error`` (a coil at T_max)."""
        if np.any(self._t >= self.max_temperature):
            return STATUS_ERROR
        if np.any(self._t > self.derate_start):
            return STATUS_WARN
        return STATUS_OK

    def message(self) -> str:
        """One line for diagnostics: the status and the coil that matters most."""
        level = self.status()
        # The coil closest to (or furthest past) its maximum, in units of its derating span.
        k = int(np.argmax((self._t - self.derate_start) / self._span))
        name, temp = self.names[k], float(self._t[k])
        if level == STATUS_ERROR:
            return (
                f"{level}: {name} at {temp:.1f} C, at or above its maximum "
                f"{self.max_temperature[k]:g} C: current limit 0"
            )
        if level == STATUS_WARN:
            return (
                f"{level}: {name} at {temp:.1f} C (derating from {self.derate_start[k]:g} C), "
                f"limit {100.0 * self.derating()[k]:.0f} % of {self.rated_limits[k]:g} A"
            )
        return f"{level}: warmest relative to its derating, {name} at {temp:.1f} C"
