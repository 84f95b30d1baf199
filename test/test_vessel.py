"""The vessel phantom: analytic signed distances, the bundled Fig. 7 layout, bad files."""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from microrobot_control.config import CONFIG_DIR, Robot, Scenario
from microrobot_control.errors import ConfigError
from microrobot_control.world.vessel import Phantom, VesselError, load_phantom, parse_phantom

PHANTOM = CONFIG_DIR / "vessel_phantom.yaml"
MM = 1e-3


def _tube(points: list[list[float]], radii: list[float]) -> Phantom:
    segment = {"name": "tube", "parent": None, "points": points, "radii": radii}
    data = {"frame": "vessel", "segments": [segment]}
    return parse_phantom(data)


def _dense_balls(phantom: Phantom, per_segment: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """Centres and radii of many balls along every segment (the lumen's definition)."""
    t = np.linspace(0.0, 1.0, per_segment)[:, None]
    centres, radii = [], []
    for name in phantom.branches:
        branch = phantom.branch(name)
        for i in range(len(branch.points) - 1):
            a, b = branch.points[i], branch.points[i + 1]
            centres.append(a + t * (b - a))
            radii.append(branch.radii[i] + t[:, 0] * (branch.radii[i + 1] - branch.radii[i]))
    return np.concatenate(centres), np.concatenate(radii)


def _ball_distance(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Distance to a union of balls (exact for the outside of the union)."""
    d = np.linalg.norm(points[:, None, :] - centres[None, :, :], axis=2) - radii[None, :]
    return d.min(axis=1)


# -- analytic shapes ---------------------------------------------------------------------------


def test_straight_tube_constant_radius():
    r, length = 0.5 * MM, 4.0 * MM
    tube = _tube([[0.0, 0.0, 0.0], [length, 0.0, 0.0]], [r, r])
    rng = np.random.default_rng(1)
    x = rng.uniform(0.0, length, 200)
    rho = rng.uniform(0.0, 3.0 * r, 200)  # inside and outside
    phi = rng.uniform(0.0, 2.0 * np.pi, 200)
    points = np.column_stack([x, rho * np.cos(phi), rho * np.sin(phi)])
    np.testing.assert_allclose(tube.signed_distance(points), rho - r, atol=1e-15)
    np.testing.assert_array_equal(tube.inside(points), rho < r)
    # beyond the end caps (hemispheres), inside and outside
    dx = rng.uniform(0.0, 2.0 * r, 100)
    beyond_end = np.column_stack([length + dx, rho[:100], np.zeros(100)])
    np.testing.assert_allclose(
        tube.signed_distance(beyond_end), np.hypot(dx, rho[:100]) - r, atol=1e-15
    )
    before_start = np.column_stack([-dx, np.zeros(100), rho[100:]])
    np.testing.assert_allclose(
        tube.signed_distance(before_start), np.hypot(dx, rho[100:]) - r, atol=1e-15
    )
    # one point gives a scalar
    np.testing.assert_allclose(tube.signed_distance([1.0 * MM, 0.2 * MM, 0.0]), -0.3 * MM)


def test_straight_cone_linear_radius():
    r1, r2, length = 0.9 * MM, 0.3 * MM, 5.0 * MM
    axis = np.array([1.0, 2.0, 2.0]) / 3.0  # inclined
    start = np.array([1.0, 1.0, 2.5]) * MM
    cone = _tube([list(start), list(start + length * axis)], [r1, r2])
    sin = (r1 - r2) / length
    cos = np.sqrt(1.0 - sin**2)
    perp = np.array([2.0, -1.0, 0.0]) / np.sqrt(5.0)
    rng = np.random.default_rng(2)
    # points whose nearest wall point is on the conical side: h sin + q cos - r1
    h = rng.uniform(1.0 * MM, 4.0 * MM, 300)
    q = rng.uniform(0.0, 1.0 * MM, 300)
    points = start + h[:, None] * axis + q[:, None] * perp
    np.testing.assert_allclose(cone.signed_distance(points), h * sin + q * cos - r1, atol=1e-15)
    # the wall: each ball r(t) = r1 + t (r2 - r1) touches it where its normal is (sin, cos)
    t = np.linspace(0.0, 1.0, 50)
    radius = r1 + t * (r2 - r1)
    wall = start + (t * length + radius * sin)[:, None] * axis + (radius * cos)[:, None] * perp
    np.testing.assert_allclose(cone.signed_distance(wall), 0.0, atol=1e-15)
    # the local radius at the nearest centerline point is interpolated linearly
    on_axis = start + (t * length)[:, None] * axis
    nearest = cone.nearest(on_axis + 0.1 * MM * perp)
    np.testing.assert_allclose(nearest.radius, radius, rtol=1e-12)
    np.testing.assert_allclose(nearest.point, on_axis, atol=1e-15)
    np.testing.assert_allclose(nearest.arc_length, t * length, atol=1e-15)
    # everywhere outside, it matches the distance to the swept balls
    centres, radii = _dense_balls(cone)
    box = start + rng.uniform(-2.0 * MM, 7.0 * MM, (400, 3))
    outside = box[cone.signed_distance(box) > 0.0]
    assert len(outside) > 300
    np.testing.assert_allclose(
        cone.signed_distance(outside), _ball_distance(outside, centres, radii), atol=1e-9
    )


# -- one Y bifurcation from a file -------------------------------------------------------------


def _y_data() -> dict[str, Any]:
    return {
        "frame": "vessel",
        "segments": [
            {
                "name": "root",
                "parent": None,
                "points": [[0.0, 0.0, 0.0], [0.0, 0.0, 2.0e-3], [0.0, 0.0, 4.0e-3]],
                "radii": [0.9e-3, 0.85e-3, 0.8e-3],
            },
            {
                "name": "a",
                "parent": "root",
                "points": [[0.0, 0.0, 4.0e-3], [2.0e-3, 0.0, 7.0e-3]],
                "radii": [0.6e-3, 0.5e-3],
            },
            {
                "name": "b",
                "parent": "root",
                "points": [[0.0, 0.0, 4.0e-3], [-2.0e-3, 1.0e-3, 7.0e-3]],
                "radii": [0.6e-3, 0.5e-3],
            },
        ],
    }


def _write(tmp_path: Path, data: dict[str, Any], name: str = "phantom.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def test_y_bifurcation(tmp_path: Path):
    data = _y_data()
    phantom = load_phantom(_write(tmp_path, data))
    assert phantom.branches == ("root", "a", "b")
    assert phantom.root == "root"
    assert phantom.children("root") == ("a", "b")
    t = np.linspace(0.2, 1.0, 9)[:, None]
    for name in ("a", "b"):
        start, end = (np.array(p) for p in data["segments"][1 if name == "a" else 2]["points"])
        on_axis = start + t * (end - start)
        assert phantom.inside(on_axis).all()
        nearest = phantom.nearest(on_axis)
        assert list(nearest.branch) == [name] * len(t)
        np.testing.assert_allclose(nearest.distance, 0.0, atol=1e-15)
        np.testing.assert_allclose(nearest.arc_length, t[:, 0] * np.linalg.norm(end - start))
        path = phantom.path_to(name)
        root = np.array(data["segments"][0]["points"])
        np.testing.assert_allclose(path.points, np.vstack([root, end]))
        np.testing.assert_allclose(path.radii, [0.9e-3, 0.85e-3, 0.8e-3, 0.5e-3])
    # the root: arc length counts the whole branch, across its bend point
    nearest = phantom.nearest([0.1e-3, 0.0, 3.0e-3])
    assert nearest.branch == "root"
    np.testing.assert_allclose(nearest.arc_length, 3.0e-3)
    np.testing.assert_allclose(nearest.radius, 0.825e-3)
    np.testing.assert_allclose(phantom.path_to("root").points, data["segments"][0]["points"])
    lower, upper = phantom.bounds()
    np.testing.assert_allclose(lower, [-2.5e-3, -0.9e-3, -0.9e-3])
    np.testing.assert_allclose(upper, [2.5e-3, 1.5e-3, 7.5e-3])
    with pytest.raises(VesselError, match="unknown branch 'c'"):
        phantom.path_to("c")
    with pytest.raises(VesselError, match="shape"):
        phantom.signed_distance(np.zeros((4, 2)))


# -- the bundled phantom -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def phantom() -> Phantom:
    return load_phantom(PHANTOM)


def test_bundled_phantom_starts_at_the_injection_point(
    phantom: Phantom, scenario: Scenario, robot: Robot
):
    start = phantom.branch(phantom.root).points[0]
    np.testing.assert_allclose(start, [1.0e-3, 1.0e-3, 2.5e-3])
    np.testing.assert_allclose(start, scenario.position0)
    assert phantom.frame == "vessel"
    # the whole robot (0.5 mm diameter) starts inside the lumen
    assert phantom.signed_distance(scenario.position0) < -robot.radius


def test_bundled_phantom_layout(phantom: Phantom):
    radii = np.concatenate([phantom.branch(name).radii for name in phantom.branches])
    assert 1.75e-3 <= 2.0 * radii.max() <= 1.85e-3
    np.testing.assert_allclose(2.0 * phantom.branch(phantom.root).radii[0], 1.8e-3)
    assert 0.45e-3 <= 2.0 * radii.min() <= 0.6e-3
    # at least 3 Y bifurcations, their planes not all parallel (inclinations)
    normals = []
    for name in phantom.branches:
        children = phantom.children(name)
        assert len(children) in (0, 2)
        if children:
            parent = phantom.branch(name)
            d = [phantom.branch(c).points[-1] - parent.points[-1] for c in children]
            normals.append(np.cross(*d) / np.linalg.norm(np.cross(*d)))
            # each child is narrower than the parent's end
            for child in children:
                assert phantom.branch(child).radii[0] < parent.radii[-1]
    assert len(normals) >= 3
    assert min(abs(n1 @ n2) for n1 in normals for n2 in normals) < 0.9
    lower, upper = phantom.bounds()
    assert 3e-3 < (upper - lower).max() < 12e-3


def test_bundled_phantom_centerline_inside(phantom: Phantom):
    for name in phantom.branches:
        branch = phantom.branch(name)
        depth = phantom.signed_distance(branch.points)
        assert np.all(depth <= -branch.radii + 1e-12), name
    centres, radii = _dense_balls(phantom, per_segment=50)
    assert np.all(phantom.signed_distance(centres) <= -radii + 1e-12)
    # every path ends inside its branch and stays inside along the way
    for name in phantom.branches:
        path = phantom.path_to(name)
        np.testing.assert_allclose(path.points[-1], phantom.branch(name).points[-1])
        assert phantom.inside(path.points).all()


def test_bundled_phantom_far_points_outside(phantom: Phantom):
    lower, upper = phantom.bounds()
    rng = np.random.default_rng(3)
    # on the faces of the bounding box grown by 3 mm: at least 3 mm from the lumen
    box = rng.uniform(lower - 3e-3, upper + 3e-3, (3000, 3))
    face = rng.integers(0, 3, 3000)
    side = rng.integers(0, 2, 3000).astype(bool)
    rows = np.arange(3000)
    box[rows, face] = np.where(side, upper[face] + 3e-3, lower[face] - 3e-3)
    assert np.all(phantom.signed_distance(box) >= 3e-3 - 1e-12)
    assert not phantom.inside(box).any()
    # inside the box: 3 mm beyond the widest lumen from the centerline means outside
    points = rng.uniform(lower, upper, (3000, 3))
    far = phantom.nearest(points).distance > 3e-3 + 0.9e-3
    assert far.sum() > 100
    assert np.all(phantom.signed_distance(points[far]) > 3e-3 - 1e-12)


def test_bundled_phantom_matches_swept_balls(phantom: Phantom):
    lower, upper = phantom.bounds()
    points = np.random.default_rng(4).uniform(lower, upper, (500, 3))
    distance = phantom.signed_distance(points)
    outside = distance > 0.0
    centres, radii = _dense_balls(phantom, per_segment=1500)
    np.testing.assert_allclose(
        distance[outside], _ball_distance(points[outside], centres, radii), atol=1e-8
    )
    # inside, the conservative depth never exceeds the true depth
    assert np.all(distance[~outside] >= -0.9e-3)
    np.testing.assert_array_equal(phantom.inside(points), ~outside)


# -- bad files ---------------------------------------------------------------------------------


def _del_radii(d: dict[str, Any]) -> None:
    del d["segments"][1]["radii"]


def _negative_radius(d: dict[str, Any]) -> None:
    d["segments"][2]["radii"][1] = -0.5e-3


def _unknown_parent(d: dict[str, Any]) -> None:
    d["segments"][2]["parent"] = "trunk"


def _detached_child(d: dict[str, Any]) -> None:
    d["segments"][1]["points"][0] = [0.0, 0.0, 3.9e-3]


def _one_point(d: dict[str, Any]) -> None:
    d["segments"][1]["points"] = d["segments"][1]["points"][:1]
    d["segments"][1]["radii"] = d["segments"][1]["radii"][:1]


def _cycle(d: dict[str, Any]) -> None:
    d["segments"][1]["parent"] = "b"
    d["segments"][2]["parent"] = "a"


def _two_roots(d: dict[str, Any]) -> None:
    d["segments"][2]["parent"] = None


def _duplicate(d: dict[str, Any]) -> None:
    d["segments"][2]["name"] = "a"


def _radii_count(d: dict[str, Any]) -> None:
    d["segments"][0]["radii"].append(0.7e-3)


def _bad_point(d: dict[str, Any]) -> None:
    d["segments"][0]["points"][1] = [0.0, 0.0]


def _no_frame(d: dict[str, Any]) -> None:
    del d["frame"]


@pytest.mark.parametrize(
    ("mutate", "key", "message"),
    [
        (_del_radii, "segments[1].radii", "missing key"),
        (_negative_radius, "segments[2].radii[1]", "must be positive"),
        (_unknown_parent, "segments[2].parent", "unknown parent 'trunk'"),
        (_detached_child, "segments[1].points[0]", "must start on the last point of parent"),
        (_one_point, "segments[1].points", "at least 2 points"),
        (_cycle, "segments[1].parent", "cycle"),
        (_two_roots, "segments[2].parent", "several roots"),
        (_duplicate, "segments[2].name", "duplicate name 'a'"),
        (_radii_count, "segments[0].radii", "one per point"),
        (_bad_point, "segments[0].points[1]", "list of 3 numbers"),
        (_no_frame, "frame", "missing key"),
    ],
)
def test_bad_files(
    tmp_path: Path, mutate: Callable[[dict[str, Any]], None], key: str, message: str
):
    data = copy.deepcopy(_y_data())
    mutate(data)
    path = _write(tmp_path, data, "bad.yaml")
    with pytest.raises(ConfigError) as info:
        load_phantom(path)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(f"{path}: {key}: "), text
    assert message in text
    assert info.value.key == key


def test_missing_file(tmp_path: Path):
    with pytest.raises(ConfigError, match="file not found"):
        load_phantom(tmp_path / "none.yaml")
