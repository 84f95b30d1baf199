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
            if not (math.isfinite(value) and value >= 0.0):
                raise LinkError(f"link {name.removesuffix('_s')} must be >= 0 s, got {value!r}")
        if not (math.isfinite(self.loss) and 0.0 <= self.loss < 1.0):
            raise LinkError(f"link loss must be a share in [0, 1), got {self.loss!r}")

    @property
    def impaired(self) -> bool:
        """Whether the link does anything at all to a frame."""
        return self.delay_s > 0.0 or self.jitter_s > 0.0 or self.loss > 0.0


@dataclass
class LinkStatistics:
    """What a link did: frames in, frames lost, and the delays it held the others for [s]."""

    frames: int = 0
    lost: int = 0
    delays_s: list[float] = field(default_factory=list)

    def as_dict(self) -> dict[str, float | int]:
        d = np.asarray(self.delays_s, dtype=float)
        return {
            "frames": self.frames,
            "lost": self.lost,
            "loss_fraction": self.lost / self.frames if self.frames else 0.0,
            "delay_p50_s": float(np.median(d)) if d.size else 0.0,
            "delay_p99_s": float(np.quantile(d, 0.99)) if d.size else 0.0,
        }

    def summary(self) -> str:
        """One line: frames, frames lost, and the delay's median and p99 [ms]."""
        d = self.as_dict()
        return (
            f"{d['frames']} frames, {d['lost']} lost, delay p50 {d['delay_p50_s'] * 1e3:.3g} ms,"
            f" p99 {d['delay_p99_s'] * 1e3:.3g} ms"
        )


class LinkModel:
    """Draws each frame's fate on one link, from a seeded generator.

    Parameters
    ----------
    properties : LinkProperties
        The link.
    seed : int
        Seed of the link's own generator: the same seed, the same frames lost in the same
        order of arrival.
    """

    def __init__(self, properties: LinkProperties, *, seed: int) -> None:
        self.properties = properties
        self.rng = np.random.default_rng(seed)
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
        self.statistics.delays_s.append(delay)
        return arrival_s + delay


class DelayLine:
    """Frames held until their departure time; among equal times, first in, first out."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, int, bytes]] = []
        self._order = itertools.count()

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, departure_s: float, port: int, frame: bytes) -> None:
        heapq.heappush(self._heap, (departure_s, next(self._order), port, frame))

    def next_departure(self) -> float | None:
        """The earliest departure held [s], or None when empty."""
        return self._heap[0][0] if self._heap else None

    def pop_due(self, now_s: float) -> list[tuple[int, bytes]]:
        """Every (port, frame) whose departure is at or before ``now_s``, in departure order."""
        due: list[tuple[int, bytes]] = []
        while self._heap and self._heap[0][0] <= now_s:
            _, _, port, frame = heapq.heappop(self._heap)
            due.append((port, frame))
        return due
