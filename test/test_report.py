"""microrobot report: metrics of a recorded session with known errors, figures, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, Transform, Twist, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from microrobot_control import bags, cli
from microrobot_control.bags import BagError, RawBagWriter
from microrobot_control.config import CONFIG_DIR
from microrobot_control.experiments.report import FIGURES, analyze, coil_summary, with_wall_metrics
from microrobot_control.world.vessel import load_phantom

DT = 1_000_000  # 1 kHz [ns]
N = 2000  # steps: 2 s
T0 = 3_000_000_000  # first stamp [ns]
WALL0 = 1_700_000_000_000_000_000  # first log time [ns]
OFFSET = np.array([10e-6, 0.0, 0.0])  # ground truth - reference after settling [m]
V_OFFSET = np.array([0.0, 2e-6, 0.0])  # ground-truth velocity - reference velocity [m/s]
EST = np.array([0.0, 0.0, -3e-6])  # estimate - ground truth [m]
V_EST = np.array([4e-5, 0.0, 0.0])  # velocity estimate - ground truth [m/s]
U_MAX = 0.05
SATURATED = range(500, 510)  # steps where the coil driver limited the command


def _stamp(msg, ns: int) -> None:
    msg.header.stamp.sec = int(ns) // 1_000_000_000
    msg.header.stamp.nanosec = int(ns) % 1_000_000_000


def _xyz(target, values) -> None:
    target.x, target.y, target.z = (float(x) for x in values)


def _reference(t: float) -> tuple[np.ndarray, np.ndarray]:
    """A straight line at constant velocity: linear interpolation is exact on it."""
    v = np.array([1e-3, -5e-4, 2.5e-4])
    return np.array([1e-3, 1e-3, 2.5e-3]) + v * t, v


def latency_ns(k: int) -> int:
    """The wall time from measurement k to its applied gradient (1 ms, every 100th 4 ms)."""
    return 4_000_000 if k % 100 == 0 else 1_000_000 + (k % 7) * 1000


def make_session(path: Path, *, skip: tuple[str, ...] = (), n: int = N) -> Path:
    """A recorded session as the recorder would write it, with known errors and latencies."""
    topics = {
        "/reference": bags.REFERENCE_TYPE,
        "/measured_position": bags.POINT_TYPE,
        "/ground_truth": bags.ODOMETRY_TYPE,
        "/state_estimate": bags.ODOMETRY_TYPE,
        "/gradient_command": bags.VECTOR_TYPE,
        "/applied_gradient": bags.VECTOR_TYPE,
        "/clock": bags.CLOCK_TYPE,
        "/diagnostics": bags.DIAGNOSTICS_TYPE,
    }
    messages: list[tuple[int, str, bytes]] = []

    def add(log_ns: int, topic: str, msg) -> None:
        if topic.lstrip("/") not in skip:
            messages.append((log_ns, topic, serialize_message(msg)))

    # Reference at 500 Hz, from 10 ms before the first step to 10 ms after the last.
    for j in range(-5, n // 2 + 5):
        ns = T0 + 2 * j * DT
        p, v = _reference((ns - T0) * 1e-9)
        msg = MultiDOFJointTrajectory()
        _stamp(msg, ns)
        point = MultiDOFJointTrajectoryPoint()
        tr, tw, acc = Transform(), Twist(), Twist()
        _xyz(tr.translation, p)
        _xyz(tw.linear, v)
        point.transforms, point.velocities, point.accelerations = [tr], [tw], [acc]
        msg.points = [point]
        add(WALL0 - 10_000_000 + j, "/reference", msg)
    for k in range(n):
        ns = T0 + k * DT
        wall = WALL0 + k * 2_000_000
        p_d, v_d = _reference(k * DT * 1e-9)
        # 1 mm off during the first half second: the settle time must hide it.
        p = p_d + OFFSET + (np.array([1e-3, 0, 0]) if k < 500 else 0.0)
        v = v_d + V_OFFSET
        add(wall, "/clock", Clock(clock=Time(sec=ns // 10**9, nanosec=ns % 10**9)))
        truth = Odometry()
        _stamp(truth, ns)
        _xyz(truth.pose.pose.position, p)
        _xyz(truth.twist.twist.linear, v)
        add(wall + 10, "/ground_truth", truth)
        meas = PointStamped()
        _stamp(meas, ns)
        _xyz(meas.point, p + 1e-6 * np.sin(k))
        add(wall + 20, "/measured_position", meas)
        est = Odometry()
        _stamp(est, ns)
        _xyz(est.pose.pose.position, p + EST)
        _xyz(est.twist.twist.linear, v + V_EST)
        add(wall + 30_000, "/state_estimate", est)
        u = np.array([0.01 * np.sin(k / 50), -0.02, 0.03]) * (3.0 if k in SATURATED else 1.0)
        cmd = Vector3Stamped()
        _stamp(cmd, ns)
        _xyz(cmd.vector, u)
        add(wall + 40_000, "/gradient_command", cmd)
        applied = Vector3Stamped()
        _stamp(applied, ns)
        _xyz(applied.vector, np.clip(u, -U_MAX, U_MAX))
        add(wall + 20 + latency_ns(k), "/applied_gradient", applied)
        if k == 3:  # a repeated measurement (lock-step retry) must not count twice
            add(wall + 25, "/measured_position", meas)
    for s in range(3):
        diag = DiagnosticArray()
        _stamp(diag, T0 + s * 10**9)
        diag.status = [
            DiagnosticStatus(
                level=bytes([1 if s == 1 else 0]),
                name="/coil_driver",
                message="limiting" if s == 1 else "ok",
                values=[KeyValue(key="u_max_Tpm", value=str(U_MAX))],
            ),
            DiagnosticStatus(level=bytes([0]), name="/controller", message="tracking"),
        ]
        add(WALL0 + s * 10**9 + 5, "/diagnostics", diag)
    with RawBagWriter(path) as bag:
        for topic, msgtype in topics.items():
            if topic.lstrip("/") not in skip:
                bag.add_topic(topic, msgtype)
        for log_ns, topic, data in sorted(messages, key=lambda m: m[0]):
            bag.write(topic, log_ns, data)
    return path


@pytest.fixture(scope="module")
def session_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_session(tmp_path_factory.mktemp("report") / "session")


def test_read_session_fields(session_bag: Path) -> None:
    s = bags.read_session(session_bag)
    assert len(s.ground_truth) == N
    assert len(s.measured_position) == N + 1
    assert len(s.reference) == N // 2 + 10
    assert s.ground_truth.stamp_ns[5] == T0 + 5 * DT
    assert s.ground_truth.log_ns[5] == WALL0 + 5 * 2_000_000 + 10
    p_d, v_d = _reference(5e-3)
    assert np.array_equal(s.state_estimate["position"][5], p_d + OFFSET + [1e-3, 0, 0] + EST)
    assert np.array_equal(s.ground_truth["velocity"][5], v_d + V_OFFSET)
    assert s.applied_gradient["vector"][505].tolist() == [
        pytest.approx(0.03 * np.sin(10.1)),
        -0.05,
        0.05,
    ]
    assert len(s.clock) == N
    assert [d.status[0].level for d in s.diagnostics] == [0, 1, 0]
    assert s.diagnostics[1].status[0].values == {"u_max_Tpm": "0.05"}
    assert s.diagnostics[1].status[0].message == "limiting"


def test_metrics_of_known_errors(session_bag: Path) -> None:
    report = analyze(bags.read_session(session_bag), settle_s=1.0)
    m = report.metrics
    assert m.rms_error_m == pytest.approx(10e-6, rel=1e-9)
    assert m.max_error_m == pytest.approx(10e-6, rel=1e-9)
    assert m.rms_error_axis_m == pytest.approx([10e-6, 0.0, 0.0], abs=1e-15)
    assert m.rms_velocity_error_mps == pytest.approx(2e-6, rel=1e-9)
    assert m.rms_estimation_error_m == pytest.approx(3e-6, rel=1e-9)
    assert m.rms_velocity_estimation_error_mps == pytest.approx(4e-5, rel=1e-9)
    assert m.peak_gradient_Tpm == pytest.approx(0.09)
    assert m.saturated_steps == len(SATURATED)
    assert m.paired_steps == N
    assert m.saturated_fraction == pytest.approx(len(SATURATED) / N)
    expected = np.array([latency_ns(k) for k in range(N)]) * 1e-9
    assert m.latency_samples == N
    assert m.latency_p50_s == pytest.approx(np.percentile(expected, 50), abs=1e-12)
    assert m.latency_p99_s == pytest.approx(np.percentile(expected, 99), abs=1e-12)
    assert m.latency_max_s == pytest.approx(4e-3, abs=1e-12)
    assert m.steps == N
    assert m.duration_s == pytest.approx((N - 1) * 1e-3)
    assert m.u_max_Tpm == U_MAX
    assert [d.name for d in report.diagnostics] == ["/coil_driver", "/controller"]
    assert report.diagnostics[0].worst_level == 1 and report.diagnostics[0].warnings == 1
    # Without the settle time the first half second's 1 mm shows.
    early = analyze(bags.read_session(session_bag), settle_s=0.0).metrics
    assert early.max_error_m == pytest.approx(1e-3 + 10e-6, rel=1e-9)
    assert early.rms_error_m > 100e-6


def test_cli_report_prints_writes_json_and_figures(
    session_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, js = tmp_path / "fig", tmp_path / "m" / "metrics.json"
    assert cli.main(["report", str(session_bag), "--out", str(out), "--json", str(js)]) == 0
    text = capsys.readouterr().out
    assert "RMS 3D tracking error         10.00 um  (x 10.00 um, y 0.00 um, z 0.00 um)" in text
    assert "saturated 0.500 % of steps (10 of 2000)" in text
    assert "p50 1.003 ms" in text
    assert "max 4.000 ms" in text
    assert "/coil_driver" in text
    data = json.loads(js.read_text())
    for key in (
        "rms_error_m",
        "max_error_m",
        "rms_estimation_error_m",
        "peak_gradient_Tpm",
        "saturated_fraction",
        "latency_p50_s",
        "latency_p99_s",
        "latency_max_s",
        "steps",
    ):
        assert key in data
    assert data["rms_error_m"] == pytest.approx(10e-6, rel=1e-9)
    assert data["steps"] == N
    for name in FIGURES:
        figure = out / name
        assert figure.is_file(), name
        assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert figure.stat().st_size > 10_000


def test_cli_report_settle_option(session_bag: Path, tmp_path: Path) -> None:
    js = tmp_path / "m.json"
    assert cli.main(["report", str(session_bag), "--settle", "0", "--json", str(js)]) == 0
    assert json.loads(js.read_text())["max_error_m"] == pytest.approx(1.01e-3, rel=1e-9)


@pytest.mark.parametrize("topic", ["state_estimate", "applied_gradient", "reference"])
def test_cli_report_missing_topic(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], topic: str
) -> None:
    path = make_session(tmp_path / "partial", skip=(topic,), n=100)
    assert cli.main(["report", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"error: {path}: topic {topic} is missing or empty"


def test_cli_report_not_a_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["report", str(tmp_path / "none")]) == 2
    assert capsys.readouterr().err.strip() == f"error: {tmp_path / 'none'}: no such bag"


def test_report_needs_overlap(tmp_path: Path) -> None:
    session = bags.read_session(make_session(tmp_path / "s", n=200))
    with pytest.raises(BagError, match="settle time"):
        analyze(session, settle_s=5.0)


def test_make_reference_bag_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ref"
    args = ["make-reference-bag", "--out", str(out), "--duration", "1.5", "--seed", "7"]
    assert cli.main(args) == 0
    assert "1500 samples on /reference at 1000 Hz" in capsys.readouterr().out
    track = bags.read_reference(out)
    t, p, _, _ = bags.synthetic_reference(duration_s=1.5, seed=7)
    assert np.array_equal(track.t_ns, t) and np.array_equal(track.p, p)
    assert cli.main(args) == 2
    assert "exists already" in capsys.readouterr().err


def _tube_along_the_session(tmp_path: Path, radius: float) -> Path:
    """A straight tube on the session's reference line, a little longer than the session."""
    p0, v = _reference(0.0)
    u = v / np.linalg.norm(v)
    a, b = p0 - 1e-3 * u, p0 + v * (N * DT * 1e-9) + 1e-3 * u
    path = tmp_path / "tube.yaml"
    path.write_text(
        "frame: vessel\nsegments:\n  - name: tube\n    parent: null\n"
        f"    points: [{a.tolist()}, {b.tolist()}]\n    radii: [{radius!r}, {radius!r}]\n"
    )
    return path


def test_wall_metrics_of_a_session_in_a_tube(
    session_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    robot_radius = 2.5e-4
    _, v = _reference(0.0)
    u = v / np.linalg.norm(v)
    # Off the axis by the part of OFFSET + 1 mm (first half second) normal to the line.
    off = OFFSET + np.array([1e-3, 0.0, 0.0])
    early = float(np.linalg.norm(off - np.dot(off, u) * u))
    late = float(np.linalg.norm(OFFSET - np.dot(OFFSET, u) * u))
    js = tmp_path / "m.json"
    roomy = _tube_along_the_session(tmp_path, robot_radius + early + 1e-4)
    assert cli.main(["report", str(session_bag), "--phantom", str(roomy), "--json", str(js)]) == 0
    wall = json.loads(js.read_text())["wall"]
    assert wall["wall_contacts"] == 0 and wall["contact_time_s"] == 0.0
    assert wall["min_clearance_m"] == pytest.approx(1e-4, abs=1e-9)
    assert "vessel wall: min clearance 100.00 um, 0 contacts" in capsys.readouterr().out
    # A tube the robot fills exactly while it is off by 1 mm: one contact of half a second.
    snug = _tube_along_the_session(tmp_path, robot_radius + early)
    report = analyze(bags.read_session(session_bag), settle_s=1.0)
    phantom = load_phantom(snug)
    wall = with_wall_metrics(report, phantom, robot_radius).metrics.wall
    assert wall["wall_contacts"] == 1
    assert wall["contact_time_s"] == pytest.approx(0.5, abs=2e-3)
    assert wall["min_clearance_m"] == pytest.approx(0.0, abs=1e-9)
    assert late < early
    # A session that did not start in the lumen gets no wall metrics.
    narrow = _tube_along_the_session(tmp_path, robot_radius)
    assert with_wall_metrics(report, load_phantom(narrow), robot_radius).metrics.wall is None


def test_coil_currents_energy_and_temperature(tmp_path: Path, capsys) -> None:
    from sensor_msgs.msg import JointState

    from microrobot_control.actuation.coils import load_coils

    coils = load_coils(CONFIG_DIR / "ema_coils.yaml")
    path = make_session(tmp_path / "with_coils")
    # A second bag: the session plus constant currents on every coil, 1 kHz for 2 s; every
    # third step answered twice (a lock-step step published again), recorded twice.
    current = 0.5 * coils.current_limits
    with RawBagWriter(tmp_path / "coils_only") as bag:
        bag.add_topic("/coil_currents", bags.JOINT_STATE_TYPE)
        for k in range(N):
            msg = JointState()
            _stamp(msg, T0 + k * DT)
            msg.name = list(coils.names)
            msg.effort = [float(i) for i in current]
            bag.write("/coil_currents", WALL0 + 2 * k, serialize_message(msg))
            if k % 3 == 0:  # a later copy that differs: only the first recorded may be kept
                msg.effort = [0.9 * float(i) for i in current]
                bag.write("/coil_currents", WALL0 + 2 * k + 1, serialize_message(msg))
    every_copy = bags.read_coil_currents(tmp_path / "coils_only", once_per_stamp=False)
    assert len(every_copy.stamp_ns) == N + (N + 2) // 3
    recorded = bags.read_coil_currents(tmp_path / "coils_only")
    assert recorded.names == coils.names and recorded.current.shape == (N, len(coils))
    np.testing.assert_array_equal(recorded.stamp_ns, T0 + np.arange(N) * DT)
    np.testing.assert_array_equal(recorded.current, np.tile(current, (N, 1)))
    assert bags.read_coil_currents(path) is None  # a session without coil_currents
    summary, temperatures = coil_summary(recorded, coils)
    # Joule heat, exactly: sum of I^2 R over N periods of 1 ms.
    expected = float(np.sum(current**2 * coils.resistances) * N * 1e-3)
    assert summary["energy_J"] == pytest.approx(expected, rel=1e-12)
    assert summary["peak_current_A"] == pytest.approx(float(current.max()))
    # Heating from ambient, below the steady state, monotonic.
    assert np.all(np.diff(temperatures, axis=0) >= 0.0)
    assert summary["peak_temperature_C"] == pytest.approx(float(temperatures.max()))
    other = load_coils(CONFIG_DIR / "ema_coils.yaml")
    renamed = bags.CoilCurrents(recorded.stamp_ns, tuple(reversed(other.names)), recorded.current)
    with pytest.raises(BagError, match="not those of"):
        coil_summary(renamed, other)


def test_the_running_contact_count_is_wall_metrics_rule() -> None:
    """The plant node's ContactCounter and wall_metrics count the same contacts and time."""
    from microrobot_control.experiments.metrics import ContactCounter, wall_metrics

    rng = np.random.default_rng(5)
    clearance = np.repeat(rng.choice([2e-6, 0.0, -1e-12, 5e-10], size=300), 3)
    counter = ContactCounter(1e-5)
    for c in clearance:
        counter.add(float(c))
    expected = wall_metrics(clearance, 1e-3)
    assert counter.contacts == expected.wall_contacts > 0
    assert counter.contact_steps * 1e-3 == pytest.approx(expected.contact_time_s)
    assert counter.min_clearance == expected.min_clearance_m
