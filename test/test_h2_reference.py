"""The 3D LQG references beside the certified design
(microrobot_control.experiments.h2_reference)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from conftest import one_line_error

from microrobot_control.cli import main
from microrobot_control.config import config_path
from microrobot_control.control.certificates import verify_gains
from microrobot_control.control.gains import read_gains
from microrobot_control.control.observer import observer_poles
from microrobot_control.experiments import h2_reference as h2
from microrobot_control.experiments.compare import lqr_gain
from microrobot_control.model import error_model, plant_model


@pytest.fixture(scope="module")
def design():
    return read_gains(config_path("gains.yaml"))


@pytest.fixture(scope="module")
def short(scenario):
    return dataclasses.replace(scenario, duration=3.0)


def test_kalman_gain_solves_the_filter_riccati_equation(robot, scenario):
    """With L = P C^T / r, P11 = L0 r and P12 = L1 r; the equation's (1, 2) entry gives
    P22 = r L1 (a + L0); its (1, 1) and (2, 2) entries must then vanish."""
    A, _, C = plant_model(robot.a)
    L = h2.kalman_gain(robot.a, scenario, 0)
    q = float(np.broadcast_to(scenario.uncertainty_bound, (3,))[0]) ** 2 * scenario.dt / 3.0
    r = scenario.noise_std**2 * scenario.dt
    p12 = L[1] * r
    P = np.array([[L[0] * r, p12], [p12, p12 * (robot.a + L[0])]])
    residual = A @ P + P @ A.T + q * np.diag([0.0, 1.0]) - P @ C.T @ C @ P / r
    np.testing.assert_allclose(residual / q, 0.0, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(P) > 0.0)
    poles = observer_poles(robot.a, np.tile(L, (3, 1)))
    assert (poles[:, :2] < 0.0).all()


def test_kalman_gain_follows_the_noise(robot, scenario):
    base = h2.kalman_gain(robot.a, scenario, 0)
    noisy = h2.kalman_gain(robot.a, dataclasses.replace(scenario, noise_std=50e-6), 0)
    rough = h2.kalman_gain(
        robot.a, dataclasses.replace(scenario, uncertainty_bound=np.full(3, 10.0)), 0
    )
    assert noisy[0] < base[0] < rough[0]  # more vision noise: slower; more D: faster


def test_lqg_gains_replace_only_the_gains(design):
    L = 1.5 * design.L  # another stable observer
    gains = h2.lqg_gains(design, e_max=2e-4, i_max=2e-6, L=L)
    for ax, new in zip(design.axes, gains.axes, strict=True):
        settings = {"e_max": 2e-4, "i_max": 2e-6, "u_bar_max": ax.u_bar_max}
        np.testing.assert_allclose(new.K, lqr_gain(design.a, settings))
        np.testing.assert_array_equal(new.L, 1.5 * ax.L)
    assert gains.certified_delay > 0.0
    assert (gains.a, gains.b, gains.u_max) == (design.a, design.b, design.u_max)
    checks = verify_gains(gains)
    assert all(c.ok for c in checks), [c.name for c in checks if not c.ok]
    for ax in gains.axes:  # the decay certified is half the slowest pole's
        A, B, _ = error_model(design.a)
        slowest = -np.linalg.eigvals(A - B @ ax.K.reshape(1, 3)).real.max()
        assert ax.alpha == pytest.approx(h2.DECAY_SHARE * slowest)
    uncertified = h2.lqg_gains(design, e_max=2e-4, i_max=2e-6, L=L, certify=False)
    assert not all(c.ok for c in verify_gains(uncertified))  # the design's Xc: not these gains
    same_observer = h2.lqg_gains(design, e_max=2e-4, i_max=2e-6)
    np.testing.assert_array_equal(same_observer.L, design.L)


def test_h2_reference_table(robot, short, design):
    result = h2.h2_reference(robot, short, design, seeds=(1,))
    assert list(result["controllers"]) == ["design", *h2.REFERENCES]
    allowed = result["controllers"]["design"]["saturated_fraction"]
    for name in h2.REFERENCES:
        c = result["controllers"][name]
        assert c["saturated_fraction"] <= allowed
        assert c["e_max_m"] in h2.E_MAX_GRID and c["i_max_ms"] in h2.I_MAX_GRID
        expected = result["controllers"]["design"]["rms_error_mean_m"] / c["rms_error_mean_m"]
        assert result["ratio"][name] == pytest.approx(expected)
    gains = result["gains"]
    np.testing.assert_array_equal(gains["lqg_design_observer"].L, design.L)
    kalman = np.stack([h2.kalman_gain(design.a, short, i) for i in range(3)])
    np.testing.assert_array_equal(gains["lqg_kalman"].L, kalman)
    assert not np.allclose(gains["lqg_kalman"].K, design.K)


def test_cmd_writes_gains_the_graph_can_read(tmp_path, capsys, short):
    import yaml

    scenario_file = tmp_path / "scenario.yaml"
    text = config_path("scenario_paper.yaml").read_text().replace("duration: 60.0", "duration: 3.0")
    scenario_file.write_text(text)
    args = ["h2-reference", "--scenario", str(scenario_file), "--json", str(tmp_path / "h2.json")]
    assert main([*args, "--write-gains", str(tmp_path / "g")]) == 0
    out = capsys.readouterr().out
    assert "design RMS / lqg_kalman RMS" in out
    data = json.loads((tmp_path / "h2.json").read_text())
    for name in h2.REFERENCES:
        path = tmp_path / "g" / f"gains_{name}.yaml"
        assert "an LQG reference, not an LMI design" in path.read_text().splitlines()[0]
        gains = read_gains(path)
        np.testing.assert_allclose(gains.axes[0].K, data["controllers"][name]["K_x"])
        assert yaml.safe_load(path.read_text())["controller"]["ros__parameters"]["u_max"] > 0
        # the certificates are the LQG gains' own: verify (and so the nodes) accept them
        assert main(["verify", str(path)]) == 0


def test_a_scenario_without_noise_has_no_kalman_gain(robot, scenario, tmp_path, capsys):
    with pytest.raises(h2.H2ReferenceError, match="needs vision noise"):
        h2.kalman_gain(robot.a, dataclasses.replace(scenario, noise_std=0.0), 0)
    quiet = tmp_path / "scenario.yaml"
    text = config_path("scenario_paper.yaml").read_text()
    quiet.write_text(text.replace("noise_std: 5.0e-6", "noise_std: 0.0"))
    assert main(["h2-reference", "--scenario", str(quiet)]) == 2
    assert "needs vision noise" in one_line_error(capsys.readouterr().err)


def test_lqg_of_a_design_without_an_input_budget(design):
    bare = dataclasses.replace(
        design, axes=tuple(dataclasses.replace(ax, u_bar_max=None) for ax in design.axes)
    )
    gains = h2.lqg_gains(bare, e_max=2e-4, i_max=2e-6)
    for ax in gains.axes:  # the coils' whole authority, as the LQR's scale and the bound held
        assert ax.u_bar_max == pytest.approx(design.b * design.u_max)
    assert all(c.ok for c in verify_gains(gains))
