"""The ``microrobot`` command line: synthesize, verify, simulate, and its one-line errors."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import one_line_error

from microrobot_control.cli import main
from microrobot_control.control.gains import read_gains, write_gains

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
METRIC_KEYS = ("rms_error_m", "max_error_m", "peak_gradient_Tpm", "saturated_fraction")


@pytest.fixture
def infeasible_design(config_variant: Callable[..., Path]) -> Path:
    return config_variant("design.yaml", {"controller.lambda_": 1e-4}, name="infeasible.yaml")


def test_synthesize_then_verify(tmp_path, capsys):
    out = tmp_path / "sub" / "g.yaml"
    assert main(["synthesize", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert f"wrote {out}" in captured.out
    assert captured.err == ""
    assert out.is_file()
    gains = read_gains(out)
    assert gains.formulation == "weighted"

    assert main(["verify", str(out)]) == 0
    captured = capsys.readouterr()
    assert "every certificate holds" in captured.out
    assert "FAIL" not in captured.out
    assert captured.err == ""


def test_synthesize_minimize_lambda_and_paper(tmp_path, capsys):
    out = tmp_path / "min.yaml"
    assert main(["synthesize", "--minimize-lambda", "--out", str(out)]) == 0
    assert "lambda_min" in capsys.readouterr().out
    assert main(["verify", str(out)]) == 0
    paper = tmp_path / "paper.yaml"
    assert main(["synthesize", "--paper", "--out", str(paper)]) == 0
    assert read_gains(paper).formulation == "paper"
    assert main(["verify", str(paper)]) == 0


def test_verify_paper_gains_fails_on_the_controller(capsys):
    code = main(["verify", str(CONFIG / "paper_gains.yaml")])
    assert code != 0
    captured = capsys.readouterr()
    assert re.search(r"controller certificate .*: FAILS on x, y, z", captured.out), captured.out
    assert re.search(r"observer certificate .*: holds", captured.out), captured.out
    assert "verification failed" in captured.err
    assert "Traceback" not in captured.err


def test_simulate_writes_json_metrics(tmp_path, capsys):
    path = tmp_path / "out" / "m.json"
    assert main(["simulate", "--duration", "3", "--json", str(path)]) == 0
    captured = capsys.readouterr()
    assert "RMS 3D tracking error" in captured.out
    metrics = json.loads(path.read_text(encoding="utf-8"))
    for key in METRIC_KEYS:
        value = metrics[key]
        assert isinstance(value, float), (key, value)
        assert math.isfinite(value), (key, value)
        assert value >= 0.0
    assert metrics["rms_error_m"] < 50e-6
    assert metrics["max_error_m"] >= metrics["rms_error_m"]
    assert 0.0 <= metrics["saturated_fraction"] <= 1.0
    assert metrics["duration_s"] == pytest.approx(3.0, abs=2e-3)


def test_simulate_with_a_gains_file_and_out_folder(tmp_path, capsys, default_gains):
    gains = tmp_path / "g.yaml"
    write_gains(gains, default_gains)
    folder = tmp_path / "run"
    assert main(["simulate", "--gains", str(gains), "--duration", "2", "--out", str(folder)]) == 0
    assert (folder / "log.npz").is_file()
    metrics = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
    assert set(METRIC_KEYS) <= set(metrics)
    assert str(gains) in capsys.readouterr().out


# ---------------------------------------------------------------------------------------------
# Bad input: exit 2, one line on stderr naming the file (and the key), no traceback


def test_missing_robot_file(tmp_path, capsys):
    missing = tmp_path / "nowhere" / "robot.yaml"
    assert main(["simulate", "--robot", str(missing), "--duration", "2"]) == 2
    line = one_line_error(capsys.readouterr().err)
    assert str(missing) in line
    assert "not found" in line


def test_malformed_scenario_file(tmp_path, capsys):
    bad = tmp_path / "scenario.yaml"
    bad.write_text("sample_rate: [1000\nduration: 60\n", encoding="utf-8")
    assert main(["simulate", "--scenario", str(bad), "--duration", "2"]) == 2
    line = one_line_error(capsys.readouterr().err)
    assert str(bad) in line
    assert "malformed YAML" in line


def test_scenario_with_bad_key(config_variant: Callable[..., Path], capsys):
    bad = config_variant("scenario_paper.yaml", {"gravity": [0.0, 9.81]})
    assert main(["synthesize", "--scenario", str(bad), "--out", str(bad.with_name("g.yaml"))]) == 2
    line = one_line_error(capsys.readouterr().err)
    assert str(bad) in line
    assert "gravity" in line
    assert not bad.with_name("g.yaml").exists()


@pytest.mark.parametrize("command", ["verify", "simulate"])
def test_gains_file_missing_a_key(tmp_path, capsys, default_gains, command):
    good = tmp_path / "good.yaml"
    write_gains(good, default_gains)
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "".join(
            line
            for line in good.read_text(encoding="utf-8").splitlines(keepends=True)
            if not line.lstrip().startswith("K_y:")
        ),
        encoding="utf-8",
    )
    argv = ["verify", str(bad)] if command == "verify" else ["simulate", "--gains", str(bad)]
    assert main(argv) == 2
    line = one_line_error(capsys.readouterr().err)
    assert str(bad) in line
    assert "controller.ros__parameters.K_y" in line
    assert "missing key" in line


def test_duration_not_beyond_settle_time(capsys):
    assert main(["simulate", "--duration", "0.5"]) == 2
    line = one_line_error(capsys.readouterr().err)
    assert "settle_time" in line


def test_infeasible_design(tmp_path, capsys, infeasible_design):
    out = tmp_path / "g.yaml"
    code = main(["synthesize", "--design", str(infeasible_design), "--out", str(out)])
    assert code != 0
    line = one_line_error(capsys.readouterr().err)
    assert "LMI 38" in line
    found = re.search(r"smallest feasible lambda is ([0-9.eE+-]+)", line)
    assert found, line
    assert float(found.group(1)) > 1e-4
    assert not out.exists()


def test_console_script_reports_without_traceback(tmp_path, infeasible_design):
    """The installed ``microrobot`` script, in its own process: exit 2 and one line."""
    script = Path(sys.executable).with_name("microrobot")
    assert script.is_file(), script
    out = tmp_path / "g.yaml"
    result = subprocess.run(
        [str(script), "synthesize", "--design", str(infeasible_design), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert result.returncode == 2, result.stderr
    line = one_line_error(result.stderr)
    assert "LMI 38" in line
    assert "smallest feasible lambda" in line
    assert not out.exists()


# ---------------------------------------------------------------------------------------------
# Timing: the shared options, synthesis per camera rate and latency


def test_simulate_takes_the_timing_options(tmp_path, capsys):
    out = tmp_path / "m.json"
    args = ["simulate", "--gains", str(CONFIG / "gains.yaml"), "--duration", "2", "--json"]
    timing = ["--latency", "0.002", "--drop-rate", "0.3", "--drop-burst", "2", "--stall", "1.2:0.1"]
    assert main([*args, str(out), *timing]) == 0
    printed = capsys.readouterr().out
    assert "latency 2 ms" in printed and "stall 100 ms at 1.2 s" in printed
    metrics = json.loads(out.read_text())
    for key in (*METRIC_KEYS, "rms_error_last_10s_m", "runaway"):
        assert key in metrics
    assert metrics["runaway"] is False
    # the same options, the same run
    again = tmp_path / "again.json"
    assert main([*args, str(again), *timing]) == 0
    assert json.loads(again.read_text()) == metrics


@pytest.mark.parametrize(
    "opts, match",
    [
        (["--camera-rate", "300"], "must divide"),
        (["--stall", "20"], "stall"),
        (["--drop-rate", "1.5"], "drop rate"),
        (["--latency", "0.2"], "coast time"),
    ],
)
def test_simulate_bad_timing_is_one_line(capsys, opts, match):
    code = main(["simulate", "--gains", str(CONFIG / "gains.yaml"), "--duration", "2", *opts])
    assert code == 2
    assert match in one_line_error(capsys.readouterr().err)


def test_synthesize_per_camera_rate_records_period_and_certified_delay(tmp_path, capsys):
    out = tmp_path / "g250.yaml"
    design = str(CONFIG / "design_realtime.yaml")
    args = ["synthesize", "--camera-rate", "250", "--design", design, "--out", str(out)]
    assert main([*args, "--latency", "0.02"]) == 0
    gains = read_gains(out)
    assert gains.sample_period == pytest.approx(4e-3)
    assert 0.02 <= gains.certified_delay < 0.1
    assert main(["verify", str(out)]) == 0
    capsys.readouterr()
    # a latency beyond the certified delay: refused, nothing written
    refused = tmp_path / "refused.yaml"
    assert (
        main(["synthesize", "--camera-rate", "250", "--latency", "0.05", "--out", str(refused)])
        == 1
    )
    assert "certified for" in capsys.readouterr().err
    assert not refused.exists()


def test_verify_refuses_a_claimed_delay_beyond_the_margin(tmp_path, capsys, default_gains):
    import dataclasses

    path = tmp_path / "claims.yaml"
    write_gains(path, dataclasses.replace(default_gains, certified_delay=0.2))
    assert main(["verify", str(path)]) == 1
    assert "certified delay within the margin" in capsys.readouterr().out
