"""The recorder's own lag behind the publishers, kept apart from the loop's latency (no rclpy)."""

from __future__ import annotations

from array import array

import numpy as np


class RecorderLag:
    """How far behind the publishers the recorder received: receive minus source time.

    The loop's latency is read from the source times in the bag; this is the recorder's own
    lag, reported apart (at nice 10 under load it reached seconds while the loop's stayed
    under 40 ms).
    """

    def __init__(self) -> None:
        self.lags_ns = array("q")
        self.worst: tuple[int, str] = (0, "")

    def add(self, name: str, lag_ns: int) -> None:
        self.lags_ns.append(lag_ns)
        if lag_ns > self.worst[0]:
            self.worst = (lag_ns, name)

    def summary(self) -> dict[str, str]:
        """``recorder_lag_{p50,p99,max}_s`` and the topic of the max; empty if none."""
        if not self.lags_ns:
            return {}
        lag = np.frombuffer(self.lags_ns, dtype=np.int64) * 1e-9
        return {
            "recorder_lag_p50_s": f"{np.percentile(lag, 50):.6f}",
            "recorder_lag_p99_s": f"{np.percentile(lag, 99):.6f}",
            "recorder_lag_max_s": f"{lag.max():.6f}",
            "recorder_lag_max_topic": self.worst[1],
        }
