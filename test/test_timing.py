"""The timing model, the observer on stamps, and the closed loop under real timing."""

from __future__ import annotations

import numpy as np
import pytest

from microrobot_control.control.observer import (
    InputTimeline,
    LuenbergerObserver,
    TimedObserver,
    observer_poles,
)
from microrobot_control.experiments.simulation import simulate
from microrobot_control.kernels import gap_gain
from microrobot_control.model import plant_model, zoh
from microrobot_control.world.timing import Stall, TimingError, TimingModel

MS = 1_000_000  # ns


# ---------------------------------------------------------------------------------------------
# The timing model


def test_frames_follow_the_camera_rate():
    s = TimingModel(camera_rate_hz=250.0).frames(1000, 1000.0)
    assert s.period_steps == 4
    np.testing.assert_array_equal(s.exposure_step, np.arange(0, 1000, 4))
    assert s.delivered.all()
    np.testing.assert_allclose(s.act_s, s.exposure_step * 1e-3)


def test_camera_rate_must_divide_the_physics_rate():
    with pytest.raises(TimingError, match="must divide"):
        TimingModel(camera_rate_hz=300.0).frames(100, 1000.0)


@pytest.mark.parametrize("burst", [1, 3])
def test_drop_rate_is_the_long_run_share_lost_in_runs(burst):
    s = TimingModel(drop_rate=0.5, drop_burst=burst, seed=1).frames(200_000, 1000.0)
    assert abs(s.lost_fraction - 0.5) < 0.01
    lost = ~s.delivered
    # every run of lost frames is a whole number of bursts long
    edges = np.flatnonzero(np.diff(np.concatenate([[0], lost.astype(int), [0]])))
    runs = edges[1::2] - edges[::2]
    if lost[-1]:
        runs = runs[:-1]  # the run cut by the end
    assert (runs % burst == 0).all()
    assert runs.min() == burst


def test_a_long_run_is_the_same_stream_block_after_block():
    """The lock-step plant draws block by block; a fixed-length run is that stream cut."""
    from microrobot_control.world.timing import BLOCK_FRAMES, FrameStream

    model = TimingModel(jitter_s=1e-3, drop_rate=0.3, drop_burst=5, seed=2)
    whole = model.frames(3 * BLOCK_FRAMES + 17, 1000.0)
    stream = FrameStream(model, 1000.0)
    blocks = [stream.next_block() for _ in range(4)]
    for i in range(3):
        np.testing.assert_array_equal(
            np.concatenate([b[i] for b in blocks])[: len(whole)],
            (whole.exposure_step, whole.delivered, whole.act_s)[i],
        )


def test_same_seed_same_schedule_other_seed_other():
    m = dict(jitter_s=2e-3, drop_rate=0.2, drop_burst=2)
    a = TimingModel(seed=3, **m).frames(5000, 1000.0)
    b = TimingModel(seed=3, **m).frames(5000, 1000.0)
    c = TimingModel(seed=4, **m).frames(5000, 1000.0)
    np.testing.assert_array_equal(a.delivered, b.delivered)
    np.testing.assert_array_equal(a.act_s, b.act_s)
    assert (a.delivered != c.delivered).any()


def test_latency_and_jitter_keep_actuation_in_order():
    s = TimingModel(latency_s=2e-3, jitter_s=5e-3, seed=0).frames(2000, 1000.0)
    lag = s.act_s - s.exposure_step * 1e-3
    assert lag.min() >= 2e-3 - 1e-12
    assert lag.max() <= 7e-3 + 1e-12
    assert (np.diff(s.act_s) >= 0).all()


def test_a_stall_loses_what_would_arrive_in_it():
    s = TimingModel(stalls=(Stall(0.5, 0.2),)).frames(1000, 1000.0)
    t = s.exposure_step * 1e-3
    np.testing.assert_array_equal(~s.delivered, (t >= 0.5) & (t < 0.7))
    assert s.longest_gap() == 200


@pytest.mark.parametrize("text", ["20", "a:b", "-1:0.5", "3:0", "1:inf"])
def test_bad_stall_is_one_clear_error(text):
    with pytest.raises(TimingError, match="stall"):
        Stall.parse(text)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(camera_rate_hz=0.0), "camera rate"),
        (dict(latency_s=-1e-3), "latency"),
        (dict(drop_rate=1.0), "drop rate"),
        (dict(drop_burst=0), "drop burst"),
    ],
)
def test_bad_timing_is_refused(kwargs, match):
    with pytest.raises(TimingError, match=match):
        TimingModel(**kwargs)


# ---------------------------------------------------------------------------------------------
# The observer on the measurement's stamp


def _error_map(a, L, h):
    """(I - Ld(h) C) Ad(h) of one axis for a gap of h seconds."""
    A, B, C = plant_model(a)
    Ad, _ = zoh(A, B, h)
    gain = np.zeros((3, 2))
    gap_gain(a, observer_poles(a, np.tile(L, (3, 1))), h, gain)
    return (np.eye(2) - gain[0].reshape(2, 1) @ C) @ Ad


def test_gap_gain_places_the_continuous_poles_over_the_gap(robot, default_gains):
    L = default_gains.L[0]
    A, _, C = plant_model(default_gains.a)
    s = np.linalg.eigvals(A - L.reshape(2, 1) @ C)
    for frames in (1, 2, 3, 4, 7, 20, 100):
        h = frames * 1e-3
        M = _error_map(default_gains.a, L, h)
        z = np.exp(s * h)
        # the characteristic polynomial (the poles themselves are ill-conditioned near 0)
        np.testing.assert_allclose(
            [np.trace(M), np.linalg.det(M)], [z.sum().real, z.prod().real], rtol=1e-6, atol=1e-9
        )
        assert np.abs(np.linalg.eigvals(M)).max() < 1.0


def test_single_period_gain_is_unstable_across_a_gap(default_gains):
    """The defect that was: predict across the gap, then correct with the one-period gain."""
    a, L, dt = default_gains.a, default_gains.L[0], 1e-3
    A, B, C = plant_model(a)
    _, _, Ld = __import__("microrobot_control.control.observer", fromlist=["x"]).observer_matrices(
        a, L, dt
    )
    radii = []
    for frames in (3, 4, 8):
        Ad, _ = zoh(A, B, frames * dt)
        radii.append(np.abs(np.linalg.eigvals((np.eye(2) - Ld @ C) @ Ad)).max())
    assert max(radii) > 1.0, radii
    assert all(np.abs(np.linalg.eigvals(_error_map(a, L, f * dt))).max() < 1.0 for f in (3, 4, 8))


def test_timed_observer_matches_the_periodic_one_at_the_period(default_gains, scenario):
    rng = np.random.default_rng(0)
    kw = dict(gravity=scenario.gravity, position0=scenario.observer_position0)
    periodic = LuenbergerObserver(default_gains.a, default_gains.b, default_gains.L, 1e-3, **kw)
    timed = TimedObserver(
        default_gains.a, default_gains.b, default_gains.L, 1e-3, max_gap=0.1, **kw
    )
    for k in range(200):
        y = scenario.position0 + 1e-5 * rng.standard_normal(3)
        periodic.update(y)
        timed.update(k * MS, y)
        u = 0.01 * rng.standard_normal(3)
        periodic.apply(u)
        timed.apply(k * MS, u)
        np.testing.assert_allclose(timed.state, periodic.state, rtol=1e-9, atol=1e-15)


def test_timed_observer_converges_for_any_gaps(default_gains):
    """Noise-free robot under a switching gradient, measured at random gaps of 1 to 60 ms:
    the estimate error shrinks at every correction, and is gone at the end."""
    a, b = default_gains.a, default_gains.b
    rng = np.random.default_rng(7)
    obs = TimedObserver(a, b, default_gains.L, 1e-3, max_gap=0.1, position0=[1e-3, 0.0, -1e-3])
    truth = np.zeros((3, 2))
    inputs = InputTimeline()
    t = 0
    errors = []
    for _ in range(60):
        gap = int(rng.integers(1, 61)) * MS
        # the gradient switches at a random instant inside the gap
        switch = t + int(rng.integers(0, gap))
        u = 0.02 * rng.standard_normal(3)
        inputs.record(switch, u)
        obs.apply(switch, u)
        inputs.propagate(truth, t, t + gap, a, b, np.zeros(3))
        t += gap
        obs.update(t, truth[:, 0])
        errors.append(np.abs(obs.state - truth).max())
    assert errors[-1] < 1e-9 * max(errors[0], 1e-12) or errors[-1] < 1e-15
    assert obs.restarts == 0


def test_timed_observer_restarts_after_a_long_gap(default_gains):
    obs = TimedObserver(default_gains.a, default_gains.b, default_gains.L, 1e-3, max_gap=0.05)
    obs.update(0, np.zeros(3))
    gap = obs.update(80 * MS, np.array([1e-3, 2e-3, 3e-3]))
    assert gap == pytest.approx(0.08)
    assert obs.restarts == 1
    np.testing.assert_allclose(obs.position, [1e-3, 2e-3, 3e-3])
    with pytest.raises(ValueError, match="not after"):
        obs.update(80 * MS, np.zeros(3))


def test_prediction_is_exact_through_switches(default_gains):
    a, b = default_gains.a, default_gains.b
    A, B, _ = plant_model(a)
    timeline = InputTimeline()
    timeline.record(2 * MS, np.array([0.01, 0.0, -0.02]))
    timeline.record(5 * MS, np.array([-0.03, 0.01, 0.0]))
    state = np.zeros((3, 2))
    timeline.propagate(state, 0, 9 * MS, a, b, np.zeros(3))
    expected = np.zeros((3, 2))
    for t0, t1, u in ((0, 2, np.zeros(3)), (2, 5, [0.01, 0.0, -0.02]), (5, 9, [-0.03, 0.01, 0])):
        Ad, Bd = zoh(A, B, (t1 - t0) * 1e-3)
        for i in range(3):
            expected[i] = Ad @ expected[i] + Bd[:, 0] * b * u[i]
    np.testing.assert_allclose(state, expected, rtol=1e-10, atol=1e-18)


# ---------------------------------------------------------------------------------------------
# The closed loop under the timing model


def test_nominal_timing_is_the_default(robot, scenario, default_gains):
    a = simulate(robot, scenario, default_gains, duration=2.0, logs=False).metrics
    b = simulate(
        robot,
        scenario,
        default_gains,
        duration=2.0,
        logs=False,
        timing=TimingModel(seed=scenario.seed),
    ).metrics
    assert a == b


def test_replay_is_bit_for_bit(robot, scenario, default_gains):
    timing = TimingModel(latency_s=2e-3, jitter_s=2e-3, drop_rate=0.3, drop_burst=2, seed=5)
    a = simulate(robot, scenario, default_gains, duration=3.0, timing=timing).log
    b = simulate(robot, scenario, default_gains, duration=3.0, timing=timing).log
    np.testing.assert_array_equal(a.position, b.position)
    np.testing.assert_array_equal(a.gradient, b.gradient)


def test_every_fourth_frame_tracks(robot, scenario, default_gains):
    """The failure that was: a camera delivering every 4th frame (here for a whole run)."""
    m = simulate(
        robot,
        scenario,
        default_gains,
        duration=4.0,
        logs=False,
        timing=TimingModel(camera_rate_hz=250.0),
    ).metrics
    assert not m.runaway
    assert m.rms_error_m < 50e-6, m


def test_coils_go_to_zero_after_the_coast_time(robot, scenario, default_gains):
    """A stall longer than the coast time: commands on the prediction for coast_time after
    the last frame, then zero gradient until frames come back."""
    timing = TimingModel(stalls=(Stall(2.0, 0.3),))
    log = simulate(robot, scenario, default_gains, duration=3.0, timing=timing, coast_time=0.1).log
    t = log.t
    coasting = (t >= 2.0) & (t < 2.099)
    off = (t >= 2.101) & (t < 2.3)
    assert np.abs(log.gradient[coasting]).max() > 0.0
    np.testing.assert_array_equal(log.gradient[off], 0.0)
    assert np.abs(log.gradient[t >= 2.31]).max() > 0.0  # back once frames are


def test_latency_is_compensated(robot, scenario, default_gains):
    m = simulate(
        robot,
        scenario,
        default_gains,
        duration=4.0,
        logs=False,
        timing=TimingModel(latency_s=5e-3),
    ).metrics
    assert m.rms_error_m < 50e-6, m


def test_coast_time_shorter_than_the_latency_is_refused(robot, scenario, default_gains):
    with pytest.raises(TimingError, match="coast time"):
        simulate(
            robot,
            scenario,
            default_gains,
            duration=2.0,
            timing=TimingModel(latency_s=0.05),
            coast_time=0.04,
        )


# ---------------------------------------------------------------------------------------------
# The certificate of `microrobot verify` for every gap


def test_verify_certifies_every_gap(default_gains):
    from microrobot_control.control.certificates import gap_check, verify_gains

    checks = [c for c in verify_gains(default_gains) if c.group == "gaps"]
    assert len(checks) == 3 and all(c.ok for c in checks), checks
    ax = default_gains.axes[0]
    assert gap_check("x", ax, default_gains.a, 1e-3, 0.1).ok


def test_gap_certificate_fails_for_the_single_period_gain(default_gains):
    """The same search finds no common Lyapunov function for the maps of the old update."""
    from microrobot_control.control.certificates import gap_certificate, gap_maps
    from microrobot_control.control.observer import observer_matrices

    a, L, dt = default_gains.a, default_gains.L[0], 1e-3
    A, B, C = plant_model(a)
    _, _, Ld = observer_matrices(a, L, dt)
    gaps, _ = gap_maps(default_gains.axes[0], a, dt, 0.01)
    old = [(np.eye(2) - Ld @ C) @ zoh(A, B, float(h))[0] for h in gaps]
    _, worst = gap_certificate(old)
    assert worst >= 1.0
