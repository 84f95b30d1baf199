"""The robustness campaign (microrobot_control.experiments.robustness): cases, the baselines'
kernel, the statistics and ``microrobot compare --montecarlo``."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from conftest import one_line_error

from microrobot_control.cli import main
from microrobot_control.experiments import compare
from microrobot_control.experiments import robustness as rb
from microrobot_control.kernels import GPC_DU1, GPC_DU2, GPC_Y0, GPC_Y2, gpc_predict
from microrobot_control.world.timing import TimingModel

PINNED = {name: (nominal, nominal) for name, (nominal, _, _) in rb.AXES.items()}


@pytest.fixture(scope="module")
def controllers(robot, scenario):
    return rb.tuned_controllers(robot, scenario)


def _run(name, controllers, robot, scenario, case, duration=4.0):
    """One controller on one case, in this process, as a campaign's worker runs it."""
    from microrobot_control.experiments.simulation import simulate

    s1 = rb.scenario_1d(scenario)
    n = int(round(duration / s1.dt))
    extra = int(compare.GPC_SETTINGS["N2"]) + 100
    ref_x = compare.reference_1d(np.arange(n + extra) * s1.dt)
    signals = rb.case_signals(s1, n, case)
    true = rb.case_robot(robot, case)
    controller = controllers[name]
    if isinstance(controller, rb.Baseline):
        return rb.run_baseline(
            controller, true, s1, signals=signals, reference_x=ref_x, timing=rb.case_timing(case)
        )
    ref3 = tuple(np.column_stack([r[:n], np.zeros(n), np.zeros(n)]) for r in ref_x)
    return simulate(
        true,
        s1,
        controller,
        duration=duration,
        signals=signals,
        reference_samples=ref3,
        logs=False,
        timing=rb.case_timing(case),
    ).metrics


# ---------------------------------------------------------------------------------------------
# Cases


def test_a_case_depends_only_on_seed_and_index():
    ranges = rb.check_ranges({})
    a = rb.draw_case(3, 7, ranges, 20.0, 1.0)
    assert a == rb.draw_case(3, 7, ranges, 20.0, 1.0)
    assert a != rb.draw_case(3, 8, ranges, 20.0, 1.0)
    assert a != rb.draw_case(4, 7, ranges, 20.0, 1.0)
    assert a != rb.draw_case(3, 7, ranges, 20.0, 1.0, attempt=1)


def test_draws_lie_in_their_ranges():
    ranges = rb.check_ranges({})
    cases = [rb.draw_case(0, i, ranges, 20.0, 1.0) for i in range(400)]
    for name, (lo, hi) in ranges.items():
        values = np.array([c.values[name] for c in cases])
        assert values.min() >= lo and values.max() <= hi, name
        assert values.max() - values.min() > 0.8 * (hi - lo), name  # the whole range is drawn
    bursts = {c.values["drop_burst"] for c in cases}
    assert bursts == {1.0, 2.0, 3.0, 4.0, 5.0}
    for c in cases:
        assert 1.0 <= c.stall_start_s and c.stall_start_s + c.values["stall_s"] <= 20.0


def test_the_nominal_case_keeps_the_run_seed():
    case = rb.draw_case(0, 2, rb.check_ranges({}), 20.0, 1.0)
    nominal = case.nominal()
    assert nominal.run_seed == case.run_seed
    assert {k: v[0] for k, v in rb.AXES.items()} == dict(nominal.values)
    assert rb.case_timing(nominal).nominal


@pytest.mark.parametrize(
    "ranges, words",
    [
        ({"speed": (0, 1)}, "unknown perturbation 'speed'"),
        ({"latency_s": (0.01, 0.0)}, "low <= high"),
        ({"radius_factor": (0.0, 1.0)}, "factors must be > 0"),
        ({"jitter_s": (-1e-3, 0.0)}, "must be >= 0"),
        ({"drop_rate": (0.0, 1.0)}, "[0, 1)"),
        ({"drop_burst": (1.0, 2.5)}, "whole numbers"),
        ({"stall_s": (0.0, float("nan"))}, "finite"),
    ],
)
def test_bad_ranges_are_refused(ranges, words):
    with pytest.raises(rb.RobustnessError, match=None) as info:
        rb.check_ranges(ranges)
    assert words in str(info.value)


def test_signals_are_the_nominal_draws_scaled(scenario):
    s1 = rb.scenario_1d(scenario)
    case = rb.draw_case(0, 0, rb.check_ranges({}), 20.0, 1.0)
    w, noise = rb.case_signals(s1, 2000, case)
    w0, noise0 = rb.case_signals(s1, 2000, case.nominal())
    w1, n1 = compare.signals_1d(s1, 2000, case.run_seed)
    np.testing.assert_array_equal(w0[:, 0], w1)
    np.testing.assert_array_equal(noise0[:, 0], n1)
    np.testing.assert_array_equal(noise, noise0)  # the same vision noise
    assert not w[:, 1:].any() and not noise[:, 1:].any()  # x only
    t = np.arange(2000) * s1.dt
    sine = s1.amplitude[0] * np.sin(s1.omega[0] * t + s1.phase[0])
    f_a, f_u = case.values["amplitude_factor"], case.values["uncertainty_factor"]
    np.testing.assert_allclose(w[:, 0], f_a * sine + f_u * (w0[:, 0] - sine), atol=1e-12)


def test_authority_margin_and_drawing_again(robot, scenario):
    ranges = rb.check_ranges({})
    nominal = rb.draw_case(0, 0, ranges, 20.0, 1.0).nominal()
    assert rb.authority_margin(robot, scenario, nominal) > 5.0  # 20.4 - 9 - 1 - feed-forward
    beyond = dataclasses.replace(nominal, values={**nominal.values, "amplitude_factor": 3.0})
    assert rb.authority_margin(robot, scenario, beyond) < 0.0
    weak = dataclasses.replace(
        nominal, values={**nominal.values, "magnetization_factor": 0.7, "radius_factor": 1.3}
    )
    assert rb.authority_margin(robot, scenario, weak) < 0.0  # 0.455 x 20.4 m/s^2 < 10
    kept = [rb.sample_case(0, i, ranges, robot, scenario, 20.0) for i in range(40)]
    assert all(rb.authority_margin(robot, scenario, c) > 0.0 for c in kept)
    assert any(c.attempt > 0 for c in kept)  # some first draws were beyond authority
    first = rb.sample_case(0, 5, ranges, robot, scenario, 20.0, controllable_only=False)
    assert first == rb.draw_case(0, 5, ranges, 20.0, 1.0)
    pinned = rb.check_ranges({**PINNED, "amplitude_factor": (3.0, 3.0)})
    with pytest.raises(rb.RobustnessError, match="within the coils' authority"):
        rb.sample_case(0, 0, pinned, robot, scenario, 20.0)


# ---------------------------------------------------------------------------------------------
# The baselines' kernel


@pytest.mark.parametrize("name", ["pid", "gpc"])
def test_baseline_kernel_is_the_class_at_nominal_timing(name, controllers, robot, scenario):
    """At a frame every step without latency the kernel's loop runs the comparison's classes:
    the same metrics as compare's own loop on the same signals."""
    s1 = rb.scenario_1d(scenario)
    n = int(round(compare.DURATION / s1.dt))  # both moves: compare's metrics need them
    w, noise = compare.signals_1d(s1, n, 11)
    n2 = int(compare.GPC_SETTINGS["N2"])
    ref_ext = compare.reference_1d(np.arange(n + n2 + 1) * s1.dt)
    ref = tuple(r[:n] for r in ref_ext)
    if name == "pid":
        pid = compare.tuned_pid(robot, s1.dt)

        def step(k, y):
            return pid.step(y, ref[0][k], ref[1][k], ref[2][k])

    else:
        step = compare.gpc_loop(robot, s1, ref_ext[0], compare.GPC_SETTINGS)
    expected = compare.metrics_1d(
        compare.simulate_1d(step, robot, s1, w, noise), robot, settle_time=s1.settle_time
    )
    w3, noise3 = np.zeros((n, 3)), np.zeros((n, 3))
    w3[:, 0], noise3[:, 0] = w, noise
    got = rb.run_baseline(
        controllers[name],
        robot,
        s1,
        signals=(w3, noise3),
        reference_x=ref_ext,
        timing=TimingModel(),
    )
    assert got.rms_error_m == pytest.approx(expected["rms_error_m"], rel=1e-9)
    assert got.peak_force_N == pytest.approx(expected["peak_force_N"], rel=1e-9)
    assert got.saturated_fraction == expected["saturated_fraction"]


def test_gpc_predicts_a_lost_frame_with_its_model(robot, scenario):
    gpc = compare.GPC(robot.a, robot.b, scenario.dt, robot.u_max)
    rng = np.random.default_rng(1)
    reference = np.full(gpc.N2 - gpc.N1 + 1, 1e-4)
    for y in rng.normal(0.0, 1e-5, 5):
        gpc.step(float(y), reference)
    state = gpc.state
    # y(t+1) = free response from y(t..t-2) with du(t-1), plus the step response's g_1 du(t)
    free = gpc.free_response(state[GPC_Y0 : GPC_Y2 + 1], state[GPC_DU2])[0]
    expected = free + gpc.g[0] * state[GPC_DU1]
    assert gpc_predict(gpc.A_tilde, gpc.B, state) == pytest.approx(expected, rel=1e-12)


def test_prediction_over_the_latency(controllers, robot, scenario):
    """4 ms between exposure and actuation: the observer-based design predicts its estimate
    there and keeps its RMS within 3x nominal; PID, which does not, loses more than 10x."""
    case = rb.draw_case(0, 0, rb.check_ranges({}), 20.0, 1.0).nominal()
    late = dataclasses.replace(case, values={**case.values, "latency_s": 0.004})
    for name, bound in (("lmi_min_lambda", 3.0), ("pid", None)):
        nominal = _run(name, controllers, robot, scenario, case).rms_error_m
        delayed = _run(name, controllers, robot, scenario, late).rms_error_m
        if bound is None:
            assert delayed > 10.0 * nominal, (name, nominal, delayed)
        else:
            assert delayed < bound * nominal, (name, nominal, delayed)


def test_a_stall_beyond_the_coast_time_lets_every_controller_go(controllers, robot, scenario):
    """0.3 s without frames: after the 0.1 s coast time the coils are at zero for all of them,
    and the robot drifts by millimetres whatever the controller."""
    case = rb.draw_case(0, 0, rb.check_ranges({}), 20.0, 1.0).nominal()
    stalled = dataclasses.replace(case, values={**case.values, "stall_s": 0.3}, stall_start_s=2.0)
    for name in ("lmi_min_lambda", "lqg", "gpc", "pid"):
        m = _run(name, controllers, robot, scenario, stalled)
        assert m.max_error_m > 2e-3, name


# ---------------------------------------------------------------------------------------------
# The campaign


@pytest.fixture(scope="module")
def campaign(robot, scenario):
    return rb.run_robustness(
        runs=4, seed=2, robot=robot, scenario=scenario, duration=3.0, workers=2
    )


def test_campaign_is_the_same_on_one_worker(campaign, robot, scenario):
    alone = rb.run_robustness(
        runs=4, seed=2, robot=robot, scenario=scenario, duration=3.0, workers=1, chunk_size=3
    )
    assert alone.summary == campaign.summary
    for name in rb.CONTROLLERS:
        for value in rb.RUN_VALUES:
            np.testing.assert_array_equal(
                alone.perturbed[name][value], campaign.perturbed[name][value]
            )
            np.testing.assert_array_equal(alone.nominal[name][value], campaign.nominal[name][value])


def test_statistics_are_those_of_the_runs(campaign):
    assert list(campaign.summary) == list(rb.CONTROLLERS)
    for name, s in campaign.summary.items():
        assert list(s) == list(rb.STATISTICS)
        rms = campaign.perturbed[name]["rms_error_m"]
        nominal = float(np.median(campaign.nominal[name]["rms_error_m"]))
        assert s["nominal_rms_error_m"] == nominal
        assert s["median_rms_error_m"] == float(np.median(rms))
        assert s["worst_rms_error_m"] == float(np.max(rms))
        assert s["p95_rms_error_m"] == float(np.percentile(rms, 95))
        runaway = campaign.perturbed[name]["runaway"] > 0.0
        assert s["runaway_fraction"] == float(np.mean(runaway))
        assert s["runaway_controllable_fraction"] == s["runaway_fraction"]  # all controllable
        assert s["within_2x_fraction"] == float(np.mean(rms <= 2 * nominal))
        sat = campaign.perturbed[name]["saturated_fraction"]
        assert s["saturating_fraction"] == float(np.mean(sat > rb.SATURATING))
    # the paper's unweighted design runs away even at the nominal point (compare: 111 mm)
    assert campaign.summary["lmi_paper_lambda"]["runaway_fraction"] == 1.0
    assert campaign.summary["lmi_min_lambda"]["nominal_rms_error_m"] < 10e-6
    assert (campaign.authority_margin_mps2 > 0.0).all()
    assert 0.0 < campaign.controllable_share <= 1.0


def test_perturbations_cost_accuracy(campaign):
    """A perturbed case is no better than its nominal run, controller by controller, in the
    median (each case has latency, jitter, losses and a stall on top of the mismatch)."""
    for name in ("lmi_min_lambda", "lqg", "gpc", "pid", "lmi_realtime"):
        s = campaign.summary[name]
        assert s["median_rms_error_m"] > s["nominal_rms_error_m"], name


def test_json_and_figure(campaign, tmp_path):
    path = rb.write_json(campaign, tmp_path / "r.json")
    data = json.loads(path.read_text())
    assert list(data["controllers"]) == list(rb.CONTROLLERS)
    for name, s in data["controllers"].items():
        for key in (
            "median_rms_error_m",
            "p95_rms_error_m",
            "worst_rms_error_m",
            "within_2x_fraction",
            "runaway_fraction",
        ):
            assert isinstance(s[key], float), (name, key)
    assert len(data["runs"]["draws"]["latency_s"]) == 4
    assert len(data["runs"]["perturbed"]["pid"]["rms_error_m"]) == 4
    assert data["settings"]["ranges"]["latency_s"] == list(rb.DEFAULT_RANGES["latency_s"])
    png = rb.write_figure(campaign, tmp_path / "fig").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_beyond_authority_every_controller_runs_away(robot, scenario):
    pinned = {**PINNED, "amplitude_factor": (3.0, 3.0)}
    result = rb.run_robustness(
        runs=1,
        robot=robot,
        scenario=scenario,
        ranges=pinned,
        duration=3.0,
        workers=1,
        controllable_only=False,
    )
    assert result.authority_margin_mps2[0] < 0.0
    for name, s in result.summary.items():
        assert s["runaway_fraction"] == 1.0, name
        assert math.isnan(s["runaway_controllable_fraction"])  # no controllable case to count
    data = result.as_dict()["controllers"]
    assert all(s["runaway_controllable_fraction"] is None for s in data.values())


def test_an_extra_design_file_is_one_more_controller(robot, scenario, tmp_path):
    from microrobot_control.config import config_path

    design = tmp_path / "design_slow.yaml"
    text = config_path("design.yaml").read_text().replace("alpha: 80.0", "alpha: 40.0")
    design.write_text(text)
    controllers = rb.tuned_controllers(robot, scenario, (design,))
    assert list(controllers) == [*rb.CONTROLLERS, "lmi_slow"]
    assert controllers["lmi_slow"].axes[0].alpha == 40.0
    with pytest.raises(rb.RobustnessError, match="already in the campaign"):
        rb.tuned_controllers(robot, scenario, (design, design))


def test_a_reported_case_runs_again_to_its_reported_values(campaign, controllers, robot, scenario):
    """The draws, run seed and stall start written for a case are the case that was run."""
    for i in (0, 3):
        case = rb.Case(
            i,
            {axis: float(campaign.draws[axis][i]) for axis in rb.AXES},
            float(campaign.stall_start_s[i]),
            int(campaign.run_seed[i]),
        )
        assert case.values == rb.sample_case(2, i, rb.check_ranges({}), robot, scenario, 3.0).values
        for name in ("lmi_min_lambda", "gpc"):
            m = _run(name, controllers, robot, scenario, case, duration=3.0)
            assert m.rms_error_m == campaign.perturbed[name]["rms_error_m"][i], (name, i)


@pytest.mark.parametrize("name", ["gpc", "pid"])
def test_baselines_across_lost_frames(name, controllers, robot, scenario):
    """A 50 ms stall at 2 s, within the coast time: GPC commands on its model's prediction at
    each of the 50 frames that never came, PID leaves its last command acting."""
    from microrobot_control.kernels import COAST_COMMANDS, COMMANDS, SUMMARY_SIZE

    s1 = rb.scenario_1d(scenario)
    n = 4000
    case = rb.draw_case(0, 0, rb.check_ranges({}), 4.0, 1.0).nominal()
    stalled = dataclasses.replace(case, values={**case.values, "stall_s": 0.05}, stall_start_s=2.0)
    timing = rb.case_timing(stalled)
    lost = int((~timing.frames(n, s1.sample_rate).delivered).sum())
    assert lost == 50
    summary = np.zeros(SUMMARY_SIZE)
    ref_x = compare.reference_1d(np.arange(n + 200) * s1.dt)
    rb.run_baseline(
        controllers[name],
        robot,
        s1,
        signals=rb.case_signals(s1, n, stalled),
        reference_x=ref_x,
        timing=timing,
        summary=summary,
    )
    coasted = 50 if name == "gpc" else 0
    assert summary[COAST_COMMANDS] == coasted
    assert summary[COMMANDS] == n - lost + coasted


# ---------------------------------------------------------------------------------------------
# The command


def test_cmd_compare_montecarlo(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["compare", "--montecarlo", "2", "--workers", "1", "--json", str(tmp_path / "r.json")]
    assert main([*args, "--out", str(out), "--range", "latency_s=0:0.002"]) == 0
    text = capsys.readouterr().out
    assert all(name in text for name in rb.CONTROLLERS)
    assert "latency_s 0..0.002" in text
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["settings"]["runs"] == 2
    assert max(data["runs"]["draws"]["latency_s"]) <= 0.002
    assert (out / "robustness.png").is_file()


@pytest.mark.parametrize(
    "args, words",
    [
        (["--montecarlo", "0"], "runs must be an integer >= 1"),
        (["--montecarlo", "2", "--range", "latency_s"], "expected AXIS=LOW:HIGH"),
        (["--montecarlo", "2", "--range", "warp=0:1"], "unknown perturbation 'warp'"),
        (["--montecarlo", "2", "--design", "/nowhere/design.yaml"], "/nowhere/design.yaml"),
        (["--montecarlo", "2", "--workers", "0"], "workers must be an integer >= 1"),
        (["--montecarlo", "2", "--seed", "-1"], "seed must be an integer >= 0"),
        (["--montecarlo", "2", "--range", "latency_s=0:0.1"], "under the coast time"),
        (["--montecarlo", "2", "--range", "latency_s=0:x"], "expected AXIS=LOW:HIGH"),
    ],
)
def test_cmd_compare_montecarlo_bad_input(args, words, capsys):
    assert main(["compare", *args]) == 2
    assert words in one_line_error(capsys.readouterr().err)


def test_the_robust_design_file_is_certified(robot, scenario):
    from microrobot_control.config import config_path

    gains = rb.shipped_design(robot, scenario, config_path("design_robust.yaml"))
    default = rb.shipped_design(robot, scenario, config_path("design.yaml"))
    assert [ax.alpha for ax in gains.axes] == [40.0, 40.0, 40.0]
    assert gains.certified_delay >= default.certified_delay
