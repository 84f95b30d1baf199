"""Haptic guidance on the Falcon grip: a wall spring near the vessel wall and a tracking-lag cue.

Forces are in the Falcon frame [N] (the driver's: x right, y up, z toward the user); vessel
quantities are mapped through the `WorkspaceMapping`'s rotation ``R`` (a vessel-frame
direction is felt as ``R^T f``) and scale.

Wall guidance
-------------
With c the nearest centerline point of the guided point p and r_c the lumen radius there, the
robot's clearance at p is ``-signed_distance(p) - robot_radius``. Where it drops below the
margin ``m = min(guidance_margin, r_c - robot_radius)`` the grip is pulled toward c by a spring
proportional to the intrusion into the margin::

    i = min(max(0, m - clearance(p)), |c - p|)            [m, vessel frame]
    F_wall = wall_stiffness * (i / scale) * R^T (c - p) / |c - p|

`wall_stiffness` is in N per metre **of grip travel** (the vessel-frame intrusion divided by
the mapping's scale): the stiffness the hand feels, which is what the device's stability
limit bounds (a sampled virtual spring K needs roughly ``b > K T / 2`` of device damping,
Colgate and Schenkel), independent of the motion scale. The margin is shrunk to the
centerline's own clearance in vessels narrower than ``robot_radius + guidance_margin``
(otherwise there would be no force-free core); the intrusion is capped at ``|c - p|``
so that the force vanishes continuously on the centerline, also at bends and bifurcations,
where the phantom's signed distance is conservative. Zero in the safe core (clearance >= m).

A damper along the same direction, ``-wall_damping * (v . n) n`` with ``n = R^T (c - p) /
|c - p|`` and v the grip velocity, faded in over the first `guidance_margin` of intrusion,
dissipates energy (its power ``-b (v . n)^2`` is never positive): it keeps the spring passive
without resisting motion along the vessel.

Tracking-lag cue
----------------
``F_lag = -lag_gain * R^T dz(p_d - p_robot)`` with a radial dead-zone ``dz(e) = e (1 -
lag_deadzone / |e|)`` for ``|e| > lag_deadzone``, else 0 (continuous). `lag_gain` is in N per
metre of vessel-frame lag. The operator feels the robot lagging behind as a pull back toward
it; the normal tracking error (about 10 um) stays inside the dead-zone.

Limits
------
The sum is clamped to ``|F| <= max_force`` (default 2 N; the Falcon peaks near 9 N), then its
change per step is limited to ``rate_limit * dt`` in norm (both preserve ``|F| <= max_force``:
the output lies between two points of that ball). A non-finite input gives exactly zero force
(and the rate limit restarts from zero).

Cost: one signed-distance query (the package's compiled kernel `kernels.wall_query`, the
formula of `Phantom.signed_distance`) and one nearest-centerline query (`nearest_segment`,
compiled the same way, the formula of `Phantom.nearest`) on one point.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from math import isfinite, sqrt
from typing import Any, NamedTuple

import numpy as np

from ..kernels import SEG_LEN, SEG_RA, SEG_RB, _compiled, wall_query_c
from ..world.wall import segment_table

FALCON_PEAK_FORCE = 9.0  # [N] about the Falcon's continuous peak; max_force may not exceed it


@dataclass(frozen=True)
class HapticSettings:
    """Parameters of the haptic guidance (see the module docstring).

    Parameters
    ----------
    guidance_margin : float
        Clearance [m] (robot surface to wall, vessel frame) below which the wall spring acts.
    wall_stiffness : float
        Wall spring [N/m] per metre of grip-frame intrusion (vessel intrusion / scale).
    wall_damping : float
        Damping [N s/m] on the grip velocity along the spring's direction, where it acts.
    lag_gain : float
        Tracking-lag cue [N/m] per metre of vessel-frame lag beyond the dead-zone.
    lag_deadzone : float
        Lag [m], vessel frame, that gives no force.
    max_force : float
        Bound on the force's norm [N], at most `FALCON_PEAK_FORCE`.
    rate_limit : float
        Bound on the change of the force per second [N/s] (norm of the change per step / dt).
    period : float
        Default time between calls [s] for the rate limit.

    Raises
    ------
    ValueError
        Naming the field that is not a finite number in its range.
    """

    guidance_margin: float = 100e-6
    wall_stiffness: float = 1000.0
    wall_damping: float = 1.0
    lag_gain: float = 1000.0
    lag_deadzone: float = 50e-6
    max_force: float = 2.0
    rate_limit: float = 200.0
    period: float = 1e-3

    def __post_init__(self) -> None:
        positive = {"guidance_margin", "max_force", "rate_limit", "period"}
        for field in fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise ValueError(f"HapticSettings.{field.name} must be a number, got {value!r}")
            value = float(value)
            if not isfinite(value):
                raise ValueError(f"HapticSettings.{field.name} must be finite, got {value!r}")
            if field.name in positive and value <= 0.0:
                raise ValueError(f"HapticSettings.{field.name} must be positive, got {value!r}")
            if value < 0.0:
                raise ValueError(f"HapticSettings.{field.name} must be non-negative, got {value!r}")
            object.__setattr__(self, field.name, value)
        if self.max_force > FALCON_PEAK_FORCE:
            raise ValueError(
                f"HapticSettings.max_force {self.max_force:g} N exceeds the Falcon's "
                f"{FALCON_PEAK_FORCE:g} N"
            )


class WallQuery(NamedTuple):
    """Signed distance and nearest centerline point of one point (see `HapticGuidance.query`).

    Attributes
    ----------
    signed_distance : float
        To the wall [m], negative inside the lumen (as `Phantom.signed_distance`).
    nearest : numpy.ndarray, shape (3,)
        Nearest centerline point [m] (as `Phantom.nearest`).
    radius : float
        Lumen radius there [m].
    """

    signed_distance: float
    nearest: np.ndarray
    radius: float


class ForceParts(NamedTuple):
    """The terms of the last force, Falcon frame [N], before the limits.

    Attributes
    ----------
    wall, damping, lag : numpy.ndarray, shape (3,)
        Wall spring, its damper and the tracking-lag cue.
    intrusion : float
        Vessel-frame intrusion into the margin [m] (0 in the safe core).
    clearance : float
        Robot clearance at the guided point [m].
    """

    wall: np.ndarray
    damping: np.ndarray
    lag: np.ndarray
    intrusion: float
    clearance: float


Vec = tuple[float, float, float]


def _point(value: Any) -> Vec | None:
    """A finite 3-vector as plain floats, or None (non-finite or malformed input)."""
    try:
        x, y, z = value
        out = (float(x), float(y), float(z))
    except (TypeError, ValueError):
        return None
    return out if isfinite(out[0]) and isfinite(out[1]) and isfinite(out[2]) else None


def _rotate(m: tuple[Vec, ...], v: Vec) -> Vec:
    return (
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    )


def nearest_segment(seg, p0, p1, p2):
    """Nearest centerline point of ``(p0, p1, p2)`` [m] over the segment table ``seg`` (S, 18).

    Returns ``(s, h, d2)``: the segment (the first one on a tie, as `Phantom.nearest`), the
    arc length along it [m] and the squared distance [m^2]. Compiled by numba like the
    package's kernels: a Python loop over the segments would cost about 50 us per call.
    """
    best = np.inf
    best_s = -1
    best_h = 0.0
    for s in range(seg.shape[0]):
        d0 = p0 - seg[s, 0]
        d1 = p1 - seg[s, 1]
        d2 = p2 - seg[s, 2]
        h = d0 * seg[s, 3] + d1 * seg[s, 4] + d2 * seg[s, 5]
        if h < 0.0:
            h = 0.0
        elif h > seg[s, SEG_LEN]:
            h = seg[s, SEG_LEN]
        r0 = d0 - h * seg[s, 3]
        r1 = d1 - h * seg[s, 4]
        r2 = d2 - h * seg[s, 5]
        dist2 = r0 * r0 + r1 * r1 + r2 * r2
        if dist2 < best:
            best = dist2
            best_s = s
            best_h = h
    return best_s, best_h, best


nearest_segment_c = _compiled(nearest_segment)


class HapticGuidance:
    """Guidance force on the Falcon grip (see the module docstring).

    Parameters
    ----------
    phantom : Phantom
        The vessel tree (vessel frame).
    mapping : WorkspaceMapping
        Its rotation maps vessel directions to the Falcon frame; its scale converts the
        intrusion to grip travel.
    robot_radius : float
        Robot radius [m].
    settings : HapticSettings
    """

    def __init__(
        self,
        phantom: Any,
        mapping: Any,
        robot_radius: float,
        settings: HapticSettings | None = None,
    ) -> None:
        robot_radius = float(robot_radius)
        if not (isfinite(robot_radius) and robot_radius > 0.0):
            raise ValueError(f"robot_radius must be positive and finite, got {robot_radius!r}")
        self.phantom = phantom
        self.mapping = mapping
        self.robot_radius = robot_radius
        self.settings = settings if settings is not None else HapticSettings()
        # rows of R^T, as floats: f_falcon = R^T f_vessel
        self._rt = tuple((float(r[0]), float(r[1]), float(r[2])) for r in mapping.rotation.T)
        self._scale = float(mapping.scale)
        self._seg = segment_table(phantom)
        if len(self._seg) == 0:
            raise ValueError("phantom has no segments")
        self._normal = np.zeros(3)
        self._rows = [tuple(float(v) for v in row) for row in self._seg]
        self._query(*(float(v) for v in self._seg[0, 0:3]))  # compile the kernels now
        self._last: Vec = (0.0, 0.0, 0.0)
        self.parts: ForceParts | None = None

    # -- geometry ------------------------------------------------------------------------------

    def query(self, point: Any) -> WallQuery:
        """Signed distance [m] and nearest centerline point [m] of one vessel-frame point.

        Same formulas as `Phantom.signed_distance` and `Phantom.nearest` (ties to the first
        segment, so at a junction the radius is that of the first segment in file order).
        """
        p = _point(point)
        if p is None:
            raise ValueError(f"query point must be 3 finite numbers, got {point!r}")
        found = self._query(*p)
        return WallQuery(found[0], np.array(found[1]), found[2])

    def _query(self, x: float, y: float, z: float) -> tuple[float, Vec, float]:
        sd = float(wall_query_c(self._seg, x, y, z, self._normal))
        k, along, _ = nearest_segment_c(self._seg, x, y, z)
        r = self._rows[k]
        nearest = (r[0] + r[3] * along, r[1] + r[4] * along, r[2] + r[5] * along)
        radius = r[SEG_RA] + along / r[SEG_LEN] * (r[SEG_RB] - r[SEG_RA])
        return sd, nearest, radius

    def clearance(self, point: Any) -> float:
        """Robot clearance [m] (surface to wall) with its centre at a vessel-frame point."""
        return -self.query(point).signed_distance - self.robot_radius

    # -- force ---------------------------------------------------------------------------------

    def reset(self) -> None:
        """Restart the rate limit from zero force."""
        self._last = (0.0, 0.0, 0.0)
        self.parts = None

    @property
    def last_force(self) -> np.ndarray:
        """The last force returned [N], Falcon frame (a copy)."""
        return np.array(self._last)

    def _zero(self) -> np.ndarray:
        self._last = (0.0, 0.0, 0.0)
        self.parts = None
        return np.zeros(3)

    def force(
        self,
        p_d: Any,
        grip_velocity: Any = None,
        p_robot: Any = None,
        *,
        p_guide: Any = None,
        dt: float | None = None,
    ) -> np.ndarray:
        """Guidance force on the grip for one cycle.

        Parameters
        ----------
        p_d : array_like, shape (3,)
            Desired point [m], vessel frame (the robot's reference).
        grip_velocity : array_like, shape (3,), optional
            Grip velocity [m/s], Falcon frame, for the wall damper (default zero).
        p_robot : array_like, shape (3,), optional
            Robot position [m], vessel frame (measured or estimated); without it, no lag cue.
        p_guide : array_like, shape (3,), optional
            The point whose clearance is guided, default `p_d`. Passing the mapped grip point
            (before the reference filter) keeps the filter's lag out of the spring loop.
        dt : float, optional
            Time since the last call [s] for the rate limit, default `settings.period`.

        Returns
        -------
        numpy.ndarray, shape (3,)
            Force [N], Falcon frame; zero if an input is not finite.
        """
        s = self.settings
        pd = _point(p_d)
        guide = pd if p_guide is None else _point(p_guide)
        vel = (0.0, 0.0, 0.0) if grip_velocity is None else _point(grip_velocity)
        robot = None if p_robot is None else _point(p_robot)
        if pd is None or guide is None or vel is None or (p_robot is not None and robot is None):
            return self._zero()
        step = s.period if dt is None else float(dt)
        if not (isfinite(step) and step > 0.0):
            return self._zero()
        rt = self._rt

        # wall spring and damper
        fx = fy = fz = 0.0
        wall = damping = (0.0, 0.0, 0.0)
        sd, c, radius = self._query(*guide)
        clearance = -sd - self.robot_radius
        margin = min(s.guidance_margin, radius - self.robot_radius)
        tx, ty, tz = c[0] - guide[0], c[1] - guide[1], c[2] - guide[2]
        dist = sqrt(tx * tx + ty * ty + tz * tz)
        intrusion = min(max(0.0, margin - clearance), dist)
        if intrusion > 0.0:
            n = _rotate(rt, (tx / dist, ty / dist, tz / dist))
            k = s.wall_stiffness * intrusion / self._scale
            weight = min(1.0, intrusion / s.guidance_margin)
            kd = -s.wall_damping * weight * (vel[0] * n[0] + vel[1] * n[1] + vel[2] * n[2])
            wall = (k * n[0], k * n[1], k * n[2])
            damping = (kd * n[0], kd * n[1], kd * n[2])
            fx, fy, fz = wall[0] + damping[0], wall[1] + damping[1], wall[2] + damping[2]

        # tracking-lag cue
        lag = (0.0, 0.0, 0.0)
        if robot is not None and s.lag_gain > 0.0:
            e = (pd[0] - robot[0], pd[1] - robot[1], pd[2] - robot[2])
            norm = sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
            if norm > s.lag_deadzone:
                kl = -s.lag_gain * (1.0 - s.lag_deadzone / norm)
                er = _rotate(rt, e)
                lag = (kl * er[0], kl * er[1], kl * er[2])
                fx, fy, fz = fx + lag[0], fy + lag[1], fz + lag[2]

        self.parts = ForceParts(
            np.array(wall), np.array(damping), np.array(lag), intrusion, clearance
        )
        if not (isfinite(fx) and isfinite(fy) and isfinite(fz)):
            return self._zero()
        magnitude = sqrt(fx * fx + fy * fy + fz * fz)
        if magnitude > s.max_force:
            k = s.max_force / magnitude
            fx, fy, fz = fx * k, fy * k, fz * k
        lx, ly, lz = self._last
        cx, cy, cz = fx - lx, fy - ly, fz - lz
        max_change = s.rate_limit * step
        size = sqrt(cx * cx + cy * cy + cz * cz)
        if size > max_change:
            k = max_change / size
            fx, fy, fz = lx + cx * k, ly + cy * k, lz + cz * k
        self._last = (fx, fy, fz)
        return np.array(self._last)
