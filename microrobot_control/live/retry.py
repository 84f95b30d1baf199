"""When a lock-step step goes unanswered: publish it again, backing off (no rclpy).

The plant publishes a frame and waits for its applied gradient. A frame lost on the way (a
late-matched subscriber, a reader that fell behind) is published again once ``period`` has
passed without anything going out; while nothing new goes out the interval doubles, up to
``cap``, so that a slow chain is not flooded with copies (2 ms retries on a loaded machine
made the recorder lose 345 frames). Anything new going out restores ``period``.
"""

from __future__ import annotations


class RetryBackoff:
    """Retry timing on one wall clock [s].

    Parameters
    ----------
    period : float
        The first retry interval [s] (> 0).
    cap : float
        The longest interval [s]; ``period`` if that is longer.
    """

    def __init__(self, period: float, cap: float) -> None:
        if not period > 0.0:
            raise ValueError(f"retry period must be > 0 s, got {period!r}")
        self.period = float(period)
        self.cap = max(self.period, float(cap))
        self.wait = self.period  # the current interval [s]
        self.last_sent = 0.0  # when anything last went out [s]

    def sent(self, now: float, *, again: bool = False) -> None:
        """Something went out at ``now``; a new frame (not ``again``) restores ``period``."""
        if not again:
            self.wait = self.period
        self.last_sent = now

    def due(self, now: float) -> bool:
        """Whether the unanswered frames are to go out again at ``now``."""
        return now - self.last_sent > self.wait

    def retried(self, now: float) -> None:
        """The unanswered frames went out again at ``now``: wait twice as long next time."""
        self.last_sent = now
        self.wait = min(2.0 * self.wait, self.cap)
