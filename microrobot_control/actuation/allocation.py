"""Coil-current allocation: from a commanded gradient to coil currents, within the limits.

Pure numpy (no ROS); SI units.

Problem
    The robot's moment is aligned with the field, direction m = B / |B|, so the force is
    F = V M (m . grad) B = V M J m. For coil currents I (k,), ``B = sum_k I_k b_k(x)`` and
    ``J m = sum_k I_k G_k(x) m``: for a fixed m both are linear in I, and the allocation solves

        A(x) I = r,   A = [[b_k(x)]; [G_k(x) m]] (6 x k),   r = [B0 m; u],   |I_k| <= L_k,

    with u [T/m] the controller's gradient command and B0 the bias field that magnetises and
    orients the robot (default 15 mT along +z of the vessel frame: our documented choice). A
    comes from the `FieldCache` by trilinear interpolation; the controller loop never calls
    magpylib.

Solution
    Weighted minimum norm, ``I = W A^T (A W A^T)^-1 r`` with W = diag(w) (`weighting`):
    ``current`` (w = 1: minimum current norm), ``power`` (w = 1 / R_k: minimum heat
    sum R_k I_k^2) or ``limits`` (w = L_k^2: minimum norm of I_k / L_k, which moves load off a
    derated coil and gives a coil derated to zero no current). With k = 6 this is A^-1 r. One
    6 x 6 solve with four right-hand sides gives the bias currents I_B = A+ [B0 m; 0] and the
    currents per unit gradient P (k, 3), so ``I(u) = I_B + P u`` (affine in u).

Saturation (the request is infeasible when some |I_k(u)| > L_k)
    ``clip``   Each component of u is clipped to the range the coils reach along that axis alone
               (with the bias on): as the paper clips u per axis. If the clipped vector still
               needs too much current, the currents are clipped (last resort).
    ``scale``  u is scaled along its own direction by the largest s in [0, 1] with
               |I_B + s P u| <= L (closed form, per coil), so the direction of the force is kept
               and the bias field too. If the bias alone does not fit (s = 0 still infeasible),
               the currents are clipped (last resort).
    The last resort is `fallback`: ``clip`` (clip each current to its limit: the field and the
    gradient then both deviate) or ``lsq`` (bounded least squares, scipy.optimize.lsq_linear
    over all coils, the field rows weighted 10x above the gradient rows in units of B0 and
    u_ref; 0.5-1 ms a call). Either way the achieved field and gradient are recomputed from the
    final currents (A I): that is what the plant gets. ``scale`` needs the last resort only when
    the bias itself does not fit (coils derated hard); ``clip`` needs it whenever the clipped
    axes do not fit together, which is common for large requests (14 % of the benchmark's mixed
    requests, 0.01-1 T/m): prefer ``scale``, and keep ``lsq`` out of a 1 kHz loop under
    ``clip`` (its p99 is then several ms).

Feasibility is that of the weighted minimum-norm currents: with k > 6 the null space of A is
not searched for another exact solution (the ``lsq`` fallback does search it, within bounds).

Cost (benchmarks/coil_allocation.py on a shared 2-core x86 VM, numpy, limits passed every
step): 35 us per allocation at p50, cache lookup included (p99 65 us on a quiet machine), and
40 us p50 (p99 about 100 us) when saturated: the closed forms run in plain Python on the k
currents, where numpy's per-call overhead would dominate.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from scipy.linalg.lapack import dposv as _dposv

from ..errors import MicrorobotError
from .coils import CoilSystem, FieldCache

POLICIES = ("clip", "scale")
WEIGHTINGS = ("current", "power", "limits")
FALLBACKS = ("clip", "lsq")
DEFAULT_BIAS_FIELD = 0.015  # [T] B0
DEFAULT_GRADIENT_SCALE = 0.0784  # [T/m] u_ref of the lsq fallback's weights (the robot's u_max)
_SINGULAR_PIVOT = 1e-12  # (min / max Cholesky pivot)^2 below which A W A^T is taken as singular
_AT_LIMIT = 1e-9  # a coil is "at its limit" within this fraction of it
_FIELD_PRIORITY = 10.0  # lsq fallback: weight of the field rows against the gradient rows


class AllocationError(MicrorobotError):
    """An allocator is set up inconsistently (coils and cache differ, bad bias or direction)."""


class Allocation(NamedTuple):
    """Result of one allocation (a NamedTuple: immutable, and cheaper to build than a frozen
    dataclass, which matters at 1 kHz).

    Attributes
    ----------
    currents : numpy.ndarray
        Coil currents, shape (k,) [A], each within its limit.
    achieved_gradient : numpy.ndarray
        (m . grad) B = J m from the final currents, shape (3,) [T/m] (m the allocator's
        direction): what the plant gets.
    achieved_field : numpy.ndarray
        B from the final currents, shape (3,) [T].
    saturated : bool
        True when the request could not be met exactly (u scaled or clipped, currents clipped,
        or A rank-deficient).
    limited_coils : tuple of str
        Coils at their limit, |I_k| >= L_k (1 - 1e-9), including coils derated to zero.
    target_gradient : numpy.ndarray
        The gradient the policy asked the coils for (the request, scaled or clipped), (3,)
        [T/m].
    scale : float
        ``scale`` policy: the factor s applied to the request (1 when feasible); ``clip``
        policy: |target| / |request| (1 when feasible or for a zero request).
    fallback : bool
        The last resort (clip of the currents or bounded least squares) was used.
    """

    currents: np.ndarray
    achieved_gradient: np.ndarray
    achieved_field: np.ndarray
    saturated: bool
    limited_coils: tuple[str, ...]
    target_gradient: np.ndarray
    scale: float
    fallback: bool


def _vector3(value: Any, what: str) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.shape != (3,):
        raise ValueError(f"{what} must have shape (3,), got {v.shape}")
    a, b, c = v.tolist()
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
        raise ValueError(f"{what} must be finite, got {[a, b, c]}")
    return v


def _reach(base: list[float], step: list[float], limits: list[float]) -> tuple[float, float]:
    """Largest t >= 0 with |base + t step| <= limits, forwards and backwards.

    Returns ``(t_forward, t_backward)``: base + t step fits for t in [-t_backward, t_forward]
    (+inf where no coil ever reaches its limit). Assumes |base| <= limits. Plain Python: on
    k ~ 8 numbers it beats numpy's per-call overhead severalfold.
    """
    forward = backward = math.inf
    for b, d, cap in zip(base, step, limits, strict=True):
        if d > 0.0:
            f, r = (cap - b) / d, (cap + b) / d
        elif d < 0.0:
            f, r = (cap + b) / -d, (cap - b) / -d
        else:
            continue
        if f < forward:
            forward = f
        if r < backward:
            backward = r
    # Both >= 0 whenever |base| <= limits; the clamp removes round-off.
    return max(forward, 0.0), max(backward, 0.0)


class Allocator:
    """Coil currents for a commanded gradient, at 1 kHz, from a `FieldCache`.

    Parameters
    ----------
    coils : CoilSystem
        The coils (names, rated current limits, resistances).
    cache : FieldCache
        Field and Jacobian per ampere over the workspace, built for these coils.
    bias_field : float
        B0 [T]: the field held along `direction` (default 15 mT).
    direction : array_like, shape (3,)
        Moment direction m (default +z), normalised here.
    policy : {'clip', 'scale'}
        What to do with an infeasible request (module docstring).
    weighting : {'current', 'power', 'limits'}
        Which norm of the currents the solution minimises (module docstring).
    fallback : {'clip', 'lsq'}
        Last resort when even the policy's target does not fit.
    gradient_scale : float
        u_ref [T/m], the unit of the gradient rows in the ``lsq`` fallback.

    Raises
    ------
    AllocationError
        Cache and coils differ, or a bad bias, direction or option.
    """

    def __init__(
        self,
        coils: CoilSystem,
        cache: FieldCache,
        *,
        bias_field: float = DEFAULT_BIAS_FIELD,
        direction: Any = (0.0, 0.0, 1.0),
        policy: str = "clip",
        weighting: str = "current",
        fallback: str = "clip",
        gradient_scale: float = DEFAULT_GRADIENT_SCALE,
    ) -> None:
        if cache.n_coils != len(coils) or (cache.names and cache.names != coils.names):
            raise AllocationError(
                f"the field cache is for coils {cache.names}, not {coils.names} ({coils.source})"
            )
        if len(coils) < 6:
            raise AllocationError(
                f"{len(coils)} coils cannot set 3 field and 3 gradient components ({coils.source})"
            )
        for name, value, allowed in (
            ("policy", policy, POLICIES),
            ("weighting", weighting, WEIGHTINGS),
            ("fallback", fallback, FALLBACKS),
        ):
            if value not in allowed:
                raise AllocationError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")
        if not (math.isfinite(bias_field) and bias_field > 0.0):
            raise AllocationError(f"bias_field must be positive, got {bias_field!r}")
        if not (math.isfinite(gradient_scale) and gradient_scale > 0.0):
            raise AllocationError(f"gradient_scale must be positive, got {gradient_scale!r}")
        m = np.asarray(direction, dtype=float).reshape(-1)
        norm = float(np.linalg.norm(m)) if m.shape == (3,) else 0.0
        if not (math.isfinite(norm) and norm > 0.0):
            raise AllocationError(f"direction must be a non-zero 3-vector, got {direction!r}")
        self.coils = coils
        self.cache = cache
        self.bias_field = float(bias_field)
        self.direction = m / norm
        self.policy = policy
        self.weighting = weighting
        self.fallback = fallback
        self.gradient_scale = float(gradient_scale)
        self.n = len(coils)
        self.names = coils.names
        self.rated_limits = coils.current_limits
        self.rated_limits.setflags(write=False)
        self._rated_caps = self.rated_limits.tolist()
        self._largest_rating = max(self._rated_caps)
        self._inv_resistance = 1.0 / coils.resistances
        self.bias = self.bias_field * self.direction  # B_des [T]
        # Rows in units of B0 and u_ref: the 6 x 6 system is then well scaled (its condition
        # is that of the geometry, not of T against T/m), the solution set is unchanged.
        self._row = np.concatenate(
            [np.full(3, 1.0 / self.bias_field), np.full(3, 1.0 / self.gradient_scale)]
        )
        self._unrow = 1.0 / self._row
        table = cache.table(self.direction) * np.repeat(self._row, self.n)  # (nodes, 6 k)
        self._cells = cache.cell_table(table)  # (nodes, 8, 6 k)
        # Right-hand sides [r_B | e_x | e_y | e_z] (scaled rows): the bias, then a unit gradient
        # per axis, so that the currents are I(u) = P [1, u_x, u_y, u_z].
        rhs = np.zeros((6, 4))
        rhs[:3, 0] = self.bias
        rhs[3:, 1:] = np.eye(3)
        self._rhs = rhs * self._row[:, None]
        if fallback == "lsq":
            # scipy.optimize takes ~0.1 s to import: not inside the first saturated step.
            import scipy.optimize  # noqa: F401

    # -- pieces ----------------------------------------------------------------------------------

    def _scaled_matrix(self, x: np.ndarray) -> np.ndarray:
        node, w = self.cache.locate(x.tolist())  # Python floats: the fast path of locate
        return np.dot(w, self._cells[node]).reshape(6, self.n)

    def matrix(self, position: Any) -> np.ndarray:
        """A(x) = [b_k; G_k m] at a position, shape (6, k) [T/A; T/(m A)] (cache interpolation).

        Raises
        ------
        ValueError
            Non-finite position or outside the cache (beyond one grid spacing).
        """
        return self._scaled_matrix(_vector3(position, "position")) * self._unrow[:, None]

    def _limits(self, limits: Any) -> tuple[np.ndarray, list[float]]:
        """This step's limits as an array and as a list (for the Python-level checks)."""
        if limits is None:
            return self.rated_limits, self._rated_caps
        lim = np.asarray(limits, dtype=float)
        if lim.shape != (self.n,):
            raise ValueError(f"limits must have shape ({self.n},), got {lim.shape}")
        values = lim.tolist()
        # NaN fails every comparison: one chained test covers finite and non-negative.
        if not all(0.0 <= v < math.inf for v in values):
            raise ValueError(f"limits must be finite and non-negative, got {values}")
        # A caller's limit never raises a coil above its rating.
        caps = [v if v < r else r for v, r in zip(values, self._rated_caps, strict=True)]
        return np.array(caps), caps

    def _basis(self, a: np.ndarray, limits: np.ndarray) -> tuple[np.ndarray, bool]:
        """Currents P (k, 4) for [r_B | e_x | e_y | e_z] from the scaled A, and whether A W A^T
        was regular (else: minimum-norm least squares)."""
        if self.weighting == "current":
            w = None
            aw = a
        else:
            w = self._inv_resistance if self.weighting == "power" else limits * limits
            aw = a * w
        chol, y, info = _dposv(np.dot(aw, a.T), self._rhs)
        if info == 0:
            d = chol.diagonal().tolist()  # Python min/max beat numpy's on 6 numbers
            # cond(A W A^T) >= (max d / min d)^2: a tiny pivot flags a rank-deficient A.
            if min(d) ** 2 > _SINGULAR_PIVOT * max(d) ** 2:
                return np.dot(aw.T, y), True
        # Rank-deficient (e.g. coils derated to zero under `limits` weighting): least squares
        # with minimum weighted norm, through the SVD.
        root = np.ones(self.n) if w is None else np.sqrt(w)
        z, *_ = np.linalg.lstsq(a * root, self._rhs, rcond=1e-10)
        return z * root[:, None], False

    def reach(self, position: Any, *, limits: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Per-axis gradient range with the bias on, each axis alone: (lower (3,), upper (3,)).

        lower <= 0 <= upper [T/m]; both 0 when the bias alone does not fit the limits.
        """
        lim, caps = self._limits(limits)
        p, _ = self._basis(self._scaled_matrix(_vector3(position, "position")), lim)
        lower, upper = self._axis_reach(p, caps)
        return np.array(lower), np.array(upper)

    @staticmethod
    def _axis_reach(p: np.ndarray, caps: list[float]) -> tuple[list[float], list[float]]:
        base = p[:, 0].tolist()
        if not all(-cap <= b <= cap for b, cap in zip(base, caps, strict=True)):
            return [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        reach = [_reach(base, column, caps) for column in p[:, 1:].T.tolist()]
        return [-r for _, r in reach], [f for f, _ in reach]

    # -- allocation ------------------------------------------------------------------------------

    def allocate(self, position: Any, gradient: Any, *, limits: Any = None) -> Allocation:
        """Currents that produce the bias field and the gradient u at a position.

        Parameters
        ----------
        position : array_like, shape (3,)
            Robot position in the coil set's frame [m].
        gradient : array_like, shape (3,)
            Requested (m . grad) B = u [T/m].
        limits : array_like, shape (k,), optional
            Current limits of this step [A] (e.g. `ThermalModel.current_limits`), each capped at
            the coil's rating; default: the ratings.

        Returns
        -------
        Allocation

        Raises
        ------
        ValueError
            Non-finite or mis-shaped input, or a position outside the field cache.
        """
        x = _vector3(position, "position")
        u = _vector3(gradient, "gradient")
        lim, caps = self._limits(limits)
        a = self._scaled_matrix(x)
        p, regular = self._basis(a, lim)
        base = p[:, 0]
        currents = base + np.dot(p[:, 1:], u)
        # The checks and the saturation run on Python lists: numpy's per-call overhead
        # (microseconds) dwarfs the work on 8 numbers.
        cur = currents.tolist()
        target = u.copy()
        scale = 1.0
        saturated = False
        fallback = False
        slack = [cap - abs(c) for c, cap in zip(cur, caps, strict=True)]
        if min(slack) < 0.0:
            saturated = True
            b0 = base.tolist()
            bias_fits = all(-cap <= b <= cap for b, cap in zip(b0, caps, strict=True))
            if self.policy == "scale":
                scale = 0.0
                if bias_fits:
                    step = [c - b for c, b in zip(cur, b0, strict=True)]
                    scale = min(1.0, _reach(b0, step, caps)[0])
                    cur = [b + scale * d for b, d in zip(b0, step, strict=True)]
                else:
                    cur = b0
                target = scale * u
            else:
                lower, upper = self._axis_reach(p, caps)
                request = u.tolist()
                clipped = [
                    min(max(v, lo), hi) for v, lo, hi in zip(request, lower, upper, strict=True)
                ]
                target = np.array(clipped)
                norm = math.hypot(*request)
                scale = math.hypot(*clipped) / norm if norm > 0.0 else 1.0
                cur = (base + np.dot(p[:, 1:], target)).tolist()
            tolerance = 1.0 + 1e-12
            if any(abs(c) > cap * tolerance for c, cap in zip(cur, caps, strict=True)):
                fallback = True
                if self.fallback == "lsq":
                    cur = self._bounded(a, target, lim).tolist()
            # Removes the last ulp of the closed forms, or is the last resort itself.
            cur = [min(max(c, -cap), cap) for c, cap in zip(cur, caps, strict=True)]
            currents = np.array(cur)
            slack = [cap - abs(c) for c, cap in zip(cur, caps, strict=True)]
        achieved = np.dot(a, currents) * self._unrow
        if not regular and not saturated:
            # A rank-deficient A may still reach this particular request.
            residual = achieved - np.concatenate([self.bias, target])
            saturated = bool(np.abs(residual * self._row).max() > 1e-6)
        limited: tuple[str, ...] = ()
        if min(slack) <= _AT_LIMIT * self._largest_rating:  # else no coil can be at its limit
            limited = tuple(
                name
                for name, room, cap in zip(self.names, slack, caps, strict=True)
                if room <= _AT_LIMIT * cap
            )
        return Allocation(
            currents=currents,
            achieved_gradient=achieved[3:],
            achieved_field=achieved[:3],
            saturated=saturated,
            limited_coils=limited,
            target_gradient=target,
            scale=scale,
            fallback=fallback,
        )

    def _bounded(self, a: np.ndarray, target: np.ndarray, lim: np.ndarray) -> np.ndarray:
        """Bounded least squares on the scaled rows; coils with a zero limit stay at zero."""
        from scipy.optimize import lsq_linear  # imported in __init__ already: no stall here

        free = lim > 0.0
        out = np.zeros(self.n)
        if not np.any(free):
            return out
        # `a` has rows in units of B0 and u_ref already; the field rows get the priority.
        priority = np.repeat([_FIELD_PRIORITY, 1.0], 3)
        r = np.concatenate([self.bias, target]) * self._row * priority
        result = lsq_linear(
            a[:, free] * priority[:, None], r, bounds=(-lim[free], lim[free]), method="bvls"
        )
        out[free] = result.x
        return out
