"""The 1D comparison of Sec. 4.1 (microrobot_control.experiments.compare): LMI designs, GPC, PID and
LQG."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from microrobot_control.experiments.compare import (
    CONTROLLERS,
    GPC,
    GPC_SETTINGS,
    METRICS,
    MOVES,
    cmd_compare,
    reference_1d,
    run_comparison,
)
from microrobot_control.model import plant_model, zoh


@pytest.fixture(scope="module")
def result(robot, scenario):
    return run_comparison(seed=0, robot=robot, scenario=scenario)


def test_json_shape(result):
    assert set(result) == {"controllers"}
    assert list(result["controllers"]) == list(CONTROLLERS)
    for metrics in result["controllers"].values():
        assert set(metrics) == set(METRICS)
        assert all(isinstance(v, float) and np.isfinite(v) for v in metrics.values())
    assert json.loads(json.dumps(result)) == result


@pytest.mark.parametrize("name", CONTROLLERS)
def test_force_limit(result, robot, name):
    assert robot.max_force == pytest.approx(1.0e-5)
    assert result["controllers"][name]["peak_force_N"] <= 1.0e-5 * (1.0 + 1.0e-9)


def test_gpc_tuned_to_the_force_limit(result):
    assert result["controllers"]["gpc"]["saturated_fraction"] == 0.0


def test_lmi_min_lambda_no_overshoot(result):
    assert result["controllers"]["lmi_min_lambda"]["overshoot_m"] <= 5.0e-6


def test_lmi_min_lambda_against_the_baselines(result):
    # Every controller tuned by the same rule (lowest RMS on this case within the force limit,
    # over a small grid of its own settings): the LMI design beats GPC and PID; LQR on the same
    # observer stays a little ahead (the LMI's attenuation objective is not the RMS error). The
    # paper's unweighted formulation is orders of magnitude behind.
    c = result["controllers"]
    assert c["lmi_min_lambda"]["rms_error_m"] < c["gpc"]["rms_error_m"]
    assert c["lmi_min_lambda"]["rms_error_m"] < c["pid"]["rms_error_m"]
    assert c["lmi_min_lambda"]["rms_error_m"] < 1.05 * c["lqg"]["rms_error_m"]
    assert c["lmi_paper_lambda"]["rms_error_m"] > 100 * c["lmi_min_lambda"]["rms_error_m"]


def test_reproducible_for_a_seed(result, robot, scenario):
    assert run_comparison(seed=0, robot=robot, scenario=scenario) == result
    other = run_comparison(seed=1, robot=robot, scenario=scenario)
    assert other != result
    for name in CONTROLLERS:
        assert (
            other["controllers"][name]["rms_error_m"] != result["controllers"][name]["rms_error_m"]
        )


def test_reference_is_smooth_and_documented():
    t = np.arange(20001) * 1e-3
    p, v, a = reference_1d(t)
    assert p[0] == 0.0 and v[0] == 0.0 and a[0] == 0.0
    assert np.max(p) == pytest.approx(MOVES[0][3])
    assert p[-1] == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_allclose(np.gradient(p, t), v, atol=1e-7)
    np.testing.assert_allclose(np.gradient(v, t), a, atol=1e-5)


def test_gpc_free_response_matches_the_discretised_plant(robot, scenario):
    """From a random input history, the CARIMA free response equals the plant held at u(t-1)."""
    dt = scenario.dt
    gpc = GPC(robot.a, robot.b, dt, robot.u_max, **GPC_SETTINGS)
    A, B, _ = plant_model(robot.a)
    Ad, Bd = zoh(A, B, dt)
    rng = np.random.default_rng(7)
    u = rng.uniform(-robot.u_max, robot.u_max, 40)
    x = np.zeros(2)
    y = []
    for uk in u:  # y(k) is measured before u(k) is applied
        y.append(x[0])
        x = Ad @ x + Bd[:, 0] * robot.b * uk
    y.append(x[0])  # y(t), t = len(u): the newest measurement
    y_past = np.array([y[-1], y[-2], y[-3]])
    du_past = u[-1] - u[-2]
    direct = []
    for _ in range(gpc.N2):  # future increments zero: u held at u(t-1)
        x = Ad @ x + Bd[:, 0] * robot.b * u[-1]
        direct.append(x[0])
    direct = np.array(direct)
    scale = np.max(np.abs(direct))
    assert scale > 1e-6
    for predicted in (gpc.free_response(y_past, du_past), gpc.predict_free(y_past, du_past)):
        np.testing.assert_allclose(predicted, direct, rtol=0.0, atol=1e-12 * scale)


def test_gpc_step_response_and_bound(robot, scenario):
    gpc = GPC(robot.a, robot.b, scenario.dt, robot.u_max, **GPC_SETTINGS)
    # g_j: unit step of u from rest; its slope tends to b / a dt per sample (the drag limit).
    slope = gpc.g[-1] - gpc.g[-2]
    assert slope == pytest.approx(robot.b / robot.a * scenario.dt, rel=1e-3)
    requested, applied = gpc.step(0.0, np.full(gpc.N2 - gpc.N1 + 1, 1.0))  # 1 m away
    assert requested > robot.u_max and applied == robot.u_max
    assert gpc.du_past == robot.u_max  # the applied increment is remembered, not the request


def test_cmd_compare_writes_json_and_figures(tmp_path, capsys):
    args = SimpleNamespace(
        robot=None, scenario=None, seed=0, json=str(tmp_path / "c.json"), out=str(tmp_path / "f")
    )
    assert cmd_compare(args) == 0
    text = capsys.readouterr().out
    assert all(name in text for name in CONTROLLERS)
    data = json.loads((tmp_path / "c.json").read_text())
    assert list(data["controllers"]) == list(CONTROLLERS)
    for name in ("compare_positions.png", "compare_errors.png"):
        png = (tmp_path / "f" / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
