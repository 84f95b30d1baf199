"""A node's faults logged as errors, without flooding the log at the loop's rate (no rclpy)."""

from __future__ import annotations

import math
import time
from typing import Any


class FaultLog:
    """A node's faults logged as errors, without flooding the log at the loop's rate.

    A fault of another kind than the last one logged is logged at once (at most ten a second);
    the same kind again at most once per ``period_s``, with the number of repeats not logged.
    Keeping the rclpy logger out of the 1 kHz path matters: each call inspects the caller's
    frame, about 0.2 ms on a small machine, even when the message is then filtered out.

    Parameters
    ----------
    logger : rclpy logger
    prefix : str, keyword-only
        Put before every message (e.g. ``"zero gradient: "``).
    period_s : float, keyword-only
        Minimum time between two messages of the same kind [s].
    """

    def __init__(self, logger: Any, *, prefix: str = "", period_s: float = 1.0) -> None:
        self._logger = logger
        self._prefix = prefix
        self._period_s = float(period_s)
        self._kind: str | None = None
        self._logged_at = -math.inf
        self.repeats = 0

    def __call__(self, kind: str, detail: str = "") -> str:
        """Note fault ``kind`` (a fixed text) with ``detail`` (what varies); return the full
        message, for the node's diagnostics."""
        message = f"{kind}: {detail}" if detail else kind
        now = time.monotonic()
        since = now - self._logged_at
        if since >= self._period_s or (kind != self._kind and since >= 0.1 * self._period_s):
            repeats = f" ({self.repeats} more not logged)" if self.repeats else ""
            self._logger.error(f"{self._prefix}{message}{repeats}")
            self._kind, self._logged_at, self.repeats = kind, now, 0
        else:
            self.repeats += 1
        return message
