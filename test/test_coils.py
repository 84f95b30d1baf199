"""EMA coils: analytic loop fields, curl- and divergence-free Jacobians, the cache, bad files."""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from microrobot_control.actuation.coils import (
    CoilSystem,
    FieldCache,
    load_coils,
    parse_coils,
    saddle_vertices,
)
from microrobot_control.config import CONFIG_DIR, parse_yaml
from microrobot_control.errors import ConfigError
from microrobot_control.world.vessel import load_phantom

COILS = CONFIG_DIR / "ema_coils.yaml"
PHANTOM = CONFIG_DIR / "vessel_phantom.yaml"
MU0 = 4e-7 * np.pi


def _coil(name: str, windings: list[dict[str, Any]], turns: int = 100) -> dict[str, Any]:
    return {
        "name": name,
        "turns": turns,
        "resistance": 1.0,
        "current_limit": 5.0,
        "thermal_resistance": 1.0,
        "heat_capacity": 1000.0,
        "ambient_temperature": 25.0,
        "max_temperature": 100.0,
        "derate_start": 80.0,
        "windings": windings,
    }


def _system(*coils: dict[str, Any], center: Any = (0.0, 0.0, 0.0)) -> CoilSystem:
    return parse_coils({"frame": "vessel", "center": list(center), "coils": list(coils)})


def _loop_axis_field(turns: int, radius: float, z: np.ndarray) -> np.ndarray:
    return MU0 * turns * radius**2 / (2.0 * (radius**2 + z**2) ** 1.5)


@pytest.fixture(scope="module")
def coils() -> CoilSystem:
    return load_coils(COILS)


@pytest.fixture(scope="module")
def workspace() -> tuple[np.ndarray, np.ndarray]:
    return load_phantom(PHANTOM).bounds()


@pytest.fixture(scope="module")
def cache(coils: CoilSystem, workspace: tuple[np.ndarray, np.ndarray]) -> FieldCache:
    return FieldCache.build(coils, *workspace)


# -- the bundled coil set ------------------------------------------------------------------------


def test_default_coil_set(coils: CoilSystem, workspace: tuple[np.ndarray, np.ndarray]):
    assert coils.names == (
        "z_top",
        "z_bottom",
        "x_pos",
        "x_neg",
        "y_pos",
        "y_neg",
        "golay_x",
        "golay_y",
    )
    assert coils.frame == "vessel"
    lower, upper = workspace
    np.testing.assert_allclose(coils.center, 0.5 * (lower + upper), atol=1e-9)
    assert np.all(coils.current_limits > 0.0)
    for coil in coils.coils:
        assert coil.ambient_temperature <= coil.derate_start < coil.max_temperature
        assert 600.0 < coil.time_constant < 3600.0  # tens of minutes, as documented


def test_default_per_ampere_at_centre(coils: CoilSystem):
    """The numbers quoted in config/ema_coils.yaml."""
    b = coils.field_per_ampere(coils.center)
    g = coils.jacobian_per_ampere(coils.center) @ np.array([0.0, 0.0, 1.0])
    helmholtz = (4.0 / 5.0) ** 1.5 * MU0 * 300 / 0.08  # the pair, both at 1 A
    np.testing.assert_allclose(b[0, 2] + b[1, 2], helmholtz, rtol=1e-9)
    assert 15e-3 / (b[0, 2] + b[1, 2]) == pytest.approx(4.45, abs=0.01)
    assert g[0, 2] == pytest.approx(0.0253, abs=1e-4)
    assert g[1, 2] == pytest.approx(-0.0253, abs=1e-4)
    assert b[2, 0] == pytest.approx(0.749e-3, abs=1e-6)
    assert b[4, 1] == pytest.approx(0.600e-3, abs=1e-6)
    # Golay sets: lateral gradient, no field at the centre; golay_y one layer out (a 35 -> 45 mm).
    assert g[6, 0] == pytest.approx(0.0753, abs=1e-4)
    assert g[7, 1] == pytest.approx(0.0455, abs=1e-4)
    assert np.abs(b[6:]).max() < 1e-15
    assert abs(g[6, 1]) < 1e-9 and abs(g[6, 2]) < 1e-9


# -- analytic fields -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "axis", [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [1.0, -2.0, 0.5]]
)
def test_loop_on_axis_field(axis: list[float]):
    radius, turns = 0.06, 250
    centre = np.array([0.01, -0.02, 0.03])
    system = _system(
        _coil(
            "loop",
            [{"type": "loop", "radius": radius, "position": centre.tolist(), "axis": axis}],
            turns,
        )
    )
    n = np.asarray(axis) / np.linalg.norm(axis)
    z = np.linspace(-0.1, 0.1, 21)
    b = system.field_per_ampere(centre + z[:, None] * n)[:, 0]
    expected = _loop_axis_field(turns, radius, z)[:, None] * n  # right-handed about the axis
    np.testing.assert_allclose(b, expected, rtol=1e-8, atol=1e-15)


def test_loop_on_axis_gradient():
    """Central differences against d/dz of the on-axis formula."""
    radius, turns = 0.08, 300
    system = _system(
        _coil(
            "loop",
            [{"type": "loop", "radius": radius, "position": [0, 0, 0], "axis": [0, 0, 1]}],
            turns,
        )
    )
    z = np.linspace(-0.05, 0.05, 11)
    g = system.jacobian_per_ampere(np.column_stack([np.zeros((11, 2)), z]))[:, 0]
    dbz_dz = -3.0 * MU0 * turns * radius**2 * z / (2.0 * (radius**2 + z**2) ** 2.5)
    np.testing.assert_allclose(g[:, 2, 2], dbz_dz, rtol=1e-7, atol=1e-9 * np.abs(dbz_dz).max())
    # On the axis, by symmetry: dBx/dx = dBy/dy = -dBz/dz / 2.
    np.testing.assert_allclose(g[:, 0, 0], -dbz_dz / 2, rtol=1e-6, atol=1e-9)


def test_helmholtz_pair_in_series():
    """Two windings of one coil, 1 A: the Helmholtz field at the centre, flat to 4th order."""
    radius, turns = 0.1, 200
    pair = [
        {"type": "loop", "radius": radius, "position": [0, 0, s * radius / 2], "axis": [0, 0, 1]}
        for s in (1, -1)
    ]
    system = _system(_coil("helmholtz", pair, turns))
    b0 = system.field_per_ampere([0.0, 0.0, 0.0])[0]
    np.testing.assert_allclose(b0, [0, 0, (4 / 5) ** 1.5 * MU0 * turns / radius], rtol=1e-9)
    z = np.array([[0.0, 0.0, 0.01 * radius]])
    flat = system.field_per_ampere(z)[0, 0, 2] / b0[2] - 1.0
    assert abs(flat) < 1e-6  # ~ (z / R)^4 = 1e-8 times a coefficient of order 1


def test_square_polyline_and_sense():
    side, turns = 0.05, 10
    h = side / 2
    square = [[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0], [-h, -h, 0]]
    system = _system(
        _coil("sq", [{"type": "polyline", "vertices": square}], turns),
        _coil("sq_rev", [{"type": "polyline", "vertices": square, "sense": -1}], turns),
    )
    b = system.field_per_ampere([0.0, 0.0, 0.0])
    expected = 2.0 * np.sqrt(2.0) * MU0 * turns / (np.pi * side)  # counter-clockwise: +z
    # magpylib's mu0 is CODATA's, 5.5e-10 off 4 pi 1e-7.
    np.testing.assert_allclose(b[0], [0, 0, expected], rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(b[1], -b[0], rtol=1e-12)


def test_saddle_vertices_closed():
    v = saddle_vertices(0.035, (0.01, 0.09), 90.0, 120.0, 8)
    assert v.shape == (2 * 9 + 1, 3)
    np.testing.assert_array_equal(v[0], v[-1])
    np.testing.assert_allclose(np.hypot(v[:, 0], v[:, 1]), 0.035)
    angles = np.degrees(np.arctan2(v[:9, 1], v[:9, 0]))
    np.testing.assert_allclose(angles[[0, -1]], [30.0, 150.0])


def test_jacobian_symmetric_and_traceless(
    coils: CoilSystem, workspace: tuple[np.ndarray, np.ndarray]
):
    """curl B = 0 (symmetric) and div B = 0 (traceless) in free space, per coil."""
    rng = np.random.default_rng(3)
    lower, upper = workspace
    points = lower + rng.random((60, 3)) * (upper - lower)
    g = coils.jacobian_per_ampere(points)  # (n, k, 3, 3)
    scale = np.abs(g).max(axis=(0, 2, 3))  # per coil
    asym = np.abs(g - np.swapaxes(g, -1, -2)).max(axis=(0, 2, 3)) / scale
    trace = np.abs(np.trace(g, axis1=-2, axis2=-1)).max(axis=0) / scale
    assert asym.max() < 1e-7, asym
    assert trace.max() < 1e-6, trace


def test_field_and_jacobian_is_linear(coils: CoilSystem):
    currents = np.array([1.0, -2.0, 0.5, 0.0, 3.0, -1.0, 0.25, 2.0])
    x = coils.center + [1e-3, -2e-3, 0.5e-3]
    b, g = coils.field_and_jacobian(x, currents)
    np.testing.assert_allclose(b[0], currents @ coils.field_per_ampere(x), rtol=1e-12)
    np.testing.assert_allclose(
        g[0], np.einsum("kij,k->ij", coils.jacobian_per_ampere(x), currents), rtol=1e-12
    )


def test_bad_points(coils: CoilSystem):
    with pytest.raises(ValueError, match="shape"):
        coils.field_per_ampere(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="finite"):
        coils.jacobian_per_ampere([0.0, np.nan, 0.0])


# -- cache ---------------------------------------------------------------------------------------


def test_cache_grid(cache: FieldCache, workspace: tuple[np.ndarray, np.ndarray]):
    lower, upper = workspace
    np.testing.assert_allclose(cache.lower, lower - 1e-3)
    np.testing.assert_allclose(cache.upper, upper + 1e-3)
    assert np.all(cache.spacing <= 2e-3 + 1e-12)
    assert cache.shape == (8, 7, 5)
    assert cache.build_time > 0.0


def test_cache_interpolation_error(
    coils: CoilSystem, cache: FieldCache, workspace: tuple[np.ndarray, np.ndarray]
):
    """The bound quoted in coils.py, at the default 2 mm grid: trilinear, error ~ spacing^2."""
    rng = np.random.default_rng(7)
    lower, upper = workspace
    points = lower + rng.random((150, 3)) * (upper - lower)
    b, g = cache.interpolate(points)
    b_direct = coils.field_per_ampere(points)
    g_direct = coils.jacobian_per_ampere(points)
    field_error = np.abs(b - b_direct).max()
    gradient_error = np.abs(g - g_direct).max()
    assert field_error < 1e-7  # [T/A]; measured 4.7e-8
    assert field_error / np.abs(b_direct).max() < 1e-4
    assert gradient_error < 5e-5  # [T/(m A)]; measured 2.8e-5
    assert gradient_error / np.abs(g_direct).max() < 1e-3


def test_cache_exact_at_nodes(coils: CoilSystem, cache: FieldCache):
    node = np.array([cache.axes[0][3], cache.axes[1][2], cache.axes[2][4]])
    b, g = cache.interpolate(node)
    np.testing.assert_allclose(b, coils.field_per_ampere(node), rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(g, coils.jacobian_per_ampere(node), rtol=1e-9, atol=1e-15)


def test_cache_extrapolates_one_spacing(coils: CoilSystem, cache: FieldCache):
    outside = cache.upper + 0.5 * cache.spacing
    b, g = cache.interpolate(outside)
    b_direct = coils.field_per_ampere(outside)
    g_direct = coils.jacobian_per_ampere(outside)
    # Linear extrapolation: the error factor t (t - 1) / 2 grows from 1/8 inside to 3/8 here.
    assert np.abs(b - b_direct).max() < 5e-4 * np.abs(b_direct).max()
    assert np.abs(g - g_direct).max() < 3e-3 * np.abs(g_direct).max()
    assert not cache.contains(outside)[0]
    cache.interpolate(cache.lower - cache.spacing)  # the edge of the band
    with pytest.raises(ValueError, match="outside the field cache"):
        cache.interpolate(cache.upper + 1.5 * cache.spacing)
    with pytest.raises(ValueError, match="outside the field cache"):
        cache.locate([np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        cache.interpolate([np.nan, 0.0, 0.0])


def test_cell_table_matches_corners(cache: FieldCache):
    values = np.arange(int(np.prod(cache.shape)), dtype=float)[:, None]
    table = cache.cell_table(values)
    x = cache.lower + np.array([0.3, 0.7, 0.5]) * (cache.upper - cache.lower)
    idx, w = cache.corners(x)
    node, w2 = cache.locate(x.tolist())
    np.testing.assert_array_equal(w, w2)
    np.testing.assert_array_equal(table[node, :, 0], values[idx, 0])
    assert w.sum() == pytest.approx(1.0)


def test_cache_for_other_coils_is_refused(cache: FieldCache):
    from microrobot_control.actuation.allocation import AllocationError, Allocator

    loop = {"type": "loop", "radius": 0.05, "position": [0, 0, 0], "axis": [0, 0, 1]}
    small = _system(*(_coil(f"c{i}", [loop]) for i in range(8)))
    with pytest.raises(AllocationError, match="field cache is for coils"):
        Allocator(small, cache)


# -- bad files -----------------------------------------------------------------------------------


def _data() -> dict[str, Any]:
    return parse_yaml(COILS.read_text(encoding="utf-8"))


def _write(tmp_path: Path, data: dict[str, Any]) -> Path:
    path = tmp_path / "coils.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _set(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        target: Any = d
        *parents, last = key.split(".")
        for part in parents:
            target = target[int(part)] if part.isdigit() else target[part]
        if value is _DELETE:
            del target[int(last) if last.isdigit() else last]
        else:
            target[int(last) if last.isdigit() else last] = value

    return mutate


_DELETE = object()


@pytest.mark.parametrize(
    ("mutate", "key", "message"),
    [
        (_set("coils.0.resistance", _DELETE), "coils[0].resistance", "missing key"),
        (_set("coils.2.resistance", -1.1), "coils[2].resistance", "must be positive"),
        (_set("coils.1.current_limit", 0.0), "coils[1].current_limit", "must be positive"),
        (_set("coils.6.heat_capacity", "a lot"), "coils[6].heat_capacity", "expected a number"),
        (_set("coils.3.derate_start", 100.0), "coils[3].derate_start", "must lie in"),
        (_set("coils.3.max_temperature", 20.0), "coils[3].max_temperature", "must exceed"),
        (_set("coils.4.turns", 0), "coils[4].turns", "must be at least 1"),
        (_set("coils.5.name", "z_top"), "coils[5].name", "duplicate name 'z_top'"),
        (_set("coils.0.windings", []), "coils[0].windings", "non-empty list"),
        (_set("coils.0.windings.0.type", "coil"), "coils[0].windings[0].type", "expected one"),
        (_set("coils.0.windings.0.axis", [0, 0, 0]), "coils[0].windings[0].axis", "zero"),
        (_set("coils.0.windings.0.radius", -0.08), "coils[0].windings[0].radius", "positive"),
        (_set("coils.0.windings.0.position", [0, 0]), "coils[0].windings[0].position", "3"),
        (_set("coils.6.windings.1.sense", 2), "coils[6].windings[1].sense", "must be 1 or -1"),
        (_set("coils.7.windings.0.span", 400.0), "coils[7].windings[0].span", "below 360"),
        (_set("coils.7.windings.0.z", [0.01, 0.01]), "coils[7].windings[0].z", "different z"),
        (
            _set(
                "coils.7.windings.0",
                {"type": "polyline", "vertices": [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 1]]},
            ),
            "coils[7].windings[0].vertices",
            "must be closed",
        ),
        (
            _set(
                "coils.7.windings.0",
                {"type": "polyline", "vertices": [[0, 0, 0], [0.1, 0], [0, 0.1, 0], [0, 0, 0]]},
            ),
            "coils[7].windings[0].vertices[1]",
            "list of 3 numbers",
        ),
        (_set("center", _DELETE), "center", "missing key"),
        (_set("coils", []), "coils", "non-empty list"),
    ],
)
def test_bad_files(
    tmp_path: Path, mutate: Callable[[dict[str, Any]], None], key: str, message: str
):
    data = copy.deepcopy(_data())
    mutate(data)
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError) as info:
        load_coils(path)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(f"{path}: {key}: "), text
    assert message in text
    assert info.value.key == key


def test_missing_file(tmp_path: Path):
    with pytest.raises(ConfigError, match="file not found"):
        load_coils(tmp_path / "none.yaml")
