"""What a network link does to a frame: delays it, jitters the delay, or loses it.

The model is ``tc netem``'s without a distribution table: each frame is held for ``delay``
plus a jitter uniform in ``[-jitter, +jitter]`` (never less than zero), frames may overtake
each other when the jitter is larger than their spacing, and each is lost with probability
``loss``, independently. One link per host port, applied to what the host sends, as netem on
the host's own interface: a frame between two hosts crosses one link, a round trip two.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import MicrorobotError


class LinkError(MicrorobotError):
    """A link property is out of range."""


@dataclass(frozen=True, kw_only=True)
class LinkProperties:
    """Properties of one link.

    Parameters
    ----------
    delay_s : float
        Added one-way delay [s], >= 0.
    jitter_s : float
        Half-width of the uniform jitter around ``delay_s`` [s], >= 0.
    loss : float
        Probability that a frame is lost, in [0, 1).
    """

    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0

    def __post_init__(self) -> None:
        for name in ("delay_s", "jitter_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 10.0):
                raise LinkError(
                    f"link {name.removesuffix('_s')} must be 0-10 s (finite), got {value!r}"
                )
        if not (math.isfinite(self.loss) and 0.0 <= self.loss < 1.0):
            raise LinkError(f"link loss must be a share in [0, 1), got {self.loss!r}")

    @property
    def impaired(self) -> bool:
        """Whether the link does anything at all to a frame."""
        return self.delay_s > 0.0 or self.jitter_s > 0.0 or self.loss > 0.0


#: Resolution of the delay histogram [s], and the longest delay it counts apart.
DELAY_BIN_S = 1e-5
DELAY_RANGE_S = 1.0


@dataclass
class LinkStatistics:
    """What a link did: frames in, frames lost (drawn by the model, or dropped because the
    link's queue was full), and how long the others really took from arrival to departure,
    as a histogram of ``DELAY_BIN_S`` bins (bounded memory however long the run)."""

    frames: int = 0
    lost: int = 0
    overflow: int = 0
    histogram: np.ndarray = field(
        default_factory=lambda: np.zeros(round(DELAY_RANGE_S / DELAY_BIN_S) + 1, dtype=np.int64)
    )

    def record_delay(self, delay_s: float) -> None:
        """Count one frame that left the link ``delay_s`` [s] after it arrived."""
        self.histogram[min(max(int(delay_s / DELAY_BIN_S), 0), self.histogram.size - 1)] += 1

    def delay_quantile(self, q: float) -> float:
        """The ``q`` quantile of the recorded delays [s], to the histogram's bin; 0 if none."""
        counts = np.cumsum(self.histogram)
        if counts[-1] == 0:
            return 0.0
        return float(np.searchsorted(counts, q * counts[-1]) + 0.5) * DELAY_BIN_S

    def as_dict(self) -> dict[str, float | int]:
        return {
            "frames": self.frames,
            "lost": self.lost,
            "overflow": self.overflow,
            "loss_fraction": (self.lost + self.overflow) / self.frames if self.frames else 0.0,
            "delay_p50_s": self.delay_quantile(0.5),
            "delay_p99_s": self.delay_quantile(0.99),
        }

    def summary(self) -> str:
        """One line: frames, frames lost, and the measured delay's median and p99 [ms]."""
        d = self.as_dict()
        full = f" ({d['overflow']} more, the queue full)" if d["overflow"] else ""
        return (
            f"{d['frames']} frames, {d['lost']} lost{full}, delay p50 "
            f"{d['delay_p50_s'] * 1e3:.3g} ms, p99 {d['delay_p99_s'] * 1e3:.3g} ms"
        )


class LinkModel:
    """Draws each frame's fate on one link, from a seeded generator.

    Parameters
    ----------
    properties : LinkProperties
        The link.
    seed : int or sequence of int
        Seed of the link's own generator (``numpy.random.SeedSequence`` entropy): the same
        seed, the same frames lost in the same order of arrival.
    """

    def __init__(self, properties: LinkProperties, *, seed: int | tuple[int, ...]) -> None:
        self.properties = properties
        self.rng = np.random.default_rng(np.random.SeedSequence(seed))
        self.statistics = LinkStatistics()

    def departure(self, arrival_s: float) -> float | None:
        """When a frame that arrived at ``arrival_s`` [s] leaves the link; None if it is lost."""
        p = self.properties
        self.statistics.frames += 1
        if p.loss > 0.0 and self.rng.random() < p.loss:
            self.statistics.lost += 1
            return None
        delay = p.delay_s
        if p.jitter_s > 0.0:
            delay = max(0.0, delay + self.rng.uniform(-p.jitter_s, p.jitter_s))
        return arrival_s + delay


#: Frames a link holds at most, as netem's default ``limit``; more are dropped.
QUEUE_LIMIT = 1000


class DelayLine:
    """Frames held until their departure time; among equal times, first in, first out.
    Each frame keeps its ingress port and its arrival time [s]."""

    def __init__(self, *, limit: int = QUEUE_LIMIT) -> None:
        self._heap: list[tuple[float, int, int, bytes, float]] = []
        self._order = itertools.count()
        self.limit = limit

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, departure_s: float, port: int, frame: bytes, arrival_s: float) -> bool:
        """Hold a frame; False (and the frame dropped) when the line is full."""
        if len(self._heap) >= self.limit:
            return False
        heapq.heappush(self._heap, (departure_s, next(self._order), port, frame, arrival_s))
        return True

    def next_departure(self) -> float | None:
        """The earliest departure held [s], or None when empty."""
        return self._heap[0][0] if self._heap else None

    def pop_due(self, now_s: float) -> list[tuple[int, bytes, float]]:
        """Every (port, frame, arrival) due at or before ``now_s``, in departure order."""
        due: list[tuple[int, bytes, float]] = []
        while self._heap and self._heap[0][0] <= now_s:
            _, _, port, frame, arrival = heapq.heappop(self._heap)
            due.append((port, frame, arrival))
        return due
