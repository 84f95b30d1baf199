"""Monte Carlo campaigns: reproducible, worker-independent, consistent summaries."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from microrobot_control.config import CONFIG_DIR
from microrobot_control.errors import MicrorobotError
from microrobot_control.experiments.montecarlo import (
    REFERENCE_CLEARANCE_M,
    RUN_FIELDS,
    VESSEL_BRANCH,
    add_arguments,
    cmd_montecarlo,
    draw_run,
    run_montecarlo,
    summarize,
)
from microrobot_control.experiments.simulation import simulate
from microrobot_control.world.reference import vessel_reference
from microrobot_control.world.vessel import load_phantom

DURATION = 2.0


@pytest.fixture(scope="module")
def campaign(robot, scenario, default_gains):
    def run(**kwargs):
        args = dict(
            runs=4, seed=7, robot=robot, scenario=scenario, gains=default_gains, duration=DURATION
        )
        args.update(kwargs)
        return run_montecarlo(**args)

    return run


@pytest.fixture(scope="module")
def two_workers(campaign):
    return campaign(workers=2)


def _same(a, b) -> None:
    for name in RUN_FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_reproducible_and_independent_of_workers(campaign, two_workers) -> None:
    calls = []
    one = campaign(workers=1, progress=lambda done, total: calls.append((done, total)))
    _same(one, two_workers)
    _same(campaign(workers=2, chunk_size=3), two_workers)
    assert calls[-1] == (4, 4)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)


def test_different_seeds_differ(campaign, two_workers) -> None:
    other = campaign(workers=1, seed=8)
    assert not np.array_equal(other.run_seed, two_workers.run_seed)
    assert not np.array_equal(other.rms_error_m, two_workers.rms_error_m)
    assert not np.array_equal(other.radius_factor, two_workers.radius_factor)
    # the runs of one campaign differ from each other too
    assert len(set(two_workers.rms_error_m.tolist())) == 4


def test_mismatch_draws_in_range(two_workers) -> None:
    for name in ("eta_factor", "magnetization_factor", "radius_factor"):
        f = getattr(two_workers, name)
        assert np.all((f >= 0.8) & (f <= 1.2)) and np.ptp(f) > 0
    assert np.all(np.abs(two_workers.offset_m) <= 50e-6) and np.ptp(two_workers.offset_m) > 0


def test_no_mismatch_no_offset_equals_simulate(robot, scenario, default_gains) -> None:
    mc = run_montecarlo(
        runs=1,
        seed=3,
        robot=robot,
        scenario=scenario,
        gains=default_gains,
        duration=DURATION,
        workers=1,
        mismatch=0.0,
        start_offset=0.0,
    )
    run_seed = draw_run(3, 0, 0.0, 0.0).run_seed
    assert mc.run_seed[0] == run_seed
    phantom = load_phantom(CONFIG_DIR / "vessel_phantom.yaml")
    reference = vessel_reference(
        phantom,
        VESSEL_BRANCH,
        duration_s=DURATION,
        rate_hz=scenario.sample_rate,
        robot_radius=robot.radius,
        clearance=REFERENCE_CLEARANCE_M,
    )
    result = simulate(
        robot,
        scenario,
        default_gains,
        duration=DURATION,
        seed=run_seed,
        reference=reference,
        phantom=phantom,
        logs=False,
    )
    m = result.metrics
    assert mc.clearance_m[0] == result.wall.min_clearance_m
    assert mc.wall_contacts[0] == result.wall.wall_contacts
    assert mc.rms_error_m[0] == m.rms_error_m
    assert mc.max_error_m[0] == m.max_error_m
    assert mc.peak_gradient_Tpm[0] == m.peak_gradient_Tpm
    assert mc.saturated_fraction[0] == m.saturated_fraction
    assert mc.eta_factor[0] == mc.magnetization_factor[0] == mc.radius_factor[0] == 1.0


def test_force_limit_and_summary(two_workers, default_gains) -> None:
    r = two_workers
    assert np.all(r.peak_gradient_Tpm <= default_gains.u_max * (1 + 1e-9))
    s = r.summary
    assert s == summarize(r)
    assert s["fraction_within_force_limit"] == 1.0
    assert s["rms_error_mean_m"] == pytest.approx(np.mean(r.rms_error_m), rel=1e-12)
    assert s["rms_error_worst_m"] == np.max(r.rms_error_m)
    rms = np.sort(r.rms_error_m)
    # p95 by linear interpolation between order statistics, computed by hand
    pos = 0.95 * (len(rms) - 1)
    lo = int(np.floor(pos))
    expected = rms[lo] + (pos - lo) * (rms[min(lo + 1, len(rms) - 1)] - rms[lo])
    assert s["rms_error_p95_m"] == pytest.approx(expected, rel=1e-12)
    assert s["fraction_in_lumen"] == np.mean(r.clearance_m >= -1e-9)
    assert s["fraction_without_contact"] == np.mean(r.wall_contacts == 0)
    assert np.all((r.wall_contacts == 0) == (r.contact_time_s == 0.0))
    assert s["clearance_min_m"] == np.min(r.clearance_m)
    assert s["runs_per_minute"] == pytest.approx(r.runs * 60 / r.wall_s)
    # the reference starts at the injection point, on the trunk's axis: the start is inside
    assert np.all(r.clearance_m < 0.9e-3)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"runs": 0}, "runs must be an integer >= 1"),
        ({"mismatch": -0.1}, "mismatch must be in [0, 1)"),
        ({"mismatch": 1.0}, "mismatch must be in [0, 1)"),
        ({"workers": 0}, "workers must be an integer >= 1"),
        ({"duration": 0.5}, "must exceed the scenario's settle_time"),
    ],
)
def test_bad_arguments(campaign, kwargs, message) -> None:
    with pytest.raises(MicrorobotError) as info:
        campaign(**kwargs)
    assert message in str(info.value)


def test_command(tmp_path, capsys) -> None:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(
        ["--runs", "3", "--duration", "2", "--workers", "2", "--seed", "1"]
        + ["--json", str(tmp_path / "mc.json"), "--out", str(tmp_path / "fig")]
    )
    assert cmd_montecarlo(args) == 0
    out, err = capsys.readouterr()
    assert "3/3 runs" in err and "RMS 3D error" in out and "in the lumen" in out
    data = json.loads((tmp_path / "mc.json").read_text())
    assert data["summary"]["runs"] == 3 and len(data["runs"]["rms_error_m"]) == 3
    assert len(data["runs"]["offset_m"]) == 3 and len(data["runs"]["in_lumen"]) == 3
    assert (tmp_path / "fig" / "montecarlo_rms.png").stat().st_size > 1000
