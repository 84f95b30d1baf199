"""Kinematics of the Novint Falcon: R. E. Stamper's model of a three-legged delta robot.

Frame and units
---------------
Positions are in the Falcon frame [m]: x to the user's right, y up, z along the grip axis,
away from the base towards the user. The workspace origin is `ORIGIN` = (0, 0, 0.150) m and
the usable box is `WORKSPACE`. Motor angles ``theta`` are the thigh angles theta_1 of legs
1-3 [rad]; encoder counts map to them affinely (`encoder_to_angle`).

Model
-----
Leg i is mounted at angle ``phi_i`` about the z axis. In the leg's own frame (u, v, w), the
grip position is ``u = cos(phi) x + sin(phi) y - r``, ``v = -sin(phi) x + cos(phi) y - s``,
``w = z``, and the leg closes as::

    u = a cos(theta1) - c + R cos(theta2)
    v = b cos(theta3) - f
    w = a sin(theta1) + R sin(theta2),       R = d + e + b sin(theta3)

(a: thigh, b: shin parallelogram side, c, f: offsets of the shin joint from the grip centre,
d, e: knee and ankle joints, r, s: leg base offsets). So ``theta3 = acos((v + f) / b)``; then
eliminating theta2 gives ``2 a rho cos(theta1 - alpha) = rho^2 + a^2 - R^2`` with
``rho = hypot(u + c, w)``, ``alpha = atan2(w, u + c)``, whose branch
``theta1 = alpha - acos(...)`` is the Falcon's (knee outwards).

Jacobian
--------
Differentiating the closure and eliminating d(theta2), d(theta3) leg by leg::

    a sin(theta2 - theta1) d(theta1) = cos(theta2) du + cot(theta3) dv + sin(theta2) dw

which gives ``J = d(theta)/d(p)`` (rows: legs) in closed form (`jacobian`).

Force to motor torque (sign and sense)
--------------------------------------
With ``theta = IK(p)`` and ``d(theta) = J dp``, let F [N] be the force the grip exerts on the
hand and tau [N m] the motor torques, positive in the sense of increasing theta1. Static
equilibrium by virtual work: ``tau . d(theta) = F . dp`` for every dp, i.e.
``tau^T J dp = F^T dp``, so ``J^T tau = F`` and::

    tau = J^-T F = (dp/d(theta))^T F

i.e. "tau = J^T F" holds with the *position* Jacobian dp/d(theta) = J^-1, not with J itself.
The firmware takes ``counts = -10000 tau`` (the gain and the minus sign of libnifalcon: a
positive count drives theta1 down), rounded and limited (`force_to_counts`).

Constants follow the libnifalcon project's geometry of Stamper's model (BSD); the code is our
own. The hot path (one forward solve and one force conversion per 1 ms cycle) is plain scalar
Python (`solve_forward`, `counts_for_force`); the numpy functions take any leading shape.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from math import acos, atan2, cos, isfinite, pi, radians, sin, sqrt
from typing import NamedTuple

import numpy as np

from .errors import KinematicsError
from .protocol import INT16_MAX

# -- encoders ----------------------------------------------------------------------------------

SHAFT_DIAMETER = 0.01425  # [m] motor capstan
DRUM_DIAMETER = 0.110  # [m] arm drum driven by the capstan cable
COUNTS_PER_REV = 1280  # encoder counts per motor revolution (320 slots, 4 edges each)
THETA_OFFSET_DEG = 35.0  # [deg] thigh angle at encoder count 0 (after homing)
# [deg/count]: cable travel per count over the drum circumference, about 0.036434
DEG_PER_COUNT = (SHAFT_DIAMETER * pi / COUNTS_PER_REV) / (pi * DRUM_DIAMETER / 360.0)
RAD_PER_COUNT = radians(DEG_PER_COUNT)
THETA_OFFSET = radians(THETA_OFFSET_DEG)

# -- motors ------------------------------------------------------------------------------------

COUNTS_PER_NM = 10000.0  # firmware counts per N m of motor torque (nominal)
MOTOR_SIGN = -1.0  # counts = MOTOR_SIGN * COUNTS_PER_NM * tau
DEFAULT_COUNT_LIMIT = 4096  # safe |counts| per motor; the wire allows up to 32767


@dataclass(frozen=True)
class Geometry:
    """Link lengths of Stamper's model [m] and leg mounting angles [rad]."""

    a: float = 0.060  # thigh
    b: float = 0.1025  # shin parallelogram side
    c: float = 0.01443  # shin joint to grip centre, u component
    d: float = 0.01125  # knee joint
    e: float = 0.01125  # ankle joint
    f: float = -0.025  # shin joint to grip centre, v component
    r: float = 0.040  # base to leg, u component
    s: float = -0.02309  # base to leg, v component
    # 90, -30, -150 degrees, plus the 15 degree tilt of the Falcon's legs
    phi: tuple[float, float, float] = (
        pi / 2 + pi / 12,
        -pi / 6 + pi / 12,
        -5 * pi / 6 + pi / 12,
    )


GEOMETRY = Geometry()


@dataclass(frozen=True)
class Box:
    """An axis-aligned box [m] in the Falcon frame."""

    lower: tuple[float, float, float]
    upper: tuple[float, float, float]

    @property
    def center(self) -> tuple[float, float, float]:
        """Centre of the box [m]."""
        lo, hi = self.lower, self.upper
        return ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2)

    def contains(self, points: np.ndarray | Sequence[float]) -> np.ndarray:
        """Whether each point, shape (..., 3) [m], lies in the closed box; shape (...)."""
        p = np.asarray(points, dtype=float)
        return np.all((p >= self.lower) & (p <= self.upper), axis=-1)

    def clip(self, points: np.ndarray | Sequence[float]) -> np.ndarray:
        """Points, shape (..., 3) [m], moved into the box coordinate by coordinate."""
        return np.clip(np.asarray(points, dtype=float), self.lower, self.upper)

    def grid(self, n: int) -> np.ndarray:
        """An n x n x n grid spanning the box, corners included; shape (n**3, 3) [m]."""
        axes = [np.linspace(lo, hi, n) for lo, hi in zip(self.lower, self.upper, strict=True)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


ORIGIN = (0.0, 0.0, 0.150)  # [m] workspace origin, Falcon frame; default start of the solver
WORKSPACE = Box(lower=(-0.03, -0.03, 0.095), upper=(0.03, 0.03, 0.155))

FK_TOL = 1e-10  # [rad] forward kinematics: max |theta - IK(p)| at convergence
FK_MAX_ITER = 50

# Scalar copies for the hot path (attribute look-ups cost as much as the arithmetic).
_A, _B, _C = GEOMETRY.a, GEOMETRY.b, GEOMETRY.c
_DE, _F, _R, _S = GEOMETRY.d + GEOMETRY.e, GEOMETRY.f, GEOMETRY.r, GEOMETRY.s
_A2 = _A * _A
_LEGS = tuple((cos(p), sin(p)) for p in GEOMETRY.phi)
_PHI = np.array(GEOMETRY.phi)
_COS_PHI, _SIN_PHI = np.cos(_PHI), np.sin(_PHI)

Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
Vector3 = tuple[float, float, float]


# -- encoders ----------------------------------------------------------------------------------


def encoder_to_angle(counts: np.ndarray | Sequence[int] | int) -> np.ndarray:
    """Thigh angle [rad] of encoder counts (any shape)."""
    return np.asarray(counts, dtype=float) * RAD_PER_COUNT + THETA_OFFSET


def angle_to_encoder(theta: np.ndarray | Sequence[float] | float) -> np.ndarray:
    """Encoder counts (not rounded) of thigh angles [rad] (any shape)."""
    return (np.asarray(theta, dtype=float) - THETA_OFFSET) / RAD_PER_COUNT


# -- numpy (vectorised) ------------------------------------------------------------------------


def _legs(position: np.ndarray | Sequence[float]) -> tuple[np.ndarray, ...]:
    """theta1, theta2, theta3 and the Jacobian rows, shape (..., 3) each (NaN where unreachable)."""
    p = np.asarray(position, dtype=float)
    if p.shape[-1:] != (3,):
        raise KinematicsError(
            f"Falcon kinematics: positions must have shape (..., 3), got {p.shape}"
        )
    x, y, w = p[..., 0:1], p[..., 1:2], p[..., 2:3]  # (..., 1) against the legs' (3,)
    u = _COS_PHI * x + _SIN_PHI * y - _R
    v = -_SIN_PHI * x + _COS_PHI * y - _S
    with np.errstate(invalid="ignore", divide="ignore"):
        c3 = (v + _F) / _B
        theta3 = np.arccos(c3)
        s3 = np.sin(theta3)
        rr = _DE + _B * s3
        uc = u + _C
        rho2 = uc * uc + w * w
        ratio = (rho2 + _A2 - rr * rr) / (2 * _A * np.sqrt(rho2))
        theta1 = np.arctan2(w, uc) - np.arccos(ratio)
        c1, s1 = np.cos(theta1), np.sin(theta1)
        c2, s2 = (uc - _A * c1) / rr, (w - _A * s1) / rr
        theta2 = np.arctan2(s2, c2)
        den = _A * (s2 * c1 - c2 * s1)
        du, dv, dw = c2 / den, c3 / s3 / den, s2 / den
    jx = _COS_PHI * du - _SIN_PHI * dv
    jy = _SIN_PHI * du + _COS_PHI * dv
    return theta1, theta2, theta3, jx, jy, dw


def _check_reach(values: np.ndarray, position: np.ndarray | Sequence[float]) -> None:
    bad = ~np.isfinite(values).reshape(-1, values.shape[-1] * values.shape[-2]).all(axis=-1)
    if bad.any():
        first = np.asarray(position, dtype=float).reshape(-1, 3)[int(np.argmax(bad))]
        raise KinematicsError(
            f"Falcon kinematics: {int(bad.sum())} position(s) out of reach, e.g. "
            f"({first[0]:.4f}, {first[1]:.4f}, {first[2]:.4f}) m"
        )


def joint_angles(position: np.ndarray | Sequence[float]) -> np.ndarray:
    """All joint angles of the three legs.

    Parameters
    ----------
    position : array_like, shape (..., 3)
        Grip positions [m], Falcon frame.

    Returns
    -------
    numpy.ndarray, shape (..., 3, 3)
        ``[..., leg, k]`` = theta_{k+1} of leg `leg` [rad].

    Raises
    ------
    KinematicsError
        If a position is out of reach.
    """
    t1, t2, t3, *_ = _legs(position)
    out = np.stack([t1, t2, t3], axis=-1)
    _check_reach(out, position)
    return out


def inverse_kinematics(position: np.ndarray | Sequence[float]) -> np.ndarray:
    """Motor (thigh) angles theta_1 of legs 1-3 [rad], shape (..., 3), of positions [m]."""
    return joint_angles(position)[..., 0]


def jacobian(position: np.ndarray | Sequence[float]) -> np.ndarray:
    """Jacobian ``J = d(theta)/d(p)`` [rad/m], shape (..., 3, 3), rows = legs, at positions [m].

    Raises
    ------
    KinematicsError
        If a position is out of reach.
    """
    _, _, _, jx, jy, jz = _legs(position)
    out = np.stack([jx, jy, jz], axis=-1)
    _check_reach(out, position)
    return out


def force_to_torque(
    position: np.ndarray | Sequence[float], force: np.ndarray | Sequence[float]
) -> np.ndarray:
    """Motor torques [N m] that make the grip exert `force` [N] at `position` [m].

    Solves ``J^T tau = F`` with ``J = d(theta)/d(p)`` (see the module docstring); torques are
    positive in the sense of increasing theta_1. Shapes (..., 3), broadcast against each other.
    """
    jac = jacobian(position)
    f = np.broadcast_to(np.asarray(force, dtype=float), jac.shape[:-1])
    return np.linalg.solve(np.swapaxes(jac, -1, -2), f[..., None])[..., 0]


def _check_limit(limit: int) -> int:
    if not 0 <= limit <= INT16_MAX:
        raise KinematicsError(f"Falcon force: count limit {limit} outside [0, {INT16_MAX}]")
    return int(limit)


def torque_to_counts(
    torque: np.ndarray | Sequence[float], *, limit: int = DEFAULT_COUNT_LIMIT
) -> np.ndarray:
    """Firmware motor counts (int, shape (..., 3)) of motor torques [N m].

    ``counts = -10000 tau``, rounded. If a motor would exceed `limit`, all three of that
    point are scaled down together, so that the force keeps its direction.
    """
    limit = _check_limit(limit)
    raw = MOTOR_SIGN * COUNTS_PER_NM * np.asarray(torque, dtype=float)
    peak = np.max(np.abs(raw), axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(peak > limit, limit / peak, 1.0)
    counts = np.clip(np.rint(raw * scale), -limit, limit)
    return counts.astype(np.int64)


def force_to_counts(
    position: np.ndarray | Sequence[float],
    force: np.ndarray | Sequence[float],
    *,
    limit: int = DEFAULT_COUNT_LIMIT,
) -> np.ndarray:
    """Firmware motor counts making the grip exert `force` [N] at `position` [m], limited."""
    return torque_to_counts(force_to_torque(position, force), limit=limit)


# -- scalar hot path ---------------------------------------------------------------------------


def ik_and_jacobian(x: float, y: float, z: float) -> tuple[Vector3, Matrix3] | None:
    """Motor angles [rad] and ``J = d(theta)/d(p)`` [rad/m] at one position [m], in plain floats.

    Returns None if the position is out of reach. Same model as `inverse_kinematics` and
    `jacobian`, without numpy overhead.
    """
    thetas = []
    rows = []
    for cphi, sphi in _LEGS:
        u = cphi * x + sphi * y - _R
        v = -sphi * x + cphi * y - _S
        c3 = (v + _F) / _B
        if not -1.0 < c3 < 1.0:
            return None
        s3 = sqrt(1.0 - c3 * c3)
        rr = _DE + _B * s3
        uc = u + _C
        rho2 = uc * uc + z * z
        ratio = (rho2 + _A2 - rr * rr) / (2.0 * _A * sqrt(rho2))
        if not -1.0 <= ratio <= 1.0:
            return None
        t1 = atan2(z, uc) - acos(ratio)
        c1, s1 = cos(t1), sin(t1)
        c2, s2 = (uc - _A * c1) / rr, (z - _A * s1) / rr
        den = _A * (s2 * c1 - c2 * s1)
        du, dv, dw = c2 / den, c3 / s3 / den, s2 / den
        thetas.append(t1)
        rows.append((cphi * du - sphi * dv, sphi * du + cphi * dv, dw))
    return (thetas[0], thetas[1], thetas[2]), (rows[0], rows[1], rows[2])


def _inverse(m: Matrix3) -> Matrix3 | None:
    (a, b, c), (d, e, f), (g, h, i) = m
    co0, co1, co2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co0 + b * co1 + c * co2
    if det == 0.0 or not isfinite(det):
        return None
    k = 1.0 / det
    return (
        (co0 * k, (c * h - b * i) * k, (b * f - c * e) * k),
        (co1 * k, (a * i - c * g) * k, (c * d - a * f) * k),
        (co2 * k, (b * g - a * h) * k, (a * e - b * d) * k),
    )


class ForwardSolution(NamedTuple):
    """Result of `solve_forward`.

    Attributes
    ----------
    position : tuple of float
        Grip position [m], Falcon frame.
    angles : tuple of float
        ``IK(position)`` [rad] (within `residual` of the angles solved for).
    jacobian : tuple of tuple of float
        ``d(theta)/d(p)`` [rad/m] at `position`, rows = legs (for `counts_for_force`).
    iterations : int
        Newton steps taken (0 when the guess already satisfied the tolerance).
    residual : float
        Max |theta - IK(position)| [rad].
    """

    position: Vector3
    angles: Vector3
    jacobian: Matrix3
    iterations: int
    residual: float


def solve_forward(
    angles: Sequence[float],
    *,
    guess: Sequence[float] = ORIGIN,
    warm: ForwardSolution | None = None,
    tol: float = FK_TOL,
    max_iter: int = FK_MAX_ITER,
) -> ForwardSolution:
    """Forward kinematics by Newton's method on the inverse kinematics.

    Iterates ``p <- p + J(p)^-1 (theta - IK(p))``, halving a step that leaves the reachable
    set or does not reduce the residual. Warm-started from the previous cycle's solution it
    converges in one or two steps, and costs nothing when the encoders did not move.

    Parameters
    ----------
    angles : sequence of 3 float
        Motor angles theta_1 of legs 1-3 [rad].
    guess : sequence of 3 float
        Start point [m] when `warm` is None; must be reachable.
    warm : ForwardSolution, optional
        A previous solution to start from (its position, angles and Jacobian are reused, so
        the first inverse kinematics evaluation is saved).
    tol : float
        Convergence threshold on max |theta - IK(p)| [rad].
    max_iter : int
        Maximum number of Newton steps.

    Raises
    ------
    KinematicsError
        If the start point is out of reach or the iteration does not converge.
    """
    t0, t1, t2 = angles
    if warm is not None:
        (x, y, z), (a0, a1, a2), jac = warm.position, warm.angles, warm.jacobian
    else:
        x, y, z = guess
        here = ik_and_jacobian(x, y, z)
        if here is None:
            raise KinematicsError(
                f"Falcon forward kinematics: start point ({x:.4f}, {y:.4f}, {z:.4f}) m "
                "is out of reach"
            )
        (a0, a1, a2), jac = here
    r0, r1, r2 = t0 - a0, t1 - a1, t2 - a2
    res = max(abs(r0), abs(r1), abs(r2))
    for step_count in range(max_iter + 1):
        if res < tol:
            return ForwardSolution((x, y, z), (a0, a1, a2), jac, step_count, res)
        if step_count == max_iter:
            break
        inv = _inverse(jac)
        if inv is None:
            break
        (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = inv
        dx = i00 * r0 + i01 * r1 + i02 * r2
        dy = i10 * r0 + i11 * r1 + i12 * r2
        dz = i20 * r0 + i21 * r1 + i22 * r2
        scale = 1.0
        for _ in range(30):
            nx, ny, nz = x + scale * dx, y + scale * dy, z + scale * dz
            trial = ik_and_jacobian(nx, ny, nz)
            if trial is not None:
                (b0, b1, b2), tjac = trial
                s0, s1, s2 = t0 - b0, t1 - b1, t2 - b2
                tres = max(abs(s0), abs(s1), abs(s2))
                if tres < res or tres < tol:
                    break
            scale *= 0.5
        else:
            break
        x, y, z, jac = nx, ny, nz, tjac
        a0, a1, a2 = b0, b1, b2
        r0, r1, r2, res = s0, s1, s2, tres
    raise KinematicsError(
        f"Falcon forward kinematics did not converge for angles ({t0:.5f}, {t1:.5f}, {t2:.5f}) "
        f"rad: residual {res:.2e} rad after {step_count} steps, tolerance {tol:.1e}"
    )


def forward_kinematics(
    angles: np.ndarray | Sequence[float],
    *,
    guess: Sequence[float] = ORIGIN,
    tol: float = FK_TOL,
    max_iter: int = FK_MAX_ITER,
) -> np.ndarray:
    """Grip position [m], shape (3,), of motor angles theta_1 [rad] (see `solve_forward`)."""
    a = np.asarray(angles, dtype=float)
    if a.shape != (3,):
        raise KinematicsError(f"Falcon forward kinematics: expected 3 angles, got shape {a.shape}")
    sol = solve_forward(
        (float(a[0]), float(a[1]), float(a[2])), guess=guess, tol=tol, max_iter=max_iter
    )
    return np.array(sol.position)


def counts_for_force(
    jac: Matrix3, force: Sequence[float], *, limit: int = DEFAULT_COUNT_LIMIT
) -> tuple[tuple[int, int, int], bool]:
    """Firmware motor counts for a grip force, given ``J = d(theta)/d(p)`` at the grip.

    Scalar twin of `force_to_counts`: ``tau = J^-T F``, ``counts = -10000 tau``, scaled down
    together if one exceeds `limit`, rounded.

    Returns
    -------
    counts : tuple of 3 int
        Motor commands, each within [-limit, limit].
    limited : bool
        True if the counts were scaled down to the limit.
    """
    if not 0 <= limit <= INT16_MAX:
        _check_limit(limit)
    fx, fy, fz = force
    inv = _inverse(jac)
    if inv is None:
        raise KinematicsError("Falcon force: the Jacobian is singular here")
    (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = inv
    # tau = inv(J)^T F: column k of inv(J) dotted with F
    g = MOTOR_SIGN * COUNTS_PER_NM
    c0 = g * (i00 * fx + i10 * fy + i20 * fz)
    c1 = g * (i01 * fx + i11 * fy + i21 * fz)
    c2 = g * (i02 * fx + i12 * fy + i22 * fz)
    peak = max(abs(c0), abs(c1), abs(c2))
    if not isfinite(peak):
        raise KinematicsError(f"Falcon force: force ({fx}, {fy}, {fz}) N is not finite")
    limited = peak > limit
    if limited:
        k = limit / peak
        c0, c1, c2 = c0 * k, c1 * k, c2 * k
    lim = int(limit)
    return (
        (
            max(-lim, min(lim, round(c0))),
            max(-lim, min(lim, round(c1))),
            max(-lim, min(lim, round(c2))),
        ),
        limited,
    )
