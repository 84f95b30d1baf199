"""The microrobot and its vision system, simulated: exact per-axis dynamics plus disturbances.

Each axis obeys ``p' = v``, ``v' = -a v + b u + w``, integrated exactly over a sample period
with the gradient ``u`` and the disturbance ``w`` held. The vision system measures the position
with white Gaussian noise.
"""

from __future__ import annotations

import numpy as np

from .config import Scenario
from .kernels import plant_step
from .model import plant_model, zoh


class ScenarioSignals:
    """Disturbance and measurement noise of a scenario, reproducible from its seed.

    Draws are made in blocks from two independent streams (uncertainty, noise) spawned from the
    seed, so a run gives the same samples whether it is read all at once or step by step.

    Parameters
    ----------
    scenario : Scenario
    seed : int, optional
        Overrides the scenario's seed.
    block : int
        Samples drawn at a time.
    """

    def __init__(self, scenario: Scenario, *, seed: int | None = None, block: int = 4096) -> None:
        self.scenario = scenario
        seq = np.random.SeedSequence(scenario.seed if seed is None else seed)
        self._rng_d, self._rng_n = (np.random.default_rng(s) for s in seq.spawn(2))
        self._hold = max(1, round(scenario.uncertainty_hold * scenario.sample_rate))
        self._block = int(block)
        self._start = 0
        self._d = np.zeros((0, 3))
        self._n = np.zeros((0, 3))

    def _extend(self, stop: int) -> None:
        s = self.scenario
        while self._start + len(self._d) < stop:
            holds = -(-self._block // self._hold)
            d = self._rng_d.uniform(-1.0, 1.0, (holds, 3)) * s.uncertainty_bound
            d = np.repeat(d, self._hold, axis=0)[: holds * self._hold]
            n = self._rng_n.standard_normal((len(d), 3)) * s.noise_std
            self._d = np.concatenate([self._d, d])
            self._n = np.concatenate([self._n, n])

    def window(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """Disturbance ``w`` [m/s^2] and noise [m] for steps ``start..stop-1``, shape (n, 3)."""
        if start < self._start:
            raise ValueError("signals are read forward only")
        self._extend(stop)
        if start - self._start > 4 * self._block:  # drop what was read long ago
            drop = start - self._start
            self._d, self._n, self._start = self._d[drop:], self._n[drop:], start
        i, j = start - self._start, stop - self._start
        s = self.scenario
        t = np.arange(start, stop)[:, None] * s.dt
        w = s.gravity + s.amplitude * np.sin(s.omega * t + s.phase) + self._d[i:j]
        return w, self._n[i:j]


class MicrorobotPlant:
    """Exact sampled dynamics of the robot on three axes.

    Parameters
    ----------
    a, b : float
        Drag [1/s] and gradient gain [(m/s^2)/(T/m)] (the *true* robot's, which may differ from
        the model the gains were designed for).
    dt : float
        Sample period [s].
    position0, velocity0 : array_like, shape (3,)
    """

    def __init__(
        self,
        a: float,
        b: float,
        dt: float,
        *,
        position0: np.ndarray = (0.0, 0.0, 0.0),
        velocity0: np.ndarray = (0.0, 0.0, 0.0),
    ) -> None:
        A, B, _ = plant_model(a)
        Ad, Bd = zoh(A, B, dt)
        self.coef = np.array([Ad[0, 0], Ad[0, 1], Ad[1, 1], Bd[0, 0], Bd[1, 0]])
        self.b = float(b)
        self.dt = float(dt)
        self.state = np.zeros((3, 2))
        self.state[:, 0] = np.asarray(position0, dtype=float).reshape(3)
        self.state[:, 1] = np.asarray(velocity0, dtype=float).reshape(3)

    @property
    def position(self) -> np.ndarray:
        """True position [m] (a copy)."""
        return self.state[:, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        """True velocity [m/s] (a copy)."""
        return self.state[:, 1].copy()

    def step(self, gradient: np.ndarray, disturbance: np.ndarray) -> None:
        """Advance one period with the applied gradient [T/m] and disturbance [m/s^2] held."""
        plant_step(
            self.coef,
            self.b,
            self.state,
            np.asarray(gradient, dtype=float).reshape(3),
            np.asarray(disturbance, dtype=float).reshape(3),
        )
