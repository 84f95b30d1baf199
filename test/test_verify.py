"""The numpy verifier and the gains file: the paper's printed gains, round trips, tampering."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml

from microrobot_control.config import AXES, parse_yaml
from microrobot_control.control.certificates import format_table, summarize, verify_gains
from microrobot_control.control.gains import read_gains, write_gains
from microrobot_control.errors import ConfigError
from microrobot_control.model import error_model

CTL = "controller.ros__parameters"
OBS = "observer.ros__parameters"


def _check(checks, axis: str, prefix: str):
    (found,) = [c for c in checks if c.axis == axis and c.name.startswith(prefix)]
    return found


# ---------------------------------------------------------------------------------------------
# The paper's printed gains (config/paper_gains.yaml)


def test_printed_gains_observer_certificate_holds(printed_gains):
    checks = verify_gains(printed_gains)
    assert all(c.ok for c in checks if c.group == "observer")
    lmi25 = _check(checks, "x", "LMI 25")
    np.testing.assert_allclose(lmi25.value, -1.84, atol=0.01)
    # Theorem 1 with the printed L and Po: every pole left of -mu/2.
    for c in checks:
        if c.name == "poles left of -mu/2":
            assert c.value < 0.0


def test_printed_gains_controller_certificate_fails(printed_gains):
    checks = verify_gains(printed_gains)
    assert summarize(checks)["controller"] is False
    assert summarize(checks)["observer"] is True
    for axis in AXES:
        lmi38 = _check(checks, axis, "LMI 38")
        assert not lmi38.ok
        assert 3.7 < lmi38.value < 3.85, lmi38.value
    assert "FAIL" in format_table(checks)


def test_printed_gains_closed_loop_poles(printed_gains):
    A, B, _ = error_model(printed_gains.a)
    K_x = printed_gains.axes[0].K
    np.testing.assert_array_equal(K_x, [30.1626, 0.3218, 4.0671])
    poles = np.sort_complex(np.linalg.eigvals(A - B @ K_x.reshape(1, 3)))
    np.testing.assert_allclose(poles, [-153.7, -0.098 - 0.130j, -0.098 + 0.130j], atol=0.05)
    np.testing.assert_allclose(poles[1:], [-0.098 - 0.130j, -0.098 + 0.130j], atol=1e-3)


def test_printed_gains_model_matches_robot(printed_gains, robot):
    np.testing.assert_allclose(printed_gains.a, robot.a, rtol=1e-12)
    np.testing.assert_allclose(printed_gains.b, robot.b, rtol=1e-12)
    np.testing.assert_allclose(printed_gains.u_max, robot.u_max, rtol=1e-12)


# ---------------------------------------------------------------------------------------------
# Round trip


def _assert_same_gains(expected, actual) -> None:
    for field in ("a", "b", "u_max", "sample_period", "feed_gravity", "formulation"):
        assert getattr(actual, field) == getattr(expected, field), field
    for ax_expected, ax_actual in zip(expected.axes, actual.axes, strict=True):
        for field in dataclasses.fields(ax_expected):
            np.testing.assert_array_equal(
                getattr(ax_actual, field.name), getattr(ax_expected, field.name), err_msg=field.name
            )


@pytest.mark.parametrize("which", ["default_gains", "paper_design", "printed_gains"])
def test_gains_round_trip_full_precision(request, tmp_path, which):
    gains = request.getfixturevalue(which)
    if isinstance(gains, tuple):
        gains = gains[0]
    path = tmp_path / "gains.yaml"
    write_gains(path, gains, header="a header\n\nsecond line")
    text = path.read_text(encoding="utf-8")
    assert text.startswith("# a header\n#\n# second line\n")
    back = read_gains(path)
    assert back.source == str(path)
    _assert_same_gains(gains, back)
    # And the file is a ROS 2 parameter file: two nodes, each with ros__parameters.
    data = yaml.safe_load(text)
    assert set(data) == {"controller", "observer"}
    assert set(data["controller"]) == {"ros__parameters"}
    assert set(data["observer"]) == {"ros__parameters"}


# ---------------------------------------------------------------------------------------------
# Tampering with a verified file


def _tamper(path: Path, out: Path, edit: Callable[[dict, dict], None]) -> Path:
    data = parse_yaml(path.read_text(encoding="utf-8"))
    edit(data["controller"]["ros__parameters"], data["observer"]["ros__parameters"])
    out.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return out


def _scale(key: str, factor: float, section: str = "ctl"):
    def edit(ctl: dict, obs: dict) -> None:
        params = ctl if section == "ctl" else obs
        params[key] = [factor * v for v in params[key]]

    return edit


def _flip(key: str, *indices: int, section: str = "ctl"):
    def edit(ctl: dict, obs: dict) -> None:
        params = ctl if section == "ctl" else obs
        values = list(params[key])
        for i in indices:
            values[i] = -values[i]
        params[key] = values

    return edit


def _set(key: str, value: float, section: str = "ctl"):
    def edit(ctl: dict, obs: dict) -> None:
        (ctl if section == "ctl" else obs)[key] = value

    return edit


@pytest.mark.parametrize(
    ("edit", "group"),
    [
        (_scale("K_x", 100.0), "controller"),
        (_scale("K_z", 0.01), "controller"),
        (_flip("K_y", 0), "controller"),
        (_flip("Xc_x", 0), "controller"),
        (_flip("Xc_x", 4), "controller"),
        (_flip("Xc_y", 1, 3), "controller"),  # an off-diagonal pair: still symmetric
        (_flip("Xc_z", 2, 6), "controller"),
        (_set("lambda_x", 1e-3), "controller"),
        (_set("u_bar_max_y", 0.1), "controller"),
        (_set("alpha_z", 1000.0), "controller"),
        (_scale("L_x", 0.01, "obs"), "observer"),
        (_flip("Po_y", 0, section="obs"), "observer"),
        (_set("mu_z", 1e5, "obs"), "observer"),
    ],
)
def test_tampered_file_fails_verification(tmp_path, default_gains, edit, group):
    good = tmp_path / "good.yaml"
    write_gains(good, default_gains)
    assert all(summarize(verify_gains(read_gains(good))).values())
    bad = _tamper(good, tmp_path / "bad.yaml", edit)
    groups = summarize(verify_gains(read_gains(bad)))
    assert groups[group] is False, groups


# ---------------------------------------------------------------------------------------------
# Malformed gains files


def _drop(key: str, section: str = "ctl"):
    def edit(ctl: dict, obs: dict) -> None:
        del (ctl if section == "ctl" else obs)[key]

    return edit


def _assign(key: str, value, section: str = "ctl"):
    def edit(ctl: dict, obs: dict) -> None:
        (ctl if section == "ctl" else obs)[key] = value

    return edit


@pytest.mark.parametrize(
    ("edit", "key", "match"),
    [
        (_drop("lambda_x"), f"{CTL}.lambda_x", "missing key"),
        (_drop("K_z"), f"{CTL}.K_z", "missing key"),
        (_drop("L_y", "obs"), f"{OBS}.L_y", "missing key"),
        (_drop("u_max"), f"{CTL}.u_max", "missing key"),
        (_assign("K_y", [1.0, 2.0]), f"{CTL}.K_y", "list of 3 numbers"),
        (_assign("Xc_z", [1.0] * 8), f"{CTL}.Xc_z", "list of 9 numbers"),
        (_assign("Po_x", [1.0, 0.0, 0.0], "obs"), f"{OBS}.Po_x", "list of 4 numbers"),
        (_assign("K_x", [1.0, "two", 3.0]), f"{CTL}.K_x", "list of 3 numbers"),
        (_assign("lambda_y", "small"), f"{CTL}.lambda_y", "expected a number"),
        (_assign("mu_x", -1.0, "obs"), f"{OBS}.mu_x", "must be positive"),
        (_assign("a", 150.0, "obs"), f"{OBS}.a", "differs"),
        (_assign("formulation", "other"), f"{CTL}.formulation", "'weighted' or 'paper'"),
        (_assign("feed_gravity", 1), f"{CTL}.feed_gravity", "true or false"),
    ],
)
def test_malformed_gains_file_names_the_key(tmp_path, default_gains, edit, key, match):
    good = tmp_path / "good.yaml"
    write_gains(good, default_gains)
    bad = _tamper(good, tmp_path / "bad.yaml", edit)
    with pytest.raises(ConfigError, match=match) as excinfo:
        read_gains(bad)
    assert excinfo.value.path == str(bad)
    assert excinfo.value.key == key
    assert str(bad) in str(excinfo.value)
    assert key in str(excinfo.value)


@pytest.mark.parametrize("section", ["controller", "observer"])
def test_gains_file_missing_section(tmp_path, default_gains, section):
    good = tmp_path / "good.yaml"
    write_gains(good, default_gains)
    data = parse_yaml(good.read_text(encoding="utf-8"))
    del data[section]
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data), encoding="utf-8")
    with pytest.raises(ConfigError, match="missing section") as excinfo:
        read_gains(bad)
    assert excinfo.value.key == section
    assert excinfo.value.path == str(bad)
