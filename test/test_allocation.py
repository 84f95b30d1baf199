"""Current allocation: exact when feasible (checked with magpylib), limits always, clip/scale."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from microrobot_control.actuation.allocation import Allocation, AllocationError, Allocator
from microrobot_control.actuation.coils import CoilSystem, FieldCache, load_coils
from microrobot_control.config import CONFIG_DIR, load_robot
from microrobot_control.world.vessel import load_phantom

M = np.array([0.0, 0.0, 1.0])
B0 = 0.015


@pytest.fixture(scope="module")
def coils() -> CoilSystem:
    return load_coils(CONFIG_DIR / "ema_coils.yaml")


@pytest.fixture(scope="module")
def workspace() -> tuple[np.ndarray, np.ndarray]:
    return load_phantom(CONFIG_DIR / "vessel_phantom.yaml").bounds()


@pytest.fixture(scope="module")
def cache(coils: CoilSystem, workspace: tuple[np.ndarray, np.ndarray]) -> FieldCache:
    return FieldCache.build(coils, *workspace)


@pytest.fixture(scope="module")
def u_max() -> float:
    return load_robot(CONFIG_DIR / "robot.yaml").u_max


@pytest.fixture(scope="module", params=["clip", "scale"])
def allocator(request: pytest.FixtureRequest, coils: CoilSystem, cache: FieldCache) -> Allocator:
    return Allocator(coils, cache, policy=request.param)


def _points(rng: np.random.Generator, workspace: tuple[np.ndarray, np.ndarray], n: int):
    lower, upper = workspace
    return lower + rng.random((n, 3)) * (upper - lower)


def _forward(coils: CoilSystem, x: np.ndarray, currents: np.ndarray):
    """B and (m . grad) B straight from magpylib, no cache."""
    b, jac = coils.field_and_jacobian(x, currents)
    return b[0], jac[0] @ M


# -- feasible requests ---------------------------------------------------------------------------


def test_feasible_request_is_exact(
    allocator: Allocator,
    coils: CoilSystem,
    workspace: tuple[np.ndarray, np.ndarray],
    u_max: float,
):
    rng = np.random.default_rng(11)
    for x in _points(rng, workspace, 12):
        u = rng.uniform(-u_max, u_max, 3)
        result = allocator.allocate(x, u)
        assert isinstance(result, Allocation)
        assert not result.saturated and not result.fallback and result.scale == 1.0
        assert result.limited_coils == ()
        # Exact against the cached model ...
        np.testing.assert_allclose(result.achieved_gradient, u, rtol=0, atol=1e-12)
        np.testing.assert_allclose(result.achieved_field, B0 * M, rtol=0, atol=1e-14)
        np.testing.assert_allclose(
            allocator.matrix(x) @ result.currents,
            np.concatenate([result.achieved_field, result.achieved_gradient]),
            atol=1e-14,
        )
        # ... and against magpylib directly, to the cache's interpolation error.
        b, gradient = _forward(coils, x, result.currents)
        np.testing.assert_allclose(b, B0 * M, rtol=0, atol=2e-7)  # 1e-5 of B0
        np.testing.assert_allclose(gradient, u, rtol=0, atol=1e-4)  # 1.3e-3 of u_max


def test_u_max_with_bias_feasible_over_the_whole_workspace(
    allocator: Allocator,
    coils: CoilSystem,
    workspace: tuple[np.ndarray, np.ndarray],
    u_max: float,
):
    """All 8 sign patterns of (+-u_max, +-u_max, +-u_max) on a 5 x 5 x 5 grid (corners too)."""
    lower, upper = workspace
    axes = [np.linspace(lo, hi, 5) for lo, hi in zip(lower, upper, strict=True)]
    worst = np.zeros(len(coils))
    for x in itertools.product(*axes):
        for signs in itertools.product((-1.0, 1.0), repeat=3):
            u = u_max * np.array(signs)
            result = allocator.allocate(x, u)
            assert not result.saturated, (x, u)
            np.testing.assert_allclose(result.achieved_gradient, u, atol=1e-12)
            worst = np.maximum(worst, np.abs(result.currents))
    # Documented in config/ema_coils.yaml: 6.2 A on the z pair, 1.05 / 1.73 A on the saddles.
    assert worst.max() < 0.7 * coils.current_limits.max()
    assert np.all(worst < 0.65 * coils.current_limits)


def test_minimum_norm(allocator: Allocator, coils: CoilSystem):
    x = coils.center + [2e-3, -1e-3, 1e-3]
    u = np.array([0.03, -0.05, 0.07])
    a = allocator.matrix(x)
    expected = np.linalg.pinv(a) @ np.concatenate([B0 * M, u])
    np.testing.assert_allclose(allocator.allocate(x, u).currents, expected, rtol=1e-9)


def test_rank_over_the_workspace(allocator: Allocator, cache: FieldCache):
    """A (in units of B0 and u_max) keeps rank 6, well conditioned, at every cache node."""
    table = cache.table(M).reshape(-1, 6, cache.n_coils)
    scaled = table / np.array([B0] * 3 + [0.0784] * 3)[None, :, None]
    sv = np.linalg.svd(scaled, compute_uv=False)
    assert np.all(np.linalg.matrix_rank(scaled) >= 6)
    assert (sv[:, 5] / sv[:, 0]).min() > 0.03  # measured 0.059


def test_power_weighting_spends_less(coils: CoilSystem, cache: FieldCache):
    plain = Allocator(coils, cache)
    power = Allocator(coils, cache, weighting="power")
    x, u = coils.center, np.array([0.05, 0.05, 0.07])
    a, b = plain.allocate(x, u), power.allocate(x, u)
    np.testing.assert_allclose(b.achieved_gradient, u, atol=1e-12)
    heat = coils.resistances
    assert heat @ b.currents**2 <= heat @ a.currents**2
    assert np.linalg.norm(a.currents) <= np.linalg.norm(b.currents)


# -- limits --------------------------------------------------------------------------------------


@pytest.mark.parametrize("weighting", ["current", "power", "limits"])
@pytest.mark.parametrize("fallback", ["clip", "lsq"])
@pytest.mark.parametrize("policy", ["clip", "scale"])
def test_limits_always_respected(
    coils: CoilSystem,
    cache: FieldCache,
    workspace: tuple[np.ndarray, np.ndarray],
    policy: str,
    fallback: str,
    weighting: str,
):
    allocator = Allocator(coils, cache, policy=policy, fallback=fallback, weighting=weighting)
    rng = np.random.default_rng(5)
    rated = coils.current_limits
    n = 60
    positions = _points(rng, workspace, n)
    positions[:5] = cache.upper + 0.9 * cache.spacing * rng.random((5, 3))  # extrapolation band
    directions = rng.normal(size=(n, 3))
    magnitudes = 10.0 ** rng.uniform(-3, 3, n)  # 1 mT/m .. 1 kT/m
    requests = directions / np.linalg.norm(directions, axis=1)[:, None] * magnitudes[:, None]
    requests[5] = 0.0
    for i, (x, u) in enumerate(zip(positions, requests, strict=True)):
        if i % 3 == 0:
            limits = None
            cap = rated
        else:
            cap = rated * rng.uniform(0.0, 1.2, len(rated))  # above the rating is capped
            cap[rng.random(len(rated)) < 0.15] = 0.0  # coils derated to zero
            limits = cap
            cap = np.minimum(cap, rated)
        result = allocator.allocate(x, u, limits=limits)
        assert np.all(np.abs(result.currents) <= cap), (i, result.currents, cap)
        assert np.all(np.isfinite(result.currents))
        # What the plant gets is recomputed from the currents, not copied from the request.
        achieved = allocator.matrix(x) @ result.currents
        np.testing.assert_allclose(result.achieved_field, achieved[:3], atol=1e-15)
        np.testing.assert_allclose(result.achieved_gradient, achieved[3:], atol=1e-13)
        if not result.saturated:
            np.testing.assert_allclose(result.achieved_gradient, u, atol=1e-9)
        for name in result.limited_coils:
            k = coils.names.index(name)
            assert abs(result.currents[k]) >= cap[k] * (1 - 1e-9)


def test_clip_is_per_axis(coils: CoilSystem, cache: FieldCache):
    allocator = Allocator(coils, cache, policy="clip")
    x = coils.center + [1e-3, 2e-3, -1e-3]
    lower, upper = allocator.reach(x)
    assert np.all(lower < -0.2) and np.all(upper > 0.2)  # T/m, with the 15 mT bias
    u = np.array([2.0, 0.02, -0.01])  # only x is out of reach
    result = allocator.allocate(x, u)
    assert result.saturated and not result.fallback
    np.testing.assert_allclose(result.target_gradient, [upper[0], 0.02, -0.01], rtol=1e-12)
    np.testing.assert_allclose(result.achieved_gradient, result.target_gradient, atol=1e-12)
    np.testing.assert_allclose(result.achieved_field, B0 * M, atol=1e-14)
    # x alone would put golay_x on its limit; y and z move it a little (off-centre coupling).
    assert abs(result.currents[coils.names.index("golay_x")]) == pytest.approx(5.0, rel=1e-3)


def test_scale_keeps_the_direction_and_the_bias(coils: CoilSystem, cache: FieldCache):
    allocator = Allocator(coils, cache, policy="scale")
    x = coils.center + [-2e-3, 1e-3, 2e-3]
    u = np.array([2.0, 0.02, -0.01])
    result = allocator.allocate(x, u)
    assert result.saturated and not result.fallback
    assert 0.0 < result.scale < 1.0
    np.testing.assert_allclose(result.achieved_gradient, result.scale * u, atol=1e-12)
    np.testing.assert_allclose(result.achieved_field, B0 * M, atol=1e-14)
    g = result.achieved_gradient
    assert g @ u / (np.linalg.norm(g) * np.linalg.norm(u)) == pytest.approx(1.0, abs=1e-12)
    assert result.limited_coils  # the binding coil sits on its limit
    # Largest s: a hair more does not fit.
    p = np.linalg.pinv(allocator.matrix(x)) @ np.concatenate([B0 * M, result.scale * 1.001 * u])
    assert np.any(np.abs(p) > coils.current_limits)


def test_clip_and_scale_differ_on_a_mixed_request(coils: CoilSystem, cache: FieldCache):
    x = coils.center
    u = np.array([1.0, 1.0, 0.05])
    clip = Allocator(coils, cache, policy="clip").allocate(x, u)
    scale = Allocator(coils, cache, policy="scale").allocate(x, u)
    # clip keeps the small z component whole; scale shrinks it with the rest.
    assert clip.achieved_gradient[2] == pytest.approx(0.05, abs=1e-12)
    assert scale.achieved_gradient[2] < 0.05
    assert np.linalg.norm(np.cross(scale.achieved_gradient, u)) < 1e-12


def test_bias_out_of_reach_falls_back(coils: CoilSystem, cache: FieldCache):
    limits = coils.current_limits.copy()
    limits[:2] = 1.0  # z pair: 15 mT needs 4.45 A each
    for policy, fallback in itertools.product(("clip", "scale"), ("clip", "lsq")):
        allocator = Allocator(coils, cache, policy=policy, fallback=fallback)
        result = allocator.allocate(coils.center, [0.01, 0.0, 0.0], limits=limits)
        assert result.saturated and result.fallback
        assert np.all(np.abs(result.currents) <= limits)
        assert {"z_top", "z_bottom"} <= set(result.limited_coils)
        assert result.achieved_field[2] < B0
    lsq = Allocator(coils, cache, fallback="lsq").allocate(coils.center, [0, 0, 0], limits=limits)
    assert lsq.achieved_field[2] == pytest.approx(2 * 1.686e-3, rel=2e-3)


def test_limits_weighting_moves_load_off_a_dead_coil(coils: CoilSystem, cache: FieldCache):
    allocator = Allocator(coils, cache, weighting="limits")
    limits = coils.current_limits.copy()
    limits[coils.names.index("x_pos")] = 0.0
    u = np.array([0.05, -0.03, 0.07])
    result = allocator.allocate(coils.center + 1e-3, u, limits=limits)
    assert result.currents[coils.names.index("x_pos")] == 0.0
    assert not result.saturated
    np.testing.assert_allclose(result.achieved_gradient, u, atol=1e-12)
    np.testing.assert_allclose(result.achieved_field, B0 * M, atol=1e-14)


def test_rank_deficient_under_limits_weighting(coils: CoilSystem, cache: FieldCache):
    """Both saddles off: no lateral gradient, but the rest is still exact (least squares)."""
    allocator = Allocator(coils, cache, weighting="limits")
    limits = coils.current_limits.copy()
    limits[6:] = 0.0
    x = coils.center
    axial = allocator.allocate(x, [0.0, 0.0, 0.06], limits=limits)
    assert not axial.saturated
    np.testing.assert_allclose(axial.achieved_gradient, [0, 0, 0.06], atol=1e-9)
    np.testing.assert_array_equal(axial.currents[6:], 0.0)
    lateral = allocator.allocate(x, [0.05, 0.0, 0.0], limits=limits)
    assert lateral.saturated
    assert abs(lateral.achieved_gradient[0]) < 1e-9


# -- input checks --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("position", "gradient", "limits", "match"),
    [
        ([np.nan, 0.0, 0.0], [0.0, 0.0, 0.0], None, "position must be finite"),
        ([0.005, 0.001, 0.004], [0.0, np.inf, 0.0], None, "gradient must be finite"),
        ([0.005, 0.001, 0.004], [0.0, 0.0], None, "gradient must have shape"),
        ([0.005, 0.001, 0.004], [0.0, 0.0, 0.0], [1.0] * 7, "limits must have shape"),
        ([0.005, 0.001, 0.004], [0.0, 0.0, 0.0], [np.nan] * 8, "limits must be finite"),
        ([0.005, 0.001, 0.004], [0.0, 0.0, 0.0], [-1.0] * 8, "non-negative"),
        ([0.5, 0.0, 0.0], [0.0, 0.0, 0.0], None, "outside the field cache"),
    ],
)
def test_bad_inputs_raise_value_error(
    allocator: Allocator, position: list, gradient: list, limits: list | None, match: str
):
    with pytest.raises(ValueError, match=match):
        allocator.allocate(position, gradient, limits=limits)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"policy": "squash"}, "policy must be one of"),
        ({"weighting": "energy"}, "weighting must be one of"),
        ({"fallback": "pray"}, "fallback must be one of"),
        ({"bias_field": 0.0}, "bias_field must be positive"),
        ({"direction": (0.0, 0.0, 0.0)}, "direction must be a non-zero 3-vector"),
        ({"direction": (1.0, 0.0)}, "direction must be a non-zero 3-vector"),
    ],
)
def test_bad_options(coils: CoilSystem, cache: FieldCache, options: dict, match: str):
    with pytest.raises(AllocationError, match=match):
        Allocator(coils, cache, **options)


def test_other_direction(coils: CoilSystem, cache: FieldCache):
    """A tilted bias: the allocation holds B = B0 m and sets J m for that m."""
    m = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)
    allocator = Allocator(coils, cache, direction=m)
    x, u = coils.center, np.array([0.02, 0.03, -0.04])
    result = allocator.allocate(x, u)
    assert not result.saturated
    b, jac = coils.field_and_jacobian(x, result.currents)
    np.testing.assert_allclose(b[0], B0 * m, atol=2e-7)
    np.testing.assert_allclose(jac[0] @ m, u, atol=1e-4)
