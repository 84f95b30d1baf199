"""Closed-loop simulation, and the observer, controller and signal classes on their own."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.linalg import expm

from microrobot_control.control.controller import TrackingController
from microrobot_control.control.observer import LuenbergerObserver
from microrobot_control.experiments.simulation import default_reference, simulate
from microrobot_control.model import error_model
from microrobot_control.world.plant import MicrorobotPlant, ScenarioSignals

LOG_FIELDS = (
    "t",
    "position",
    "velocity",
    "measured_position",
    "position_estimate",
    "velocity_estimate",
    "p_d",
    "v_d",
    "gradient",
    "saturated",
)


@pytest.fixture(scope="module")
def default_run(robot, scenario, default_gains):
    """The one long run of the suite: the default design on the paper's scenario."""
    return simulate(robot, scenario, default_gains, duration=15.0)


# ---------------------------------------------------------------------------------------------
# The closed loop


def test_default_design_converges(default_run, robot, default_gains):
    m = default_run.metrics
    assert m.rms_error_m < 20e-6, m
    assert all(e < 20e-6 for e in m.rms_error_axis_m), m
    assert m.max_error_m < 100e-6, m
    gradient = default_run.log.gradient
    assert np.all(np.isfinite(gradient))
    assert np.abs(gradient).max() <= robot.u_max
    assert np.abs(gradient).max() <= default_gains.u_max
    assert m.peak_gradient_Tpm <= robot.u_max
    assert m.peak_force_N <= robot.max_force * (1.0 + 1e-12)
    assert m.saturated_fraction < 0.01


def test_default_run_log_is_consistent(default_run, scenario):
    log = default_run.log
    n = int(round(15.0 * scenario.sample_rate))
    for field in LOG_FIELDS:
        assert len(getattr(log, field)) == n, field
    np.testing.assert_allclose(log.t, np.arange(n) * scenario.dt)
    np.testing.assert_array_equal(log.position[0], scenario.position0)
    np.testing.assert_array_equal(log.p_d[0], scenario.position0)  # reference starts at rest
    noise = log.measured_position - log.position
    np.testing.assert_allclose(noise.std(axis=0), scenario.noise_std, rtol=0.05)


def test_paper_formulation_is_far_worse(robot, scenario, paper_design, default_run):
    paper = simulate(robot, scenario, paper_design[0], duration=10.0).metrics
    default = default_run.metrics
    assert paper.rms_error_m > 1e-3, paper
    assert default.rms_error_m < 20e-6
    assert paper.rms_error_m > 50.0 * default.rms_error_m
    assert np.abs(paper.peak_gradient_Tpm) <= robot.u_max


def test_duration_must_exceed_settle_time(robot, scenario, default_gains):
    with pytest.raises(ValueError, match="settle_time"):
        simulate(robot, scenario, default_gains, duration=scenario.settle_time)


def test_same_seed_same_log_other_seed_other_log(robot, scenario, default_gains):
    def run(seed):
        return simulate(robot, scenario, default_gains, duration=2.0, seed=seed).log

    first, again, other = run(7), run(7), run(8)
    for field in LOG_FIELDS:
        np.testing.assert_array_equal(getattr(again, field), getattr(first, field), err_msg=field)
    assert not np.array_equal(other.measured_position, first.measured_position)
    assert not np.array_equal(other.position, first.position)
    # No seed given: the scenario's.
    np.testing.assert_array_equal(run(None).measured_position, run(scenario.seed).measured_position)


def test_compiled_loop_matches_the_classes(robot, scenario, default_gains):
    """simulate() (one compiled loop) and the classes the nodes use, stepped by hand, agree."""
    duration = 1.5
    log = simulate(robot, scenario, default_gains, duration=duration).log
    n = len(log.t)
    dt = scenario.dt
    w, noise = ScenarioSignals(scenario).window(0, n)
    p_d, v_d, a_d = default_reference(scenario).sample(np.arange(n) * dt)
    plant = MicrorobotPlant(
        robot.a, robot.b, dt, position0=scenario.position0, velocity0=scenario.velocity0
    )
    observer = LuenbergerObserver(
        default_gains.a,
        default_gains.b,
        default_gains.L,
        dt,
        gravity=scenario.gravity,
        position0=scenario.observer_position0,
        velocity0=scenario.observer_velocity0,
    )
    controller = TrackingController(
        default_gains.a,
        default_gains.b,
        default_gains.K,
        default_gains.u_max,
        dt,
        gravity=scenario.gravity,
        feed_gravity=default_gains.feed_gravity,
    )
    position = np.empty((n, 3))
    estimate = np.empty((n, 3))
    gradient = np.empty((n, 3))
    for k in range(n):
        position[k] = plant.position
        y = plant.position + noise[k]
        p_hat, v_hat = observer.update(y)
        estimate[k] = p_hat
        u = controller.update(p_hat, v_hat, y, p_d[k], v_d[k], a_d[k])
        gradient[k] = u
        observer.apply(u)
        plant.step(u, w[k])
    np.testing.assert_allclose(log.position, position, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(log.position_estimate, estimate, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(log.gradient, gradient, rtol=1e-9, atol=1e-15)


# ---------------------------------------------------------------------------------------------
# The input bound of LMIs 51-52, on the nominal continuous error loop


def _nominal_response(Acl: np.ndarray, x0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """X~(t) of X~' = Acl X~ from x0, shape (len(t), 3), by the modal decomposition."""
    lam, V = np.linalg.eig(Acl)
    c = np.linalg.solve(V, x0.astype(complex))
    X = (np.exp(np.outer(t, lam)) * c) @ V.T
    # Cross-check against the matrix exponential at a few instants.
    for k in np.linspace(0, len(t) - 1, 5).astype(int):
        np.testing.assert_allclose(
            X[k].real, expm(Acl * t[k]) @ x0, rtol=1e-6, atol=1e-9 * np.abs(x0).max()
        )
    return X.real


@pytest.mark.parametrize("which", ["default_design", "paper_design"])
def test_input_bound_holds_from_the_initial_error(request, which):
    gains = request.getfixturevalue(which)[0]
    A, B, _ = error_model(gains.a)
    for ax in gains.axes:
        Acl = A - B @ ax.K.reshape(1, 3)
        poles = np.linalg.eigvals(Acl)
        horizon = 15.0 / -poles.real.max()
        step = 0.05 / np.abs(poles).max()
        t = np.linspace(0.0, horizon, int(horizon / step) + 2)
        X = _nominal_response(Acl, ax.X0, t)
        u_bar = X @ ax.K
        assert np.abs(u_bar).max() <= ax.u_bar_max, (np.abs(u_bar).max(), ax.u_bar_max)
        # The trajectory stays in the ellipsoid X~^T Xc^-1 X~ <= 1 that LMI 51 starts it in.
        d = 1.0 / np.sqrt(np.diag(ax.Xc))
        Y = X * d
        level = np.einsum("ij,ij->i", Y, np.linalg.solve(d[:, None] * ax.Xc * d, Y.T).T)
        assert level.max() <= 1.0 + 1e-6, level.max()


# ---------------------------------------------------------------------------------------------
# The observer on its own


def _run_observer(robot, L, gradient, *, v0, n=300, dt=1e-3, gravity=(0.0, 0.0, 9.81)):
    """Plant and observer fed the exact position and the applied gradient; errors per step."""
    gravity = np.asarray(gravity)
    plant = MicrorobotPlant(robot.a, robot.b, dt, position0=[1e-3, -2e-3, 0.5e-3], velocity0=v0)
    observer = LuenbergerObserver(
        robot.a,
        robot.b,
        L,
        dt,
        gravity=gravity,
        position0=[1.1e-3, -2.05e-3, 0.4e-3],  # 100, 50, 100 um off
        velocity0=np.asarray(v0) + [5e-3, -5e-3, 2e-3],
    )
    velocity, err_p, err_v = [], [], []
    for k in range(n):
        p_hat, v_hat = observer.update(plant.position)
        velocity.append(plant.velocity)
        err_p.append(p_hat - plant.position)
        err_v.append(v_hat - plant.velocity)
        u = gradient(k * dt)
        observer.apply(u)
        plant.step(u, gravity)
    return np.array(velocity), np.array(err_p), np.array(err_v)


def test_observer_converges_at_rest(robot, default_gains):
    hold = np.array([0.0, 0.0, -9.81 / robot.b])  # the gradient that holds the robot against g
    velocity, err_p, err_v = _run_observer(
        robot, default_gains.L, lambda t: hold, v0=[0.0, 0.0, 0.0]
    )
    np.testing.assert_allclose(velocity, 0.0, atol=1e-12)
    assert np.abs(err_v[0]).max() > 1e-3
    np.testing.assert_allclose(err_p[100:], 0.0, atol=1e-12)
    np.testing.assert_allclose(err_v[100:], 0.0, atol=1e-9)


@pytest.mark.parametrize(
    "motion",
    ["coasting at 10 mm/s", "sinusoidal gradients"],
)
def test_observer_converges_to_the_true_velocity(robot, default_gains, motion):
    """Exact positions, the true applied acceleration, no noise, no unknown disturbance."""
    if motion == "coasting at 10 mm/s":
        v0 = np.array([10e-3, -10e-3, 5e-3])
        balance = robot.a * v0 / robot.b + [0.0, 0.0, -9.81 / robot.b]

        def gradient(t):
            return balance

    else:
        v0 = np.zeros(3)

        def gradient(t):
            return 0.03 * np.array([np.sin(20.0 * t), np.cos(13.0 * t), np.sin(7.0 * t)])

    velocity, err_p, err_v = _run_observer(robot, default_gains.L, gradient, v0=v0)
    speed = np.abs(velocity).max()
    assert speed > 5e-3
    # After 0.1 s (more than 100 time constants of the observer) the estimate has converged:
    # within 0.1 % of the speed, and the position within 0.1 % of one sample's travel.
    np.testing.assert_allclose(err_v[100:], 0.0, atol=1e-3 * speed)
    np.testing.assert_allclose(err_p[100:], 0.0, atol=1e-3 * speed * 1e-3)


# ---------------------------------------------------------------------------------------------
# The controller on its own

K_TEST = np.tile([1.0e4, 1.0e2, 1.0e5], (3, 1))
U_MAX = 0.05


def _controller(robot, *, u_max=U_MAX, integrate_measurement=True):
    return TrackingController(
        robot.a,
        robot.b,
        K_TEST,
        u_max,
        1e-3,
        feed_gravity=False,
        integrate_measurement=integrate_measurement,
    )


def _hold(controller, p_hat, y, n=50):
    zero = np.zeros(3)
    return np.array(
        [
            controller.update(np.asarray(p_hat), zero, np.asarray(y), zero, zero, zero)
            for _ in range(n)
        ]
    )


def test_control_law_with_feedforward(robot):
    K = np.array([[100.0, 2.0, 300.0], [50.0, 1.0, 20.0], [10.0, 3.0, 40.0]])
    gravity = np.array([0.0, 0.0, 9.81])
    ctl = TrackingController(robot.a, robot.b, K, 1.0, 1e-3, gravity=gravity)
    p_hat = np.array([1e-4, -2e-4, 3e-4])
    v_hat = np.array([1e-3, 0.0, -1e-3])
    p_d = np.array([0.0, 1e-4, 1e-4])
    v_d = np.array([2e-3, -1e-3, 0.0])
    a_d = np.array([0.01, 0.0, -0.02])
    u = ctl.update(p_hat, v_hat, p_hat, p_d, v_d, a_d)
    u_bar = -(K[:, 0] * (p_hat - p_d) + K[:, 1] * (v_hat - v_d))
    np.testing.assert_allclose(ctl.u_bar, u_bar, rtol=1e-14)
    np.testing.assert_allclose(u, (u_bar + robot.a * v_d + a_d - gravity) / robot.b, rtol=1e-14)
    assert not ctl.saturated.any()
    np.testing.assert_allclose(ctl.integral, (p_hat - p_d) * 1e-3, rtol=1e-14)
    # The next command carries the integral term.
    u2 = ctl.update(p_hat, v_hat, p_hat, p_d, v_d, a_d)
    u_bar2 = u_bar - K[:, 2] * (p_hat - p_d) * 1e-3
    np.testing.assert_allclose(u2, (u_bar2 + robot.a * v_d + a_d - gravity) / robot.b, rtol=1e-12)


def test_anti_windup_freezes_the_integral_while_winding(robot):
    # x saturates negative, z positive; y stays linear.
    error = np.array([1e-2, 1e-5, -1e-2])
    ctl = _controller(robot)
    u = _hold(ctl, error, error)
    np.testing.assert_array_equal(ctl.saturated, [True, False, True])
    np.testing.assert_array_equal(u[:, 0], -U_MAX)
    np.testing.assert_array_equal(u[:, 2], U_MAX)
    assert ctl.integral[0] == 0.0
    assert ctl.integral[2] == 0.0
    np.testing.assert_allclose(ctl.integral[1], 50 * 1e-5 * 1e-3, rtol=1e-12)

    # Integrating freely (no saturation), the same error winds the integral up.
    free = _controller(robot, u_max=1e6)
    _hold(free, error, error)
    assert not free.saturated.any()
    np.testing.assert_allclose(free.integral, 50 * error * 1e-3, rtol=1e-12)


def test_anti_windup_lets_the_integral_unwind(robot):
    # Saturated negative by the estimate, while the measured error says the other way: the
    # integral moves, since that takes the command back out of saturation.
    ctl = _controller(robot)
    u = _hold(ctl, [1e-2, 1e-2, 1e-2], [-1e-3, -1e-3, -1e-3])
    np.testing.assert_array_equal(u, -U_MAX)
    np.testing.assert_allclose(ctl.integral, -50 * 1e-3 * 1e-3, rtol=1e-12)
    # The same with the estimated error integrated: now it would wind up, so it is frozen.
    est = _controller(robot, integrate_measurement=False)
    _hold(est, [1e-2, 1e-2, 1e-2], [-1e-3, -1e-3, -1e-3])
    np.testing.assert_array_equal(est.integral, 0.0)


def test_controller_never_exceeds_u_max(robot):
    rng = np.random.default_rng(1)
    ctl = TrackingController(
        robot.a, robot.b, K_TEST, U_MAX, 1e-3, gravity=np.array([0.0, 0.0, 9.81])
    )
    commands = []
    for _ in range(2000):
        scale = 10.0 ** rng.uniform(-8, 2)
        args = [scale * rng.standard_normal(3) for _ in range(6)]
        u = ctl.update(*args)
        assert u.shape == (3,)
        commands.append(u)
        unsaturated = ~ctl.saturated
        assert np.all(np.abs(u[unsaturated]) <= U_MAX)
        np.testing.assert_array_equal(np.abs(u[ctl.saturated]), U_MAX)
    commands = np.array(commands)
    assert np.abs(commands).max() <= U_MAX
    assert np.isclose(np.abs(commands).max(), U_MAX)  # the bound was actually reached


# ---------------------------------------------------------------------------------------------
# Disturbance and noise signals


@pytest.mark.parametrize("hold", [0.0, 0.003])
@pytest.mark.parametrize("block", [7, 64, 4096])
def test_signals_same_in_one_window_or_many(scenario, hold, block):
    sc = dataclasses.replace(scenario, uncertainty_hold=hold)
    n = 2000
    w_all, noise_all = ScenarioSignals(sc).window(0, n)
    assert w_all.shape == noise_all.shape == (n, 3)
    signals = ScenarioSignals(sc, block=block)
    sizes = np.random.default_rng(3).integers(1, 60, size=n)
    edges = np.concatenate([[0], np.cumsum(sizes)])
    edges = edges[edges < n].tolist() + [n]
    parts = [signals.window(i, j) for i, j in zip(edges[:-1], edges[1:], strict=True)]
    np.testing.assert_array_equal(np.concatenate([p[0] for p in parts]), w_all)
    np.testing.assert_array_equal(np.concatenate([p[1] for p in parts]), noise_all)
    # Reading the last window again gives the same samples.
    again = signals.window(edges[-2], n)
    np.testing.assert_array_equal(again[0], w_all[edges[-2] :])
    np.testing.assert_array_equal(again[1], noise_all[edges[-2] :])


def test_signals_refuse_samples_already_dropped(scenario):
    signals = ScenarioSignals(scenario, block=8)
    signals.window(0, 10)
    signals.window(100, 110)  # far enough ahead that the first samples are dropped
    with pytest.raises(ValueError, match="forward"):
        signals.window(0, 10)


@pytest.mark.parametrize("hold", [0.0, 0.003])
def test_signals_follow_the_scenario(scenario, hold):
    sc = dataclasses.replace(scenario, uncertainty_hold=hold)
    n = 3000
    w, noise = ScenarioSignals(sc).window(0, n)
    t = np.arange(n)[:, None] * sc.dt
    D = w - sc.gravity - sc.amplitude * np.sin(sc.omega * t + sc.phase)
    assert np.all(np.abs(D) <= sc.uncertainty_bound + 1e-12)
    assert np.abs(D).max() > 0.9 * sc.uncertainty_bound.max()
    np.testing.assert_allclose(noise.std(axis=0), sc.noise_std, rtol=0.1)
    hold_steps = max(1, round(hold * sc.sample_rate))
    changes = np.flatnonzero(np.any(np.abs(np.diff(D, axis=0)) > 1e-9, axis=1)) + 1
    assert np.all(changes % hold_steps == 0)
    other_seed = ScenarioSignals(sc, seed=sc.seed + 1).window(0, n)
    assert not np.array_equal(other_seed[1], noise)


def _issue(u: np.ndarray, u_limit: float, scale: bool) -> np.ndarray:
    """The in-process actuation stage on one command (the plain Python kernel)."""
    from microrobot_control.kernels import SUMMARY_SIZE, TIMELINE_CAPACITY, issue_command

    applied = np.empty(3)
    timelines = (
        np.zeros((3, TIMELINE_CAPACITY), dtype=np.int64),
        np.zeros((3, TIMELINE_CAPACITY), dtype=np.int64),
        np.zeros((3, TIMELINE_CAPACITY, 3)),
        np.zeros((3, 2), dtype=np.int64),
    )
    sat = np.zeros(3, dtype=np.bool_)
    status = issue_command(
        u, sat, u_limit, scale, applied, np.zeros(SUMMARY_SIZE), *timelines, 0, 0, 10
    )
    assert status in (0, 1)
    return applied


@pytest.mark.parametrize("policy", ["clip", "scale"])
def test_in_process_actuation_is_the_coil_drivers_saturation(policy: str) -> None:
    """simulate()'s actuation stage and the coil driver's saturate() are the same rule, bit
    for bit, for commands inside and beyond the limit."""
    from microrobot_control.actuation.saturation import saturate

    rng = np.random.default_rng(3)
    for u in rng.normal(0.0, 0.08, size=(200, 3)):
        np.testing.assert_array_equal(_issue(u, 0.05, policy == "scale"), saturate(u, 0.05, policy))


def test_scale_keeps_the_command_direction_where_the_robot_is_weaker(
    robot, scenario, default_gains
):
    """With coils weaker than the gains assume, ``scale`` changes the run and keeps each applied
    gradient within the limit; ``clip`` is the default, and an unknown policy is refused."""
    weak = dataclasses.replace(robot, max_force=0.5 * robot.max_force)
    runs = {
        policy: simulate(weak, scenario, default_gains, duration=1.5, saturation=policy)
        for policy in ("clip", "scale")
    }
    limit = weak.u_max
    for result in runs.values():
        assert np.max(np.abs(result.log.gradient)) <= limit * (1 + 1e-12)
        assert result.log.saturated.any()
    assert not np.array_equal(runs["clip"].log.gradient, runs["scale"].log.gradient)
    default = simulate(weak, scenario, default_gains, duration=1.5)
    np.testing.assert_array_equal(default.log.gradient, runs["clip"].log.gradient)
    with pytest.raises(ValueError, match="saturation must be one of clip, scale"):
        simulate(weak, scenario, default_gains, duration=1.5, saturation="wrap")
