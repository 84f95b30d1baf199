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
    log_x,
    log_y,
    log_xh,
    log_u,
    log_sat,
):
    """The in-process loop of :func:`microrobot_control.simulation.simulate` over ``len(p_d)``
    steps: measure, estimate, command, saturate, apply. Logs are written in place."""
    n = p_d.shape[0]
    y = np.zeros(3)
    acc = np.zeros(3)
    for i in range(3):
        acc[i] = gravity[i]
    u = np.zeros(3)
    u_bar = np.zeros(3)
    sat = np.zeros(3, dtype=np.bool_)
    applied = np.zeros(3)
    for k in range(n):
        for i in range(3):
            y[i] = x[i, 0] + noise[k, i]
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
        any_sat = False
        for i in range(3):
            log_xh[k, i, 0] = xh[i, 0]
            log_xh[k, i, 1] = xh[i, 1]
            log_u[k, i] = u[i]
            any_sat = any_sat or sat[i]
            applied[i] = min(max(u[i], -u_limit), u_limit)
            acc[i] = obs_b * applied[i] + gravity[i]
        log_sat[k] = any_sat
        plant_step_c(plant_coef, plant_b, x, applied, w[k])


observer_step_c = _compiled(observer_step)
controller_step_c = _compiled(controller_step)
plant_step_c = _compiled(plant_step)
closed_loop = _compiled(_closed_loop)
