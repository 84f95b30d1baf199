"""The controller's reference samples by stamp: p_d, p_d', p_d'' at any time (no rclpy)."""

from __future__ import annotations

import bisect

import numpy as np


class ReferenceBuffer:
    """Reference samples by stamp, interpolated at any time inside their span."""

    def __init__(self, keep_ns: int) -> None:
        self.stamps: list[int] = []
        self.values: list[np.ndarray] = []  # (3, 3): p, v, a
        self.keep_ns = keep_ns
        self.first: int | None = None  # stamp of the first sample ever added

    def add(self, stamp: int, value: np.ndarray) -> bool:
        """Add a sample; False (and nothing added) if it is older than the newest one."""
        if self.stamps and stamp <= self.stamps[-1]:
            if stamp == self.stamps[-1]:
                self.values[-1] = value
                return True
            return False
        if not self.stamps:
            self.first = stamp
        self.stamps.append(stamp)
        self.values.append(value)
        return True

    def newest(self) -> int | None:
        return self.stamps[-1] if self.stamps else None

    def begins_after(self, stamp: int) -> bool:
        """Whether ``stamp`` lies before the first sample ever added (held, not interpolated)."""
        return self.first is not None and stamp < self.first

    def at(self, stamp: int) -> np.ndarray | None:
        """p, v, a at ``stamp``; before the first sample, hold its position at rest."""
        if not self.stamps:
            return None
        i = bisect.bisect_left(self.stamps, stamp)
        if i == 0:
            if self.stamps[0] == stamp:
                return self.values[0]
            held = np.zeros((3, 3))
            held[0] = self.values[0][0]
            return held
        if i == len(self.stamps):
            return self.values[-1]
        t0, t1 = self.stamps[i - 1], self.stamps[i]
        w = (stamp - t0) / (t1 - t0)
        return (1.0 - w) * self.values[i - 1] + w * self.values[i]

    def forget_before(self, stamp: int) -> None:
        i = bisect.bisect_left(self.stamps, stamp - self.keep_ns)
        if i > 1:
            del self.stamps[: i - 1]
            del self.values[: i - 1]
