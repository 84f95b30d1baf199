"""A 3D blood-vessel phantom: a tree of centerline polylines with a radius per point.

The lumen of one centerline segment (two consecutive points a, b with radii r_a, r_b) is the
union of the balls centred on the segment whose radius is interpolated linearly from r_a to r_b:
a tapered capsule ("round cone"), i.e. the convex hull of the two end balls. The lumen of the
phantom is the union of all its segments. Pure numpy; every length is in metres, in the phantom's
frame (``vessel``).

File format (YAML)::

    frame: vessel                 # frame of the points
    junction_tolerance: 1.0e-6    # [m] optional; a child must start this close to its parent's end
    segments:
      - name: trunk
        parent: null              # exactly one root
        points: [[x, y, z], ...]  # [m], at least 2
        radii: [r, ...]           # [m], one per point, positive
      - name: left
        parent: trunk             # starts on the parent's last point
        ...
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..config import _Reader, load_yaml, number_list
from ..errors import ConfigError, MicrorobotError

DEFAULT_JUNCTION_TOLERANCE = 1e-6  # [m]


class VesselError(MicrorobotError):
    """A query on a phantom is invalid (unknown branch, points of the wrong shape)."""


@dataclass(frozen=True)
class Branch:
    """One named centerline polyline of the phantom.

    Parameters
    ----------
    name : str
        Branch name, unique in the phantom.
    parent : str or None
        Name of the parent branch (None for the root).
    points : numpy.ndarray
        Centerline points, shape (m, 3) [m], m >= 2.
    radii : numpy.ndarray
        Lumen radius at each point, shape (m,) [m].
    """

    name: str
    parent: str | None
    points: np.ndarray
    radii: np.ndarray

    @property
    def length(self) -> float:
        """Arc length of the centerline [m]."""
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())


class Nearest(NamedTuple):
    """Nearest centerline point of each query point (see `Phantom.nearest`).

    Attributes
    ----------
    point : numpy.ndarray
        Nearest point on the centerline, shape (n, 3) [m].
    branch : numpy.ndarray
        Name of the branch it lies on, shape (n,), str.
    radius : numpy.ndarray
        Lumen radius there, interpolated linearly along the segment, shape (n,) [m].
    arc_length : numpy.ndarray
        Arc length from the start of that branch to the point, shape (n,) [m].
    distance : numpy.ndarray
        Distance from the query point to the centerline point, shape (n,) [m].
    """

    point: np.ndarray
    branch: np.ndarray
    radius: np.ndarray
    arc_length: np.ndarray
    distance: np.ndarray


class Centerline(NamedTuple):
    """A centerline polyline: points, shape (m, 3) [m], and radii, shape (m,) [m]."""

    points: np.ndarray
    radii: np.ndarray


class Phantom:
    """A vessel tree with vectorised geometric queries.

    Parameters
    ----------
    branches : sequence of Branch
        The branches: exactly one root (checked here), every parent present, no cycle, each
        child starting on its parent's last point. `load_phantom` checks all of it; this
        constructor
        trusts the rest of its input.
    frame : str
        Frame of the points.
    source : str
        Where the phantom came from (file path), for messages.
    """

    def __init__(self, branches: list[Branch], frame: str = "vessel", source: str = "<memory>"):
        self.frame = frame
        self.source = source
        self._branches = {b.name: b for b in branches}
        roots = [b.name for b in branches if b.parent is None]
        if len(roots) != 1:
            raise VesselError(f"{source}: expected exactly one root branch, got {roots}")
        self.root = roots[0]
        a, b, ra, rb, owner, start = [], [], [], [], [], []
        for index, branch in enumerate(branches):
            seg_len = np.linalg.norm(np.diff(branch.points, axis=0), axis=1)
            a.append(branch.points[:-1])
            b.append(branch.points[1:])
            ra.append(branch.radii[:-1])
            rb.append(branch.radii[1:])
            owner.append(np.full(len(seg_len), index))
            start.append(np.concatenate([[0.0], np.cumsum(seg_len)[:-1]]))
        self._names = np.array([br.name for br in branches])
        self._a = np.concatenate(a)  # (S, 3) segment starts
        self._b = np.concatenate(b)  # (S, 3) segment ends
        self._ra = np.concatenate(ra)  # (S,)
        self._rb = np.concatenate(rb)  # (S,)
        self._owner = np.concatenate(owner)  # (S,) branch index of each segment
        self._start = np.concatenate(start)  # (S,) arc length of each segment start in its branch
        axis = self._b - self._a
        self._len = np.linalg.norm(axis, axis=1)
        self._unit = axis / self._len[:, None]
        # Round cone in the meridian half-plane (h along the axis, q radial): the side wall is the
        # line h sin + q cos = r_a with sin = (r_a - r_b) / L, tangent to both end balls.
        self._sin = (self._ra - self._rb) / self._len
        self._cos = np.sqrt(1.0 - self._sin**2)
        # Orthonormal frame (unit, e1, e2) per segment, so that the axial and radial coordinates
        # of all points in all segments come from one matrix product, free of the cancellation
        # of |p - a|^2 - h^2.
        helper = np.where(
            (np.abs(self._unit[:, 0]) < 0.9)[:, None], [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]
        )
        e1 = np.cross(self._unit, helper)
        e1 /= np.linalg.norm(e1, axis=1)[:, None]
        e2 = np.cross(self._unit, e1)
        basis = np.concatenate([self._unit, e1, e2])  # (3 S, 3)
        self._frame = np.ascontiguousarray(basis.T)  # (3, 3 S)
        self._offset = np.einsum("sk,sk->s", basis, np.tile(self._a, (3, 1)))  # (3 S,)

    # -- description ---------------------------------------------------------------------------

    @property
    def branches(self) -> tuple[str, ...]:
        """Branch names, in file order."""
        return tuple(self._branches)

    def branch(self, name: str) -> Branch:
        """The branch called `name` (VesselError if there is none)."""
        try:
            return self._branches[name]
        except KeyError:
            raise VesselError(
                f"{self.source}: unknown branch {name!r} (known: {', '.join(self.branches)})"
            ) from None

    def children(self, name: str) -> tuple[str, ...]:
        """Names of the branches whose parent is `name`."""
        self.branch(name)
        return tuple(b.name for b in self._branches.values() if b.parent == name)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box of the lumen, (lower, upper), each of shape (3,) [m].

        Exact: a round cone's extent in any direction is reached on one of its end balls.
        """
        pts = np.concatenate([self._a, self._b])
        rad = np.concatenate([self._ra, self._rb])[:, None]
        return (pts - rad).min(axis=0), (pts + rad).max(axis=0)

    def geometry(self) -> dict[str, np.ndarray]:
        """Per-segment arrays, in file order (copies): start ``a`` and end ``b`` (S, 3) [m],
        ``unit`` axis (S, 3), ``length`` (S,) [m], radii ``ra`` and ``rb`` (S,) [m], and the
        side wall's ``sin`` and ``cos`` (S,) of its slope against the axis."""
        return {
            "a": self._a.copy(),
            "b": self._b.copy(),
            "unit": self._unit.copy(),
            "length": self._len.copy(),
            "ra": self._ra.copy(),
            "rb": self._rb.copy(),
            "sin": self._sin.copy(),
            "cos": self._cos.copy(),
        }

    def path_to(self, branch: str) -> Centerline:
        """Centerline from the root's first point to the last point of `branch`.

        At each junction the parent's last point (and its radius) is kept and the child's first
        point, which coincides with it within the junction tolerance, is dropped.

        Parameters
        ----------
        branch : str
            Name of the target branch.

        Returns
        -------
        Centerline
            points, shape (m, 3) [m], and radii, shape (m,) [m].
        """
        chain = [self.branch(branch)]
        while chain[-1].parent is not None:
            chain.append(self._branches[chain[-1].parent])
        chain.reverse()
        points = [chain[0].points] + [b.points[1:] for b in chain[1:]]
        radii = [chain[0].radii] + [b.radii[1:] for b in chain[1:]]
        return Centerline(np.concatenate(points), np.concatenate(radii))

    # -- queries -------------------------------------------------------------------------------

    def _prepare(self, points: Any) -> tuple[np.ndarray, bool]:
        p = np.asarray(points, dtype=float)
        single = p.ndim == 1
        if p.shape[-1:] != (3,) or p.ndim not in (1, 2):
            raise VesselError(f"points must have shape (n, 3) or (3,), got {p.shape}")
        return p.reshape(-1, 3), single

    def _project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Axial coordinate h from each segment's start (n, S) and squared radial distance q2."""
        n_seg = len(self._len)
        local = p @ self._frame
        local -= self._offset
        h = local[:, :n_seg]
        q2 = local[:, n_seg : 2 * n_seg] ** 2
        q2 += local[:, 2 * n_seg :] ** 2
        return h, q2

    def signed_distance(self, points: Any) -> np.ndarray:
        """Signed distance to the vessel wall [m]: negative inside the lumen.

        Exact outside the lumen. Inside, it is exact within a single segment; where segments
        overlap (at the polyline's bends and at bifurcations) its magnitude is the largest depth
        inside any one segment, a lower bound of the true distance to the wall (conservative).

        Parameters
        ----------
        points : array_like
            Query points, shape (n, 3) or (3,) [m].

        Returns
        -------
        numpy.ndarray
            Shape (n,) (or () for one point) [m].
        """
        p, single = self._prepare(points)
        h, q2 = self._project(p)
        q = np.sqrt(q2)
        sin, cos, length = self._sin, self._cos, self._len
        u = h * cos - q * sin  # coordinate along the side wall, from the start ball's tangent point
        per_segment = h * sin + q * cos - self._ra  # the side wall
        cap_a = np.sqrt(h * h + q2) - self._ra  # the start ball
        np.copyto(per_segment, cap_a, where=u < 0.0)
        h = h - length
        cap_b = np.sqrt(h * h + q2) - self._rb  # the end ball
        np.copyto(per_segment, cap_b, where=u > length * cos)
        result = per_segment.min(axis=1)
        return result[0] if single else result

    def inside(self, points: Any) -> np.ndarray:
        """True where a point lies in the lumen (signed distance < 0); shape (n,) bool."""
        return self.signed_distance(points) < 0.0

    def nearest(self, points: Any) -> Nearest:
        """Nearest centerline point (Euclidean) of each query point.

        Ties (a point equidistant from two branches, e.g. exactly at a junction) go to the
        branch that comes first in the file.

        Parameters
        ----------
        points : array_like
            Query points, shape (n, 3) or (3,) [m].

        Returns
        -------
        Nearest
            point [m], branch name, local radius [m], arc length along the branch [m] and the
            distance to the centerline [m]; arrays of length n (scalars for one point).
        """
        p, single = self._prepare(points)
        h, q2 = self._project(p)
        hc = np.clip(h, 0.0, self._len)
        dist2 = q2 + (h - hc) ** 2
        seg = np.argmin(dist2, axis=1)
        rows = np.arange(len(p))
        along = hc[rows, seg]
        frac = along / self._len[seg]
        result = Nearest(
            point=self._a[seg] + self._unit[seg] * along[:, None],
            branch=self._names[self._owner[seg]],
            radius=self._ra[seg] + frac * (self._rb[seg] - self._ra[seg]),
            arc_length=self._start[seg] + along,
            distance=np.sqrt(dist2[rows, seg]),
        )
        if single:
            return Nearest(*(field[0] for field in result))
        return result


# -- loading -----------------------------------------------------------------------------------


def _read_branch(r: _Reader, key: str) -> Branch:
    path = r.path
    name = r.string("name")
    parent = r.raw("parent")
    if parent is not None and (not isinstance(parent, str) or not parent):
        raise ConfigError(
            f"expected a branch name or null, got {parent!r}", path=path, key=key + "parent"
        )
    raw_points = r.raw("points")
    if not isinstance(raw_points, list) or len(raw_points) < 2:
        raise ConfigError("expected a list of at least 2 points", path=path, key=key + "points")
    points = np.array(
        [number_list(p, path, f"{key}points[{i}]", 3) for i, p in enumerate(raw_points)]
    )
    radii = number_list(r.raw("radii"), path, key + "radii")
    if len(radii) != len(points):
        raise ConfigError(
            f"expected {len(points)} radii (one per point), got {len(radii)}",
            path=path,
            key=key + "radii",
        )
    for i, radius in enumerate(radii):
        if radius <= 0.0:
            raise ConfigError(
                f"must be positive, got {radius:g}", path=path, key=f"{key}radii[{i}]"
            )
    lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
    for i, (length, dr) in enumerate(zip(lengths, np.abs(np.diff(radii)), strict=True)):
        if length <= dr:
            raise ConfigError(
                f"segment length {length:g} m must exceed its change of radius {dr:g} m",
                path=path,
                key=f"{key}points[{i + 1}]",
            )
    return Branch(name=name, parent=parent, points=points, radii=radii)


def parse_phantom(data: dict[str, Any], path: str = "<memory>") -> Phantom:
    """Build a phantom from an already parsed YAML mapping, validating it (see `load_phantom`)."""
    r = _Reader(data, path)
    frame = r.string("frame")
    tolerance = r.number("junction_tolerance", DEFAULT_JUNCTION_TOLERANCE, positive=True)
    branches, keys = r.named("segments", "segments", lambda b: _read_branch(b, b.prefix))
    by_name = {b.name: b for b in branches}
    roots = [b.name for b in branches if b.parent is None]
    if not roots:
        raise ConfigError(
            "no root: exactly one segment must have parent null", path=path, key="segments"
        )
    if len(roots) > 1:
        raise ConfigError(
            f"several roots ({', '.join(roots)}): exactly one segment may have parent null",
            path=path,
            key=keys[roots[1]] + ".parent",
        )
    for branch in branches:
        if branch.parent is not None and branch.parent not in by_name:
            raise ConfigError(
                f"unknown parent {branch.parent!r}", path=path, key=keys[branch.name] + ".parent"
            )
    for branch in branches:
        chain = [branch.name]
        while by_name[chain[-1]].parent is not None:
            chain.append(by_name[chain[-1]].parent)
            if chain[-1] in chain[:-1]:
                raise ConfigError(
                    f"cycle {' -> '.join(chain)}", path=path, key=keys[branch.name] + ".parent"
                )
    for branch in branches:
        if branch.parent is None:
            continue
        gap = float(np.linalg.norm(branch.points[0] - by_name[branch.parent].points[-1]))
        if gap > tolerance:
            raise ConfigError(
                f"must start on the last point of parent {branch.parent!r} "
                f"(off by {gap:.3g} m, tolerance {tolerance:g} m)",
                path=path,
                key=keys[branch.name] + ".points[0]",
            )
    return Phantom(branches, frame=frame, source=path)


def load_phantom(path: str | Path) -> Phantom:
    """Load and validate a vessel phantom file.

    Checks: a `frame` string; a non-empty `segments` list, each with a unique `name`, a `parent`
    (null for exactly one root), at least 2 `points` of 3 finite numbers [m] and one positive
    radius per point [m]; each segment longer than its change of radius; parents exist; no cycle;
    each child starts on its parent's last point within `junction_tolerance` [m] (default 1 um).

    Parameters
    ----------
    path : str or Path
        The YAML file.

    Returns
    -------
    Phantom

    Raises
    ------
    ConfigError
        One line naming the file and the dotted key.
    """
    path = str(path)
    return parse_phantom(load_yaml(path), path)
