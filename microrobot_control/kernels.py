"""Per-step kernels of the plant, the observer and the controller: the one implementation.

Each kernel is a plain loop over the three axes on preallocated arrays, written in the subset
of Python that numba compiles. The classes (used by the ROS nodes) call the kernels as plain
Python; :func:`closed_loop` strings them into the in-process simulation and is compiled with
numba when it is installed (``MICROROBOT_NO_JIT=1`` turns compilation off), which makes a 60 s
run at 1 kHz take a fraction of a second instead of seconds. Same source, same arithmetic.
"""

from __future__ import annotations

import os

import numpy as np

try:  # numba is optional: without it everything runs, only the simulation is slower.
    if os.environ.get("MICROROBOT_NO_JIT"):
        raise ImportError
    from numba import njit as _njit

    HAVE_JIT = True
except ImportError:  # pragma: no cover - exercised when numba is absent
    HAVE_JIT = False


def _compiled(function):
    """``function`` compiled by numba (cached on disk), or ``function`` itself."""
    if not HAVE_JIT:
        return function
    return _njit(cache=True, nogil=True)(function)


def observer_step(phi, gu, gy, xh, acc, y):
    """``xh[i] = phi[i] xh[i] + gu[i] acc[i] + gy[i] y[i]`` on each axis, in place.

    ``phi`` (3, 2, 2), ``gu`` and ``gy`` (3, 2), ``xh`` (3, 2) the estimate [m, m/s],
    ``acc`` (3,) the known acceleration of the past period [m/s^2], ``y`` (3,) the measurement.
    """
    for i in range(3):
        p = xh[i, 0]
        v = xh[i, 1]
        xh[i, 0] = phi[i, 0, 0] * p + phi[i, 0, 1] * v + gu[i, 0] * acc[i] + gy[i, 0] * y[i]
        xh[i, 1] = phi[i, 1, 0] * p + phi[i, 1, 1] * v + gu[i, 1] * acc[i] + gy[i, 1] * y[i]


def controller_step(
    K,
    a,
    b,
    g_ff,
    u_max,
    dt,
    integrate_measurement,
    integral,
    p_hat,
    v_hat,
    y,
    p_d,
    v_d,
    a_d,
    u_out,
    u_bar_out,
    saturated_out,
):
    """Gradient command of one period on each axis; advances ``integral`` in place.

    ``u_bar = -K [p_hat - p_d, v_hat - v_d, integral]``,
    ``u = (u_bar + a v_d + a_d - g_ff) / b`` clipped to ``+/- u_max``; the integral of the
    measured (or estimated) error is frozen on an axis while integrating would deepen its
    saturation (conditional integration).
    """
    for i in range(3):
        e = p_hat[i] - p_d[i]
        u_bar = -(K[i, 0] * e + K[i, 1] * (v_hat[i] - v_d[i]) + K[i, 2] * integral[i])
        u = (u_bar + a * v_d[i] + a_d[i] - g_ff[i]) / b
        if u > u_max:
            u_clipped = u_max
        elif u < -u_max:
            u_clipped = -u_max
        else:
            u_clipped = u
        sat = u_clipped != u
        step = ((y[i] - p_d[i]) if integrate_measurement else e) * dt
        # d u / d integral = -K[i, 2] / b: integrating deepens the saturation when the
        # resulting change of u has the sign of u.
        if not (sat and (-K[i, 2] * step) * u > 0.0):
            integral[i] += step
        u_out[i] = u_clipped
        u_bar_out[i] = u_bar
        saturated_out[i] = sat


def plant_step(coef, b, x, u, w):
    """Exact sampled dynamics of the robot on each axis, in place.

    ``coef = [Ad00, Ad01, Ad11, Bd0, Bd1]`` of ``p' = v, v' = -a v + acc``; ``x`` (3, 2) is
    [p, v]; the acceleration ``b u + w`` [m/s^2] is held over the period.
    """
    for i in range(3):
        acc = b * u[i] + w[i]
        p = x[i, 0]
        v = x[i, 1]
        x[i, 0] = coef[0] * p + coef[1] * v + coef[3] * acc
        x[i, 1] = coef[2] * v + coef[4] * acc


# Columns of the packed segment table of a vessel phantom (see wall.segment_table): start a,
# unit axis, end b, length, radii at a and b, sin and cos of the side wall's slope, then the
# centre of the segment and the radius of a ball around it that holds the whole capsule.
SEG_A, SEG_UNIT, SEG_B, SEG_LEN, SEG_RA, SEG_RB, SEG_SIN, SEG_COS, SEG_MID, SEG_REACH = (
    0,
    3,
    6,
    9,
    10,
    11,
    12,
    13,
    14,
    17,
)
SEG_COLUMNS = 18
# Entries of the packed wall parameters (see wall.WallModel.params).
(
    WALL_CONTACT,
    WALL_FRICTION,
    WALL_NEAR,
    WALL_RADIUS,
    WALL_VDW,
    WALL_CUTOFF,
    WALL_EDL,
    WALL_KAPPA,
) = range(8)
WALL_PARAMS = 8


def segment_distance(seg, s, p0, p1, p2, normal):
    """Signed distance [m] of ``(p0, p1, p2)`` to the wall of segment ``s`` (a tapered capsule)
    of the table ``seg``, exact; writes the outward unit normal into ``normal`` (3,)."""
    d0 = p0 - seg[s, 0]
    d1 = p1 - seg[s, 1]
    d2 = p2 - seg[s, 2]
    h = d0 * seg[s, 3] + d1 * seg[s, 4] + d2 * seg[s, 5]
    r0 = d0 - h * seg[s, 3]
    r1 = d1 - h * seg[s, 4]
    r2 = d2 - h * seg[s, 5]
    q = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    sin = seg[s, SEG_SIN]
    cos = seg[s, SEG_COS]
    u = h * cos - q * sin
    if u < 0.0:  # the start ball
        n = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if n > 0.0:
            normal[0], normal[1], normal[2] = d0 / n, d1 / n, d2 / n
        else:
            normal[0], normal[1], normal[2] = -seg[s, 3], -seg[s, 4], -seg[s, 5]
        return n - seg[s, SEG_RA]
    if u > seg[s, SEG_LEN] * cos:  # the end ball
        e0 = p0 - seg[s, 6]
        e1 = p1 - seg[s, 7]
        e2 = p2 - seg[s, 8]
        n = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        if n > 0.0:
            normal[0], normal[1], normal[2] = e0 / n, e1 / n, e2 / n
        else:
            normal[0], normal[1], normal[2] = seg[s, 3], seg[s, 4], seg[s, 5]
        return n - seg[s, SEG_RB]
    # The side wall, tangent to both balls.
    if q == 0.0:  # on the axis every radial direction is as near: pick one
        if abs(seg[s, 3]) < 0.9:
            r0, r1, r2 = 0.0, -seg[s, 5], seg[s, 4]
        else:
            r0, r1, r2 = seg[s, 5], 0.0, -seg[s, 3]
        q = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        normal[0] = sin * seg[s, 3] + cos * r0 / q
        normal[1] = sin * seg[s, 4] + cos * r1 / q
        normal[2] = sin * seg[s, 5] + cos * r2 / q
        return h * sin - seg[s, SEG_RA]
    normal[0] = sin * seg[s, 3] + cos * r0 / q
    normal[1] = sin * seg[s, 4] + cos * r1 / q
    normal[2] = sin * seg[s, 5] + cos * r2 / q
    return h * sin + q * cos - seg[s, SEG_RA]


def wall_query(seg, p0, p1, p2, normal):
    """Signed distance [m] of the point ``(p0, p1, p2)`` to the wall of the segment table
    ``seg`` (S, 18); writes the outward unit normal there into ``normal`` (3,). Negative inside
    the lumen; ``inf`` without segments.

    Per segment the distance is exact; over the tree it is the minimum, the deepest segment's,
    as in :meth:`microrobot_control.vessel.Phantom.signed_distance`. A segment's distance is at
    least ``|p - mid| - reach``, so segments whose bound cannot beat the best so far are skipped
    without computing their distance (most of them, in a tree).
    """
    n_seg = seg.shape[0]
    if n_seg == 0:
        return np.inf
    # Start from the segment the point is deepest in by its bounding ball (|p - mid|^2 - reach^2,
    # no square root): usually the answer, so that the others are culled.
    first = 0
    first_bound = np.inf
    for s in range(n_seg):
        m0 = p0 - seg[s, 14]
        m1 = p1 - seg[s, 15]
        m2 = p2 - seg[s, 16]
        bound = m0 * m0 + m1 * m1 + m2 * m2 - seg[s, SEG_REACH] * seg[s, SEG_REACH]
        if bound < first_bound:
            first_bound = bound
            first = s
    best = segment_distance_c(seg, first, p0, p1, p2, normal)
    n0, n1, n2 = normal[0], normal[1], normal[2]
    for s in range(n_seg):
        if s == first:
            continue
        m0 = p0 - seg[s, 14]
        m1 = p1 - seg[s, 15]
        m2 = p2 - seg[s, 16]
        limit = best + seg[s, SEG_REACH]
        if limit <= 0.0 or m0 * m0 + m1 * m1 + m2 * m2 >= limit * limit:
            continue  # |p - mid| - reach >= best: this segment cannot be deeper
        dist = segment_distance_c(seg, s, p0, p1, p2, normal)
        if dist < best:
            best = dist
            n0, n1, n2 = normal[0], normal[1], normal[2]
    normal[0], normal[1], normal[2] = n0, n1, n2
    return best


def near_wall_acceleration(seg, wall, x, normal, acc_out):
    """Acceleration [m/s^2] of the near-wall forces on the robot at ``x[:, 0]``, into
    ``acc_out`` (3,): van der Waals attraction ``A r / (6 D^2)`` toward the wall and the
    electric double layer ``C exp(-kappa D)`` away from it, per unit mass, at the gap ``D``
    (floored at the cut-off) between the robot's surface and the wall."""
    gap = -wall_query_c(seg, x[0, 0], x[1, 0], x[2, 0], normal) - wall[WALL_RADIUS]
    if gap < wall[WALL_CUTOFF]:
        gap = wall[WALL_CUTOFF]
    toward_wall = wall[WALL_VDW] / (gap * gap) - wall[WALL_EDL] * np.exp(-wall[WALL_KAPPA] * gap)
    for i in range(3):
        acc_out[i] = toward_wall * normal[i]


def wall_contact(seg, wall, x, normal):
    """Rigid, inelastic wall: where the robot (radius ``wall[WALL_RADIUS]``) overlaps the wall,
    move its centre back along the normal and remove its outward velocity, with Coulomb
    friction on the tangential velocity in proportion to the removed normal velocity. In place
    on ``x`` (3, 2). Returns the clearance [m] between the robot's surface and the wall after
    the correction (0 in contact) and whether there was contact."""
    contact = False
    clearance = 0.0
    for _ in range(3):  # a corner between two segments can need a second projection
        clearance = -wall_query_c(seg, x[0, 0], x[1, 0], x[2, 0], normal) - wall[WALL_RADIUS]
        if clearance >= 0.0 or wall[WALL_CONTACT] == 0.0:
            break
        contact = True
        vn = 0.0
        for i in range(3):
            x[i, 0] += clearance * normal[i]
            vn += x[i, 1] * normal[i]
        if vn > 0.0:
            vt2 = 0.0
            for i in range(3):
                x[i, 1] -= vn * normal[i]
                vt2 += x[i, 1] * x[i, 1]
            vt = np.sqrt(vt2)
            if vt > 0.0:
                keep = max(0.0, 1.0 - wall[WALL_FRICTION] * vn / vt)
                for i in range(3):
                    x[i, 1] *= keep
        clearance = 0.0
    return clearance, contact


# Entries of the running summary of closed_loop (see simulation.simulate, logs=False).
(
    SUM_E2,
    MAX_E2,
    SUM_EX2,
    SUM_EY2,
    SUM_EZ2,
    SUM_EST2,
    SUM_VEST2,
    PEAK_U,
    SAT_STEPS,
    MIN_CLEARANCE,
    CONTACTS,
    CONTACT_STEPS,
) = range(12)
SUMMARY_SIZE = 12


def _closed_loop(
    plant_coef,
    plant_b,
    x,
    phi,
    gu,
    gy,
    obs_b,
    gravity,
    xh,
    K,
    a,
    b,
    g_ff,
    u_max,
    u_limit,
    dt,
    integrate_measurement,
    integral,
    p_d,
    v_d,
    a_d,
    w,
    noise,
    seg,
    wall,
    log,
    log_x,
    log_y,
    log_xh,
    log_u,
    log_sat,
    log_clearance,
    log_contact,
    first,
    contact_tolerance,
    summary,
):
    """The in-process loop of :func:`microrobot_control.simulation.simulate` over ``len(p_d)``
    steps: measure, estimate, command, saturate, apply, and, with a vessel (``seg`` has rows),
    the near-wall forces and the wall contact.

    With ``log`` the logs are written in place (``log_clearance`` [m] and ``log_contact`` are the
    state after each step's wall contact: NaN and False without a vessel). Either way the
    running ``summary`` (SUMMARY_SIZE,) is filled: sums of squared errors from step ``first``
    (the settle time) on, peaks and counts over the whole run; without ``log`` the log arrays
    are not touched (they may be empty), which saves most of the memory traffic of a run.
    """
    n = p_d.shape[0]
    vessel = seg.shape[0] > 0
    near = vessel and wall[WALL_NEAR] != 0.0
    normal = np.zeros(3)
    w_k = np.zeros(3)
    a_wall = np.zeros(3)
    y = np.zeros(3)
    acc = np.zeros(3)
    for i in range(3):
        acc[i] = gravity[i]
    u = np.zeros(3)
    u_bar = np.zeros(3)
    sat = np.zeros(3, dtype=np.bool_)
    applied = np.zeros(3)
    for j in range(SUMMARY_SIZE):
        summary[j] = 0.0
    summary[MIN_CLEARANCE] = np.inf if vessel else np.nan
    touching = False
    for k in range(n):
        for i in range(3):
            y[i] = x[i, 0] + noise[k, i]
        if log:
            for i in range(3):
                log_x[k, i, 0] = x[i, 0]
                log_x[k, i, 1] = x[i, 1]
                log_y[k, i] = y[i]
        observer_step_c(phi, gu, gy, xh, acc, y)
        controller_step_c(
            K,
            a,
            b,
            g_ff,
            u_max,
            dt,
            integrate_measurement,
            integral,
            xh[:, 0],
            xh[:, 1],
            y,
            p_d[k],
            v_d[k],
            a_d[k],
            u,
            u_bar,
            sat,
        )
        if k >= first:
            e2 = 0.0
            est2 = 0.0
            vest2 = 0.0
            for i in range(3):
                e = x[i, 0] - p_d[k, i]
                summary[SUM_EX2 + i] += e * e
                e2 += e * e
                d = xh[i, 0] - x[i, 0]
                est2 += d * d
                d = xh[i, 1] - x[i, 1]
                vest2 += d * d
            summary[SUM_E2] += e2
            summary[SUM_EST2] += est2
            summary[SUM_VEST2] += vest2
            if e2 > summary[MAX_E2]:
                summary[MAX_E2] = e2
        any_sat = False
        for i in range(3):
            if log:
                log_xh[k, i, 0] = xh[i, 0]
                log_xh[k, i, 1] = xh[i, 1]
                log_u[k, i] = u[i]
            if abs(u[i]) > summary[PEAK_U]:
                summary[PEAK_U] = abs(u[i])
            any_sat = any_sat or sat[i]
            applied[i] = min(max(u[i], -u_limit), u_limit)
            acc[i] = obs_b * applied[i] + gravity[i]
        if any_sat:
            summary[SAT_STEPS] += 1.0
        if log:
            log_sat[k] = any_sat
        for i in range(3):
            w_k[i] = w[k, i]
        if near:
            near_wall_acceleration_c(seg, wall, x, normal, a_wall)
            for i in range(3):
                w_k[i] += a_wall[i]
        plant_step_c(plant_coef, plant_b, x, applied, w_k)
        if vessel:
            clearance, contact = wall_contact_c(seg, wall, x, normal)
            if clearance < summary[MIN_CLEARANCE]:
                summary[MIN_CLEARANCE] = clearance
            now = clearance <= contact_tolerance
            if now:
                summary[CONTACT_STEPS] += 1.0
                if not touching:
                    summary[CONTACTS] += 1.0
            touching = now
            if log:
                log_clearance[k] = clearance
                log_contact[k] = contact
        elif log:
            log_clearance[k] = np.nan
            log_contact[k] = False


observer_step_c = _compiled(observer_step)
controller_step_c = _compiled(controller_step)
plant_step_c = _compiled(plant_step)
segment_distance_c = _compiled(segment_distance)
wall_query_c = _compiled(wall_query)
near_wall_acceleration_c = _compiled(near_wall_acceleration)
wall_contact_c = _compiled(wall_contact)
closed_loop = _compiled(_closed_loop)
