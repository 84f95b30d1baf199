"""The microrobot and its vision system, simulated: exact per-axis dynamics plus disturbances.

Each axis obeys ``p' = v``, ``v' = -a v + b u + w``, integrated exactly over a sample period
with the gradient ``u`` and the disturbance ``w`` held. The vision system measures the position
with white Gaussian noise.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from ..config import Scenario
from ..kernels import (
    TIMELINE_CAPACITY,
    plant_step,
    timeline_at_c,
    timeline_propagate_c,
    timeline_prune_c,
    timeline_push_c,
)
from ..model import plant_model, zoh
from .wall import WallModel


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
        have = self._start + len(self._d)
        if have >= stop:
            return
        # Whole blocks, drawn in one call: a stream drawn in one call or block by block gives
        # the same samples, and one call (and one concatenation) is several times faster.
        blocks = -(-(stop - have) // self._block)
        holds = blocks * -(-self._block // self._hold)
        d = self._rng_d.uniform(-1.0, 1.0, (holds, 3))
        d *= s.uncertainty_bound
        if self._hold > 1:
            d = np.repeat(d, self._hold, axis=0)
        n = self._rng_n.standard_normal((len(d), 3))
        n *= s.noise_std
        self._d = np.concatenate([self._d, d]) if len(self._d) else d
        self._n = np.concatenate([self._n, n]) if len(self._n) else n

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
    wall : WallModel, optional
        The vessel the robot moves in: wall contact after every step, and near-wall forces
        added to the disturbance when the wall settings enable them.
    """

    def __init__(
        self,
        a: float,
        b: float,
        dt: float,
        *,
        position0: ArrayLike = (0.0, 0.0, 0.0),
        velocity0: ArrayLike = (0.0, 0.0, 0.0),
        wall: WallModel | None = None,
    ) -> None:
        A, B, _ = plant_model(a)
        Ad, Bd = zoh(A, B, dt)
        self.coef = np.array([Ad[0, 0], Ad[0, 1], Ad[1, 1], Bd[0, 0], Bd[1, 0]])
        self.a = float(a)
        self.b = float(b)
        self.dt = float(dt)
        self.state = np.zeros((3, 2))
        self.state[:, 0] = np.asarray(position0, dtype=float).reshape(3)
        self.state[:, 1] = np.asarray(velocity0, dtype=float).reshape(3)
        self.wall = wall
        self.clearance = math.nan  # [m] after the last step (NaN without a vessel)
        self.in_contact = False
        if wall is not None:
            wall.check_start(self.state[:, 0])
            self.clearance = float(wall.clearance(self.state[:, 0].reshape(1, 3))[0])

    @property
    def position(self) -> np.ndarray:
        """True position [m] (a copy)."""
        return self.state[:, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        """True velocity [m/s] (a copy)."""
        return self.state[:, 1].copy()

    def step_through(
        self, actuation: ActuationTimeline, t0_ns: int, dt_ns: int, disturbance: np.ndarray
    ) -> None:
        """Advance ``dt_ns`` from ``t0_ns`` [ns] with the gradient of ``actuation`` as it
        switches (exactly, piece by piece: the in-process simulation's arithmetic) and the
        disturbance [m/s^2] held; the wall as in :meth:`step`."""
        w = np.asarray(disturbance, dtype=float).reshape(3)
        if self.wall is not None and self.wall.settings.near_wall_forces:
            w = w + self.wall.near_wall_acceleration(self.state)
        actuation.propagate(self.state, self.a, self.b, w, t0_ns, t0_ns + dt_ns)
        if self.wall is not None:
            self.clearance, self.in_contact = self.wall.contact(self.state)

    def step(self, gradient: np.ndarray, disturbance: np.ndarray) -> None:
        """Advance one period with the applied gradient [T/m] and disturbance [m/s^2] held."""
        w = np.asarray(disturbance, dtype=float).reshape(3)
        if self.wall is not None and self.wall.settings.near_wall_forces:
            w = w + self.wall.near_wall_acceleration(self.state)
        plant_step(self.coef, self.b, self.state, np.asarray(gradient, dtype=float).reshape(3), w)
        if self.wall is not None:
            self.clearance, self.in_contact = self.wall.contact(self.state)


class TimelineFullError(RuntimeError):
    """More gradients on their way to the coils than an :class:`ActuationTimeline` holds."""


class ActuationTimeline:
    """The gradients that act on the robot, each from its switch instant [ns] until the next
    one or its deadline (then zero): the coils as the in-process simulation models them
    (the same ring and kernels, :func:`microrobot_control.kernels.timeline_push`)."""

    def __init__(self, capacity: int = TIMELINE_CAPACITY) -> None:
        self.switch = np.zeros(capacity, dtype=np.int64)
        self.deadline = np.zeros(capacity, dtype=np.int64)
        self.value = np.zeros((capacity, 3))
        self.state = np.zeros(2, dtype=np.int64)
        self._u = np.zeros(3)
        self._acc = np.zeros(3)

    def push(self, t_switch: int, t_deadline: int, gradient: np.ndarray) -> None:
        """``gradient`` [T/m] acts from ``t_switch`` until ``t_deadline`` [ns]; switch instants
        must not decrease."""
        u = np.asarray(gradient, dtype=float).reshape(3)
        if not timeline_push_c(
            self.switch, self.deadline, self.value, self.state, int(t_switch), int(t_deadline), u
        ):
            raise TimelineFullError(f"more than {len(self.switch)} gradients on their way")

    def at(self, t_ns: int) -> np.ndarray:
        """The gradient acting at ``t_ns`` [T/m]."""
        out = np.zeros(3)
        timeline_at_c(self.switch, self.deadline, self.value, self.state, int(t_ns), out)
        return out

    def propagate(self, x, a, b, base, t0_ns: int, t1_ns: int) -> None:
        """Move ``x`` (3, 2) exactly from ``t0_ns`` to ``t1_ns`` under ``b u(t) + base``."""
        timeline_prune_c(self.switch, self.state, int(t0_ns))
        timeline_propagate_c(
            self.switch,
            self.deadline,
            self.value,
            self.state,
            x,
            a,
            b,
            base,
            int(t0_ns),
            int(t1_ns),
            self._u,
            self._acc,
        )
