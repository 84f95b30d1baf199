"""A periodic host loop's time base: cycles on a grid of absolute deadlines, stamped on it.

The Falcon's host loop runs at 1 kHz on a machine that does not always let it: a cycle wakes
late, or a stall of tens of milliseconds swallows several. Stamping each sample with the wall
time it happened to run at, while the reference filter advanced a fixed period per cycle, made
a session's positions and velocities disagree with its stamps by 100 % and more.
:class:`DeadlineGrid` makes the time base explicit: cycle j is due at ``origin + j period`` and
is stamped with that time; a loop that wakes late takes the latest cycle that is due (no burst
of catch-up cycles) and reports how long it has been since the last one it took, so a missed
cycle becomes a longer step, not a lost one.

Plain Python, no rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import floor, isfinite


@dataclass(frozen=True)
class Cycle:
    """One cycle of the loop.

    Attributes
    ----------
    index : int
        j, the cycle's place on the grid (0 at the origin).
    stamp_ns : int
        Its stamp [ns]: the stamp origin plus ``j`` periods.
    elapsed_s : float
        Time since the last cycle taken [s], a whole number of periods (the first cycle: one).
    missed : int
        Cycles between the last one taken and this one that never ran.
    """

    index: int
    stamp_ns: int
    elapsed_s: float
    missed: int


class DeadlineGrid:
    """Cycles due every ``period_s`` from ``origin_s``, stamped from ``stamp_origin_ns``.

    Parameters
    ----------
    period_s : float
        The loop's period [s].
    origin_s : float
        When cycle 0 is due, on the clock the loop reads (``time.monotonic()``) [s].
    stamp_origin_ns : int
        The stamp of cycle 0 [ns] (the ROS clock at the origin).

    Examples
    --------
    >>> grid = DeadlineGrid(0.001, origin_s=10.0, stamp_origin_ns=5_000_000_000)
    >>> grid.take(10.0).stamp_ns
    5000000000
    >>> cycle = grid.take(10.0042)  # woke 3 cycles late
    >>> cycle.index, cycle.stamp_ns, round(cycle.elapsed_s, 9), cycle.missed
    (4, 5004000000, 0.004, 3)
    >>> round(grid.wait_s(10.0042), 6)  # until cycle 5 is due
    0.0008
    """

    def __init__(self, period_s: float, *, origin_s: float, stamp_origin_ns: int) -> None:
        period_s = float(period_s)
        if not (isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be positive and finite, got {period_s!r}")
        self.period_s = period_s
        self.origin_s = float(origin_s)
        self.stamp_origin_ns = int(stamp_origin_ns)
        self.last: int | None = None  #: index of the last cycle taken
        self.missed = 0  #: cycles that never ran, in all

    def due(self, now_s: float) -> int:
        """Index of the latest cycle due at ``now_s`` (-1 before the origin)."""
        # a wake-up a hair before its deadline (timer granularity) counts as on it
        return floor((now_s - self.origin_s) / self.period_s + 1e-6)

    def take(self, now_s: float) -> Cycle:
        """The cycle to run now: the latest one due, and at least the one after the last."""
        index = self.due(now_s)
        if self.last is not None:
            index = max(index, self.last + 1)
            elapsed = index - self.last
        else:
            index = max(index, 0)
            elapsed = 1
        missed = elapsed - 1
        self.missed += missed
        self.last = index
        return Cycle(
            index=index,
            stamp_ns=self.stamp_origin_ns + round(index * self.period_s * 1e9),
            elapsed_s=elapsed * self.period_s,
            missed=missed,
        )

    def wait_s(self, now_s: float) -> float:
        """Time from ``now_s`` until the cycle after the last one taken is due [s], >= 0."""
        following = 0 if self.last is None else self.last + 1
        return max(0.0, self.origin_s + following * self.period_s - now_s)
