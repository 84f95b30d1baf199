"""A scripted synthetic operator that drives the (emulated) Falcon grip through the phantom.

It stands in for a human to record the bundled joystick sessions, and says so (`describe`).
The script, in the vessel frame:

1. rest at the root's first point (the injection point) for `lead_in_s`;
2. minimum-jerk moves (`reference.minimum_jerk` in arc length) along the centerline toward
   the target branch, from bifurcation to bifurcation, resting `pause_s` at each one and at
   the far end, which is where the robot stops fitting (`reference.fitting_path` with the
   robot's radius and `clearance`);
3. one minimum-jerk move back to the start, and rest there until `duration_s`.

The path is the centerline polyline itself (linear interpolation between its densely
resampled points, no spline), so the noise-free desired point stays where the robot fits:
on a centerline segment the robot's clearance is the local radius minus its own, and the
path stops before that drops below `clearance`. At a junction the child's own (smaller)
starting radius is used, which `Phantom.path_to` replaces by the parent's. The hand's speed
is zero at every bifurcation and at both ends, not at the polyline's other corners, where the
direction turns at once (the reference filter rounds them).

The grip position is the noise-free path mapped back through the mapping
(`WorkspaceMapping.inverse`, un-indexed), plus physiological tremor in the grip frame: per
axis a sum of `tremor_components` sinusoids with frequencies drawn uniformly in
`tremor_band` and random phases, each of amplitude ``tremor_amplitude / tremor_components``,
so that ``|tremor_i(t)| <= tremor_amplitude`` on each axis. The default 0.1 mm (about 35 um
RMS per axis with 4 components) is the order measured for the unsupported hand in
microsurgery (eye surgeons holding still: 49 um RMS, 0.2 mm range; Riviere, Rader and Khosla
1997). The mapping scales it down (0.2 -> 20 um in the vessel).

With ``clutch=True`` the clutch button is pressed for the middle half of the far-end pause
and, while it is held, the hand moves (minimum jerk) toward the Falcon box's centre, as far
as the rest of the path then stays in the box: after the release the mapping re-indexes, and
the mapped path is unchanged. Random numbers come only from `seed`.

Pure numpy; no ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..world.reference import fitting_path, minimum_jerk
from .falcon.kinematics import WORKSPACE, Box

DEFAULT_ROBOT_RADIUS = 0.25e-3  # [m] the bundled robot (config/robot.yaml)
DEFAULT_CLEARANCE = 20e-6  # [m] as `microrobot make-reference-bag --clearance`


@dataclass(frozen=True)
class Event:
    """One piece of the script.

    Attributes
    ----------
    kind : str
        ``"rest"`` (lead-in, final), ``"pause"`` (bifurcation, far end) or ``"move"``.
    label : str
        What it is, e.g. ``"pause at the end of trunk"``.
    t_start, t_end : float
        Time interval [s].
    s_start, s_end : float
        Arc length along the path at its start and end [m].
    """

    kind: str
    label: str
    t_start: float
    t_end: float
    s_start: float
    s_end: float


def _positive(value: float, name: str, *, allow_zero: bool = False) -> float:
    value = float(value)
    if not np.isfinite(value) or value < 0.0 or (value == 0.0 and not allow_zero):
        need = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be finite and {need}, got {value!r}")
    return value


class SyntheticOperator:
    """Scripted hand for the emulated Falcon (see the module docstring).

    Parameters
    ----------
    phantom : Phantom
        The vessel tree.
    mapping : WorkspaceMapping
        Grip <-> vessel mapping (its un-indexed `inverse` is used; its clutch bitmask for
        `buttons`).
    branch : str
        Target branch; the path runs from the root to its end (as far as the robot fits).
    duration_s : float
        Length of the whole script [s].
    pause_s : float
        Rest at each bifurcation, at the far end and at the end [s].
    lead_in_s : float
        Rest at the start before the first move [s].
    tremor_amplitude : float
        Peak tremor per axis at the grip [m] (0: none).
    tremor_band : (float, float)
        Tremor frequency band [Hz].
    tremor_components : int
        Sinusoids per axis.
    seed : int
        Seed of the tremor's frequencies and phases.
    robot_radius : float
        Robot radius [m].
    clearance : float
        Gap to keep between the robot and the wall [m].
    clutch : bool
        Press the clutch in the far-end pause and re-centre the hand meanwhile.
    workspace : Box
        Falcon box the hand must stay in [m] (checked, tremor included).

    Raises
    ------
    ValueError
        If a parameter is invalid, the pauses leave no time to move, the path leaves the
        Falcon workspace, or the robot does not fit at the start.
    """

    def __init__(
        self,
        phantom: Any,
        mapping: Any,
        branch: str,
        *,
        duration_s: float = 60.0,
        pause_s: float = 2.0,
        lead_in_s: float = 1.0,
        tremor_amplitude: float = 1e-4,
        tremor_band: tuple[float, float] = (8.0, 12.0),
        tremor_components: int = 4,
        seed: int = 0,
        robot_radius: float = DEFAULT_ROBOT_RADIUS,
        clearance: float = DEFAULT_CLEARANCE,
        clutch: bool = False,
        workspace: Box = WORKSPACE,
    ) -> None:
        self.phantom = phantom
        self.mapping = mapping
        self.branch = branch
        self.duration_s = _positive(duration_s, "duration_s")
        self.pause_s = _positive(pause_s, "pause_s", allow_zero=True)
        self.lead_in_s = _positive(lead_in_s, "lead_in_s", allow_zero=True)
        self.tremor_amplitude = _positive(tremor_amplitude, "tremor_amplitude", allow_zero=True)
        lo_f, hi_f = (float(v) for v in tremor_band)
        if not (np.isfinite(lo_f) and np.isfinite(hi_f) and 0.0 < lo_f <= hi_f):
            raise ValueError(
                f"tremor_band must be (low, high) with 0 < low <= high Hz, got {tremor_band!r}"
            )
        self.tremor_band = (lo_f, hi_f)
        if int(tremor_components) != tremor_components or tremor_components < 1:
            raise ValueError(
                f"tremor_components must be a positive integer, got {tremor_components!r}"
            )
        self.tremor_components = int(tremor_components)
        self.seed = int(seed)
        self.robot_radius = _positive(robot_radius, "robot_radius")
        self.clearance = _positive(clearance, "clearance", allow_zero=True)
        self.clutch = bool(clutch)
        self.workspace = workspace

        self._build_path()
        self._build_schedule()
        self._build_tremor()
        self._build_clutch()
        self._check()

    # -- construction --------------------------------------------------------------------------

    def _build_path(self) -> None:
        chain = [self.phantom.branch(self.branch)]
        while chain[-1].parent is not None:
            chain.append(self.phantom.branch(chain[-1].parent))
        chain.reverse()
        self.chain = tuple(b.name for b in chain)
        centerline = self.phantom.path_to(self.branch)
        radii = np.array(centerline.radii, dtype=float)
        junctions: list[tuple[str, np.ndarray]] = []
        index = -1
        for parent, child in zip(chain[:-1], chain[1:], strict=True):
            index += len(parent.points) - (0 if index < 0 else 1)
            # path_to keeps the parent's radius at the junction; the child's lumen starts
            # narrower, and the robot must fit in it right after the junction
            radii[index] = min(radii[index], float(child.radii[0]))
            junctions.append((parent.name, centerline.points[index]))
        points = fitting_path(
            centerline.points, radii, robot_radius=self.robot_radius, clearance=self.clearance
        )
        self.points = points  # (k, 3) [m], vessel frame
        self.arc = np.concatenate(
            [[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
        )
        self.length = float(self.arc[-1])
        waypoints = [("start", 0.0)]
        for name, point in junctions:
            gap = np.linalg.norm(points - point, axis=1)
            k = int(np.argmin(gap))
            if gap[k] > 1e-12 or k == len(points) - 1:
                break  # the robot stops fitting before (or at) this bifurcation
            waypoints.append((f"the bifurcation at the end of {name}", float(self.arc[k])))
        waypoints.append(("the far end", self.length))
        self.waypoints = tuple(waypoints)  # (label, arc length [m])
        # the parents whose bifurcation the path reaches
        self.bifurcations = tuple(name for name, _ in junctions[: len(waypoints) - 2])

    def _build_schedule(self) -> None:
        n_pauses = len(self.waypoints) - 1  # bifurcations and the far end
        fixed = self.lead_in_s + self.pause_s * (n_pauses + 1)
        moving = self.duration_s - fixed
        if moving <= 0.0:
            raise ValueError(
                f"duration_s {self.duration_s:g} s leaves no time to move after "
                f"{fixed:g} s of rests and pauses"
            )
        # every move at the same peak speed: time proportional to length, out and back
        per_metre = moving / (2.0 * self.length)
        events = []
        t = 0.0
        if self.lead_in_s > 0.0:
            events.append(Event("rest", "rest at the start", 0.0, self.lead_in_s, 0.0, 0.0))
            t = self.lead_in_s
        for (_, s0), (label, s1) in zip(self.waypoints[:-1], self.waypoints[1:], strict=True):
            move = (s1 - s0) * per_metre
            events.append(Event("move", f"move to {label}", t, t + move, s0, s1))
            t += move
            events.append(Event("pause", f"pause at {label}", t, t + self.pause_s, s1, s1))
            t += self.pause_s
        back = self.length * per_metre
        events.append(Event("move", "move back to the start", t, t + back, self.length, 0.0))
        t += back
        events.append(Event("rest", "rest at the start", t, self.duration_s, 0.0, 0.0))
        self.events = tuple(e for e in events if e.t_end > e.t_start)
        self._t0 = np.array([e.t_start for e in self.events])
        self._t1 = np.array([e.t_end for e in self.events])
        self._s0 = np.array([e.s_start for e in self.events])
        self._s1 = np.array([e.s_end for e in self.events])
        self.peak_speed = 1.875 / per_metre  # [m/s] vessel frame, minimum-jerk peak

    def _build_tremor(self) -> None:
        rng = np.random.default_rng(self.seed)
        n = self.tremor_components
        lo, hi = self.tremor_band
        self.tremor_frequencies = rng.uniform(lo, hi, size=(3, n))  # [Hz]
        self.tremor_phases = rng.uniform(0.0, 2.0 * np.pi, size=(3, n))  # [rad]
        self._tremor_each = self.tremor_amplitude / n

    def _build_clutch(self) -> None:
        self.clutch_interval: tuple[float, float] | None = None
        self._clutch_move: tuple[float, float] | None = None
        self.clutch_shift = np.zeros(3)  # [m] grip displacement while clutched, Falcon frame
        if not self.clutch:
            return
        if self.mapping.clutch_button == 0:
            raise ValueError("clutch=True needs a mapping with a clutch_button")
        if self.pause_s <= 0.0:
            raise ValueError("clutch=True needs pause_s > 0 (the press is in the far-end pause)")
        far = next(e for e in self.events if e.kind == "pause" and e.s_end == self.length)
        span = far.t_end - far.t_start
        self.clutch_interval = (far.t_start + 0.25 * span, far.t_start + 0.75 * span)
        self._clutch_move = (far.t_start + 0.3 * span, far.t_start + 0.7 * span)
        # re-centre the hand as far as the rest of the path (all of it, on the way back) stays
        # in the box: grip + alpha * wish inside, for alpha in [0, 1]
        grip = self._unindexed(self.points)
        wish = np.asarray(self.workspace.center) - self._unindexed(self.points[-1])
        lo = np.asarray(self.workspace.lower) + self.tremor_amplitude
        hi = np.asarray(self.workspace.upper) - self.tremor_amplitude
        alpha = 1.0
        for i in range(3):
            if wish[i] > 0.0:
                alpha = min(alpha, float(np.min((hi[i] - grip[:, i]) / wish[i])))
            elif wish[i] < 0.0:
                alpha = min(alpha, float(np.min((lo[i] - grip[:, i]) / wish[i])))
        self.clutch_shift = max(0.0, alpha) * wish

    def _check(self) -> None:
        gap = -self.phantom.signed_distance(self.points) - self.robot_radius
        if float(gap.min()) < self.clearance - 1e-9:
            raise ValueError(
                f"the path toward {self.branch!r} comes within {float(gap.min()):.3g} m of the "
                f"wall, less than the clearance {self.clearance:g} m"
            )
        grip = self._unindexed(self.points)
        lo = np.asarray(self.workspace.lower) + self.tremor_amplitude
        hi = np.asarray(self.workspace.upper) - self.tremor_amplitude
        for shifted in (grip, grip + self.clutch_shift):
            if np.any(shifted < lo) or np.any(shifted > hi):
                bad = shifted[np.argmax(np.any((shifted < lo) | (shifted > hi), axis=1))]
                raise ValueError(
                    f"the hand would leave the Falcon workspace (e.g. at {bad.tolist()} m with "
                    f"{self.tremor_amplitude:g} m of tremor): use a smaller mapping scale or "
                    "WorkspaceMapping.fit_to_phantom"
                )

    def _unindexed(self, p_vessel: np.ndarray) -> np.ndarray:
        return self.mapping.inverse(p_vessel, offset=np.zeros(3))

    # -- script --------------------------------------------------------------------------------

    @property
    def duration(self) -> float:
        """Length of the script [s] (the hand rests at the start afterwards)."""
        return self.duration_s

    def arc_length(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """Arc length along the path [m] and its rate [m/s] at times `t` [s] (any shape)."""
        t = np.asarray(t, dtype=float)
        k = np.clip(np.searchsorted(self._t0, t, side="right") - 1, 0, len(self._t0) - 1)
        t0, t1, s0, s1 = self._t0[k], self._t1[k], self._s0[k], self._s1[k]
        span = t1 - t0
        f, df, _ = minimum_jerk((t - t0) / span)
        return s0 + (s1 - s0) * f, (s1 - s0) * df / span

    def path(self, t: Any) -> np.ndarray:
        """Noise-free desired point [m], vessel frame, at times `t` [s]: shape t.shape + (3,)."""
        s, _ = self.arc_length(t)
        return np.stack([np.interp(s, self.arc, self.points[:, i]) for i in range(3)], axis=-1)

    def path_velocity(self, t: Any) -> np.ndarray:
        """Velocity [m/s] of `path`, vessel frame (one-sided at the polyline's corners)."""
        s, ds = self.arc_length(t)
        seg = np.clip(np.searchsorted(self.arc, s, side="right") - 1, 0, len(self.arc) - 2)
        tangent = np.diff(self.points, axis=0) / np.diff(self.arc)[:, None]
        return tangent[seg] * np.asarray(ds)[..., None]

    def shift(self, t: Any) -> np.ndarray:
        """Grip displacement [m], Falcon frame, accumulated while clutched, at times `t`."""
        t = np.asarray(t, dtype=float)
        if self._clutch_move is None:
            return np.zeros(t.shape + (3,))
        a, b = self._clutch_move
        f, _, _ = minimum_jerk((t - a) / (b - a))
        return np.asarray(f)[..., None] * self.clutch_shift

    def hand_path(self, t: Any) -> np.ndarray:
        """Noise-free grip position [m], Falcon frame, at times `t` [s]."""
        return self._unindexed(self.path(t)) + self.shift(t)

    def tremor(self, t: Any) -> np.ndarray:
        """Tremor [m], Falcon frame, at times `t` [s]: shape t.shape + (3,)."""
        t = np.asarray(t, dtype=float)
        phase = 2.0 * np.pi * self.tremor_frequencies * t[..., None, None] + self.tremor_phases
        return self._tremor_each * np.sin(phase).sum(axis=-1)

    def hand(self, t: Any) -> np.ndarray:
        """Grip position [m], Falcon frame, at times `t` [s]: the `EmulatedFalcon` hand.

        A scalar `t` gives shape (3,); an array gives t.shape + (3,).
        """
        return self.hand_path(t) + self.tremor(t)

    def __call__(self, t: Any) -> np.ndarray:
        return self.hand(t)

    def sampled_hand(self, *, rate_hz: float = 1000.0, tail_s: float = 1.0):
        """`hand` precomputed every ``1 / rate_hz`` over the script (plus ``tail_s``) and
        interpolated linearly: a scalar callable t -> (x, y, z) [m] for the 1 kHz host loop,
        where the vectorised `hand` costs more than the rest of a cycle. Held at the ends.
        The error is below the tremor's second derivative times dt^2 / 8 (about 0.5 nm at the
        default tremor and 1 kHz)."""
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate_hz must be positive, got {rate_hz!r}")
        dt = 1.0 / rate_hz
        n = int(math.ceil((self.duration + tail_s) / dt)) + 1
        table = [(float(x), float(y), float(z)) for x, y, z in self.hand(np.arange(n) * dt)]
        last = n - 1

        def hand(t: float) -> tuple[float, float, float]:
            x = t * rate_hz
            if not x > 0.0:  # also NaN
                return table[0]
            k = int(x)
            if k >= last:
                return table[last]
            f = x - k
            a, b = table[k], table[k + 1]
            return (
                a[0] + f * (b[0] - a[0]),
                a[1] + f * (b[1] - a[1]),
                a[2] + f * (b[2] - a[2]),
            )

        return hand

    def buttons(self, t: Any) -> Any:
        """Grip buttons at times `t` [s]: the clutch bitmask while pressed, else 0.

        An int for a scalar `t` (the `EmulatedFalcon` buttons callable), else an int array.
        """
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape, dtype=np.int64)
        if self.clutch_interval is not None:
            a, b = self.clutch_interval
            out[(t >= a) & (t < b)] = self.mapping.clutch_button
        return int(out) if out.ndim == 0 else out

    def pauses(self) -> list[Event]:
        """The pauses at the bifurcations and at the far end."""
        return [e for e in self.events if e.kind == "pause"]

    def describe(self) -> str:
        """A short description for bag metadata and READMEs (says that it is synthetic)."""
        stops = self.bifurcations
        at = f" at the bifurcations after {', '.join(stops)} and" if stops else ""
        text = (
            f"Synthetic operator (scripted, not a human) on the emulated Falcon: "
            f"{self.duration_s:g} s; from the root of the phantom along "
            f"{' -> '.join(self.chain)} to {self.length * 1e3:.2f} mm of centerline, as far as "
            f"the robot (radius {self.robot_radius * 1e3:g} mm) fits with "
            f"{self.clearance * 1e6:g} um clearance; minimum-jerk moves (peak "
            f"{self.peak_speed * 1e3:.2f} mm/s in the vessel) with {self.pause_s:g} s pauses"
            f"{at} at the far end, then back to the start; mapping scale "
            f"{self.mapping.scale:.4g}; physiological tremor {self.tremor_amplitude * 1e3:g} mm "
            f"peak per axis at the grip, {self.tremor_components} sinusoids per axis in "
            f"{self.tremor_band[0]:g}-{self.tremor_band[1]:g} Hz (seed {self.seed})"
        )
        if self.clutch_interval is not None:
            a, b = self.clutch_interval
            text += (
                f"; clutch (buttons 0x{self.mapping.clutch_button:x}) held {a:.2f}-{b:.2f} s "
                f"while the hand re-centres by {np.linalg.norm(self.clutch_shift) * 1e3:.1f} mm"
            )
        return text + "."
