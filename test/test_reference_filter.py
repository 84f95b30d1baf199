"""Third-order reference filter: exact linear core, bounds, hold, derivatives, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from microrobot_control.teleop.reference_filter import (
    DEFAULT_BANDWIDTH,
    ReferenceFilter,
    bounds_from_force_limit,
    discretize,
    gain,
    step_response,
)
from microrobot_control.world.reference import derivative_consistency

DT = 1e-3


@pytest.fixture(scope="module")
def bounds(robot):
    return bounds_from_force_limit(robot)


def test_discretisation_matches_the_series_of_the_zoh():
    # independent of scipy.linalg.expm: Ad = sum (A dt)^k / k!, Bd = sum A^k dt^(k+1) B / (k+1)!
    w = DEFAULT_BANDWIDTH
    a = np.array([[0, 1, 0], [0, 0, 1], [-(w**3), -3 * w**2, -3 * w]])
    b = np.array([0.0, 0.0, w**3])
    ad, bd = np.eye(3), DT * b
    term = np.eye(3)
    for k in range(1, 25):
        term = term @ a * DT / k
        ad = ad + term
        bd = bd + term @ b * DT / (k + 1)
    mine_a, mine_b = discretize(w, DT)
    np.testing.assert_allclose(mine_a, ad, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(mine_b, bd, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("bandwidth", [DEFAULT_BANDWIDTH, 30.0])
def test_unit_step_equals_the_analytic_response(bandwidth):
    f = ReferenceFilter(dt=DT, bandwidth=bandwidth, initial=(0.0, 0.0, 0.0))
    n = 4000
    x = np.zeros((n, 3))
    x[:, 1] = 1.0
    p, v, a = f.filter(x)
    t = (np.arange(n) + 1) * DT  # row k: after sample k
    np.testing.assert_allclose(p[:, 1], step_response(t, bandwidth), rtol=0, atol=1e-9)
    wt = bandwidth * t
    np.testing.assert_allclose(v[:, 1], bandwidth * wt**2 / 2 * np.exp(-wt), atol=1e-9)
    np.testing.assert_allclose(a[:, 1], bandwidth**2 * wt * (1 - wt / 2) * np.exp(-wt), atol=1e-8)
    np.testing.assert_array_equal(p[:, [0, 2]], 0.0)  # axes are independent
    assert np.all(p[:, 1] <= 1.0 + 1e-12)  # critically damped: no overshoot


def test_ramp_is_followed_with_a_lag_of_three_over_omega():
    f = ReferenceFilter(initial=(0.0, 0.0, 0.0))
    n = 5000
    slope = np.array([1e-3, -2e-3, 0.5e-3])  # [m/s]
    t = np.arange(n) * DT
    x = t[:, None] * slope
    p, v, _ = f.filter(x)
    assert f.lag == pytest.approx(3.0 / DEFAULT_BANDWIDTH)
    # the state after sample k is at (k + 1) dt; the zero-order hold costs dt / 2
    lag_time = 3.0 / DEFAULT_BANDWIDTH - DT / 2
    np.testing.assert_allclose(x[-1] - p[-1], slope * lag_time, rtol=1e-9)
    np.testing.assert_allclose(v[-1], slope, rtol=1e-9)


def test_ten_hertz_tremor_attenuated_by_the_documented_factor():
    f = ReferenceFilter(initial=(0.0, 0.0, 0.0))
    n = 6000
    t = np.arange(n) * DT
    amp = 20e-6  # 0.1 mm at the grip after a 0.2 scale
    x = np.zeros((n, 3))
    x[:, 0] = amp * np.sin(2 * np.pi * 10.0 * t)
    p, _, _ = f.filter(x)
    tail = slice(3000, n)  # transient gone (e^{-omega 3 s} ~ 1e-12)
    basis = np.column_stack(
        [np.sin(2 * np.pi * 10.0 * t[tail]), np.cos(2 * np.pi * 10.0 * t[tail])]
    )
    coef, *_ = np.linalg.lstsq(basis, p[tail, 0], rcond=None)
    measured = np.hypot(*coef) / amp
    assert measured == pytest.approx(gain(10.0, DEFAULT_BANDWIDTH, DT), rel=1e-6)
    assert 1.0 / measured == pytest.approx(306.4, rel=1e-3)  # the docstring's 1/306
    assert f.attenuation(10.0) == pytest.approx(306.4, rel=1e-3)
    assert gain(10.0, DEFAULT_BANDWIDTH) == pytest.approx(1 / 306.35, rel=1e-4)


def test_bounds_hold_on_violent_input(bounds, robot):
    f = ReferenceFilter(v_max=bounds.v_max, a_max=bounds.a_max, initial=(1e-3, 1e-3, 2.5e-3))
    rng = np.random.default_rng(0)
    targets = rng.uniform(-10e-3, 10e-3, (12, 3)) + (1e-3, 1e-3, 2.5e-3)
    x = np.repeat(targets, 1500, axis=0)  # 10 mm steps every 1.5 s
    x[::7] += rng.normal(scale=2e-3, size=(len(x[::7]), 3))  # and spikes
    p, v, a = f.filter(x)
    speed = np.linalg.norm(v, axis=1)
    accel = np.linalg.norm(a, axis=1)
    assert speed.max() <= bounds.v_max * (1 + 1e-9)
    assert accel.max() <= bounds.a_max * (1 + 1e-9)
    assert speed.max() > 0.99 * bounds.v_max  # the bounds did act
    assert f.limited_steps > 1000
    feedforward = robot.a * np.abs(v) + np.abs(a)
    assert feedforward.max() <= bounds.budget * (1 + 1e-9)


def test_bounded_step_settles_without_overshoot_and_keeps_its_direction(bounds):
    f = ReferenceFilter(v_max=bounds.v_max, a_max=bounds.a_max, initial=(0.0, 0.0, 0.0))
    target = np.array([8e-3, -5e-3, 3e-3])
    p, v, _ = f.filter(np.tile(target, (15000, 1)))
    unit = target / np.linalg.norm(target)
    along = p @ unit
    # straight line: a norm bound does not bend the move (a per-axis bound would)
    off_line = np.linalg.norm(p - along[:, None] * unit, axis=1)
    assert off_line.max() < 1e-12
    assert along.max() <= np.linalg.norm(target) + 1e-12
    assert np.all(np.diff(along) >= -1e-15)  # monotone
    np.testing.assert_allclose(p[-1], target, atol=1e-9)
    cruise = np.linalg.norm(v, axis=1)
    assert np.sum(cruise > 0.999 * bounds.v_max) > 3000  # cruised at v_max for seconds


@pytest.mark.parametrize("bounded", [False, True])
def test_hold_comes_to_rest_smoothly(bounds, bounded):
    limits = {"v_max": bounds.v_max, "a_max": bounds.a_max} if bounded else {}
    f = ReferenceFilter(initial=(0.0, 0.0, 0.0), **limits)
    t = np.arange(2000) * DT
    x = np.column_stack([1.5e-3 * t, -1.0e-3 * t, 0.3e-3 * t])  # fast ramp: v near v_max
    f.filter(x)
    p0, v0, a0 = f.state
    assert np.linalg.norm(v0) > 1e-3
    out = [f.hold() for _ in range(4000)]
    assert f.holding
    p = np.array([o[0] for o in out])
    v = np.array([o[1] for o in out])
    a = np.array([o[2] for o in out])
    assert f.at_rest(v_tol=1e-9, a_tol=1e-9)
    np.testing.assert_allclose(
        p[-1], p0 + 3 * v0 / DEFAULT_BANDWIDTH + 3 * a0 / DEFAULT_BANDWIDTH**2, atol=1e-9
    )
    # smooth: the acceleration changes by a bounded jerk, no step at the hold instant
    jerk = np.diff(np.vstack([a0, a]), axis=0) / DT
    assert np.max(np.linalg.norm(jerk, axis=1)) < 0.5
    # it stops ahead, never backs up
    direction = v0 / np.linalg.norm(v0)
    assert np.all(np.diff(np.vstack([p0, p]) @ direction) >= -1e-15)
    assert np.all(v @ direction >= -1e-12)
    assert np.linalg.norm(v[-1]) < 1e-9 < np.linalg.norm(v[0])
    f.step(p[-1])
    assert not f.holding


@pytest.mark.parametrize("violent", [False, True])
def test_velocity_and_acceleration_are_the_derivatives(bounds, violent):
    f = ReferenceFilter(v_max=bounds.v_max, a_max=bounds.a_max, initial=(0.0, 0.0, 0.0))
    t = np.arange(8000) * DT
    if violent:
        x = np.repeat(np.random.default_rng(5).uniform(-5e-3, 5e-3, (8, 3)), 1000, axis=0)
    else:
        x = np.column_stack([np.sin(0.7 * t), np.cos(0.4 * t) - 1, 0.5 * np.sin(1.1 * t)]) * 1e-3
        x += 20e-6 * np.sin(2 * np.pi * 10 * t)[:, None]
    p, v, a = f.filter(x)
    # the trapezoidal rule over one step misses only the jerk's term, j dt^2 / 12 (for a
    # constant jerk; the linear steps' jerk varies a little within the step)
    jerk = np.max(np.abs(np.diff(a, axis=0))) / DT
    np.testing.assert_allclose(
        np.diff(p, axis=0) / DT, (v[1:] + v[:-1]) / 2, rtol=0, atol=1.001 * jerk * DT**2 / 12
    )
    np.testing.assert_allclose(
        np.diff(v, axis=0) / DT, (a[1:] + a[:-1]) / 2, rtol=0, atol=2e-3 * np.max(np.abs(a))
    )
    assert np.max(np.abs(v)) > 5e-4
    assert jerk * DT**2 / 12 < 1e-3 * np.max(np.abs(v))  # so the check above is tight
    assert (f.limited_steps > 0) == violent


@pytest.mark.parametrize("h", [3 * DT, 3.5 * DT, 0.4 * DT, 57.3 * DT])
def test_a_step_of_any_length_is_the_exact_step_of_that_length(h):
    # while no bound acts, a step of h (in sub-steps of at most dt: 3 x 1 ms, 4 x 0.875 ms,
    # 1 x 0.4 ms, 58 x 0.988 ms) is the exact zero-order-hold step of h, from discretize itself
    x = np.array([1e-3, -2e-3, 0.5e-3])
    f = ReferenceFilter(initial=(0.0, 0.0, 0.0))
    ad, bd = discretize(DEFAULT_BANDWIDTH, h)
    state = np.zeros((3, 3))  # rows p, v, a; columns the axes
    for _ in range(5):
        p, v, a = f.step(x, dt=h)
        state = ad @ state + np.outer(bd, x)
    np.testing.assert_allclose(np.array([p, v, a]), state, rtol=1e-9, atol=1e-18)


@pytest.mark.parametrize("violent", [False, True])
def test_derivatives_hold_over_irregular_steps(bounds, violent):
    # Steps as a 1 kHz host loop on a loaded machine makes them: mostly 1 ms, one in ten
    # longer (2 to 55 ms, cycles missed). Stepped by the true elapsed time, p, v and a agree
    # with those times up to the quadrature rules' own error (their docstring); stepped by the
    # nominal period, as before, they disagree by about 30 %.
    rng = np.random.default_rng(3)
    h = np.where(rng.random(6000) < 0.1, rng.integers(2, 56, 6000), 1) * DT
    t = np.cumsum(h)
    t_ns = np.round(t * 1e9).astype(np.int64)
    if violent:
        x = rng.uniform(-5e-3, 5e-3, (8, 3))[np.minimum(t.astype(int), 7)]
    else:
        x = np.column_stack([np.sin(0.7 * t), np.cos(0.4 * t) - 1, 0.5 * np.sin(1.1 * t)]) * 1e-3
    results = {}
    for true_time in (True, False):
        f = ReferenceFilter(v_max=bounds.v_max, a_max=bounds.a_max, initial=(0.0, 0.0, 0.0))
        out = [f.step(row, dt=step if true_time else None) for row, step in zip(x, h, strict=True)]
        p, v, a = (np.array([o[i] for o in out]) for i in range(3))
        results[true_time] = derivative_consistency(t_ns, p, v, a)
        if true_time:
            assert np.all(np.linalg.norm(v, axis=1) <= bounds.v_max * (1 + 1e-9))
            assert np.all(np.linalg.norm(a, axis=1) <= bounds.a_max * (1 + 1e-9))
            assert (f.limited_steps > 0) == violent
    good, fixed_period = results[True], results[False]
    assert good.longest_s == pytest.approx(0.055)
    assert fixed_period.position > 0.2 and fixed_period.velocity > 0.2
    if violent:
        # the bounds act for seconds at a time: within a 55 ms gap the motion is a chain of
        # rate-limited sub-steps, which the rules over the whole gap follow less closely
        assert good.position < 1e-2
    else:
        assert good.position < 1e-3 and good.velocity < 0.1


@pytest.mark.parametrize("dt", [0.0, -1e-3, float("nan"), float("inf")])
def test_a_step_of_no_positive_length_is_refused_and_the_state_kept(dt):
    f = ReferenceFilter(initial=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="dt must be positive"):
        f.step((1.1, 2.0, 3.0), dt=dt)
    with pytest.raises(ValueError, match="dt must be positive"):
        f.hold(dt=dt)
    assert f.state[0].tolist() == [1.0, 2.0, 3.0] and not f.holding


def test_non_finite_input_rejected_and_state_kept():
    f = ReferenceFilter(initial=(1.0, 2.0, 3.0))
    f.step((1.1, 2.0, 3.0))
    before = f.state
    for bad in [(np.nan, 0.0, 0.0), (0.0, np.inf, 0.0), (0.0, 0.0, -np.inf)]:
        with pytest.raises(ValueError, match="not finite"):
            f.step(bad)
    for got, want in zip(f.state, before, strict=True):
        np.testing.assert_array_equal(got, want)
    x = np.zeros((10, 3))
    x[5, 2] = np.nan
    with pytest.raises(ValueError, match="sample 5 is not finite"):
        f.filter(x)
    with pytest.raises(ValueError, match="3 components"):
        f.step((0.0, 0.0))
    with pytest.raises(ValueError, match="not finite"):
        f.reset((0.0, np.nan, 0.0))
    with pytest.raises(ValueError, match="shape"):
        f.filter(np.zeros((10, 2)))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"dt": 0.0}, "dt"),
        ({"bandwidth": -1.0}, "bandwidth"),
        ({"v_max": 0.0}, "v_max"),
        ({"a_max": float("nan")}, "a_max"),
    ],
)
def test_invalid_parameters_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ReferenceFilter(**kwargs)


def test_reset_puts_it_at_rest():
    f = ReferenceFilter(initial=(0.0,))
    f.filter(np.ones(100))
    f.reset((0.5,))
    p, v, a = f.state
    np.testing.assert_array_equal(p, [0.5])
    np.testing.assert_array_equal(v, [0.0])
    np.testing.assert_array_equal(a, [0.0])
    assert f.at_rest()


def test_bounds_from_the_force_limit(robot):
    b = bounds_from_force_limit(robot)
    assert robot.accel_max == pytest.approx(20.372, rel=1e-4)
    assert b.headroom == pytest.approx(robot.accel_max - 9.81 - 10.0)
    assert b.budget == pytest.approx(0.5 * b.headroom)
    assert b.feedforward_peak == pytest.approx(b.budget)
    assert robot.a * b.v_max + b.a_max == pytest.approx(b.budget)
    assert b.a_max == pytest.approx(DEFAULT_BANDWIDTH * b.v_max)
    assert b.v_max == pytest.approx(1.724e-3, rel=1e-3)
    assert b.a_max == pytest.approx(16.24e-3, rel=1e-3)
    # per-axis vectors (the paper scenario): the tightest axis decides
    b3 = bounds_from_force_limit(robot, gravity=(0, 0, 9.81), disturbance=(10, 9, 5))
    assert b3.headroom == pytest.approx(robot.accel_max - 9.81 - 5.0)
    assert bounds_from_force_limit(robot, fraction=1.0).v_max == pytest.approx(2 * b.v_max)
    with pytest.raises(ValueError, match="used up"):
        bounds_from_force_limit(robot, disturbance=11.0)
    with pytest.raises(ValueError, match="fraction"):
        bounds_from_force_limit(robot, fraction=1.5)
    with pytest.raises(ValueError, match="disturbance"):
        bounds_from_force_limit(robot, disturbance=-1.0)
