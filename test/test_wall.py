"""The robot against the vessel wall: kernel geometry, rigid contact, near-wall forces."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from microrobot_control.config import CONFIG_DIR, WallSettings, load_scenario
from microrobot_control.errors import ConfigError
from microrobot_control.experiments.metrics import wall_metrics
from microrobot_control.experiments.simulation import simulate
from microrobot_control.world.plant import MicrorobotPlant
from microrobot_control.world.reference import fitting_path, vessel_reference
from microrobot_control.world.vessel import parse_phantom
from microrobot_control.world.wall import EPSILON_0, WallModel, surface_forces

MM = 1e-3
PHANTOM = CONFIG_DIR / "vessel_phantom.yaml"


def _tube(radius: float = 0.5 * MM):
    data = {
        "frame": "vessel",
        "segments": [
            {
                "name": "tube",
                "parent": None,
                "points": [[0.0, 0.0, 0.0], [10 * MM, 0.0, 0.0]],
                "radii": [radius, radius],
            }
        ],
    }
    return parse_phantom(data)


def test_kernel_distance_and_normal_match_the_phantom(phantom, robot, scenario) -> None:
    wall = WallModel(phantom, robot, scenario.wall)
    rng = np.random.default_rng(4)
    lower, upper = phantom.bounds()
    points = np.concatenate(
        [
            rng.uniform(lower - 1 * MM, upper + 1 * MM, (1500, 3)),
            *(phantom.branch(name).points for name in phantom.branches),  # junctions, on axis
        ]
    )
    expected = phantom.signed_distance(points)
    got = np.array([wall.signed_distance(p)[0] for p in points])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-15)
    h = 1e-9
    for p in points[:200]:
        _, normal = wall.signed_distance(p)
        grad = [
            (phantom.signed_distance(p + e) - phantom.signed_distance(p - e)) / (2 * h)
            for e in np.eye(3) * h
        ]
        np.testing.assert_allclose(normal, grad, atol=1e-6)
        assert math.isclose(np.linalg.norm(normal), 1.0, rel_tol=1e-12)


def test_contact_in_a_straight_tube_holds_the_robot_at_the_wall(robot, scenario) -> None:
    tube = _tube(0.5 * MM)
    wall = WallModel(tube, robot, scenario.wall)
    plant = MicrorobotPlant(robot.a, robot.b, 1e-3, position0=(5 * MM, 0, 0), wall=wall)
    push = np.array([0.0, robot.u_max, 0.0])  # full force toward +y, no disturbance
    for _ in range(300):
        plant.step(push, np.zeros(3))
        assert plant.clearance >= 0.0
    # Resting on the wall: the centre is R - r from the axis, no velocity into the wall.
    np.testing.assert_allclose(plant.position, [5 * MM, 0.5 * MM - robot.radius, 0.0], atol=1e-12)
    assert plant.in_contact and plant.clearance == 0.0
    assert plant.velocity[1] == pytest.approx(0.0, abs=1e-15)
    # Without a force it leaves contact (nothing glues it to the wall with near-wall forces off).
    plant.step(np.array([0.0, -robot.u_max, 0.0]), np.zeros(3))
    assert not plant.in_contact and plant.clearance > 0.0


def test_contact_slides_along_the_wall_and_friction_slows_it(robot, scenario) -> None:
    tube = _tube(0.5 * MM)
    force = np.array([robot.u_max, robot.u_max, 0.0])  # into the wall and along the tube
    travelled = {}
    for friction in (0.0, 0.5):
        settings = dataclasses.replace(scenario.wall, friction=friction)
        plant = MicrorobotPlant(
            robot.a,
            robot.b,
            1e-3,
            position0=(2 * MM, 0.2 * MM, 0),
            wall=WallModel(tube, robot, settings),
        )
        for _ in range(200):
            plant.step(force, np.zeros(3))
        assert plant.in_contact
        travelled[friction] = plant.position[0] - 2 * MM
    assert travelled[0.0] > 0.0
    assert 0.0 < travelled[0.5] < travelled[0.0]


def test_no_contact_model_lets_the_robot_through_the_wall(robot, scenario) -> None:
    settings = dataclasses.replace(scenario.wall, contact=False)
    plant = MicrorobotPlant(
        robot.a, robot.b, 1e-3, position0=(5 * MM, 0, 0), wall=WallModel(_tube(), robot, settings)
    )
    for _ in range(300):
        plant.step(np.array([0.0, robot.u_max, 0.0]), np.zeros(3))
    assert plant.clearance < 0.0 and not plant.in_contact


def test_start_outside_the_lumen_is_refused(robot, scenario) -> None:
    wall = WallModel(_tube(0.2 * MM), robot, scenario.wall)  # narrower than the robot
    with pytest.raises(ValueError, match="does not fit in the lumen"):
        wall.check_start(np.array([5 * MM, 0.0, 0.0]))
    with pytest.raises(ValueError, match="does not fit"):
        MicrorobotPlant(robot.a, robot.b, 1e-3, position0=(5 * MM, 0, 0), wall=wall)


def test_surface_forces_against_the_formulas(robot) -> None:
    s = WallSettings()
    gap = np.array([0.5e-9, 1e-9, 3e-9, 1e-6])
    d = np.maximum(gap, s.min_gap)
    vdw = s.hamaker_constant * robot.radius / (6 * d**2)
    kappa = 1 / s.debye_length
    edl = (
        4
        * math.pi
        * EPSILON_0
        * s.relative_permittivity
        * robot.radius
        * kappa
        * s.zeta_robot
        * s.zeta_wall
        * np.exp(-kappa * d)
    )
    np.testing.assert_allclose(surface_forces(gap, robot, s), vdw - edl, rtol=1e-12)
    # Floored at min_gap, attraction wins at contact with the defaults, both vanish far away.
    assert surface_forces(0.0, robot, s) == surface_forces(s.min_gap, robot, s) > 0
    assert abs(surface_forces(1e-6, robot, s)) < 1e-12
    # Like charges repel: with no van der Waals the net force pushes away from the wall.
    assert surface_forces(1e-9, robot, dataclasses.replace(s, hamaker_constant=0.0)) < 0


def test_near_wall_acceleration_acts_along_the_normal(robot, scenario) -> None:
    settings = dataclasses.replace(scenario.wall, near_wall_forces=True)
    wall = WallModel(_tube(0.5 * MM), robot, settings)
    gap = 2e-9
    state = np.zeros((3, 2))
    state[:, 0] = [5 * MM, 0.5 * MM - robot.radius - gap, 0.0]
    acc = wall.near_wall_acceleration(state)
    expected = float(surface_forces(gap, robot, settings)) / robot.mass
    np.testing.assert_allclose(acc, [0.0, expected, 0.0], rtol=1e-9, atol=1e-18)
    off = WallModel(_tube(0.5 * MM), robot, scenario.wall)
    np.testing.assert_array_equal(off.near_wall_acceleration(state), np.zeros(3))


def test_simulation_in_the_phantom_keeps_the_robot_in_the_lumen(
    phantom, robot, scenario, default_gains
) -> None:
    # Up to the very tip of the finest branch, which is the robot's own diameter: contacts.
    reference = vessel_reference(phantom, "left_up_b", duration_s=20.0, rate_hz=1000.0)
    result = simulate(
        robot, scenario, default_gains, duration=20.0, reference=reference, phantom=phantom
    )
    clearance = -phantom.signed_distance(result.log.position) - robot.radius
    assert clearance.min() >= -1e-12
    assert result.wall.wall_contacts > 0
    again = wall_metrics(result.log.clearance, scenario.dt)
    assert again == result.wall
    # The same run without logs: the kernel's running sums give the same metrics.
    lean = simulate(
        robot,
        scenario,
        default_gains,
        duration=20.0,
        reference=reference,
        phantom=phantom,
        logs=False,
    )
    assert lean.log is None
    assert lean.wall == result.wall
    for key, value in result.metrics.as_dict().items():
        np.testing.assert_allclose(lean.metrics.as_dict()[key], value, rtol=1e-9, err_msg=key)


def test_a_fitting_reference_avoids_the_wall(phantom, robot, scenario, default_gains) -> None:
    reference = vessel_reference(
        phantom,
        "left_up_b",
        duration_s=20.0,
        rate_hz=1000.0,
        robot_radius=robot.radius,
        clearance=20e-6,
    )
    gap = -phantom.signed_distance(reference.p) - robot.radius
    assert gap.min() >= 20e-6 - 1e-9
    result = simulate(
        robot,
        scenario,
        default_gains,
        duration=20.0,
        reference=reference,
        phantom=phantom,
        logs=False,
    )
    assert result.wall.wall_contacts == 0 and result.wall.min_clearance_m > 0.0
    assert result.metrics.rms_error_m < 10e-6


def test_fitting_path_stops_where_the_robot_no_longer_fits() -> None:
    points = np.array([[0.0, 0, 0], [1 * MM, 0, 0], [2 * MM, 0, 0]])
    radii = np.array([0.4 * MM, 0.3 * MM, 0.2 * MM])
    path = fitting_path(points, radii, robot_radius=0.2 * MM, clearance=0.05 * MM, spacing=0.1 * MM)
    np.testing.assert_allclose(path[-1], [1.5 * MM, 0, 0], atol=1e-15)  # radius 0.25 mm there
    short = fitting_path(points, radii, robot_radius=0.2 * MM, clearance=0.062 * MM)
    np.testing.assert_allclose(short[-1], [1.35 * MM, 0, 0], atol=1e-15)  # last with room
    assert np.all(np.diff(path[:, 0]) <= 0.1 * MM + 1e-15)
    full = fitting_path(points, radii, spacing=0.1 * MM)
    np.testing.assert_allclose(full[-1], points[-1])
    with pytest.raises(ValueError, match="narrower than the robot"):
        fitting_path(points, radii, robot_radius=0.5 * MM)


def test_wall_section_of_the_scenario(tmp_path) -> None:
    text = (CONFIG_DIR / "scenario_paper.yaml").read_text()
    s = load_scenario(CONFIG_DIR / "scenario_paper.yaml")
    assert s.wall.contact and not s.wall.near_wall_forces
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("near_wall_forces: false", "near_wall_forces: maybe"))
    with pytest.raises(
        ConfigError, match=r"bad.yaml: wall.near_wall_forces: expected true or false"
    ):
        load_scenario(bad)
    bad.write_text(text.replace("min_gap: 1.0e-9", "min_gap: -1.0"))
    with pytest.raises(ConfigError, match=r"wall.min_gap: must be positive"):
        load_scenario(bad)
    absent = tmp_path / "absent.yaml"
    absent.write_text(text.split("\nwall:")[0] + "\n")
    assert load_scenario(absent).wall == WallSettings()
