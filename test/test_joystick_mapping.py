"""Falcon -> vessel position mapping: frames, clutch (indexing), dead-band, fit to the phantom."""

from __future__ import annotations

import numpy as np
import pytest

from microrobot_control.teleop.falcon.kinematics import WORKSPACE
from microrobot_control.teleop.joystick import (
    CENTER_BUTTON,
    DEFAULT_ROTATION,
    FALCON_CENTER,
    WorkspaceMapping,
    check_rotation,
)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _box_corners(lower, upper) -> np.ndarray:
    lo, hi = np.asarray(lower), np.asarray(upper)
    return np.array([[(lo, hi)[b >> k & 1][k] for k in range(3)] for b in range(8)])


def test_round_trip_with_any_rotation_and_offset():
    rng = np.random.default_rng(1)
    for _ in range(5):
        mapping = WorkspaceMapping(
            scale=rng.uniform(0.05, 0.5),
            rotation=_random_rotation(rng),
            falcon_center=rng.uniform(-0.01, 0.01, 3) + FALCON_CENTER,
            vessel_center=rng.uniform(-5e-3, 5e-3, 3),
        )
        grip = rng.uniform(WORKSPACE.lower, WORKSPACE.upper, (200, 3))
        np.testing.assert_allclose(mapping.inverse(mapping.forward(grip)), grip, atol=1e-15)
        vessel = rng.uniform(-5e-3, 5e-3, (200, 3))
        np.testing.assert_allclose(mapping.forward(mapping.inverse(vessel)), vessel, atol=1e-16)
        mapping.index(grip[0], vessel[0])
        assert np.linalg.norm(mapping.offset) > 0.0
        np.testing.assert_allclose(mapping.inverse(mapping.forward(grip)), grip, atol=1e-15)
        np.testing.assert_allclose(mapping.forward(grip[0]), vessel[0], atol=1e-16)


def test_default_rotation_keeps_up_up_and_pushing_forward():
    r = check_rotation(DEFAULT_ROTATION)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=0.0)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-15)
    mapping = WorkspaceMapping(vessel_center=(1e-3, 2e-3, 3e-3))
    assert mapping.scale == 0.2
    np.testing.assert_allclose(mapping.falcon_center, (0.0, 0.0, 0.125))
    c = np.array(FALCON_CENTER)
    v0 = np.array((1e-3, 2e-3, 3e-3))
    np.testing.assert_allclose(mapping.forward(c), v0, atol=1e-18)
    # grip right -> vessel +x; grip up -> vessel +z; grip away from the user -> vessel +y
    np.testing.assert_allclose(mapping.forward(c + (0.01, 0, 0)), v0 + (2e-3, 0, 0), atol=1e-17)
    np.testing.assert_allclose(mapping.forward(c + (0, 0.01, 0)), v0 + (0, 0, 2e-3), atol=1e-17)
    np.testing.assert_allclose(mapping.forward(c + (0, 0, -0.01)), v0 + (0, 2e-3, 0), atol=1e-17)


@pytest.mark.parametrize(
    ("rotation", "message"),
    [
        (np.diag([1.0, 1.0, 1.01]), "not orthonormal"),
        (np.diag([1.0, 1.0, -1.0]), "not a proper rotation"),
        (np.eye(2), "3 x 3"),
        (np.full((3, 3), np.nan), "finite"),
        ([[1, 0, 0], [0, 1, 0], [0, 1, 0]], "not orthonormal"),
    ],
)
def test_invalid_rotation_rejected(rotation, message):
    with pytest.raises(ValueError, match=message) as info:
        WorkspaceMapping(rotation=rotation)
    assert "rotation" in str(info.value)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"scale": 0.0}, "scale"),
        ({"scale": float("nan")}, "scale"),
        ({"deadband": -1e-3}, "deadband"),
        ({"clutch_button": 0x10}, "clutch_button"),
        ({"clutch_button": True}, "clutch_button"),
        ({"falcon_center": (0.0, 0.0)}, "falcon_center"),
        ({"vessel_center": (0.0, np.inf, 0.0)}, "vessel_center"),
    ],
)
def test_invalid_parameters_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        WorkspaceMapping(**kwargs)


def test_velocity_and_force_maps():
    rng = np.random.default_rng(2)
    r = _random_rotation(rng)
    mapping = WorkspaceMapping(scale=0.25, rotation=r)
    v = rng.normal(size=(10, 3))
    np.testing.assert_allclose(mapping.vessel_velocity(v), 0.25 * v @ r.T, atol=1e-15)
    np.testing.assert_allclose(mapping.falcon_velocity(mapping.vessel_velocity(v)), v, atol=1e-14)
    # differences map like velocities
    p = rng.uniform(WORKSPACE.lower, WORKSPACE.upper, (2, 3))
    np.testing.assert_allclose(
        mapping.forward(p[1]) - mapping.forward(p[0]), mapping.vessel_velocity(p[1] - p[0])
    )
    # a vessel-frame direction is felt as R^T f, unscaled
    f = rng.normal(size=3)
    np.testing.assert_allclose(mapping.falcon_force(f), r.T @ f, atol=1e-15)
    np.testing.assert_allclose(mapping.falcon_force(r @ f), f, atol=1e-15)
    np.testing.assert_allclose(mapping.vessel_force(mapping.falcon_force(f)), f, atol=1e-15)
    assert np.linalg.norm(mapping.falcon_force(f)) == pytest.approx(np.linalg.norm(f))


def test_clutch_holds_then_reindexes_without_a_jump():
    mapping = WorkspaceMapping(scale=0.2, vessel_center=(1e-3, 1e-3, 2.5e-3))
    c = np.array(FALCON_CENTER)
    t = np.linspace(0.0, 1.0, 101)
    approach = c + np.outer(t, (0.01, 0.005, -0.008))
    out = [mapping.update(p, 0) for p in approach]
    np.testing.assert_allclose(out[-1], mapping.forward(approach[-1]), atol=1e-18)
    held = out[-1].copy()
    # clutch: the grip goes back past the centre; the output holds exactly
    back = approach[-1] + np.outer(t, (-0.02, -0.01, 0.015))
    for p in back:
        np.testing.assert_array_equal(mapping.update(p, CENTER_BUTTON | 0x1), held)
        assert mapping.clutched
    # release: continues from the held point, then follows the grip with the same scale
    after = back[-1] + np.outer(t, (0.004, -0.002, 0.001))
    out = np.array([mapping.update(p, 0x1) for p in after])  # another button: no clutch
    assert not mapping.clutched
    np.testing.assert_allclose(out[0], held, atol=1e-18)
    np.testing.assert_allclose(
        out - held, mapping.vessel_velocity(after - back[-1]), rtol=0, atol=1e-17
    )
    steps = np.linalg.norm(np.diff(np.vstack([held, out]), axis=0), axis=1)
    grip_steps = np.linalg.norm(np.diff(np.vstack([back[-1], after]), axis=0), axis=1)
    assert np.all(steps <= 0.2 * grip_steps + 1e-17)
    # the offset moved by exactly the vessel image of the grip's travel while clutched
    np.testing.assert_allclose(
        mapping.offset, -mapping.vessel_velocity(back[-1] - approach[-1]), atol=1e-17
    )


def test_clutch_disabled_and_other_buttons_ignored():
    mapping = WorkspaceMapping(clutch_button=0)
    c = np.array(FALCON_CENTER)
    for buttons in (0x1, 0x2, 0x4, 0x8, 0xF):
        p = c + np.random.default_rng(buttons).uniform(-0.01, 0.01, 3)
        np.testing.assert_allclose(mapping.update(p, buttons), mapping.forward(p), atol=1e-18)


def test_deadband_holds_inside_the_ball_and_drags_it_without_a_jump():
    db = 1e-3
    mapping = WorkspaceMapping(scale=0.2, deadband=db)
    c = np.array(FALCON_CENTER)
    first = mapping.update(c)
    np.testing.assert_allclose(first, mapping.forward(c), atol=1e-18)
    rng = np.random.default_rng(3)
    for _ in range(200):  # anywhere inside the ball: no output change at all
        d = rng.normal(size=3)
        d *= rng.uniform(0, 0.999 * db) / np.linalg.norm(d)
        np.testing.assert_array_equal(mapping.update(c + d), first)
    # cross the edge in small steps: continuous, moves by scale * (|d| - deadband)
    xs = np.linspace(0.0, 3e-3, 3001)
    out = np.array([mapping.update(c + (x, 0.0, 0.0)) for x in xs])
    np.testing.assert_array_equal(out[xs <= db], np.broadcast_to(first, (int(np.sum(xs <= db)), 3)))
    beyond = xs > db
    np.testing.assert_allclose(out[beyond, 0] - first[0], 0.2 * (xs[beyond] - db), atol=1e-17)
    assert np.max(np.abs(np.diff(out[:, 0]))) <= 0.2 * (xs[1] - xs[0]) + 1e-17
    # backlash: reversing by less than 2 deadband changes nothing
    top = out[-1].copy()
    for x in np.linspace(3e-3, 3e-3 - 1.99 * db, 50):
        np.testing.assert_array_equal(mapping.update(c + (x, 0.0, 0.0)), top)
    # and by more, it moves again, continuously
    moved = mapping.update(c + (3e-3 - 2.5 * db, 0.0, 0.0))
    np.testing.assert_allclose(moved[0] - top[0], -0.2 * 0.5 * db, atol=1e-17)


def test_deadband_zero_is_transparent():
    mapping = WorkspaceMapping(deadband=0.0)
    rng = np.random.default_rng(4)
    for p in rng.uniform(WORKSPACE.lower, WORKSPACE.upper, (50, 3)):
        np.testing.assert_allclose(mapping.update(p), mapping.forward(p), atol=1e-18)


def test_index_starts_the_session_where_the_robot_is():
    mapping = WorkspaceMapping(deadband=0.5e-3)
    grip = np.array((0.012, -0.004, 0.140))
    robot = np.array((1e-3, 1e-3, 2.5e-3))
    mapping.index(grip, robot)
    np.testing.assert_allclose(mapping.update(grip), robot, atol=1e-18)
    mapping.reset()
    np.testing.assert_array_equal(mapping.offset, np.zeros(3))


def test_update_rejects_non_finite_grip():
    mapping = WorkspaceMapping()
    with pytest.raises(ValueError, match="p_falcon"):
        mapping.update((0.0, float("nan"), 0.12))
    with pytest.raises(ValueError, match="p_falcon"):
        mapping.update((0.0, 0.12))


@pytest.mark.parametrize("margin", [0.0, 0.5e-3])
def test_fit_to_phantom_cover_maps_the_box_onto_the_bounds(phantom, margin):
    mapping = WorkspaceMapping.fit_to_phantom(phantom, margin=margin)
    lower, upper = phantom.bounds()
    lower, upper = lower - margin, upper + margin
    mapped = mapping.forward(_box_corners(WORKSPACE.lower, WORKSPACE.upper))
    lo, hi = mapped.min(axis=0), mapped.max(axis=0)
    np.testing.assert_allclose((lo + hi) / 2, (lower + upper) / 2, atol=1e-15)
    assert np.all(lo <= lower + 1e-15) and np.all(hi >= upper - 1e-15)  # covers
    limiting = int(np.argmax(upper - lower))  # x: 10.25 mm of the phantom's 10.25 x 8.75 x 6
    np.testing.assert_allclose([lo[limiting], hi[limiting]], [lower[limiting], upper[limiting]])
    assert mapping.scale == pytest.approx((upper - lower).max() / 0.06)
    np.testing.assert_allclose(mapping.falcon_center, WORKSPACE.center)


def test_fit_to_phantom_inside_and_the_bundled_numbers(phantom):
    mapping = WorkspaceMapping.fit_to_phantom(phantom, cover=False)
    lower, upper = phantom.bounds()
    mapped = mapping.forward(_box_corners(WORKSPACE.lower, WORKSPACE.upper))
    lo, hi = mapped.min(axis=0), mapped.max(axis=0)
    assert np.all(lo >= lower - 1e-15) and np.all(hi <= upper + 1e-15)  # inside
    np.testing.assert_allclose([lo[2], hi[2]], [lower[2], upper[2]])  # z (6 mm) limits
    assert mapping.scale == pytest.approx(6.0e-3 / 0.06)
    cover = WorkspaceMapping.fit_to_phantom(phantom)
    assert cover.scale == pytest.approx(10.25e-3 / 0.06)
    np.testing.assert_allclose(cover.vessel_center, (5.225e-3, 1.375e-3, 3.9e-3), atol=1e-12)
    with pytest.raises(ValueError, match="margin"):
        WorkspaceMapping.fit_to_phantom(phantom, margin=-4e-3)
