"""Robot parameters (Table 1), the per-axis models and their discretisation, config validation."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from microrobot_control.config import load_robot, load_scenario, parse_yaml
from microrobot_control.control.design import load_design
from microrobot_control.errors import ConfigError
from microrobot_control.model import error_model, plant_model, zoh

# ---------------------------------------------------------------------------------------------
# Table 1 and the derived quantities docs/design.md prints


def test_table1_inputs(robot):
    np.testing.assert_allclose(
        [robot.viscosity, robot.radius, robot.mass, robot.magnetization, robot.max_force],
        [16e-3, 2.5e-4, 4.9087e-7, 1.95e6, 1e-5],
        rtol=1e-12,
    )


def test_derived_quantities_match_reference(robot):
    # Each to half a unit of the last digit docs/design.md prints.
    np.testing.assert_allclose(robot.volume, 6.545e-11, atol=0.0005e-11)
    np.testing.assert_allclose(robot.density, 7500.0, rtol=1e-3)
    np.testing.assert_allclose(robot.a, 153.60, atol=0.005)
    np.testing.assert_allclose(robot.b, 260.0, atol=0.05)
    np.testing.assert_allclose(robot.u_max, 0.07835, atol=0.000005)
    np.testing.assert_allclose(robot.accel_max, 20.37, atol=0.005)
    np.testing.assert_allclose(1.0 / robot.a, 6.5e-3, atol=0.05e-3)  # drag time constant


def test_derived_quantities_follow_the_formulas(robot):
    np.testing.assert_allclose(robot.volume, 4.0 / 3.0 * math.pi * robot.radius**3, rtol=1e-14)
    np.testing.assert_allclose(
        robot.a, 6.0 * math.pi * robot.viscosity * robot.radius / robot.mass, rtol=1e-14
    )
    np.testing.assert_allclose(robot.b, robot.magnetization / robot.density, rtol=1e-14)
    # The force limit is reached at u_max, whether written V M u or m b u.
    np.testing.assert_allclose(
        robot.volume * robot.magnetization * robot.u_max, robot.max_force, rtol=1e-12
    )
    np.testing.assert_allclose(robot.mass * robot.b * robot.u_max, robot.max_force, rtol=1e-12)


# ---------------------------------------------------------------------------------------------
# Models


def test_plant_model_matrices(robot):
    A, B, C = plant_model(robot.a)
    np.testing.assert_array_equal(A, [[0.0, 1.0], [0.0, -robot.a]])
    np.testing.assert_array_equal(B, [[0.0], [1.0]])
    np.testing.assert_array_equal(C, [[1.0, 0.0]])


def test_error_model_matrices(robot):
    A, B, E = error_model(robot.a)
    np.testing.assert_array_equal(A, [[0.0, 1.0, 0.0], [0.0, -robot.a, 0.0], [1.0, 0.0, 0.0]])
    np.testing.assert_array_equal(B, [[0.0], [1.0], [0.0]])
    np.testing.assert_array_equal(E, [[0.0], [1.0], [0.0]])


@pytest.mark.parametrize("a", [0.0, -1.0, math.inf, math.nan])
def test_models_reject_bad_drag(a):
    with pytest.raises(ValueError, match="drag coefficient"):
        plant_model(a)
    with pytest.raises(ValueError, match="drag coefficient"):
        error_model(a)


@pytest.mark.parametrize("dt", [1e-3, 0.05, 1.0])
def test_zoh_double_integrator(dt):
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    Ad, Bd = zoh(A, [0.0, 1.0], dt)  # a 1-D B is one input column
    np.testing.assert_allclose(Ad, [[1.0, dt], [0.0, 1.0]], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(Bd, [[dt**2 / 2.0], [dt]], rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize("dt", [1e-4, 1e-3, 0.02])
def test_zoh_drag_model(robot, dt):
    a = robot.a
    A, B, _ = plant_model(a)
    Ad, Bd = zoh(A, B, dt)
    decay = math.exp(-a * dt)
    np.testing.assert_allclose(Ad, [[1.0, (1.0 - decay) / a], [0.0, decay]], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(
        Bd, [[(dt - (1.0 - decay) / a) / a], [(1.0 - decay) / a]], rtol=1e-9, atol=1e-18
    )


def test_zoh_rejects_bad_input():
    A = np.eye(2)
    with pytest.raises(ValueError, match="sample period"):
        zoh(A, [0.0, 1.0], 0.0)
    with pytest.raises(ValueError, match="sample period"):
        zoh(A, [0.0, 1.0], -1e-3)
    with pytest.raises(ValueError, match="incompatible shapes"):
        zoh(A, [0.0, 1.0, 0.0], 1e-3)


# ---------------------------------------------------------------------------------------------
# YAML numbers


@pytest.mark.parametrize(
    ("text", "value"),
    [("1.95e6", 1.95e6), ("1e-3", 1e-3), ("2E5", 2e5), ("-4e2", -400.0), ("1.0e-4", 1e-4)],
)
def test_exponent_without_sign_or_dot_is_a_float(text, value):
    parsed = parse_yaml(f"x: {text}")["x"]
    assert isinstance(parsed, float)
    assert parsed == value


def test_robot_file_with_plain_exponents(tmp_path):
    path = tmp_path / "robot.yaml"
    path.write_text(
        "viscosity: 16e-3\nradius: 2.5e-4\nmass: 4.9087e-7\nmagnetization: 1.95e6\n"
        "max_force: 1e-5\n",
        encoding="utf-8",
    )
    robot = load_robot(path)
    assert robot.magnetization == 1.95e6
    assert robot.viscosity == 16e-3
    assert robot.max_force == 1e-5


# ---------------------------------------------------------------------------------------------
# Bad robot and scenario files: every error names the file and the key


def _assert_config_error(excinfo: pytest.ExceptionInfo, path: Path, key: str | None) -> None:
    err = excinfo.value
    message = str(err)
    assert err.path == str(path)
    assert str(path) in message
    assert "\n" not in message
    if key is not None:
        assert err.key == key
        assert key in message


def test_missing_file(tmp_path):
    path = tmp_path / "absent.yaml"
    with pytest.raises(ConfigError, match="not found") as excinfo:
        load_robot(path)
    _assert_config_error(excinfo, path, None)


@pytest.mark.parametrize("text", ["viscosity: [1.0,\n", "radius: 1\n  mass: 2\n", "a: 'b\n"])
def test_malformed_yaml(tmp_path, text):
    path = tmp_path / "robot.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match="malformed YAML") as excinfo:
        load_robot(path)
    _assert_config_error(excinfo, path, None)


@pytest.mark.parametrize("text", ["", "- 1\n- 2\n", "just a string\n"])
def test_top_level_not_a_mapping(tmp_path, text):
    path = tmp_path / "robot.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match="mapping") as excinfo:
        load_robot(path)
    _assert_config_error(excinfo, path, None)


@pytest.mark.parametrize(
    ("changes", "drop", "key", "match"),
    [
        ({}, ["mass"], "mass", "missing key"),
        ({"radius": "abc"}, [], "radius", "expected a number"),
        ({"radius": True}, [], "radius", "expected a number"),
        ({"radius": None}, [], "radius", "expected a number"),
        ({"radius": [2.5e-4, 1.0]}, [], "radius", "expected a number"),
        ({"radius": -1}, [], "radius", "must be positive"),
        ({"radius": 0}, [], "radius", "must be positive"),
        ({"viscosity": -16e-3}, [], "viscosity", "must be positive"),
        ({"max_force": 0.0}, [], "max_force", "must be positive"),
        ({"mass": float("inf")}, [], "mass", "finite"),
    ],
)
def test_bad_robot_file(config_variant: Callable[..., Path], changes, drop, key, match):
    path = config_variant("robot.yaml", changes, drop)
    with pytest.raises(ConfigError, match=match) as excinfo:
        load_robot(path)
    _assert_config_error(excinfo, path, key)


@pytest.mark.parametrize(
    ("changes", "drop", "key", "match"),
    [
        ({"gravity": [0.0, 9.81]}, [], "gravity", "list of 3 numbers"),
        ({"gravity": [0.0, 0.0, 9.81, 0.0]}, [], "gravity", "list of 3 numbers"),
        ({"gravity": [0.0, "down", 9.81]}, [], "gravity", "list of 3 numbers"),
        ({"disturbance.amplitude": [9.0, 8.0]}, [], "disturbance.amplitude", "list of 3"),
        ({"disturbance.amplitude": [9.0, -8.0, 4.0]}, [], "disturbance.amplitude", "negative"),
        (
            {"disturbance.uncertainty_bound": [1.0, 2.0]},
            [],
            "disturbance.uncertainty_bound",
            "list of 3",
        ),
        ({"vision.noise_std": "5 um"}, [], "vision.noise_std", "expected a number"),
        ({"sample_rate": -1000.0}, [], "sample_rate", "must be positive"),
        ({"seed": 1.5}, [], "seed", "expected an integer"),
        ({"settle_time": 1e3}, [], "settle_time", "shorter than duration"),
        ({}, ["initial_state.position"], "initial_state.position", "missing key"),
        ({}, ["vision"], "vision", "missing section"),
        ({"disturbance": 3.0}, [], "disturbance", "expected a mapping"),
    ],
)
def test_bad_scenario_file(config_variant: Callable[..., Path], changes, drop, key, match):
    path = config_variant("scenario_paper.yaml", changes, drop)
    with pytest.raises(ConfigError, match=match) as excinfo:
        load_scenario(path)
    _assert_config_error(excinfo, path, key)


@pytest.mark.parametrize(
    ("changes", "drop", "key", "match"),
    [
        ({"formulation": "robust"}, [], "formulation", "'weighted' or 'paper'"),
        ({"controller.lambda_": [1.0, 1.0]}, [], "controller.lambda_", "list of 3"),
        ({"controller.lambda_": -1.0}, [], "controller.lambda_", "must be positive"),
        ({"observer.mu": "fast"}, [], "observer.mu", "expected a number"),
        ({"controller.feed_gravity": "yes"}, [], "controller.feed_gravity", "true or false"),
        ({}, ["controller.initial_error"], "controller.initial_error", "missing key"),
    ],
)
def test_bad_design_file(config_variant: Callable[..., Path], scenario, changes, drop, key, match):
    path = config_variant("design.yaml", changes, drop)
    with pytest.raises(ConfigError, match=match) as excinfo:
        load_design(path, scenario)
    _assert_config_error(excinfo, path, key)


def test_bundled_scenario_is_table2(scenario):
    np.testing.assert_allclose(scenario.position0, [1e-3, 1e-3, 2.5e-3])
    np.testing.assert_allclose(scenario.velocity0, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(scenario.observer_position0, [1e-3, 1e-3, 2e-3])
    np.testing.assert_allclose(scenario.gravity, [0.0, 0.0, 9.81])
    np.testing.assert_allclose(scenario.amplitude, [9.0, 8.0, 4.0])
    np.testing.assert_allclose(scenario.omega, [0.5, 0.6, 0.7])
