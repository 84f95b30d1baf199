"""The whole graph through scripts/run_graph: real processes, real DDS on localhost.

Each run gets a fresh ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST. The reference
bag is generated here (not one of the bundled bags), so the graph is shown to track a session
it was not tuned on.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import fresh_domain

from microrobot_control.bags import (
    read_coil_currents,
    read_session,
    synthetic_reference,
    write_reference_bag,
)
from microrobot_control.config import CONFIG_DIR, load_robot
from microrobot_control.control.gains import read_gains
from microrobot_control.experiments.metrics import RUNAWAY_M

REPO = Path(__file__).resolve().parent.parent
RUN_GRAPH = REPO / "scripts" / "run_graph"
U_MAX = load_robot(CONFIG_DIR / "robot.yaml").u_max

pytestmark = pytest.mark.graph


def graph_env() -> dict[str, str]:
    """The environment of one graph: localhost discovery, a fresh domain (conftest.fresh_domain)."""
    domain = fresh_domain()
    env = dict(os.environ)
    env.pop("ROS_LOCALHOST_ONLY", None)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain))
    return env


def run_graph(
    *args: str | Path, timeout: float = 600, script: Path = RUN_GRAPH
) -> subprocess.CompletedProcess:
    """``script`` (run_graph, or run_hosts) with ``args``, in a graph environment of its own."""
    return subprocess.run(
        [str(script), *map(str, args)],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def write_session_3s(path: Path) -> Path:
    """A 3 s synthetic reference session (seed 11) as a bag at ``path``.

    3.005 s: the last sample (3.004 s) is not on a /clock tick (every 10 ms of sim time), so
    the session only ends if the waiting plant gets the clock past it.
    """
    t_ns, p, v, a = synthetic_reference(duration_s=3.005, rate_hz=1000.0, seed=11)
    write_reference_bag(path, t_ns, p, v, a)
    return path


@pytest.fixture(scope="module")
def foreign_bag(tmp_path_factory) -> Path:
    return write_session_3s(tmp_path_factory.mktemp("bags") / "foreign_3s")


@pytest.fixture(scope="module")
def lockstep_runs(foreign_bag, tmp_path_factory):
    out = tmp_path_factory.mktemp("graph")
    runs = {}
    # run b composes the observer, controller and coil driver in one process (--compose: they
    # hand over in the process), run e the plant with them (--compose-all), and run d spins
    # rclpy's EventsExecutor: all must give run a's
    # ground truth (the default LeanExecutor, separate processes) bit for bit; run c, another
    # seed, exercises rclpy's SingleThreadedExecutor
    for name, seed, executor, extra in (
        ("a", 7, "lean", ()),
        ("b", 7, "lean", ("--compose",)),
        ("c", 8, "single", ()),
        ("d", 7, "events", ()),
        ("e", 7, "lean", ("--compose-all",)),
    ):
        proc = run_graph(
            "--bag",
            foreign_bag,
            "--out",
            out / name,
            "--seed",
            str(seed),
            "--executor",
            executor,
            *extra,
        )
        runs[name] = (proc, out / name)
    return runs


def test_lockstep_session_completes_cleanly(lockstep_runs, decode_every_message):
    for proc, out in lockstep_runs.values():
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
        assert "every node exited cleanly" in proc.stdout
        assert "Traceback" not in proc.stderr
        # the plant's own latency record: one latency per answered step, all positive
        record = json.loads((out / "plant_latency.json").read_text())
        assert record["mode"] == "lockstep" and record["steps"] >= 3000
        latencies = np.array(record["latencies_s"])
        assert len(latencies) >= record["steps"] - 1
        assert np.all(latencies > 0) and record["wall_s"] > 0
    # every message of every recorded topic is readable by rosbags and by the mcap decoder
    counts = decode_every_message(lockstep_runs["a"][1] / "bag")
    assert {"/coil_currents", "/applied_gradient", "/diagnostics", "/clock"} <= set(counts)


def test_lockstep_graph_tracks_the_bag(lockstep_runs, foreign_bag):
    _, out = lockstep_runs["a"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] >= 3000
    assert metrics["rms_error_m"] < 20e-6
    assert metrics["max_error_m"] < 60e-6
    assert metrics["peak_gradient_Tpm"] <= U_MAX * (1 + 1e-12)
    session = read_session(out / "bag")
    assert np.all(np.abs(session.applied_gradient["vector"]) <= U_MAX * (1 + 1e-12))
    # one ground-truth sample per step, stamped on the 1 kHz grid, none missing (a step the
    # plant published again while waiting for its answer appears twice, with the same stamp)
    stamps = session.ground_truth.stamp_ns
    assert np.all(np.diff(stamps) >= 0)
    assert np.all(np.diff(np.unique(stamps)) == 1_000_000)
    # every measurement was answered by an applied gradient with its stamp, but the last: the
    # bag has no reference after it, so the plant waits on it until run_graph stops the graph
    measured = np.unique(session.measured_position.stamp_ns)
    answered = np.isin(measured, session.applied_gradient.stamp_ns)
    assert answered[:-1].all() and len(measured) >= 3000
    figures = list(out.glob("*.png"))
    assert len(figures) >= 6 and all(f.stat().st_size > 0 for f in figures)


#: What one lock-step step is made of, compared across runs by stamp.
STEP_TOPICS = {
    "ground_truth": ("position", "velocity"),
    "measured_position": ("position",),
    "state_estimate": ("position", "velocity"),
    "gradient_command": ("vector",),
    "applied_gradient": ("vector",),
}
STEP_NS = 1_000_000


def steps_by_stamp(bag: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per topic of a step, the stamps (sorted, once each) and their values. A step published
    again is recorded again: every copy of a stamp must carry the same values. The coil
    driver's shutdown zero, stamped 1 ns after the last step it answered, is not a step."""
    session = read_session(bag)
    out = {}
    for name, fields in STEP_TOPICS.items():
        series = getattr(session, name)
        out[name] = _once_per_stamp(name, series.stamp_ns, np.hstack([series[f] for f in fields]))
    currents = read_coil_currents(bag, once_per_stamp=False)
    assert currents is not None
    out["coil_currents"] = _once_per_stamp("coil_currents", currents.stamp_ns, currents.current)
    off_grid = out["applied_gradient"][0] % STEP_NS != 0
    assert off_grid.sum() == 1 and np.all(out["applied_gradient"][1][off_grid] == 0.0)
    assert np.all(out["applied_gradient"][0][off_grid] % STEP_NS == 1)
    out["applied_gradient"] = tuple(x[~off_grid] for x in out["applied_gradient"])
    on_grid = out["coil_currents"][0] % STEP_NS == 0
    out["coil_currents"] = tuple(x[on_grid] for x in out["coil_currents"])
    return out


def _once_per_stamp(name: str, stamps: np.ndarray, values: np.ndarray):
    unique, first, inverse = np.unique(stamps, return_index=True, return_inverse=True)
    differ = ~np.all(values == values[first][inverse], axis=1)
    assert not differ.any(), f"{name}: stamp {stamps[differ][0]} recorded with two values"
    return unique, values[first]


def assert_same_steps(quiet: Path, other: Path, what: str) -> None:
    """Every step of the quiet run is in the other run, bit for bit, and no other step."""
    a, b = steps_by_stamp(quiet / "bag"), steps_by_stamp(other / "bag")
    for name, (stamps, values) in a.items():
        other_stamps, other_values = b[name]
        missing = np.setdiff1d(stamps, other_stamps)
        extra = np.setdiff1d(other_stamps, stamps)
        assert not missing.size, f"{what}: {name}: {missing.size} stamps missing, from {missing[0]}"
        assert not extra.size, f"{what}: {name}: {extra.size} stamps more, from {extra[0]}"
        assert len(stamps) >= 3000
        differ = ~np.all(values == other_values, axis=1)
        assert not differ.any(), (
            f"{what}: {name}: {differ.sum()} steps differ, the first at {stamps[differ][0]} ns"
        )


@pytest.fixture(scope="module")
def loaded_run(foreign_bag, tmp_path_factory):
    """Run a's seed while two busy processes (one per core here) take the CPU."""
    out = tmp_path_factory.mktemp("graph") / "loaded"
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        proc = run_graph("--bag", foreign_bag, "--out", out, "--seed", "7")
    finally:
        for p in busy:
            p.kill()
            p.wait()
    return proc, out


@pytest.fixture(scope="module")
def hostile_timing_run(foreign_bag, tmp_path_factory):
    """Run a's seed with the timing lock-step must not depend on pushed to extremes: /clock
    only every 0.5 s of sim time (a node deciding by its clock sees it lag by up to 500
    steps) and every step not answered within 2 ms of wall time published again (backing
    off while it stays unanswered). 2 ms is the chain's own round trip (four hops at a p50 of
    0.47-0.9 ms each here), so steps are repeated on a quiet machine too (3127 repeated
    commands for 3006 steps, one run); with 10 ms, 14 here and none in a quiet CI run, where
    the test showed nothing."""
    out = tmp_path_factory.mktemp("graph") / "hostile"
    params = out.parent / "hostile.yaml"
    params.write_text(
        "plant_simulator:\n  ros__parameters:\n    clock_period: 0.5\n    retry_period: 0.002\n"
        "bag_player:\n  ros__parameters:\n    lookahead: 1.0\n",
        encoding="utf-8",
    )
    return run_graph(
        "--bag", foreign_bag, "--out", out, "--seed", "7", "--params-file", params
    ), out


def test_lockstep_is_bit_for_bit_under_load(lockstep_runs, loaded_run):
    proc, out = loaded_run
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert_same_steps(lockstep_runs["a"][1], out, "loaded")


def test_lockstep_is_bit_for_bit_with_a_lagging_clock_and_repeated_steps(
    lockstep_runs, hostile_timing_run
):
    proc, out = hostile_timing_run
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert_same_steps(lockstep_runs["a"][1], out, "hostile timing")
    # the timing really was hostile: steps were published again and answered again
    session = read_session(out / "bag")
    assert len(session.measured_position) > len(np.unique(session.measured_position.stamp_ns))
    repeated = [
        int(s.values["repeated_steps"])
        for d in session.diagnostics
        for s in d.status
        if s.name.endswith("coil_driver") and "repeated_steps" in s.values
    ]
    assert repeated and max(repeated) > 0


def test_same_seed_same_ground_truth_other_seed_other(lockstep_runs):
    truths = {}
    for name, (_, out) in lockstep_runs.items():
        truth = read_session(out / "bag").ground_truth
        # a step published again while discovery completes is recorded twice: keep one
        stamps, first = np.unique(truth.stamp_ns, return_index=True)
        truths[name] = (stamps, truth["position"][first])
    for same in ("b", "d", "e"):
        n = min(len(truths["a"][0]), len(truths[same][0]))
        assert n >= 3000
        np.testing.assert_array_equal(truths["a"][0][:n], truths[same][0][:n])
        np.testing.assert_array_equal(truths["a"][1][:n], truths[same][1][:n])
    for same in ("b", "d", "e"):
        assert_same_steps(lockstep_runs["a"][1], lockstep_runs[same][1], f"run {same}")
    m = min(n, len(truths["c"][0]))
    assert not np.array_equal(truths["a"][1][:m], truths["c"][1][:m])


@pytest.mark.parametrize(
    "camera_rate, timing",
    [
        (
            None,
            [
                "--latency",
                "0.002",
                "--jitter",
                "0.001",
                "--drop-rate",
                "0.2",
                "--drop-burst",
                "2",
                "--stall",
                "1.5:0.2",
                "--stall",  # the first frame lost: both start the estimate a frame before
                "0:0.003",
            ],
        ),
        (
            250.0,
            [
                "--camera-rate",
                "250",
                "--latency",
                "0.006",
                "--jitter",
                "0.003",
                "--drop-rate",
                "0.1",
                "--stall",
                "2:0.05",
                "--coast-time",
                "0.05",
            ],
        ),
    ],
    ids=["1kHz", "250Hz"],
)
def test_lockstep_graph_is_the_simulation_under_the_timing_model(
    foreign_bag, tmp_path, camera_rate, timing
):
    """The same timing model (and seed) in the lock-step graph and in ``simulate`` with the
    coils holding a command through lost frames (the graph's way): the same run, step by step."""
    from microrobot_control.cli import main as microrobot
    from microrobot_control.config import load_scenario
    from microrobot_control.control.gains import read_gains
    from microrobot_control.experiments.simulation import simulate
    from microrobot_control.world.timing import Stall, TimingModel

    gains_file = CONFIG_DIR / "gains.yaml"
    if camera_rate is not None:  # gains for the camera's period (the nodes refuse others)
        gains_file = tmp_path / "gains_250.yaml"
        assert (
            microrobot(
                [
                    "synthesize",
                    "--camera-rate",
                    "250",
                    "--design",
                    str(CONFIG_DIR / "design_realtime.yaml"),
                    "--out",
                    str(gains_file),
                ]
            )
            == 0
        )
    proc = run_graph(
        "--bag",
        foreign_bag,
        "--out",
        tmp_path / "t",
        "--seed",
        "7",
        "--compose-all",
        "--gains",
        gains_file,
        *timing,
    )
    # A hostile timing may lose the robot: run_graph then says so and exits 3 (checked below
    # against the simulation's own verdict); the bag is complete either way.
    assert proc.returncode in (0, 3), proc.stdout[-2000:] + proc.stderr[-2000:]
    truth = read_session(tmp_path / "t" / "bag", require=["ground_truth"]).ground_truth
    stamps, first = np.unique(truth.stamp_ns, return_index=True)
    position = truth["position"][first]

    opts = dict(zip(timing[::2], timing[1::2], strict=True))
    stalls = [
        Stall.parse(v) for k, v in zip(timing[::2], timing[1::2], strict=True) if k == "--stall"
    ]
    model = TimingModel(
        camera_rate_hz=camera_rate,
        latency_s=float(opts["--latency"]),
        jitter_s=float(opts["--jitter"]),
        drop_rate=float(opts["--drop-rate"]),
        drop_burst=int(opts.get("--drop-burst", 1)),
        stalls=tuple(stalls),
        seed=7,
    )
    _, p, v, a = synthetic_reference(duration_s=3.005, rate_hz=1000.0, seed=11)
    n = len(p)  # the bag's samples, 0 to 3.004 s; later the reference is held
    sim = simulate(
        load_robot(CONFIG_DIR / "robot.yaml"),
        load_scenario(CONFIG_DIR / "scenario_paper.yaml"),
        read_gains(gains_file),
        duration=n * 1e-3,
        seed=7,
        reference_samples=(p, v, a),
        timing=model,
        coast_time=float(opts.get("--coast-time", 0.1)),
        coast="hold",
    ).log
    k = stamps // 1_000_000
    keep = k < n
    assert keep.sum() >= n - 1
    np.testing.assert_allclose(position[keep], sim.position[k[keep]], rtol=0, atol=1e-12)
    # and the timing model did act: frames were lost and the robot left the reference
    assert sim.gradient.std() > 0
    metrics = json.loads((tmp_path / "t" / "metrics.json").read_text())
    ran_away = metrics["max_error_m"] > RUNAWAY_M
    assert proc.returncode == (3 if ran_away else 0)
    assert ("the robot ran away" in proc.stderr) == ran_away


def test_realtime_session_completes_and_closes_the_loop(foreign_bag, tmp_path):
    # How well real time tracks depends on the machine's load (benchmarks/graph_realtime.py
    # measures it); what must hold on any machine is asserted here.
    proc = run_graph("--bag", foreign_bag, "--out", tmp_path / "rt", "--realtime")
    # Beside two busy processes the live loop can lose the robot (coils zeroed for stale
    # inputs, the robot adrift): then run_graph must say so and exit 3; what follows holds
    # either way.
    assert proc.returncode in (0, 3), proc.stdout[-2000:] + proc.stderr[-2000:]
    assert (proc.returncode == 3) == ("the robot ran away" in proc.stderr)
    assert "every node exited cleanly" in proc.stdout
    metrics = json.loads((tmp_path / "rt" / "metrics.json").read_text())
    assert np.isfinite(metrics["latency_p50_s"]) and metrics["latency_p50_s"] > 0.0
    session = read_session(tmp_path / "rt" / "bag")
    stamps = session.measured_position.stamp_ns
    # wall-clock stamps of the camera's exposures: on its grid (the rate the real-time gains
    # are for, run_graph's default), a frame the late plant loop passed over missing
    frame_ns = round(read_gains(CONFIG_DIR / "gains_realtime.yaml").sample_period * 1e9)
    assert len(stamps) > 2.0e9 / frame_ns
    assert np.all(np.diff(stamps) % frame_ns == 0) and np.all(np.diff(stamps) > 0)
    assert np.median(np.diff(stamps)) == frame_ns
    # the loop is closed and stamps travel the chain: applied gradients carry the stamps of the
    # measurements they answer. The watchdog's zeros, a fault's ramp down (zero gradient, the
    # bias going down: a loaded run that lost the robot latched "runaway", and 15 % of its
    # applied gradients were those) and the shutdown zero are stamped on the driver's clock:
    # every non-zero one answers a frame. How many of the measurements get an answer before
    # the next one depends on the load; many must.
    applied = session.applied_gradient.stamp_ns
    pushed = np.abs(session.applied_gradient["vector"]).max(axis=1) > 1e-9
    assert np.isin(applied[pushed], stamps).mean() > 0.95
    assert np.isin(stamps, applied).sum() >= 100
    assert np.all(np.abs(session.applied_gradient["vector"]) <= U_MAX * (1 + 1e-12))
    # the robot moved with the reference (the plant steps with the applied gradients)
    moved = np.abs(session.ground_truth["position"][-1] - session.ground_truth["position"][0])
    assert moved.max() > 20e-6
    # the plant's own record counts every frame interval that ended as on time or late
    record = json.loads((tmp_path / "rt" / "plant_latency.json").read_text())
    assert record["mode"] == "realtime"
    assert record["camera_rate_hz"] == pytest.approx(1e9 / frame_ns)
    assert record["on_time"] + record["late"] == record["steps"] // (frame_ns // 1_000_000)
    assert len(record["latencies_s"]) >= 100 and min(record["latencies_s"]) > 0


def test_falcon_session_through_the_whole_graph(tmp_path):
    # The emulated Falcon and its scripted operator as the reference source, in real time, with
    # the robot in the phantom. Asserted: what holds under any load (the rate is reported).
    proc = run_graph(
        "--falcon",
        "--duration",
        "15",
        "--phantom",
        REPO / "config" / "vessel_phantom.yaml",
        "--out",
        tmp_path / "falcon",
    )
    # (under load the live loop can lose the robot: run_graph then says so and exits 3)
    assert proc.returncode in (0, 3), proc.stdout[-2000:] + proc.stderr[-2000:]
    assert (proc.returncode == 3) == ("the robot ran away" in proc.stderr)
    assert "emulated Falcon toward left_up_b" in proc.stdout
    session = read_session(tmp_path / "falcon" / "bag")
    ref = session.reference.stamp_ns
    # Streamed through the whole session, in order. How fast is the machine's business (about
    # 1 kHz when quiet, 183 Hz in one run beside two busy processes and a second graph): no
    # rate is asserted, but no second of the session went without a reference sample, and the
    # bag has the session to its end (the recorder takes what it still holds before closing:
    # in CI it once lagged 6 s behind and lost them).
    assert np.all(np.diff(ref) > 0)
    seconds = (ref - ref[0]) // 1_000_000_000
    assert (ref[-1] - ref[0]) * 1e-9 > 15.0 - 1.0
    assert np.array_equal(np.unique(seconds), np.arange(seconds[-1] + 1))
    assert any(t.endswith("falcon/pose") and n > 50 for t, n in session.counts.items())
    # The loop closed: most applied gradients answer recorded measurements by their stamps
    # (with 7 processes on 2 cores the recorder itself falls behind and misses some: 91 % in
    # one loaded run), and all within the force limit.
    applied = session.applied_gradient.stamp_ns
    answers = np.isin(applied, session.measured_position.stamp_ns)
    assert answers.sum() >= 100 and answers.mean() > 0.5
    assert np.all(np.abs(session.applied_gradient["vector"]) <= U_MAX * (1 + 1e-9))
    metrics = json.loads((tmp_path / "falcon" / "metrics.json").read_text())
    assert metrics["wall"] is not None and metrics["wall"]["min_clearance_m"] >= -1e-9


def test_compose_all_is_refused_in_real_time(foreign_bag, tmp_path):
    proc = run_graph(
        "--bag", foreign_bag, "--out", tmp_path / "out", "--compose-all", "--realtime", timeout=120
    )
    assert proc.returncode == 2
    assert "--compose-all is for lock-step only" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr


def test_bad_bags_are_one_line_errors(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    for bag in (tmp_path / "missing", empty):
        proc = run_graph("--bag", bag, "--out", tmp_path / "out", timeout=120)
        assert proc.returncode == 2
        assert "Traceback" not in proc.stderr
        assert str(bag) in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1
