"""Falcon kinematics: closure of the legs, FK(IK(p)) = p, the Jacobian, force to counts."""

from __future__ import annotations

from math import pi

import numpy as np
import pytest

from microrobot_control.teleop.falcon import kinematics as kin
from microrobot_control.teleop.falcon.errors import FalconError, KinematicsError

RNG_SEED = 11


def _random_points(n: int, seed: int = RNG_SEED) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(kin.WORKSPACE.lower, kin.WORKSPACE.upper, size=(n, 3))


def _leg_closure(angles: np.ndarray) -> np.ndarray:
    """Grip position of each leg, shape (..., 3 legs, 3), from its three joint angles."""
    g = kin.GEOMETRY
    t1, t2, t3 = angles[..., 0], angles[..., 1], angles[..., 2]
    rr = g.d + g.e + g.b * np.sin(t3)
    u = g.a * np.cos(t1) - g.c + rr * np.cos(t2)
    v = g.b * np.cos(t3) - g.f
    w = g.a * np.sin(t1) + rr * np.sin(t2)
    phi = np.array(g.phi)
    # undo the leg frame: (u + r, v + s) is the position rotated by -phi
    x = np.cos(phi) * (u + g.r) - np.sin(phi) * (v + g.s)
    y = np.sin(phi) * (u + g.r) + np.cos(phi) * (v + g.s)
    return np.stack([x, y, w], axis=-1)


# -- constants and encoders --------------------------------------------------------------------


def test_encoder_scale_and_offset() -> None:
    np.testing.assert_allclose(
        kin.DEG_PER_COUNT, (0.01425 * pi / 1280) / (pi * 0.110 / 360), rtol=1e-15
    )
    np.testing.assert_allclose(kin.DEG_PER_COUNT, 0.03644, atol=1e-5)
    np.testing.assert_allclose(np.degrees(kin.encoder_to_angle(0)), 35.0, rtol=1e-15)
    np.testing.assert_allclose(np.degrees(kin.encoder_to_angle(1000)), 35 + 36.434659, rtol=1e-7)
    counts = np.arange(-32768, 32768, 97)
    np.testing.assert_allclose(
        kin.angle_to_encoder(kin.encoder_to_angle(counts)), counts, atol=1e-9
    )


def test_workspace_box() -> None:
    assert kin.WORKSPACE.contains(kin.ORIGIN)
    np.testing.assert_allclose(kin.WORKSPACE.lower, (-0.03, -0.03, 0.095))
    np.testing.assert_allclose(kin.WORKSPACE.upper, (0.03, 0.03, 0.155))
    assert not kin.WORKSPACE.contains((0.0, 0.0, 0.16))
    np.testing.assert_allclose(kin.WORKSPACE.clip((1.0, -1.0, 0.0)), (0.03, -0.03, 0.095))
    grid = kin.WORKSPACE.grid(3)
    assert grid.shape == (27, 3)
    assert kin.WORKSPACE.contains(grid).all()


# -- inverse kinematics ------------------------------------------------------------------------


def test_ik_at_origin_is_symmetric_and_sane() -> None:
    theta = kin.inverse_kinematics(kin.ORIGIN)
    # the three legs are 120 degrees apart around the z axis: same angle at x = y = 0
    np.testing.assert_allclose(theta, theta[0], atol=1e-12)
    assert 0.5 < theta[0] < 1.0  # about 47 degrees: thighs half way between flat and vertical
    joints = kin.joint_angles(kin.ORIGIN)
    assert np.all((joints[:, 1] > pi / 2) & (joints[:, 1] < pi))  # knee bent outwards
    np.testing.assert_allclose(joints[:, 2], joints[0, 2], atol=1e-12)
    # IK is monotonic in z along the axis: pulling the grip out raises every thigh
    z = np.linspace(0.095, 0.155, 13)
    theta_z = kin.inverse_kinematics(np.column_stack([0 * z, 0 * z, z]))
    assert np.all(np.diff(theta_z, axis=0) > 0)


def test_ik_closes_every_leg_over_the_workspace() -> None:
    grid = kin.WORKSPACE.grid(9)
    closed = _leg_closure(kin.joint_angles(grid))
    np.testing.assert_allclose(closed, np.repeat(grid[:, None, :], 3, axis=1), atol=1e-12)


def test_encoder_counts_of_the_workspace_fit_in_int16() -> None:
    counts = kin.angle_to_encoder(kin.inverse_kinematics(kin.WORKSPACE.grid(13)))
    assert np.all(np.abs(counts) < 4000)  # far inside int16: no wrap-around anywhere
    assert counts.min() < 0 < counts.max()  # and the zero-count angle lies inside


def test_unreachable_position_raises() -> None:
    with pytest.raises(KinematicsError, match="out of reach") as info:
        kin.inverse_kinematics([[0.0, 0.0, 0.15], [0.0, 0.0, 0.5]])
    assert isinstance(info.value, FalconError)
    assert "\n" not in str(info.value)
    assert kin.ik_and_jacobian(0.0, 0.0, 0.5) is None
    with pytest.raises(KinematicsError, match="shape"):
        kin.inverse_kinematics([0.0, 0.15])


def test_scalar_and_numpy_paths_agree() -> None:
    points = _random_points(200)
    theta = kin.inverse_kinematics(points)
    jac = kin.jacobian(points)
    for p, t, j in zip(points, theta, jac, strict=True):
        angles, jac_s = kin.ik_and_jacobian(*p)
        np.testing.assert_allclose(angles, t, atol=1e-14)
        np.testing.assert_allclose(jac_s, j, rtol=1e-12, atol=1e-12)


# -- forward kinematics ------------------------------------------------------------------------


def test_fk_inverts_ik_over_the_whole_workspace_from_the_origin() -> None:
    grid = kin.WORKSPACE.grid(11)
    theta = kin.inverse_kinematics(grid)
    found = np.array([kin.forward_kinematics(t) for t in theta])
    np.testing.assert_allclose(found, grid, atol=1e-6)
    # in fact much tighter than asked: Newton converged to the tolerance
    np.testing.assert_allclose(found, grid, atol=1e-10)


def test_fk_warm_start_takes_at_most_two_steps_per_count() -> None:
    rng = np.random.default_rng(3)
    points = _random_points(100, seed=5)
    steps = []
    for p in points:
        counts = np.rint(kin.angle_to_encoder(kin.inverse_kinematics(p)))
        first = kin.solve_forward(kin.encoder_to_angle(counts), guess=p)
        moved = counts + rng.integers(-3, 4, size=3)  # a 1 ms move: a few counts
        second = kin.solve_forward(kin.encoder_to_angle(moved), warm=first)
        steps.append(second.iterations)
        np.testing.assert_allclose(kin.inverse_kinematics(second.position), second.angles)
        np.testing.assert_allclose(second.angles, kin.encoder_to_angle(moved), atol=1e-10)
        np.testing.assert_allclose(second.jacobian, kin.jacobian(second.position), rtol=1e-12)
    assert max(steps) <= 2
    # no motion: the warm start is already the answer
    again = kin.solve_forward(second.angles, warm=second)
    assert again.iterations == 0
    assert again.position == second.position


def test_fk_failures_raise() -> None:
    corner = kin.inverse_kinematics((0.03, 0.03, 0.095))
    with pytest.raises(KinematicsError, match="did not converge"):
        kin.forward_kinematics(corner, max_iter=1)
    with pytest.raises(KinematicsError, match="did not converge"):
        kin.forward_kinematics((2.5, 2.5, 2.5))  # no grip position has these angles
    with pytest.raises(KinematicsError, match="start point"):
        kin.forward_kinematics(corner, guess=(0.0, 0.0, 0.5))
    with pytest.raises(KinematicsError, match="3 angles"):
        kin.forward_kinematics((0.1, 0.2))


# -- Jacobian ----------------------------------------------------------------------------------


def test_jacobian_matches_finite_differences() -> None:
    points = _random_points(100)
    h = 1e-6
    jac = kin.jacobian(points)
    for k in range(3):
        step = np.zeros(3)
        step[k] = h
        fd = (kin.inverse_kinematics(points + step) - kin.inverse_kinematics(points - step)) / (
            2 * h
        )
        np.testing.assert_allclose(jac[:, :, k], fd, rtol=1e-6, atol=1e-6)


def test_jacobian_is_well_conditioned_in_the_workspace() -> None:
    assert np.linalg.cond(kin.jacobian(kin.WORKSPACE.grid(9))).max() < 10


# -- force to torque to counts -----------------------------------------------------------------


def test_torque_obeys_virtual_work() -> None:
    """tau . d(theta) = F . dp, with d(theta) from the inverse kinematics alone."""
    rng = np.random.default_rng(2)
    points = _random_points(200, seed=9)
    force = rng.normal(size=(200, 3))
    tau = kin.force_to_torque(points, force)
    dp = rng.normal(size=(200, 3)) * 1e-7
    dtheta = (kin.inverse_kinematics(points + dp) - kin.inverse_kinematics(points - dp)) / 2
    np.testing.assert_allclose(
        np.sum(tau * dtheta, axis=1), np.sum(force * dp, axis=1), rtol=1e-5, atol=1e-13
    )


def test_force_sign_convention() -> None:
    # pulling the grip out (+z) needs torque raising the thighs (+theta), i.e. negative counts
    tau = kin.force_to_torque(kin.ORIGIN, (0.0, 0.0, 1.0))
    assert np.all(tau > 0)
    np.testing.assert_allclose(tau, tau[0], rtol=1e-10)  # symmetric legs share the load
    counts = kin.force_to_counts(kin.ORIGIN, (0.0, 0.0, 1.0))
    np.testing.assert_array_equal(counts, np.rint(-10000 * tau).astype(int))
    assert np.all(counts < 0)
    np.testing.assert_array_equal(
        kin.force_to_counts(kin.ORIGIN, (0.0, 0.0, -1.0)), -counts
    )  # linear in F


@pytest.mark.parametrize("limit", [0, 1, 100, 4096, 32767])
def test_count_limit_never_exceeded_and_direction_kept(limit: int) -> None:
    rng = np.random.default_rng(limit)
    points = _random_points(500, seed=limit + 1)
    force = rng.normal(size=(500, 3)) * rng.choice([0.1, 10.0, 1e3, 1e6], size=(500, 1))
    counts = kin.force_to_counts(points, force, limit=limit)
    assert np.abs(counts).max() <= limit
    raw = -10000 * kin.force_to_torque(points, force)
    over = np.abs(raw).max(axis=1) > limit
    if limit >= 100:
        # scaled, not clipped per motor: the counts stay parallel to the unlimited torques
        scaled = raw[over] * (limit / np.abs(raw[over]).max(axis=1, keepdims=True))
        np.testing.assert_allclose(counts[over], scaled, atol=0.5 + 1e-9)
        np.testing.assert_array_equal(counts[~over], np.rint(raw[~over]))
    # the scalar hot path gives the same counts
    for p, f, c in zip(points[:50], force[:50], counts[:50], strict=True):
        jac = kin.ik_and_jacobian(*p)[1]
        got, limited = kin.counts_for_force(jac, f, limit=limit)
        np.testing.assert_array_equal(got, c)
        assert limited == (np.abs(-10000 * kin.force_to_torque(p, f)).max() > limit)


def test_count_limit_beyond_int16_rejected() -> None:
    with pytest.raises(KinematicsError, match="count limit"):
        kin.force_to_counts(kin.ORIGIN, (0.0, 0.0, 1.0), limit=40000)
    jac = kin.ik_and_jacobian(*kin.ORIGIN)[1]
    with pytest.raises(KinematicsError, match="count limit"):
        kin.counts_for_force(jac, (0.0, 0.0, 1.0), limit=-1)
    with pytest.raises(KinematicsError, match="not finite"):
        kin.counts_for_force(jac, (0.0, float("nan"), 1.0))
