"""Per-step kernels of the plant, the observer and the controller: the one implementation.

Each kernel is a plain loop over the three axes on preallocated arrays, written in the subset
of Python that numba compiles. The classes (used by the ROS nodes) call the kernels as plain
Python; :func:`closed_loop` strings them into the in-process simulation and is compiled with
numba when it is installed (``MICROROBOT_NO_JIT=1`` turns compilation off), which makes a 60 s
run at 1 kHz take a fraction of a second instead of seconds. Same source, same arithmetic.
"""

from __future__ import annotations

import math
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
    p_d_measured,
    u_out,
    u_bar_out,
    saturated_out,
):
    """Gradient command on each axis; advances ``integral`` in place.

    ``p_hat``, ``v_hat`` and ``p_d``, ``v_d``, ``a_d`` are taken at the instant the command
    will act (the state predicted there, the reference there); ``y`` and ``p_d_measured`` at
    the measurement's exposure, for the integral, which advances by ``dt`` [s].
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
        step = ((y[i] - p_d_measured[i]) if integrate_measurement else e) * dt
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


def propagate(a, x, acc, h):
    """Exact motion of ``p' = v, v' = -a v + acc`` over ``h`` [s] on each axis, in place.

    ``x`` (3, 2) is [p, v] [m, m/s], ``acc`` (3,) the acceleration held over the interval
    [m/s^2]: ``v(h) = e v + g acc`` and ``p(h) = p + g v + (h - g) acc / a`` with
    ``e = exp(-a h)`` and ``g = (1 - e) / a`` (computed as ``-expm1(-a h) / a``, accurate for
    short intervals). Any ``h >= 0``: no assumed period.
    """
    g = -math.expm1(-a * h) / a
    e = 1.0 - a * g
    q = (h - g) / a
    for i in range(3):
        p = x[i, 0]
        v = x[i, 1]
        x[i, 0] = p + g * v + q * acc[i]
        x[i, 1] = e * v + g * acc[i]


def gap_gain(a, poles, h, out):
    """Correction gain of the observer after ``h`` [s] without a correction, on each axis.

    The predictor-corrector ``x+ = x- + Ld (y - p-)`` after an exact prediction over ``h`` has
    the error map ``(I - Ld C) Ad(h)``; ``Ld`` places its eigenvalues at ``exp(s_i h)``, the
    poles ``s_i`` of the certified continuous observer mapped over the interval that really
    passed (Ackermann's formula for the pair ``(Ad(h), C Ad(h))``, in closed form):
    ``Ld0 = 1 - exp((s1 + s2 + a) h)``, ``Ld1 = (e - (z1 + z2) + z1 z2 / e) / g`` with
    ``e = exp(-a h)``, ``g = (1 - e) / a``, ``z_i = exp(s_i h)``. Every such map is stable,
    whatever the gap; a long gap tends to a restart from the measurement.

    ``poles`` (3, 3) holds per axis ``[re1, re2, im]``: two real poles (``im = 0``) or the pair
    ``re1 +/- j im``; ``out`` (3, 2) receives ``Ld``.
    """
    g = -math.expm1(-a * h) / a
    e = 1.0 - a * g
    for i in range(3):
        re1 = poles[i, 0]
        re2 = poles[i, 1]
        im = poles[i, 2]
        if im == 0.0:
            zsum = math.exp(re1 * h) + math.exp(re2 * h)
        else:
            zsum = 2.0 * math.exp(re1 * h) * math.cos(im * h)
        ratio = math.exp((re1 + re2 + a) * h)  # z1 z2 / e, finite for any h
        out[i, 0] = 1.0 - ratio
        out[i, 1] = (e - zsum + ratio) / g


def correct(x, gain, y):
    """``x += gain (y - p)`` on each axis, in place (``x`` (3, 2), ``gain`` (3, 2))."""
    for i in range(3):
        r = y[i] - x[i, 0]
        x[i, 0] += gain[i, 0] * r
        x[i, 1] += gain[i, 1] * r


# Input timelines: the gradients that act, each from a switch instant until the next one or
# its deadline (then zero), as a ring of CAPACITY entries. ``state`` (2,) int64: head, count.
TIMELINE_CAPACITY = 2048


def timeline_buffers(capacity: int = TIMELINE_CAPACITY):
    """Fresh storage of the loops' three timelines: switch and deadline instants (3, capacity)
    int64, values (3, capacity, 3) and states (3, 2) int64, in the order the loops take them."""
    return (
        np.zeros((3, capacity), dtype=np.int64),
        np.zeros((3, capacity), dtype=np.int64),
        np.zeros((3, capacity, 3)),
        np.zeros((3, 2), dtype=np.int64),
    )


def timeline_push(switch, deadline, value, state, t_switch, t_deadline, u):
    """Append a gradient ``u`` (3,) that acts from ``t_switch`` until ``t_deadline`` [ns].
    Switch instants must not decrease. Returns False (nothing added) when the ring is full."""
    n = switch.shape[0]
    if state[1] >= n:
        return False
    j = (state[0] + state[1]) % n
    switch[j] = t_switch
    deadline[j] = t_deadline
    for i in range(3):
        value[j, i] = u[i]
    state[1] += 1
    return True


def timeline_prune(switch, state, t):
    """Forget entries that a later entry has replaced by ``t`` [ns]."""
    n = switch.shape[0]
    while state[1] >= 2 and switch[(state[0] + 1) % n] <= t:
        state[0] = (state[0] + 1) % n
        state[1] -= 1


def timeline_at(switch, deadline, value, state, t, u_out):
    """The gradient acting at ``t`` [ns] into ``u_out`` (zero before the first switch and
    after the deadline of the one in force); returns the next instant after ``t`` at which
    that changes (a switch or that deadline), or -1 if none is known."""
    n = switch.shape[0]
    for i in range(3):
        u_out[i] = 0.0
    following = -1
    current = -1
    for k in range(state[1]):
        j = (state[0] + k) % n
        if switch[j] <= t:
            current = j
        else:
            following = switch[j]
            break
    if current >= 0 and t < deadline[current]:
        for i in range(3):
            u_out[i] = value[current, i]
        if following < 0 or deadline[current] < following:
            following = deadline[current]
    return following


def timeline_propagate(switch, deadline, value, state, x, a, b, base, t0, t1, u, acc):
    """Propagate ``x`` (3, 2) exactly from ``t0`` to ``t1`` [ns] under the acceleration
    ``b u(t) + base`` [m/s^2], ``u(t)`` the timeline's gradient, in pieces between its
    switches and deadlines. ``u``, ``acc`` (3,) are scratch."""
    t = t0
    while t < t1:
        following = timeline_at_c(switch, deadline, value, state, t, u)
        end = t1 if following < 0 or following > t1 else following
        for i in range(3):
            acc[i] = b * u[i] + base[i]
        propagate_c(a, x, acc, (end - t) * 1e-9)
        t = end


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
    as in :meth:`microrobot_control.world.vessel.Phantom.signed_distance`. A segment's distance is
    at least ``|p - mid| - reach``, so segments whose bound cannot beat the best so far are skipped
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
    COMMANDS,
    EST_FRAMES,
    SUM_E2_LAST,
    MAX_E2_ALL,
    COAST_COMMANDS,
) = range(17)
SUMMARY_SIZE = 17


def issue_command(
    u,
    sat,
    u_limit,
    scale_limit,
    applied,
    summary,
    timelines_switch,
    timelines_deadline,
    timelines_value,
    timelines_state,
    t_act,
    t_truth,
    deadline,
):
    """Put the command ``u`` (3,) on its way: held to the coils' limit ``u_limit`` into
    ``applied`` (per axis; with ``scale_limit`` the whole vector scaled, its direction kept,
    as the coil driver's ``saturation: scale`` and ``actuation.saturation.saturate`` do),
    counted in ``summary``, and recorded, until ``deadline`` [ns], in the
    controller's timeline (ring 2, as commanded, from ``t_act``), the observer's (ring 1, as
    applied, from ``t_act``) and the robot's (ring 0, as applied, from ``t_truth``). Returns 1
    if it saturated, 0 if not, -1 if a timeline was full."""
    any_sat = False
    peak = max(abs(u[0]), abs(u[1]), abs(u[2])) if scale_limit else 0.0
    for i in range(3):
        if not scale_limit:
            applied[i] = min(max(u[i], -u_limit), u_limit)
        elif peak > u_limit:
            applied[i] = u[i] * (u_limit / peak)
        else:
            applied[i] = u[i]
        if abs(applied[i]) > summary[PEAK_U]:
            summary[PEAK_U] = abs(applied[i])
        any_sat = any_sat or sat[i] or applied[i] != u[i]
    summary[COMMANDS] += 1.0
    if any_sat:
        summary[SAT_STEPS] += 1.0
    ok = timeline_push_c(
        timelines_switch[2],
        timelines_deadline[2],
        timelines_value[2],
        timelines_state[2],
        t_act,
        deadline,
        u,
    )
    ok = (
        timeline_push_c(
            timelines_switch[1],
            timelines_deadline[1],
            timelines_value[1],
            timelines_state[1],
            t_act,
            deadline,
            applied,
        )
        and ok
    )
    ok = (
        timeline_push_c(
            timelines_switch[0],
            timelines_deadline[0],
            timelines_value[0],
            timelines_state[0],
            t_truth,
            deadline,
            applied,
        )
        and ok
    )
    if not ok:
        return -1
    return 1 if any_sat else 0


def reference_at(t, dt_ns, p_d, v_d, a_d, p_out, v_out, a_out):
    """The reference at ``t`` [ns], linear between the samples at ``k dt_ns`` (as the
    controller node interpolates between bag samples), held after the last."""
    n = p_d.shape[0]
    k = t // dt_ns
    if k >= n - 1:
        k = n - 1
        w = 0.0
    else:
        w = (t - k * dt_ns) / dt_ns
    for i in range(3):
        if w == 0.0:
            p_out[i] = p_d[k, i]
            v_out[i] = v_d[k, i]
            a_out[i] = a_d[k, i]
        else:
            p_out[i] = (1.0 - w) * p_d[k, i] + w * p_d[k + 1, i]
            v_out[i] = (1.0 - w) * v_d[k, i] + w * v_d[k + 1, i]
            a_out[i] = (1.0 - w) * a_d[k, i] + w * a_d[k + 1, i]


# The two baselines of the comparison (microrobot_control.experiments.compare): one axis each.
# PID parameters and state, packed for the kernels (see pid_step).
PID_KP, PID_KI, PID_KD, PID_TF, PID_A, PID_B, PID_G, PID_UMAX = range(8)
PID_PARAMS = 8
PID_INTEGRAL, PID_D, PID_E_PREV, PID_HAS_PREV = range(4)
PID_STATE = 4
# GPC state (see gpc_step): y(t), y(t-1), y(t-2), du(t-1), du(t-2), u(t-1).
GPC_Y0, GPC_Y1, GPC_Y2, GPC_DU1, GPC_DU2, GPC_U = range(6)
GPC_STATE = 6


def pid_step(params, state, y, p_d, v_d, a_d, h, h_integral, out):
    """One PID update on a measurement ``y`` [m] taken ``h`` [s] after the one before.

    ``params`` (PID_PARAMS,): Kp [1/s^2], Ki [1/s^3], Kd [1/s], Tf [s], a [1/s],
    b [(m/s^2)/(T/m)], the gravity fed forward g [m/s^2], u_max [T/m]. ``state`` (PID_STATE,)
    is advanced in place: the integral of e [m s], the filtered derivative [m/s], the last e [m]
    and whether there is one. ``u_bar = -(Kp e + Ki integral + Kd d)`` with ``e = y - p_d`` and
    ``d`` the derivative of e through ``1 / (Tf s + 1)`` (backward Euler over ``h``);
    ``u = (u_bar + a v_d + a_d - g) / b`` clipped to ``+/- u_max``; the integral advances by
    ``e h_integral`` unless that would deepen the saturation (conditional integration).
    ``out`` (2,) receives the requested and the applied gradient [T/m].
    """
    e = y - p_d
    if state[PID_HAS_PREV] != 0.0:
        state[PID_D] = (params[PID_TF] * state[PID_D] + (e - state[PID_E_PREV])) / (
            params[PID_TF] + h
        )
    state[PID_E_PREV] = e
    state[PID_HAS_PREV] = 1.0
    u_bar = -(
        params[PID_KP] * e + params[PID_KI] * state[PID_INTEGRAL] + params[PID_KD] * state[PID_D]
    )
    u = (u_bar + params[PID_A] * v_d + a_d - params[PID_G]) / params[PID_B]
    u_max = params[PID_UMAX]
    applied = u_max if u > u_max else (-u_max if u < -u_max else u)
    step = e * h_integral
    if not (applied != u and -params[PID_KI] * step * u > 0.0):
        state[PID_INTEGRAL] += step
    out[0] = u
    out[1] = applied


def gpc_step(gain, gain_f, state, y, future_reference, u_max, out):
    """One GPC period (:class:`microrobot_control.experiments.compare.GPC`) on ``y`` [m].

    ``gain`` (N2 - N1 + 1,) is the first row of ``(G^T G + rho I)^-1 G^T``, ``gain_f`` (4,)
    that row times the free-response map of ``[y(t), y(t-1), y(t-2), du(t-1)]``;
    ``future_reference`` the reference ``r(t+N1..t+N2)`` [m]. ``state`` (GPC_STATE,) is
    advanced in place; the increment remembered is the one applied within ``+/- u_max``.
    ``out`` (2,) receives the requested and the applied gradient [T/m].
    """
    state[GPC_Y2] = state[GPC_Y1]
    state[GPC_Y1] = state[GPC_Y0]
    state[GPC_Y0] = y
    du = 0.0
    for j in range(gain.shape[0]):
        du += gain[j] * future_reference[j]
    du -= (
        gain_f[0] * state[GPC_Y0]
        + gain_f[1] * state[GPC_Y1]
        + gain_f[2] * state[GPC_Y2]
        + gain_f[3] * state[GPC_DU1]
    )
    requested = state[GPC_U] + du
    applied = u_max if requested > u_max else (-u_max if requested < -u_max else requested)
    state[GPC_DU2] = state[GPC_DU1]
    state[GPC_DU1] = applied - state[GPC_U]
    state[GPC_U] = applied
    out[0] = requested
    out[1] = applied


def gpc_predict(A_tilde, B, state):
    """The GPC model's one-step prediction ``y(t+1)`` [m] from ``state``, without noise: what
    the controller takes as the measurement of a frame that never came."""
    return (
        -A_tilde[1] * state[GPC_Y0]
        - A_tilde[2] * state[GPC_Y1]
        - A_tilde[3] * state[GPC_Y2]
        + B[0] * state[GPC_DU1]
        + B[1] * state[GPC_DU2]
    )


def tracking_sums(x, p_d, k, first, last, summary):
    """Add step ``k``'s tracking error ``x[:, 0] - p_d[k]`` to the running ``summary``: per
    axis and 3D squared sums from step ``first``, over the last window from ``last``, peaks."""
    e2 = 0.0
    for i in range(3):
        e = x[i, 0] - p_d[k, i]
        if k >= first:
            summary[SUM_EX2 + i] += e * e
        e2 += e * e
    if e2 > summary[MAX_E2_ALL]:
        summary[MAX_E2_ALL] = e2
    if k >= first:
        summary[SUM_E2] += e2
        if e2 > summary[MAX_E2]:
            summary[MAX_E2] = e2
    if k >= last:
        summary[SUM_E2_LAST] += e2


def _closed_loop(
    plant_a,
    plant_b,
    x,
    model_a,
    model_b,
    poles,
    gravity,
    xh,
    max_gap_ns,
    K,
    g_ff,
    u_max,
    u_limit,
    scale_limit,
    frame_ns,
    latency_ns,
    coast_ns,
    coast_predict,
    integrate_measurement,
    integral,
    p_d,
    v_d,
    a_d,
    w,
    noise,
    dt_ns,
    exposure_step,
    delivered,
    act_ns,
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
    last,
    contact_tolerance,
    timelines_switch,
    timelines_deadline,
    timelines_value,
    timelines_state,
    summary,
):
    """The in-process loop of :func:`microrobot_control.experiments.simulation.simulate` over
    ``len(p_d)`` physics steps of ``dt_ns`` (errors summed from step ``first``, and over the last
    window from step ``last``), frames on the schedule ``exposure_step`` / ``delivered`` /
    ``act_ns`` (:class:`microrobot_control.world.timing.FrameSchedule`).

    At each delivered frame (exposed at the start of its step): the observer predicts its
    estimate exactly from the last frame through the gradients that acted (as it models them:
    each from its frame's stamp plus ``latency_ns`` until the next one or its deadline, the
    stamp plus ``coast_ns``), corrects it with the gain for the interval that passed
    (:func:`gap_gain`) or, after more than ``max_gap_ns``, restarts its position at the
    measurement; the controller predicts that estimate to the instant its command will act
    (stamp plus ``latency_ns``) through the commands already on their way, takes the reference
    there, integrates the measured error over at most one frame period, and commands; the
    gradient within ``u_limit`` acts on the robot from ``act_ns`` of the frame until the next
    command or the deadline (then zero). Between those instants the robot moves exactly, with
    the disturbance of each physics step held over it; with a vessel (``seg`` has rows) the
    near-wall forces and the wall contact apply at each step.

    The three timelines (the robot's, the observer's and the controller's) live in
    ``timelines_*`` (3 rings, see :func:`timeline_push`). With ``log`` the per-step logs are
    written in place: state, last measurement, estimate, the gradient acting at the step's
    start, whether the last command saturated, clearance and contact (NaN and False without a
    vessel). Either way ``summary`` (SUMMARY_SIZE,) is filled: sums of squared tracking errors
    from step ``first`` on, estimation errors at the delivered frames from ``first`` on, peaks
    and counts; ``summary[SAT_STEPS]`` counts saturated commands, ``summary[COMMANDS]`` all.
    Returns 0, or 1 if a timeline overflowed (more commands on their way than it holds).
    """
    n = p_d.shape[0]
    nf = exposure_step.shape[0]
    vessel = seg.shape[0] > 0
    near = vessel and wall[WALL_NEAR] != 0.0
    normal = np.zeros(3)
    base = np.zeros(3)
    a_wall = np.zeros(3)
    y = np.zeros(3)
    u = np.zeros(3)
    u_bar = np.zeros(3)
    sat = np.zeros(3, dtype=np.bool_)
    applied = np.zeros(3)
    scratch_u = np.zeros(3)
    scratch_acc = np.zeros(3)
    gain = np.zeros((3, 2))
    xp = np.zeros((3, 2))
    pd = np.zeros(3)
    vd = np.zeros(3)
    ad = np.zeros(3)
    pdi = np.zeros(3)
    vdi = np.zeros(3)
    adi = np.zeros(3)
    acting = np.zeros(3)
    base_ctl = np.zeros(3)
    truth_sw, truth_dl, truth_u, truth_st = (
        timelines_switch[0],
        timelines_deadline[0],
        timelines_value[0],
        timelines_state[0],
    )
    obs_sw, obs_dl, obs_u, obs_st = (
        timelines_switch[1],
        timelines_deadline[1],
        timelines_value[1],
        timelines_state[1],
    )
    ctl_sw, ctl_dl, ctl_u, ctl_st = (
        timelines_switch[2],
        timelines_deadline[2],
        timelines_value[2],
        timelines_state[2],
    )
    for j in range(3):
        timelines_state[j, 0] = 0
        timelines_state[j, 1] = 0
    for j in range(SUMMARY_SIZE):
        summary[j] = 0.0
    summary[MIN_CLEARANCE] = np.inf if vessel else np.nan
    touching = False
    last_sat = False
    t_hat = 0  # set at the first delivered frame: the initial estimate stands a frame before it
    t_meas = -1  # exposure of the last delivered frame (none yet)
    f = 0
    for k in range(n):
        t0 = k * dt_ns
        while f < nf and exposure_step[f] < k:
            f += 1
        if f < nf and exposure_step[f] == k and delivered[f]:
            for i in range(3):
                y[i] = x[i, 0] + noise[k, i]
            # observer: exact prediction to the exposure, then the gain of the gap
            if t_meas < 0:
                t_hat = t0 - frame_ns
            timeline_prune_c(obs_sw, obs_st, t_hat)
            timeline_propagate_c(
                obs_sw,
                obs_dl,
                obs_u,
                obs_st,
                xh,
                model_a,
                model_b,
                gravity,
                t_hat,
                t0,
                scratch_u,
                scratch_acc,
            )
            gap = t0 - t_hat
            if gap > max_gap_ns:
                for i in range(3):
                    xh[i, 0] = y[i]
            else:
                gap_gain_c(model_a, poles, gap * 1e-9, gain)
                correct_c(xh, gain, y)
            t_hat = t0
            t_meas = t0
            # controller: the estimate at the instant the command will act
            t_act = t0 + latency_ns
            for i in range(3):
                xp[i, 0] = xh[i, 0]
                xp[i, 1] = xh[i, 1]
            timeline_prune_c(ctl_sw, ctl_st, t0)
            timeline_propagate_c(
                ctl_sw,
                ctl_dl,
                ctl_u,
                ctl_st,
                xp,
                model_a,
                model_b,
                gravity,
                t0,
                t_act,
                scratch_u,
                scratch_acc,
            )
            reference_at_c(t_act, dt_ns, p_d, v_d, a_d, pd, vd, ad)
            reference_at_c(t0, dt_ns, p_d, v_d, a_d, pdi, vdi, adi)
            span = gap if gap < frame_ns else frame_ns
            controller_step_c(
                K,
                model_a,
                model_b,
                g_ff,
                u_max,
                span * 1e-9,
                integrate_measurement,
                integral,
                xp[:, 0],
                xp[:, 1],
                y,
                pd,
                vd,
                ad,
                pdi,
                u,
                u_bar,
                sat,
            )
            status = issue_command_c(
                u,
                sat,
                u_limit,
                scale_limit,
                applied,
                summary,
                timelines_switch,
                timelines_deadline,
                timelines_value,
                timelines_state,
                t_act,
                act_ns[f],
                t0 + coast_ns,
            )
            if status < 0:
                return 1
            last_sat = status == 1
            if k >= first:
                est2 = 0.0
                vest2 = 0.0
                for i in range(3):
                    d = xh[i, 0] - x[i, 0]
                    est2 += d * d
                    d = xh[i, 1] - x[i, 1]
                    vest2 += d * d
                summary[SUM_EST2] += est2
                summary[SUM_VEST2] += vest2
                summary[EST_FRAMES] += 1.0
        elif (
            coast_predict
            and f < nf
            and exposure_step[f] == k
            and t_meas >= 0
            and t0 - t_meas < coast_ns
        ):
            # A frame that never came, within the coast time of the last one: command on the
            # observer's prediction (no correction, the integral held), to the same deadline.
            t_act = t0 + latency_ns
            for i in range(3):
                xp[i, 0] = xh[i, 0]
                xp[i, 1] = xh[i, 1]
                # the known acceleration and the integral's estimate of the rest of w (gravity
                # in it unless fed forward)
                base_ctl[i] = g_ff[i] + K[i, 2] * integral[i]
            timeline_propagate_c(
                obs_sw,
                obs_dl,
                obs_u,
                obs_st,
                xp,
                model_a,
                model_b,
                base_ctl,
                t_hat,
                t_act,
                scratch_u,
                scratch_acc,
            )
            reference_at_c(t_act, dt_ns, p_d, v_d, a_d, pd, vd, ad)
            controller_step_c(
                K,
                model_a,
                model_b,
                g_ff,
                u_max,
                0.0,
                integrate_measurement,
                integral,
                xp[:, 0],
                xp[:, 1],
                xp[:, 0],
                pd,
                vd,
                ad,
                pd,
                u,
                u_bar,
                sat,
            )
            status = issue_command_c(
                u,
                sat,
                u_limit,
                scale_limit,
                applied,
                summary,
                timelines_switch,
                timelines_deadline,
                timelines_value,
                timelines_state,
                t_act,
                act_ns[f],
                t_meas + coast_ns,
            )
            if status < 0:
                return 1
            last_sat = status == 1
            summary[COAST_COMMANDS] += 1.0
        if log:
            timeline_at_c(truth_sw, truth_dl, truth_u, truth_st, t0, acting)
            for i in range(3):
                log_x[k, i, 0] = x[i, 0]
                log_x[k, i, 1] = x[i, 1]
                log_y[k, i] = y[i]
                log_xh[k, i, 0] = xh[i, 0]
                log_xh[k, i, 1] = xh[i, 1]
                log_u[k, i] = acting[i]
            log_sat[k] = last_sat
        tracking_sums_c(x, p_d, k, first, last, summary)
        # the robot over the step, the disturbance held, the gradient as it switches
        for i in range(3):
            base[i] = w[k, i]
        if near:
            near_wall_acceleration_c(seg, wall, x, normal, a_wall)
            for i in range(3):
                base[i] += a_wall[i]
        timeline_prune_c(truth_sw, truth_st, t0)
        timeline_propagate_c(
            truth_sw,
            truth_dl,
            truth_u,
            truth_st,
            x,
            plant_a,
            plant_b,
            base,
            t0,
            t0 + dt_ns,
            scratch_u,
            scratch_acc,
        )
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
    return 0


def _baseline_loop(
    plant_a,
    plant_b,
    x,
    use_gpc,
    pid_params,
    pid_state,
    gpc_gain,
    gpc_gain_f,
    gpc_A_tilde,
    gpc_B,
    gpc_n1,
    gpc_state,
    u_max,
    u_limit,
    frame_ns,
    latency_ns,
    max_gap_ns,
    coast_ns,
    p_d,
    p_d_x,
    v_d_x,
    a_d_x,
    w,
    noise,
    dt_ns,
    exposure_step,
    delivered,
    act_ns,
    first,
    last,
    timelines_switch,
    timelines_deadline,
    timelines_value,
    timelines_state,
    summary,
):
    """The loop of :func:`_closed_loop` (no vessel) with a baseline of the comparison, PID
    (:func:`pid_step`) or, with ``use_gpc``, GPC (:func:`gpc_step`, its input bound
    ``u_max``), on the x axis; y and z get no command. The robot, the frames and the actuation
    are the same: the command of frame f acts from ``act_ns[f]`` until the next one or its
    deadline (exposure plus ``coast_ns``), within ``u_limit``, counted in ``summary`` by
    :func:`issue_command`.

    At a delivered frame the baseline takes the measurement at the exposure and the reference
    where its command will act (the exposure plus ``latency_ns``: GPC its window
    ``r(t+N1..t+N2)`` from the sample nearest there, PID the feed-forward there); PID
    differentiates over the interval that really passed and integrates over at most one frame
    period. After more than ``max_gap_ns`` without a frame it restarts (PID without its last
    error and its derivative, GPC at rest at the measurement: the coils were at zero). At a
    frame that never came, within the coast time of the last one, GPC steps on its own model's
    prediction; PID leaves its command acting.
    ``p_d`` (n, 3) is the reference of the error sums; ``p_d_x``, ``v_d_x``, ``a_d_x`` the x
    axis sampled at every step and beyond the end (GPC's horizon). Returns 0, or 1 if a
    timeline overflowed.
    """
    n = p_d.shape[0]
    nf = exposure_step.shape[0]
    n_ref = p_d_x.shape[0]
    window = gpc_gain.shape[0]
    base = np.zeros(3)
    u = np.zeros(3)
    sat = np.zeros(3, dtype=np.bool_)
    applied = np.zeros(3)
    out = np.zeros(2)
    scratch_u = np.zeros(3)
    scratch_acc = np.zeros(3)
    for j in range(3):
        timelines_state[j, 0] = 0
        timelines_state[j, 1] = 0
    for j in range(SUMMARY_SIZE):
        summary[j] = 0.0
    summary[MIN_CLEARANCE] = np.nan
    t_meas = -1
    f = 0
    for k in range(n):
        t0 = k * dt_ns
        while f < nf and exposure_step[f] < k:
            f += 1
        frame = f < nf and exposure_step[f] == k
        issued = False
        deadline = 0
        t_act = t0 + latency_ns
        ka = (t_act + dt_ns // 2) // dt_ns  # the reference sample nearest the actuation instant
        if ka + gpc_n1 + window > n_ref:
            ka = n_ref - gpc_n1 - window
        measured = frame and delivered[f]
        coasting = not measured and frame and use_gpc and t_meas >= 0 and t0 - t_meas < coast_ns
        y = 0.0
        if measured:
            y = x[0, 0] + noise[k, 0]
            gap = frame_ns if t_meas < 0 else t0 - t_meas
            restart = t_meas >= 0 and gap > max_gap_ns
            if use_gpc and restart:  # at rest at the measurement: the coils were at zero
                for j in range(GPC_STATE):
                    gpc_state[j] = 0.0
                gpc_state[GPC_Y0] = y
                gpc_state[GPC_Y1] = y
            if not use_gpc:
                if restart:  # no derivative across the outage, nor from before it
                    pid_state[PID_HAS_PREV] = 0.0
                    pid_state[PID_D] = 0.0
                span = gap if gap < frame_ns else frame_ns
                kf = ka if ka < n_ref else n_ref - 1
                pid_step_c(
                    pid_params,
                    pid_state,
                    y,
                    p_d_x[k],
                    v_d_x[kf],
                    a_d_x[kf],
                    gap * 1e-9,
                    span * 1e-9,
                    out,
                )
        elif coasting:  # a frame that never came: GPC's model predicts it
            y = gpc_predict_c(gpc_A_tilde, gpc_B, gpc_state)
        if use_gpc and (measured or coasting):
            gpc_step_c(
                gpc_gain,
                gpc_gain_f,
                gpc_state,
                y,
                p_d_x[ka + gpc_n1 : ka + gpc_n1 + window],
                u_max,
                out,
            )
        if measured:
            t_meas = t0
            issued = True
            deadline = t0 + coast_ns
        elif coasting:
            issued = True
            deadline = t_meas + coast_ns
            summary[COAST_COMMANDS] += 1.0
        if issued:
            u[0] = out[1]
            sat[0] = out[0] != out[1]
            for j in range(3):
                timeline_prune_c(timelines_switch[j], timelines_state[j], t0)
            status = issue_command_c(
                u,
                sat,
                u_limit,
                False,
                applied,
                summary,
                timelines_switch,
                timelines_deadline,
                timelines_value,
                timelines_state,
                t_act,
                act_ns[f],
                deadline,
            )
            if status < 0:
                return 1
        tracking_sums_c(x, p_d, k, first, last, summary)
        for i in range(3):
            base[i] = w[k, i]
        timeline_prune_c(timelines_switch[0], timelines_state[0], t0)
        timeline_propagate_c(
            timelines_switch[0],
            timelines_deadline[0],
            timelines_value[0],
            timelines_state[0],
            x,
            plant_a,
            plant_b,
            base,
            t0,
            t0 + dt_ns,
            scratch_u,
            scratch_acc,
        )
    return 0


observer_step_c = _compiled(observer_step)
controller_step_c = _compiled(controller_step)
plant_step_c = _compiled(plant_step)
segment_distance_c = _compiled(segment_distance)
wall_query_c = _compiled(wall_query)
near_wall_acceleration_c = _compiled(near_wall_acceleration)
wall_contact_c = _compiled(wall_contact)
propagate_c = _compiled(propagate)
gap_gain_c = _compiled(gap_gain)
correct_c = _compiled(correct)
timeline_push_c = _compiled(timeline_push)
timeline_prune_c = _compiled(timeline_prune)
timeline_at_c = _compiled(timeline_at)
timeline_propagate_c = _compiled(timeline_propagate)
reference_at_c = _compiled(reference_at)
issue_command_c = _compiled(issue_command)
tracking_sums_c = _compiled(tracking_sums)
pid_step_c = _compiled(pid_step)
gpc_step_c = _compiled(gpc_step)
gpc_predict_c = _compiled(gpc_predict)
closed_loop = _compiled(_closed_loop)
baseline_loop = _compiled(_baseline_loop)
