"""Haptic guidance: wall spring toward the centerline, lag cue, force and rate limits."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from microrobot_control.teleop.haptics import HapticGuidance, HapticSettings

ROBOT_RADIUS = 0.25e-3
FAST = HapticSettings(rate_limit=1e9)  # static checks: no rate limit in the way


@pytest.fixture
def guidance(phantom, mapping):
    return HapticGuidance(phantom, mapping, ROBOT_RADIUS, FAST)


def _segment_midpoints(phantom):
    g = phantom.geometry()
    return (g["a"] + g["b"]) / 2, g


def test_query_matches_the_phantom(phantom, guidance):
    lower, upper = phantom.bounds()
    rng = np.random.default_rng(0)
    points = rng.uniform(lower - 1e-3, upper + 1e-3, (500, 3))
    sd = phantom.signed_distance(points)
    near = phantom.nearest(points)
    for i, p in enumerate(points):
        q = guidance.query(p)
        assert q.signed_distance == pytest.approx(sd[i], abs=1e-15)
        np.testing.assert_allclose(q.nearest, near.point[i], atol=1e-15)
        assert guidance.clearance(p) == pytest.approx(-sd[i] - ROBOT_RADIUS, abs=1e-15)


def test_zero_on_the_centerline_even_in_narrow_branches(phantom, guidance):
    mids, g = _segment_midpoints(phantom)
    assert np.min((g["ra"] + g["rb"]) / 2 - ROBOT_RADIUS) < FAST.guidance_margin  # narrow ones
    for p in mids:
        f = guidance.force(p, (0.05, -0.02, 0.01))
        # (a midpoint in floating point is within 1e-19 m of the axis: the capped intrusion)
        np.testing.assert_allclose(f, 0.0, atol=1e-12)
    for name in phantom.branches:  # the polyline's vertices too (bends, bifurcations)
        for p in phantom.branch(name).points:
            assert np.linalg.norm(guidance.force(p)) < 1e-9


def test_zero_in_the_safe_core(phantom, guidance):
    trunk = phantom.branch("trunk").points
    c = (trunk[0] + trunk[1]) / 2
    for d in np.linspace(0.0, 0.5e-3, 26):  # clearance 0.64 - d mm > 0.1 mm margin
        p = c + (0.0, d, 0.0)
        assert guidance.clearance(p) > FAST.guidance_margin
        np.testing.assert_array_equal(guidance.force(p, (0.1, 0.1, 0.1)), 0.0)


def test_spring_points_to_the_centerline_and_grows_with_intrusion(phantom, mapping, guidance):
    trunk = phantom.branch("trunk").points
    c = (trunk[0] + trunk[1]) / 2
    r = mapping.rotation
    magnitudes = []
    for d in np.linspace(0.55e-3, 1.0e-3, 46):
        p = c + (0.0, d, 0.0)
        f = guidance.force(p)
        parts = guidance.parts
        clearance = -float(phantom.signed_distance(p)) - ROBOT_RADIUS
        intrusion = FAST.guidance_margin - clearance
        assert intrusion > 0.0
        assert parts.intrusion == pytest.approx(intrusion, abs=1e-15)
        toward = phantom.nearest(p).point - p
        felt = r @ f  # back in the vessel frame
        cosine = felt @ toward / np.linalg.norm(felt) / np.linalg.norm(toward)
        assert cosine > 1 - 1e-12
        expected = FAST.wall_stiffness * intrusion / mapping.scale
        assert np.linalg.norm(f) == pytest.approx(min(expected, FAST.max_force), rel=1e-12)
        magnitudes.append(np.linalg.norm(f))
    magnitudes = np.array(magnitudes)
    assert magnitudes[0] > 0.0
    grows = np.diff(magnitudes)
    saturated = magnitudes[1:] >= FAST.max_force * (1 - 1e-12)
    assert np.all(grows[~saturated] > 0.0) and saturated.any() and not saturated.all()


def test_damper_is_passive_and_acts_along_the_spring(phantom, guidance):
    trunk = phantom.branch("trunk").points
    p = (trunk[0] + trunk[1]) / 2 + (0.0, 0.7e-3, 0.0)
    rng = np.random.default_rng(1)
    for v in rng.normal(scale=0.05, size=(50, 3)):
        guidance.force(p, v)
        parts = guidance.parts
        n = parts.wall / np.linalg.norm(parts.wall)
        assert parts.damping @ v <= 0.0
        np.testing.assert_allclose(np.cross(parts.damping, n), 0.0, atol=1e-15)
        assert np.linalg.norm(parts.damping) == pytest.approx(
            FAST.wall_damping * min(1.0, parts.intrusion / FAST.guidance_margin) * abs(v @ n)
        )


def test_never_exceeds_max_force(phantom, guidance):
    lower, upper = phantom.bounds()
    rng = np.random.default_rng(2)
    for _ in range(400):
        p = rng.uniform(lower - 3e-3, upper + 3e-3)
        f = guidance.force(p, rng.normal(scale=1.0, size=3), p - rng.normal(scale=5e-3, size=3))
        assert np.linalg.norm(f) <= FAST.max_force * (1 + 1e-12)
    outside = upper + 2e-3
    assert np.linalg.norm(guidance.force(outside)) == pytest.approx(FAST.max_force)


def test_rate_limit(phantom, mapping):
    settings = HapticSettings(rate_limit=100.0, max_force=2.0)
    guidance = HapticGuidance(phantom, mapping, ROBOT_RADIUS, settings)
    lower, upper = phantom.bounds()
    outside = upper + 2e-3  # saturated spring: 2 N wanted at once
    forces = np.array([guidance.force(outside) for _ in range(30)])
    steps = np.linalg.norm(np.diff(np.vstack([np.zeros(3), forces]), axis=0), axis=1)
    assert np.all(steps <= 100.0 * 1e-3 * (1 + 1e-12))
    np.testing.assert_allclose(steps[:19], 0.1, rtol=1e-12)  # 0.1 N per 1 ms step
    assert np.linalg.norm(forces[19]) == pytest.approx(2.0)
    np.testing.assert_allclose(forces[25], forces[19], atol=1e-15)
    # back to the centerline: ramps down, not off
    c = (phantom.branch("trunk").points[0] + phantom.branch("trunk").points[1]) / 2
    down = guidance.force(c, dt=2e-3)
    assert np.linalg.norm(down) == pytest.approx(2.0 - 0.2)
    np.testing.assert_allclose(guidance.last_force, down)
    guidance.reset()
    np.testing.assert_array_equal(guidance.last_force, 0.0)


def test_lag_cue_sign_and_dead_zone(phantom, mapping, guidance):
    trunk = phantom.branch("trunk").points
    p_d = (trunk[0] + trunk[1]) / 2  # on the centerline: no wall force
    direction = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    for lag in (0.0, 10e-6, 49.9e-6):  # normal tracking error: nothing
        np.testing.assert_array_equal(guidance.force(p_d, None, p_d - lag * direction), 0.0)
    for lag in (60e-6, 0.3e-3, 1e-3):
        e = lag * direction  # the robot is behind: p_d - p_robot = e
        f = guidance.force(p_d, None, p_d - e)
        expected = -FAST.lag_gain * (lag - FAST.lag_deadzone) * mapping.falcon_force(direction)
        np.testing.assert_allclose(f, expected, rtol=1e-12, atol=1e-15)
        assert (mapping.rotation @ f) @ e < 0.0  # pulls the hand back toward the robot
    # continuous at the dead-zone's edge
    just = guidance.force(p_d, None, p_d - (FAST.lag_deadzone + 1e-9) * direction)
    assert np.linalg.norm(just) < FAST.lag_gain * 1.1e-9


def test_non_finite_inputs_give_zero_and_restart_the_ramp(phantom, mapping):
    settings = HapticSettings(rate_limit=100.0)
    guidance = HapticGuidance(phantom, mapping, ROBOT_RADIUS, settings)
    outside = phantom.bounds()[1] + 2e-3
    ok = (0.0, 0.0, 0.0)
    for _ in range(10):
        guidance.force(outside)
    assert np.linalg.norm(guidance.last_force) > 0.5
    nan = (np.nan, 0.0, 0.0)
    inf = (0.0, np.inf, 0.0)
    cases = [
        {"p_d": nan},
        {"p_d": outside, "grip_velocity": inf},
        {"p_d": outside, "p_robot": nan},
        {"p_d": outside, "p_guide": inf},
        {"p_d": outside, "dt": float("nan")},
        {"p_d": (1.0, 2.0)},
    ]
    for kwargs in cases:
        np.testing.assert_array_equal(guidance.force(**kwargs), 0.0)
        np.testing.assert_array_equal(guidance.last_force, 0.0)
        guidance.force(outside, ok)
        assert np.linalg.norm(guidance.last_force) == pytest.approx(0.1)  # ramps from zero


@pytest.mark.parametrize("name", [f.name for f in fields(HapticSettings)])
def test_settings_validation_names_the_field(name):
    with pytest.raises(ValueError, match=name):
        HapticSettings(**{name: -1.0})
    with pytest.raises(ValueError, match=name):
        HapticSettings(**{name: float("nan")})
    with pytest.raises(ValueError, match=name):
        HapticSettings(**{name: True})


def test_settings_limits():
    with pytest.raises(ValueError, match="max_force"):
        HapticSettings(max_force=10.0)
    with pytest.raises(ValueError, match="guidance_margin"):
        HapticSettings(guidance_margin=0.0)
    assert HapticSettings(wall_damping=0.0, lag_gain=0.0).lag_gain == 0.0
    with pytest.raises(ValueError, match="robot_radius"):
        HapticGuidance(None, None, 0.0)
