"""Loop telemetry of one node: what its callbacks cost and how its frames arrived.

A plain class, no rclpy (the nodes wrap their subscriptions' callbacks with it, see
:func:`microrobot_control.ros.make_subscription`, and put :meth:`LoopTelemetry.window`
into their diagnostics once a second). Per window:

* ``cb_p50_ms``, ``cb_p99_ms``, ``cb_max_ms``: wall time of the node's callbacks [ms], all
  topics together, and ``cb_busy``: their sum over the window's length (the share of the window
  the node spent in its callbacks; more than the CPU it got means it waited inside them);
* ``frames``: camera frames (``measured_position``) taken; ``skipped_frames``: frames the stamps
  say were exposed between two taken ones and never seen by this node (a keep-last-1 input
  skipping to the newest, or frames lost upstream); ``overruns``: callbacks longer than a frame
  period;
* ``age_p50_ms``, ``age_p99_ms``, ``age_max_ms``: in wall time, how old each frame was when its
  callback began (now minus its exposure stamp) [ms]: where along the chain it grows is where
  the loop fell behind (``microrobot timeline`` reads it back from a bag).

DDS does not tell a subscriber how many samples wait in its queue, so the queue depth is not
measured; the age of the frames taken shows the same backlog from the outside.
"""

from __future__ import annotations

from array import array

import numpy as np

__all__ = ["LoopTelemetry"]

#: Callback durations kept per window; a 1 kHz node with three inputs stays well inside.
WINDOW_CAPACITY = 20_000


class LoopTelemetry:
    """Callback times, frames and frame ages of one node, window by window.

    Parameters
    ----------
    frame_period_s : float, keyword-only
        The camera's frame period [s]; 0: the smallest interval between two frames taken so
        far stands for it (frames lie on the camera's grid; an estimate counts skipped frames
        short, never long, until two consecutive frames came).
    wall_stamps : bool, keyword-only
        Stamps are wall-clock times (real time): frame ages are measured. In lock-step the
        stamps are simulated time and ages mean nothing.
    """

    def __init__(self, *, frame_period_s: float = 0.0, wall_stamps: bool = False) -> None:
        if not (frame_period_s >= 0.0 and np.isfinite(frame_period_s)):
            raise ValueError(f"frame period must be >= 0 s, got {frame_period_s!r}")
        self.frame_ns = round(frame_period_s * 1e9)
        self._infer = self.frame_ns == 0
        self.wall_stamps = bool(wall_stamps)
        self._callbacks = array("d")
        self._ages = array("d")
        self._busy_s = 0.0
        self._frames = 0
        self._skipped = 0
        self._overruns = 0
        self._last_frame: int | None = None
        self._window_start: float | None = None
        self.totals = {"frames": 0, "skipped_frames": 0, "overruns": 0}

    def callback(self, duration_s: float) -> None:
        """One callback took ``duration_s`` of wall time."""
        if len(self._callbacks) < WINDOW_CAPACITY:
            self._callbacks.append(duration_s)
        self._busy_s += duration_s
        if self.frame_ns and duration_s * 1e9 > self.frame_ns:
            self._overruns += 1
            self.totals["overruns"] += 1

    def frame(self, stamp_ns: int, now_ns: int) -> None:
        """A frame stamped ``stamp_ns`` was taken at wall time ``now_ns`` [ns]."""
        if self._last_frame is not None and stamp_ns <= self._last_frame:
            return  # a repeat (lock-step retry) or out of order: not a new frame
        if self._last_frame is not None:
            gap = stamp_ns - self._last_frame
            if self._infer and (self.frame_ns == 0 or gap < self.frame_ns):
                self.frame_ns = gap
            missed = round(gap / self.frame_ns) - 1
            if missed > 0:
                self._skipped += missed
                self.totals["skipped_frames"] += missed
        self._last_frame = stamp_ns
        self._frames += 1
        self.totals["frames"] += 1
        if self.wall_stamps and len(self._ages) < WINDOW_CAPACITY:
            self._ages.append((now_ns - stamp_ns) * 1e-9)

    def window(self, now_s: float) -> dict[str, float | int]:
        """The window since the last call (at monotonic time ``now_s`` [s]), then a new one."""
        values: dict[str, float | int] = {
            "frames": self._frames,
            "skipped_frames": self._skipped,
            "overruns": self._overruns,
        }
        values.update(_spread_ms("cb", self._callbacks))
        if self._window_start is not None and now_s > self._window_start:
            values["cb_busy"] = round(self._busy_s / (now_s - self._window_start), 4)
        values.update(_spread_ms("age", self._ages))
        self._callbacks = array("d")
        self._ages = array("d")
        self._busy_s = 0.0
        self._frames = self._skipped = self._overruns = 0
        self._window_start = now_s
        return values


def _spread_ms(name: str, seconds: array) -> dict[str, float]:
    """``{name}_p50_ms``, ``{name}_p99_ms``, ``{name}_max_ms`` of durations in seconds; empty
    when there are none."""
    if not seconds:
        return {}
    ms = np.frombuffer(seconds, dtype=float) * 1e3
    return {
        f"{name}_p50_ms": round(float(np.percentile(ms, 50)), 4),
        f"{name}_p99_ms": round(float(np.percentile(ms, 99)), 4),
        f"{name}_max_ms": round(float(ms.max()), 4),
    }
