"""Electromagnetic-actuation coils: geometry, field and gradient per ampere, and a field cache.

Pure numpy and magpylib (no ROS). SI units throughout; every position is in the coil file's
``frame`` (``vessel``), every field in tesla [T], every gradient in tesla per metre [T/m].

Model
    Each coil is one electrical channel (one amplifier) made of one or more windings
    (magpylib current sources: circular loops `magpylib.current.Circle` or closed polylines
    `magpylib.current.Polyline`, e.g. the four saddles of a Golay set). The coils are air-core,
    so the field is exactly linear in the currents: ``B(x) = sum_k I_k b_k(x)`` and
    ``J(x) = dB/dx (x) = sum_k I_k G_k(x)``, with ``b_k`` and ``G_k`` the field and the Jacobian
    (``G[i, j] = dB_i / dx_j``) of coil k at one ampere. In free space curl B = 0 and div B = 0:
    ``G_k`` is symmetric and traceless.

Jacobian
    ``jacobian_per_ampere`` takes central finite differences of magpylib's field with the step
    `JACOBIAN_STEP` = 10 um. The truncation error is about (h / L)^2 / 6 relative, L being the
    distance to the nearest conductor (>= 30 mm for the default coil set): 2e-8 relative; the
    round-off, eps |B| / h, is about 1e-12 relative. Measured on the default set over the
    workspace, per coil: symmetric and traceless to 3e-8 of max |G| (the truncation
    error), and a loop's on-axis gradient matches the analytic
    -3 mu0 N R^2 z / (2 (R^2 + z^2)^2.5) to 2e-8 relative (test/test_coils.py).

Cache
    The 1 kHz loop never calls magpylib: `FieldCache` holds ``b_k`` and ``G_k`` on a regular grid
    over the workspace (the phantom's bounding box plus a 1 mm margin) and interpolates
    trilinearly. For the default coil set (config/ema_coils.yaml) on the default 2 mm grid
    (8 x 7 x 5 nodes over the phantom, built in about 0.3 s), the interpolation error against
    direct magpylib at random workspace points is at most 5e-8 T/A on the field (3e-5 of the
    largest field per ampere) and 3e-5 T/(m A) on the gradient (4e-4 of the largest gradient per
    ampere) (test/test_coils.py, benchmarks/coil_allocation.py). In the allocator's terms, with
    the 15 mT bias and u_max on every axis, a magpylib forward computation from the allocated
    currents differs from the request by under 0.1 uT and 4e-5 T/m (0.05 % of u_max). The
    error scales as the spacing squared: a 1 mm grid (14 x 12 x 9) gives 7e-5 on the gradient
    and takes about 2.5 s to build. Within one spacing outside the grid the boundary cell
    extrapolates linearly, with up to 3x that error at half a spacing out.

File format (YAML): see config/ema_coils.yaml, and `load_coils` for what is checked.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import _Reader, load_yaml, number_list
from ..errors import ConfigError

JACOBIAN_STEP = 1e-5  # [m] central-difference step of jacobian_per_ampere (see module doc)
DEFAULT_SPACING = 2e-3  # [m] FieldCache grid spacing (upper bound; the grid fits the box exactly)
DEFAULT_MARGIN = 1e-3  # [m] FieldCache margin around the workspace box
DEFAULT_SADDLE_SEGMENTS = 16  # chords per arc (7.5 deg for 120): sagitta 0.2 % of the radius
CLOSED_TOLERANCE = 1e-9  # [m] a polyline's last vertex must be this close to its first
_BAND = 1.0 + 1e-9  # [spacings] how far outside the grid box the cache extrapolates
_CHUNK = 8192  # observer points per magpylib call (bounds memory on polylines)

WINDING_TYPES = ("loop", "saddle", "polyline")


@dataclass(frozen=True)
class Winding:
    """One winding of a coil, relative to the coil system's centre.

    Parameters
    ----------
    kind : str
        ``loop``, ``saddle`` or ``polyline`` (saddles are stored as their polyline).
    sense : float
        +1 or -1: multiplies the winding's current.
    radius : float
        Loop radius [m] (loops only; 0 otherwise).
    position : numpy.ndarray
        Loop centre (3,) [m] (loops only).
    axis : numpy.ndarray
        Loop unit normal (3,); positive current circulates right-handed about it (loops only).
    vertices : numpy.ndarray
        Closed polyline (m, 3) [m] (saddles and polylines; empty for loops).
    """

    kind: str
    sense: float = 1.0
    radius: float = 0.0
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass(frozen=True)
class Coil:
    """One electrical channel: its windings and its electrical and thermal ratings.

    Parameters
    ----------
    name : str
        Unique name.
    role : str
        What the coil is for (free text, for messages and reports).
    turns : int
        Turns of every winding.
    resistance : float
        Electrical resistance R [Ohm].
    current_limit : float
        Largest current magnitude I_max [A] (amplifier rating, before thermal derating).
    thermal_resistance : float
        Coil-to-ambient thermal resistance R_th [K/W].
    heat_capacity : float
        Heat capacity C of the winding and its bobbin [J/K].
    ambient_temperature : float
        T_amb [C].
    max_temperature : float
        Temperature at which the current limit reaches zero [C].
    derate_start : float
        Temperature at which derating starts [C], in [ambient_temperature, max_temperature).
    windings : tuple of Winding
    inductance : float
        Self-inductance L [H]; NaN when the file gives none (no slew limit).
    supply_voltage : float
        The amplifier's voltage V [V]; with L it bounds the current's slew rate,
        dI/dt <= (V - R |I|) / L. NaN when the file gives none.
    """

    name: str
    role: str
    turns: int
    resistance: float
    current_limit: float
    thermal_resistance: float
    heat_capacity: float
    ambient_temperature: float
    max_temperature: float
    derate_start: float
    windings: tuple[Winding, ...]
    inductance: float = math.nan
    supply_voltage: float = math.nan

    @property
    def time_constant(self) -> float:
        """Thermal time constant R_th C [s]."""
        return self.thermal_resistance * self.heat_capacity


def _rotation_to(axis: np.ndarray) -> Any:
    """The scipy Rotation turning +z onto `axis` (a unit vector), the shortest way."""
    from scipy.spatial.transform import Rotation

    z = np.array([0.0, 0.0, 1.0])
    cross = np.cross(z, axis)
    sin, cos = float(np.linalg.norm(cross)), float(axis @ z)
    if sin < 1e-15:
        # Parallel or antiparallel: no unique axis; any perpendicular one turns -z back.
        return Rotation.identity() if cos > 0 else Rotation.from_rotvec([math.pi, 0.0, 0.0])
    return Rotation.from_rotvec(cross / sin * math.atan2(sin, cos))


def saddle_vertices(
    radius: float,
    z: tuple[float, float],
    phi: float,
    span: float,
    segments: int = DEFAULT_SADDLE_SEGMENTS,
) -> np.ndarray:
    """Closed polyline of a saddle on a cylinder of `radius` around the z axis.

    The arc at ``z[0]`` runs from ``phi - span / 2`` to ``phi + span / 2``, a straight side goes
    to ``z[1]``, the arc at ``z[1]`` runs back and the other side closes the loop.

    Parameters
    ----------
    radius : float
        Cylinder radius [m].
    z : (float, float)
        Axial positions of the two arcs [m].
    phi, span : float
        Centre and angular width of the arcs [deg].
    segments : int
        Chords per arc.

    Returns
    -------
    numpy.ndarray
        Vertices, shape (2 segments + 3, 3) [m]; last = first.
    """
    angles = np.radians(phi + np.linspace(-span / 2.0, span / 2.0, segments + 1))
    ring = np.column_stack([radius * np.cos(angles), radius * np.sin(angles)])
    first = np.column_stack([ring, np.full(len(ring), z[0])])
    second = np.column_stack([ring[::-1], np.full(len(ring), z[1])])
    return np.concatenate([first, second, first[:1]])


class CoilSystem:
    """A set of coils with vectorised field and Jacobian per ampere (magpylib).

    Parameters
    ----------
    coils : sequence of Coil
        The channels, in current-vector order.
    center : array_like, shape (3,)
        Position of the coils' origin in `frame` [m]; winding geometry is relative to it.
    frame : str
        Frame of `center` and of every query point.
    source : str
        Where the coil set came from (file path), for messages.
    """

    def __init__(
        self,
        coils: Sequence[Coil],
        *,
        center: Any = (0.0, 0.0, 0.0),
        frame: str = "vessel",
        source: str = "<memory>",
    ) -> None:
        if not coils:
            raise ValueError("a coil system needs at least one coil")
        self.coils = tuple(coils)
        self.center = np.asarray(center, dtype=float).reshape(3)
        self.frame = frame
        self.source = source
        self._sources = [self._magpylib_coil(c) for c in self.coils]

    def _magpylib_coil(self, coil: Coil) -> Any:
        import magpylib

        parts: list[magpylib.current.Circle | magpylib.current.Polyline] = []
        for w in coil.windings:
            current = coil.turns * w.sense  # one ampere of channel current
            if w.kind == "loop":
                parts.append(
                    magpylib.current.Circle(
                        current=current,
                        diameter=2.0 * w.radius,
                        position=self.center + w.position,
                        orientation=_rotation_to(w.axis),
                    )
                )
            else:
                parts.append(
                    magpylib.current.Polyline(current=current, vertices=self.center + w.vertices)
                )
        return magpylib.Collection(*parts, style_label=coil.name)

    # -- description ---------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.coils)

    @property
    def names(self) -> tuple[str, ...]:
        """Coil names, in current-vector order."""
        return tuple(c.name for c in self.coils)

    @property
    def current_limits(self) -> np.ndarray:
        """Rated current limits I_max, shape (k,) [A]."""
        return np.array([c.current_limit for c in self.coils])

    @property
    def resistances(self) -> np.ndarray:
        """Resistances, shape (k,) [Ohm]."""
        return np.array([c.resistance for c in self.coils])

    @property
    def inductances(self) -> np.ndarray:
        """Self-inductances, shape (k,) [H] (NaN: not given, no slew limit)."""
        return np.array([c.inductance for c in self.coils])

    @property
    def supply_voltages(self) -> np.ndarray:
        """Amplifier voltages, shape (k,) [V] (NaN: not given)."""
        return np.array([c.supply_voltage for c in self.coils])

    def magpylib_sources(self) -> list[Any]:
        """One magpylib Collection per coil, carrying the field of one ampere (for plotting)."""
        return [s.copy() for s in self._sources]

    # -- fields ----------------------------------------------------------------------------------

    @staticmethod
    def _points(points: Any) -> tuple[np.ndarray, bool]:
        p = np.asarray(points, dtype=float)
        if p.shape[-1:] != (3,) or p.ndim not in (1, 2):
            raise ValueError(f"points must have shape (n, 3) or (3,), got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("points must be finite")
        return p.reshape(-1, 3), p.ndim == 1

    def _field(self, p: np.ndarray) -> np.ndarray:
        import magpylib

        out = np.empty((len(p), len(self.coils), 3))
        for start in range(0, len(p), _CHUNK):
            chunk = p[start : start + _CHUNK]
            b = magpylib.getB(self._sources, chunk, squeeze=False)  # (k, 1, 1, n, 3)
            out[start : start + len(chunk)] = np.moveaxis(b[:, 0, 0], 0, 1)
        return out

    def field_per_ampere(self, points: Any) -> np.ndarray:
        """Field of each coil at one ampere, b_k(x).

        Parameters
        ----------
        points : array_like, shape (n, 3) or (3,)
            Query points in the coil set's frame [m].

        Returns
        -------
        numpy.ndarray
            Shape (n, k, 3) [T/A] ((k, 3) for a single point).
        """
        p, single = self._points(points)
        b = self._field(p)
        return b[0] if single else b

    def jacobian_per_ampere(self, points: Any, *, step: float = JACOBIAN_STEP) -> np.ndarray:
        """Jacobian of each coil's field at one ampere, G_k[i, j] = dB_i / dx_j.

        Central finite differences of magpylib's field (see the module docstring for the
        accuracy of the default step).

        Parameters
        ----------
        points : array_like, shape (n, 3) or (3,)
            Query points [m].
        step : float
            Difference step h [m].

        Returns
        -------
        numpy.ndarray
            Shape (n, k, 3, 3) [T/(m A)] ((k, 3, 3) for a single point).
        """
        p, single = self._points(points)
        if not (math.isfinite(step) and step > 0.0):
            raise ValueError(f"step must be positive, got {step!r}")
        shifts = np.concatenate([np.eye(3), -np.eye(3)]) * step  # (6, 3)
        b = self._field((p[:, None, :] + shifts[None]).reshape(-1, 3))
        b = b.reshape(len(p), 6, len(self.coils), 3)
        # G[n, k, i, j] = (B_i(x + h e_j) - B_i(x - h e_j)) / 2h
        jac = np.moveaxis((b[:, :3] - b[:, 3:]) / (2.0 * step), 1, -1)
        return jac[0] if single else jac

    def field_and_jacobian(
        self, points: Any, currents: Any, *, step: float = JACOBIAN_STEP
    ) -> tuple[np.ndarray, np.ndarray]:
        """Total field (n, 3) [T] and Jacobian (n, 3, 3) [T/m] for coil currents (k,) [A].

        Direct magpylib (slow: for checks and offline use, not the control loop).
        """
        i = np.asarray(currents, dtype=float).reshape(len(self.coils))
        b = np.einsum("nkc,k->nc", self.field_per_ampere(np.atleast_2d(points)), i)
        g = np.einsum("nkij,k->nij", self.jacobian_per_ampere(np.atleast_2d(points), step=step), i)
        return b, g


# -- field cache -------------------------------------------------------------------------------


class FieldCache:
    """Field and Jacobian per ampere on a regular grid, with trilinear interpolation.

    Build it with `FieldCache.build` (a box) or `FieldCache.for_phantom`. Interpolation works up
    to one grid spacing outside the box (linear extrapolation from the boundary cell); farther
    out it raises ValueError. See the module docstring for the measured accuracy.

    Parameters
    ----------
    axes : tuple of three numpy.ndarray
        Grid coordinates along x, y, z [m], each uniformly spaced, length >= 2.
    field : numpy.ndarray
        b_k at the nodes, shape (nx, ny, nz, k, 3) [T/A].
    jacobian : numpy.ndarray
        G_k at the nodes, shape (nx, ny, nz, k, 3, 3) [T/(m A)].
    names : tuple of str
        Coil names, in current order.
    build_time : float
        Seconds spent computing the nodes (0 if not built here).
    """

    def __init__(
        self,
        axes: tuple[np.ndarray, np.ndarray, np.ndarray],
        field: np.ndarray,
        jacobian: np.ndarray,
        *,
        names: tuple[str, ...] = (),
        build_time: float = 0.0,
    ) -> None:
        self.axes = tuple(np.asarray(a, dtype=float) for a in axes)
        self.shape = tuple(len(a) for a in self.axes)
        if any(n < 2 for n in self.shape):
            raise ValueError(f"every grid axis needs at least 2 nodes, got {self.shape}")
        k = field.shape[3]
        if field.shape != (*self.shape, k, 3) or jacobian.shape != (*self.shape, k, 3, 3):
            raise ValueError("field and jacobian do not match the grid")
        self.lower = np.array([a[0] for a in self.axes])
        self.upper = np.array([a[-1] for a in self.axes])
        self.spacing = (self.upper - self.lower) / (np.array(self.shape) - 1)
        self.n_coils = k
        self.names = names
        self.build_time = build_time
        n = int(np.prod(self.shape))
        self._field = np.ascontiguousarray(field.reshape(n, k * 3))
        self._jacobian = np.ascontiguousarray(jacobian.reshape(n, k * 9))
        nx, ny, nz = self.shape
        # Flat (C-order) offsets of a cell's 8 corners, in the order of locate's weights.
        self._offsets = np.array(
            [dx * ny * nz + dy * nz + dz for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]
        )
        self._lo = [float(v) for v in self.lower]
        self._inv = [float(1.0 / h) for h in self.spacing]
        self._cells = [n - 2 for n in self.shape]
        self._strides = (ny * nz, nz, 1)

    @classmethod
    def build(
        cls,
        coils: CoilSystem,
        lower: Any,
        upper: Any,
        *,
        spacing: float = DEFAULT_SPACING,
        margin: float = DEFAULT_MARGIN,
        step: float = JACOBIAN_STEP,
    ) -> FieldCache:
        """Compute the nodes over the box [lower - margin, upper + margin] with magpylib.

        Parameters
        ----------
        coils : CoilSystem
        lower, upper : array_like, shape (3,)
            Workspace box [m].
        spacing : float
            Largest grid spacing [m]; each axis gets ceil(extent / spacing) + 1 >= 2 nodes.
        margin : float
            Added on every side [m].
        step : float
            Finite-difference step of the Jacobian [m].
        """
        lo = np.asarray(lower, dtype=float).reshape(3) - margin
        hi = np.asarray(upper, dtype=float).reshape(3) + margin
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
            raise ValueError(f"empty or non-finite box {lo} .. {hi}")
        if not (math.isfinite(spacing) and spacing > 0.0):
            raise ValueError(f"spacing must be positive, got {spacing!r}")
        # The 1e-9 keeps an exact multiple of the spacing from gaining a node to round-off.
        counts = [max(2, math.ceil(float(e) / spacing - 1e-9) + 1) for e in hi - lo]
        axes = tuple(np.linspace(a, b, n) for a, b, n in zip(lo, hi, counts, strict=True))
        start = time.perf_counter()
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        field = coils.field_per_ampere(grid)
        jacobian = coils.jacobian_per_ampere(grid, step=step)
        elapsed = time.perf_counter() - start
        k = len(coils)
        return cls(
            axes,  # type: ignore[arg-type]
            field.reshape(*counts, k, 3),
            jacobian.reshape(*counts, k, 3, 3),
            names=coils.names,
            build_time=elapsed,
        )

    @classmethod
    def for_phantom(cls, coils: CoilSystem, phantom: Any, **options: Any) -> FieldCache:
        """`build` over a vessel phantom's bounding box (`Phantom.bounds`); same options."""
        lower, upper = phantom.bounds()
        return cls.build(coils, lower, upper, **options)

    def contains(self, points: Any) -> np.ndarray:
        """Whether each point (n, 3) lies in the grid box (bool, shape (n,))."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        return np.all((p >= self.lower) & (p <= self.upper), axis=1)

    # -- interpolation ---------------------------------------------------------------------------

    def locate(self, position: Sequence[float]) -> tuple[int, np.ndarray]:
        """Cell and trilinear weights of one position: the hot path (Python floats are fastest).

        Parameters
        ----------
        position : sequence of 3 float
            [m].

        Returns
        -------
        node : int
            Flat (C-order) index of the cell's lower corner; the cell's corners are
            ``node + offsets`` (see `corners`), the rows of ``cell_table(...)[node]``.
        weights : numpy.ndarray
            Shape (8,), summing to 1, corners ordered (x, y, z) = 000, 001, 010, ..., 111.

        Raises
        ------
        ValueError
            Non-finite position, or farther than one spacing outside the grid box.
        """
        x, y, z = position
        lo, inv, cells = self._lo, self._inv, self._cells
        fx = (x - lo[0]) * inv[0]
        fy = (y - lo[1]) * inv[1]
        fz = (z - lo[2]) * inv[2]
        # Also False for NaN. Up to one spacing out (plus round-off), the boundary cell
        # extrapolates linearly.
        if not (
            -_BAND <= fx <= cells[0] + 1.0 + _BAND
            and -_BAND <= fy <= cells[1] + 1.0 + _BAND
            and -_BAND <= fz <= cells[2] + 1.0 + _BAND
        ):
            raise ValueError(
                f"position {[x, y, z]} outside the field cache "
                f"{self.lower.tolist()} .. {self.upper.tolist()} (beyond one spacing)"
            )
        ix = min(max(math.floor(fx), 0), cells[0])
        iy = min(max(math.floor(fy), 0), cells[1])
        iz = min(max(math.floor(fz), 0), cells[2])
        tx, ty, tz = fx - ix, fy - iy, fz - iz
        sz = 1.0 - tz
        a = (1.0 - tx) * (1.0 - ty)
        b = (1.0 - tx) * ty
        c = tx * (1.0 - ty)
        d = tx * ty
        weights = np.array([a * sz, a * tz, b * sz, b * tz, c * sz, c * tz, d * sz, d * tz])
        return ix * self._strides[0] + iy * self._strides[1] + iz, weights

    def corners(self, position: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """Flat node indices (8,) and trilinear weights (8,) of one position (see `locate`)."""
        node, weights = self.locate([float(v) for v in position])
        return self._offsets + node, weights

    def cell_table(self, values: np.ndarray) -> np.ndarray:
        """Per-node values stacked by cell, for one-row lookups in a hot loop.

        Parameters
        ----------
        values : numpy.ndarray
            Shape (nodes, f), one row per node (C order).

        Returns
        -------
        numpy.ndarray
            Shape (nodes, 8, f): row ``node`` holds the values at the 8 corners of the cell
            whose lower corner is ``node`` (rows of nodes on the upper faces are padding).
            ``weights @ table[node]`` is the trilinear interpolation.
        """
        values = np.asarray(values)
        n = values.shape[0]
        index = np.minimum(np.arange(n)[:, None] + self._offsets[None, :], n - 1)
        return np.ascontiguousarray(values[index])

    def interpolate(self, points: Any) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated field and Jacobian per ampere.

        Parameters
        ----------
        points : array_like, shape (n, 3) or (3,)
            [m], within one spacing of the grid box.

        Returns
        -------
        field : numpy.ndarray
            Shape (n, k, 3) [T/A] ((k, 3) for a single point).
        jacobian : numpy.ndarray
            Shape (n, k, 3, 3) [T/(m A)] ((k, 3, 3) for a single point).
        """
        p, single = CoilSystem._points(points)
        idx = np.empty((len(p), 8), dtype=np.intp)
        w = np.empty((len(p), 8))
        for n, q in enumerate(p):
            idx[n], w[n] = self.corners(q)
        k = self.n_coils
        b = np.einsum("nc,ncf->nf", w, self._field[idx]).reshape(-1, k, 3)
        g = np.einsum("nc,ncf->nf", w, self._jacobian[idx]).reshape(-1, k, 3, 3)
        return (b[0], g[0]) if single else (b, g)

    def table(self, direction: Any) -> np.ndarray:
        """Allocation matrix A = [b_k; G_k m] at every node for a moment direction m.

        Parameters
        ----------
        direction : array_like, shape (3,)
            Moment direction m (normalised here).

        Returns
        -------
        numpy.ndarray
            Shape (nodes, 6 k): each row is the (6, k) matrix, C-order, rows
            (Bx, By, Bz, (G m)_x, (G m)_y, (G m)_z) [T/A, T/(m A)].
        """
        m = np.asarray(direction, dtype=float).reshape(3)
        m = m / np.linalg.norm(m)
        k = self.n_coils
        b = self._field.reshape(-1, k, 3)
        gm = self._jacobian.reshape(-1, k, 3, 3) @ m  # (nodes, k, 3)
        a = np.concatenate([b, gm], axis=2)  # (nodes, k, 6)
        return np.ascontiguousarray(np.swapaxes(a, 1, 2).reshape(-1, 6 * k))


# -- loading -----------------------------------------------------------------------------------


def _read_winding(r: _Reader) -> Winding:
    kind = r.raw("type")
    if kind not in WINDING_TYPES:
        raise ConfigError(
            f"expected one of {', '.join(WINDING_TYPES)}, got {kind!r}",
            path=r.path,
            key=r._key("type"),
        )
    sense = r.number("sense", 1.0)
    if sense not in (1.0, -1.0):
        raise ConfigError(f"must be 1 or -1, got {sense:g}", path=r.path, key=r._key("sense"))
    if kind == "loop":
        axis = r.vector("axis")
        norm = float(np.linalg.norm(axis))
        if norm == 0.0:
            raise ConfigError("must not be the zero vector", path=r.path, key=r._key("axis"))
        return Winding(
            kind=kind,
            sense=sense,
            radius=r.number("radius", positive=True),
            position=r.vector("position"),
            axis=axis / norm,
        )
    if kind == "saddle":
        radius = r.number("radius", positive=True)
        z = r.vector("z", 2)
        if z[0] == z[1]:
            raise ConfigError("the two arcs must be at different z", path=r.path, key=r._key("z"))
        phi = r.number("phi")
        span = r.number("span", positive=True)
        if span >= 360.0:
            raise ConfigError(
                f"must be below 360 degrees, got {span:g}", path=r.path, key=r._key("span")
            )
        segments = r.integer("segments", DEFAULT_SADDLE_SEGMENTS)
        if segments < 1:
            raise ConfigError("must be at least 1", path=r.path, key=r._key("segments"))
        vertices = saddle_vertices(radius, (float(z[0]), float(z[1])), phi, span, segments)
        return Winding(kind=kind, sense=sense, vertices=vertices)
    raw = r.raw("vertices")
    if not isinstance(raw, list) or len(raw) < 4:
        raise ConfigError(
            "expected a closed list of at least 4 vertices", path=r.path, key=r._key("vertices")
        )
    vertices = np.array(
        [number_list(item, r.path, f"{r._key('vertices')}[{i}]", 3) for i, item in enumerate(raw)]
    )
    if np.linalg.norm(vertices[-1] - vertices[0]) > CLOSED_TOLERANCE:
        raise ConfigError(
            "must be closed (last vertex = first)", path=r.path, key=r._key("vertices")
        )
    return Winding(kind=kind, sense=sense, vertices=vertices)


def _read_coil(r: _Reader) -> Coil:
    name = r.string("name")
    role = r.raw("role", "")
    if not isinstance(role, str):
        raise ConfigError(f"expected a string, got {role!r}", path=r.path, key=r._key("role"))
    turns = r.integer("turns")
    if turns < 1:
        raise ConfigError("must be at least 1", path=r.path, key=r._key("turns"))
    resistance = r.number("resistance", positive=True)
    limit = r.number("current_limit", positive=True)
    r_th = r.number("thermal_resistance", positive=True)
    capacity = r.number("heat_capacity", positive=True)
    ambient = r.number("ambient_temperature")
    t_max = r.number("max_temperature")
    if t_max <= ambient:
        raise ConfigError(
            f"must exceed ambient_temperature ({ambient:g} C), got {t_max:g}",
            path=r.path,
            key=r._key("max_temperature"),
        )
    derate = r.number("derate_start")
    if not ambient <= derate < t_max:
        raise ConfigError(
            f"must lie in [ambient_temperature, max_temperature) = [{ambient:g}, {t_max:g}) C, "
            f"got {derate:g}",
            path=r.path,
            key=r._key("derate_start"),
        )
    # Optional, together: the slew limit of the current (the coil driver's soft start and ramp).
    inductance, supply = (
        math.nan if r.raw(key, None) is None else r.number(key, positive=True)
        for key in ("inductance", "supply_voltage")
    )
    if math.isnan(inductance) != math.isnan(supply):
        missing = "supply_voltage" if math.isnan(supply) else "inductance"
        raise ConfigError(
            "inductance and supply_voltage go together (the current's slew limit)",
            path=r.path,
            key=r._key(missing),
        )
    if supply <= resistance * limit:
        raise ConfigError(
            f"{supply:g} V cannot drive current_limit {limit:g} A through {resistance:g} Ohm",
            path=r.path,
            key=r._key("supply_voltage"),
        )
    windings = [_read_winding(w) for w in r.mappings("windings", "windings")]
    return Coil(
        name=name,
        role=role,
        turns=turns,
        resistance=resistance,
        current_limit=limit,
        thermal_resistance=r_th,
        heat_capacity=capacity,
        ambient_temperature=ambient,
        max_temperature=t_max,
        derate_start=derate,
        windings=tuple(windings),
        inductance=inductance,
        supply_voltage=supply,
    )


def parse_coils(data: dict[str, Any], path: str = "<memory>") -> CoilSystem:
    """Build a coil system from an already parsed YAML mapping (see `load_coils`)."""
    r = _Reader(data, path)
    frame = r.string("frame")
    center = r.vector("center")
    coils, _ = r.named("coils", "coils", _read_coil)
    return CoilSystem(coils, center=center, frame=frame, source=path)


def load_coils(path: str | Path) -> CoilSystem:
    """Load and validate a coil file (config/ema_coils.yaml documents the format).

    Checks: a `frame` string; `center` (3 numbers [m]); a non-empty `coils` list, each with a
    unique `name`, an optional `role`, `turns` >= 1, positive `resistance` [Ohm],
    `current_limit` [A], `thermal_resistance` [K/W] and `heat_capacity` [J/K], optionally
    `inductance` [H] with `supply_voltage` [V] (enough to drive the current limit), temperatures
    [C] with ambient < max and derate_start in [ambient, max), and a non-empty `windings` list:
    ``loop`` (positive radius, position, non-zero axis), ``saddle`` (positive radius, two
    different z, phi, span in (0, 360) degrees, segments >= 1) or closed ``polyline``
    (>= 4 vertices); `sense` +1 or -1.

    Parameters
    ----------
    path : str or Path
        The YAML file.

    Returns
    -------
    CoilSystem

    Raises
    ------
    ConfigError
        One line naming the file and the dotted key.
    """
    path = str(path)
    return parse_coils(load_yaml(path), path)
