"""Supervision of the live loop: plausibility gates and latched faults (no rclpy).

A :class:`Supervisor` watches what the controller sees, frame by frame, and decides on the
stamps it is given (the measurement's exposure time; wall-clock "now" only where the question
is about wall time: a stamp from the future, a latency). Two kinds of verdict:

* **drop**: the frame is not used, nothing latches. A frame stamped in the future (beyond
  ``future_tolerance``) is dropped, so that a single bad stamp cannot make every real frame
  "older than the newest one" and blind the chain.
* **fault**: latched, with its cause and the stamp it was found at. Every later call says
  "not allowed" until :meth:`Supervisor.reset`. The owner (the controller's node) commands zero
  and the coil driver ramps the coils down; only an explicit reset resumes.

Gates (each can be switched off by its limit, see :class:`SupervisorLimits`):

* non-finite measurement or estimate: fault at once;
* **plausibility**: a measurement may differ from the last one accepted by at most the noise
  (``n_sigma`` standard deviations of the difference of two frames) plus the distance the robot
  can travel in the interval (``max_speed`` times it: the terminal speed under the largest
  force and gravity, from the robot's drag). A frame outside the bound is dropped; implausible
  frames for ``gate_time`` in a row are a fault. A real jump (vision re-acquired elsewhere) also
  latches: the operator decides.
* **frozen camera**: ``frozen_frames`` frames in a row with bit-identical positions and
  increasing stamps (a real camera's noise never repeats a centroid); fault.
* **estimate bound**: the estimate more than ``estimate_bound`` from the measurement of its
  frame for ``runaway_time`` (the observer no longer follows the robot; an observer started
  elsewhere converges well within that), or outside the workspace box; fault.
* **lumen**: with a vessel loaded, a measurement outside the lumen by more than
  ``lumen_tolerance`` for ``gate_time``; fault.
* **runaway**: the measured tracking error beyond ``runaway_error`` for ``runaway_time``; fault.
* **latency**: the measurement-to-actuation latency beyond ``latency_limit`` (the certified
  delay) in every frame for ``late_time``, once the loop has run on time at least once (a
  process's warm-up is refused frame by frame, not latched on); fault. A single late frame is
  the controller's to refuse (zero for that frame), not a fault: under load one frame in a
  hundred is late.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..errors import MicrorobotError


class SupervisorError(MicrorobotError):
    """Limits that cannot supervise anything (negative, non-finite, inconsistent)."""


class Fault(NamedTuple):
    """A latched fault: what was found, its numbers, and the stamp it was found at [ns]."""

    cause: str
    detail: str
    stamp_ns: int

    def message(self) -> str:
        return f"{self.cause}: {self.detail}" if self.detail else self.cause


@dataclass(frozen=True, kw_only=True)
class SupervisorLimits:
    """Bounds of the gates, SI. ``math.inf`` (or 0 for the counts) switches a gate off.

    Parameters
    ----------
    noise_std : float
        Standard deviation of the measurement noise, per axis [m].
    max_speed : float
        Largest speed the robot can have [m/s] (terminal speed under the force bound and
        gravity, plus the largest flow the lab expects).
    n_sigma : float
        Noise allowance of the plausibility gate, in standard deviations of the difference of
        two frames (sqrt(2) ``noise_std``).
    gate_time : float
        Implausible (or outside the lumen) for this long in a row [s] is a fault.
    frozen_frames : int
        This many consecutive bit-identical positions are a frozen camera (0: off).
    estimate_bound : float
        Largest distance between the estimate and its frame's measurement [m].
    workspace : tuple of numpy.ndarray, optional
        (low, high) corners of the box the robot must stay in [m].
    lumen : callable, optional
        Signed distance to the vessel wall [m] (negative inside) of a point.
    lumen_tolerance : float
        How far outside the lumen a measurement may be [m] (noise, the wall's compliance).
    runaway_error : float
        Tracking error bound [m]. ``runaway_time`` [s]: beyond it for this long is a fault.
    latency_limit : float
        Measurement-to-actuation latency the gains are certified for [s]. ``late_time`` [s]:
        late in every frame for this long is a fault.
    future_tolerance : float
        A stamp further ahead of "now" than this [s] is dropped.
    """

    noise_std: float
    max_speed: float
    n_sigma: float = 8.0
    gate_time: float = 0.05
    frozen_frames: int = 5
    estimate_bound: float = 1e-3
    workspace: tuple[np.ndarray, np.ndarray] | None = None
    lumen: Callable[[np.ndarray], float] | None = None
    lumen_tolerance: float = 1e-4
    runaway_error: float = 5e-3
    runaway_time: float = 0.2
    latency_limit: float = math.inf
    late_time: float = 0.1
    future_tolerance: float = 0.05

    def __post_init__(self) -> None:
        for name in (
            "noise_std",
            "max_speed",
            "n_sigma",
            "gate_time",
            "estimate_bound",
            "lumen_tolerance",
            "runaway_error",
            "runaway_time",
            "latency_limit",
            "late_time",
            "future_tolerance",
        ):
            value = getattr(self, name)
            if not (value >= 0.0) or math.isnan(value):
                raise SupervisorError(f"supervisor limit {name} = {value!r} must be >= 0")
        if self.frozen_frames < 0:
            raise SupervisorError(f"supervisor limit frozen_frames = {self.frozen_frames} < 0")
        if self.workspace is not None:
            low, high = (np.asarray(c, dtype=float) for c in self.workspace)
            if low.shape != (3,) or high.shape != (3,) or not (low < high).all():
                raise SupervisorError("supervisor workspace must be (low, high), low < high")

    def plausible_step(self, gap_s: float) -> float:
        """Largest plausible distance [m] per axis between two frames ``gap_s`` apart."""
        return self.n_sigma * math.sqrt(2.0) * self.noise_std + self.max_speed * gap_s


class _Run:
    """How long a condition has held, on the stamps [ns]."""

    __slots__ = ("since",)

    def __init__(self) -> None:
        self.since: int | None = None

    def update(self, holds: bool, stamp: int) -> float:
        """Seconds the condition has held up to ``stamp`` (0 when it does not hold now)."""
        if not holds:
            self.since = None
            return -1.0
        if self.since is None:
            self.since = stamp
        return (stamp - self.since) * 1e-9


class Supervisor:
    """The gates of :class:`SupervisorLimits` over a stream of frames; latches the first fault.

    Parameters
    ----------
    limits : SupervisorLimits
    """

    def __init__(self, limits: SupervisorLimits) -> None:
        self.limits = limits
        self.latched: Fault | None = None
        self.counts = {"dropped_future": 0, "dropped_implausible": 0, "faults": 0, "resets": 0}
        self._clear()

    def _clear(self) -> None:
        self._last: tuple[int, np.ndarray] | None = None  # the last accepted frame
        self._same = 0
        self._implausible = _Run()
        self._outside = _Run()
        self._runaway = _Run()
        self._late = _Run()
        self._off = _Run()
        self._on_time_seen = False

    @property
    def ok(self) -> bool:
        return self.latched is None

    def latch(self, cause: str, detail: str, stamp: int) -> Fault:
        """Latch a fault found outside the gates (a node's own: a lost coil driver, say)."""
        if self.latched is None:
            self.latched = Fault(cause, detail, int(stamp))
            self.counts["faults"] += 1
        return self.latched

    def reset(self) -> Fault | None:
        """Clear the latched fault (the operator's decision) and forget the history of the
        gates, so that the next frame starts them afresh. Returns the fault cleared."""
        cleared, self.latched = self.latched, None
        self._clear()
        if cleared is not None:
            self.counts["resets"] += 1
        return cleared

    def admit(self, stamp: int, y: np.ndarray, *, now: int | None = None) -> bool:
        """Whether measurement ``y`` [m] stamped ``stamp`` [ns] may be used.

        ``now`` [ns] (wall time only) drops a frame from the future. Returns False for a frame
        dropped or once a fault is latched (which this call may latch)."""
        lim = self.limits
        if self.latched is not None:
            return False
        if now is not None and stamp - now > lim.future_tolerance * 1e9:
            self.counts["dropped_future"] += 1
            return False
        if not np.isfinite(y).all():
            self.latch("non-finite measurement", str(y.tolist()), stamp)
            return False
        if self._last is not None:
            last_stamp, last_y = self._last
            if stamp <= last_stamp:
                return False  # not newer: the caller's ordering, not the camera's fault
            gap = (stamp - last_stamp) * 1e-9
            jump = float(np.max(np.abs(y - last_y)))
            bound = lim.plausible_step(gap)
            held = self._implausible.update(jump > bound, stamp)
            if jump > bound:
                self.counts["dropped_implausible"] += 1
                if held >= lim.gate_time:
                    self.latch(
                        "implausible measurements",
                        f"{jump * 1e3:.3f} mm from the last plausible frame "
                        f"(bound {bound * 1e3:.3f} mm) for {held * 1e3:.0f} ms",
                        stamp,
                    )
                return False
            self._same = self._same + 1 if np.array_equal(y, last_y) else 0
            if lim.frozen_frames and self._same >= lim.frozen_frames:
                self.latch(
                    "frozen camera",
                    f"{self._same + 1} frames in a row at the same position {y.tolist()}",
                    stamp,
                )
                return False
        if lim.lumen is not None:
            depth = float(lim.lumen(y))
            held = self._outside.update(depth > lim.lumen_tolerance, stamp)
            if held >= lim.gate_time:
                self.latch(
                    "measured outside the lumen",
                    f"{depth * 1e3:.3f} mm beyond the wall for {held * 1e3:.0f} ms",
                    stamp,
                )
                return False
        self._last = (stamp, y.copy())
        return True

    def check(
        self,
        stamp: int,
        y: np.ndarray,
        p_hat: np.ndarray,
        p_d: np.ndarray,
    ) -> bool:
        """Whether the frame ``stamp`` may be commanded: estimate ``p_hat``, measurement ``y``,
        reference ``p_d`` at the stamp [m]. False once a fault is latched (which this call may
        latch)."""
        lim = self.limits
        if self.latched is not None:
            return False
        if not np.isfinite(p_hat).all():
            self.latch("non-finite estimate", str(p_hat.tolist()), stamp)
            return False
        off = float(np.max(np.abs(p_hat - y)))
        held = self._off.update(off > lim.estimate_bound, stamp)
        if held >= lim.runaway_time:
            self.latch(
                "estimate off the measurement",
                f"{off * 1e3:.3f} mm > {lim.estimate_bound * 1e3:g} mm for {held * 1e3:.0f} ms",
                stamp,
            )
            return False
        if lim.workspace is not None:
            low, high = lim.workspace
            if (p_hat < low).any() or (p_hat > high).any():
                self.latch("estimate outside the workspace", str(p_hat.tolist()), stamp)
                return False
        error = float(np.linalg.norm(y - p_d))
        held = self._runaway.update(error > lim.runaway_error, stamp)
        if held >= lim.runaway_time:
            self.latch(
                "runaway",
                f"tracking error {error * 1e3:.3f} mm > {lim.runaway_error * 1e3:g} mm for "
                f"{held * 1e3:.0f} ms",
                stamp,
            )
            return False
        return True

    def timely(self, stamp: int, latency_s: float) -> bool:
        """Wall time: whether frame ``stamp``, ``latency_s`` [s] from its exposure to the coils
        acting, is within the certified delay. A late frame returns False (the caller refuses
        it); late in every frame for ``late_time`` latches a fault."""
        lim = self.limits
        if self.latched is not None:
            return False
        late = latency_s > lim.latency_limit
        if not late:
            self._on_time_seen = True
        # Only a loop that has run on time can fall behind: a process's first frames (its
        # warm-up: 0.3 s late once, in a full test run) are refused, not latched on.
        held = self._late.update(late and self._on_time_seen, stamp)
        if held >= lim.late_time:
            self.latch(
                "latency beyond the certified delay",
                f"{latency_s * 1e3:.2f} ms > {lim.latency_limit * 1e3:g} ms in every frame for "
                f"{held * 1e3:.0f} ms",
                stamp,
            )
        return not late
