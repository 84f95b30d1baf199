"""The loop's timing as a seeded model: camera rate, latency, jitter, dropped frames, stalls.

A live loop meets timing the lock-step graph never shows: a camera slower than the physics, a
latency from exposure to actuation that varies, frames that are lost alone or in runs, a
process that stalls. :class:`TimingModel` describes that timing and :meth:`TimingModel.frames`
turns it, for a run of given length, into a :class:`FrameSchedule`: for every camera frame its
exposure step, whether it reaches the controller, and when the command computed from it acts.
The in-process simulation, the Monte Carlo campaign and the lock-step plant all take their
timing from it, so a real-time failure can be replayed bit for bit from a seed.

Definitions (all times from the start of the run):

* Frame f is exposed at ``t_f = f / camera_rate``, on the physics step ``f * m`` where
  ``m = sample_rate / camera_rate`` must be a whole number (the physics steps at the scenario's
  sample rate; the plant integrates exactly between any two instants).
* The command computed from frame f acts from ``t_f + latency + j_f``, ``j_f`` uniform in
  ``[0, jitter]``, and never before the command of the frame before (actuation is in order).
* Lost frames: a run of ``drop_burst`` consecutive frames is lost, starting at any frame not in
  a run with probability ``p = F / (N (1 - F) + F)`` (F the drop rate, N the burst), so that a
  fraction F of the frames is lost in the long run; with N = 1 each frame is lost alone and
  independently with probability F.
* A stall ``(T, S)``: no frame that would arrive (at ``t_f + latency + j_f``) in ``[T, T + S)``
  arrives.

Plain numpy; no ROS.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import MicrorobotError

#: Default of ``coast_time``: a command acts at most this long after the exposure of the frame
#: it answers [s]; then the coils go to zero until a new command (the actuator's deadline).
DEFAULT_COAST_TIME = 0.1
#: Default of ``max_gap``: after more than this without a frame [s] the observer restarts its
#: position at the measurement instead of correcting.
DEFAULT_MAX_GAP = 0.1


class TimingError(MicrorobotError):
    """A timing model that cannot be run (a rate that does not divide the physics rate, ...)."""


@dataclass(frozen=True)
class Stall:
    """Nothing arrives for ``duration_s`` seconds from ``start_s`` [s]."""

    start_s: float
    duration_s: float

    @classmethod
    def parse(cls, text: str) -> Stall:
        """``"T:S"`` (seconds) as a :class:`Stall`; :class:`TimingError` naming the text."""
        start, sep, duration = text.partition(":")
        try:
            stall = cls(float(start), float(duration))
        except ValueError:
            raise TimingError(f"stall {text!r}: expected T:S in seconds, e.g. 20:0.5") from None
        if not sep or not (math.isfinite(stall.start_s) and math.isfinite(stall.duration_s)):
            raise TimingError(f"stall {text!r}: expected T:S in seconds, e.g. 20:0.5")
        if stall.start_s < 0.0 or stall.duration_s <= 0.0:
            raise TimingError(f"stall {text!r}: T must be >= 0 and S > 0")
        return stall


@dataclass(frozen=True)
class FrameSchedule:
    """What happens to every camera frame of a run.

    Attributes
    ----------
    exposure_step : ndarray of int64, shape (n,)
        The physics step each frame is exposed on.
    delivered : ndarray of bool, shape (n,)
        Whether the frame reaches the observer and the controller.
    act_s : ndarray of float, shape (n,)
        When the command computed from the frame acts [s] from the start (defined for every
        frame; a lost frame has no command).
    period_steps : int
        Physics steps per camera frame.
    dt : float
        The physics step [s].
    """

    exposure_step: np.ndarray
    delivered: np.ndarray
    act_s: np.ndarray
    period_steps: int
    dt: float

    def __len__(self) -> int:
        return len(self.exposure_step)

    @property
    def lost_fraction(self) -> float:
        """Share of the frames that never arrived."""
        return float(1.0 - self.delivered.mean()) if len(self) else 0.0

    def longest_gap(self) -> int:
        """The most consecutive frames lost [frames]."""
        longest = run = 0
        for ok in self.delivered.tolist():
            run = 0 if ok else run + 1
            longest = max(longest, run)
        return longest


@dataclass(frozen=True)
class TimingModel:
    """The timing a loop runs under (see the module docstring for the definitions).

    Parameters
    ----------
    camera_rate_hz : float or None
        Frames per second; None: one frame per physics step.
    latency_s : float
        Exposure-to-actuation latency [s].
    jitter_s : float
        Extra latency, uniform in ``[0, jitter_s]`` per frame [s].
    drop_rate : float
        Long-run share of frames lost, in [0, 1).
    drop_burst : int
        Frames lost in a row each time.
    stalls : sequence of Stall
        Intervals in which nothing arrives.
    seed : int
        Seed of the jitter and of the losses.
    """

    camera_rate_hz: float | None = None
    latency_s: float = 0.0
    jitter_s: float = 0.0
    drop_rate: float = 0.0
    drop_burst: int = 1
    stalls: tuple[Stall, ...] = field(default_factory=tuple)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.camera_rate_hz is not None and not (
            math.isfinite(self.camera_rate_hz) and self.camera_rate_hz > 0.0
        ):
            raise TimingError(f"camera rate must be positive, got {self.camera_rate_hz!r}")
        for name in ("latency_s", "jitter_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise TimingError(f"{name.removesuffix('_s')} must be >= 0 s, got {value!r}")
        if not (0.0 <= self.drop_rate < 1.0):
            raise TimingError(f"drop rate must be in [0, 1), got {self.drop_rate!r}")
        if int(self.drop_burst) != self.drop_burst or self.drop_burst < 1:
            raise TimingError(f"drop burst must be a whole number >= 1, got {self.drop_burst!r}")
        object.__setattr__(self, "stalls", tuple(self.stalls))

    @property
    def nominal(self) -> bool:
        """No latency, jitter, loss or stall (whatever the camera rate)."""
        return (
            self.latency_s == 0.0
            and self.jitter_s == 0.0
            and self.drop_rate == 0.0
            and not self.stalls
        )

    def period_steps(self, sample_rate: float) -> int:
        """Physics steps per frame at ``sample_rate`` [Hz]; :class:`TimingError` if the camera
        rate does not divide it."""
        if self.camera_rate_hz is None:
            return 1
        ratio = sample_rate / self.camera_rate_hz
        steps = round(ratio)
        if steps > 10**7:
            raise TimingError(
                f"camera rate {self.camera_rate_hz:g} Hz: more than 10^7 physics steps a frame"
            )
        if steps < 1 or abs(ratio - steps) > 1e-9 * ratio:
            raise TimingError(
                f"camera rate {self.camera_rate_hz:g} Hz must divide the physics rate "
                f"{sample_rate:g} Hz (1000 Hz: 1000, 500, 250, 200, 125, 100, ... Hz)"
            )
        return steps

    def frame_period(self, sample_rate: float) -> float:
        """Time between frames [s]."""
        return self.period_steps(sample_rate) / sample_rate

    def frames(self, n_steps: int, sample_rate: float) -> FrameSchedule:
        """The schedule of every frame exposed in the first ``n_steps`` physics steps."""
        m = self.period_steps(sample_rate)
        n = -(-int(n_steps) // m)
        stream = FrameStream(self, sample_rate)
        parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        while sum(len(p[0]) for p in parts) < n:
            parts.append(stream.next_block())
        exposure, delivered, act = (
            (np.concatenate([p[i] for p in parts])[:n] for i in range(3))
            if parts
            else (np.zeros(0, np.int64), np.zeros(0, bool), np.zeros(0))
        )
        return FrameSchedule(exposure, delivered, act, m, 1.0 / sample_rate)


#: Frames drawn per block of a :class:`FrameStream` (each block from its own seed).
BLOCK_FRAMES = 4096


class FrameStream:
    """The frames of a :class:`TimingModel`, block after block, for a run of any length.

    Block ``j`` (frames ``j B`` to ``(j + 1) B - 1``, ``B = BLOCK_FRAMES``) draws its jitter
    and its losses from ``SeedSequence([seed, j])``; a run of lost frames and the order of
    actuation carry over from one block to the next. :meth:`TimingModel.frames` is the same
    stream cut to a length, so a lock-step plant that draws block by block and an in-process
    run of fixed length get the same frames.
    """

    def __init__(self, model: TimingModel, sample_rate: float) -> None:
        self.model = model
        self.period_steps = model.period_steps(sample_rate)
        self.dt = 1.0 / sample_rate
        self.block = 0
        self._last_act = -math.inf
        self._burst_left = 0

    def next_block(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(exposure step, delivered, act time [s]) of the next ``BLOCK_FRAMES`` frames."""
        model, B = self.model, BLOCK_FRAMES
        first = self.block * B
        rng_jitter, rng_drop = (
            np.random.default_rng(s)
            for s in np.random.SeedSequence([int(model.seed), self.block]).spawn(2)
        )
        self.block += 1
        exposure = (first + np.arange(B, dtype=np.int64)) * self.period_steps
        act = exposure * self.dt + model.latency_s
        if model.jitter_s > 0.0:
            act = act + rng_jitter.uniform(0.0, model.jitter_s, B)
        act = np.maximum.accumulate(np.maximum(act, self._last_act))
        self._last_act = float(act[-1])
        delivered = self._losses(B, rng_drop)
        for stall in model.stalls:
            delivered &= ~((act >= stall.start_s) & (act < stall.start_s + stall.duration_s))
        return exposure, delivered, act

    def _losses(self, n: int, rng: np.random.Generator) -> np.ndarray:
        delivered = np.ones(n, dtype=bool)
        rate = self.model.drop_rate
        if rate == 0.0:
            return delivered
        burst = int(self.model.drop_burst)
        p = rate / (burst * (1.0 - rate) + rate)
        draws = rng.random(n)
        f = 0
        while f < n:
            if self._burst_left > 0:
                take = min(self._burst_left, n - f)
                delivered[f : f + take] = False
                self._burst_left -= take
                f += take
            elif draws[f] < p:
                self._burst_left = burst
            else:
                f += 1
        return delivered


def parse_stalls(texts: Sequence[str] | None) -> tuple[Stall, ...]:
    """Stalls from ``--stall T:S`` options (none: no stall)."""
    return tuple(Stall.parse(t) for t in texts or ())


def add_timing_arguments(p) -> None:
    """The timing options shared by ``simulate``, ``montecarlo`` and ``scripts/run_graph``."""
    g = p.add_argument_group("timing (camera, latency, losses, stalls)")
    g.add_argument(
        "--camera-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="camera frames per second; must divide the physics rate (default: one frame per "
        "physics step)",
    )
    g.add_argument(
        "--latency", type=float, default=0.0, metavar="S", help="exposure to actuation [s]"
    )
    g.add_argument(
        "--jitter",
        type=float,
        default=0.0,
        metavar="S",
        help="extra latency, uniform in [0, S] per frame [s]",
    )
    g.add_argument(
        "--drop-rate",
        type=float,
        default=0.0,
        metavar="F",
        help="long-run share of frames lost, in [0, 1)",
    )
    g.add_argument(
        "--drop-burst", type=int, default=1, metavar="N", help="frames lost in a row each time"
    )
    g.add_argument(
        "--stall",
        action="append",
        default=[],
        metavar="T:S",
        help="nothing arrives for S seconds from time T (repeatable)",
    )


def timing_from_arguments(args, *, seed: int) -> TimingModel:
    """The :class:`TimingModel` of parsed :func:`add_timing_arguments` options."""
    return TimingModel(
        camera_rate_hz=args.camera_rate,
        latency_s=args.latency,
        jitter_s=args.jitter,
        drop_rate=args.drop_rate,
        drop_burst=args.drop_burst,
        stalls=parse_stalls(args.stall),
        seed=seed,
    )


def describe(timing: TimingModel, sample_rate: float) -> str:
    """One line for people: the camera, latency, losses and stalls of a run."""
    rate = timing.camera_rate_hz or sample_rate
    parts = [f"camera {rate:g} Hz", f"latency {timing.latency_s * 1e3:g} ms"]
    if timing.jitter_s:
        parts.append(f"jitter {timing.jitter_s * 1e3:g} ms")
    if timing.drop_rate:
        parts.append(f"{timing.drop_rate * 100:g} % frames lost (runs of {timing.drop_burst})")
    for s in timing.stalls:
        parts.append(f"stall {s.duration_s * 1e3:g} ms at {s.start_s:g} s")
    return ", ".join(parts)
