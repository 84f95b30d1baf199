"""microrobot timeline: the hops from the publishers' send times, the node that fell behind."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message

from microrobot_control import bags, cli
from microrobot_control.bags import BagError, RawBagWriter
from microrobot_control.experiments.timeline import format_timeline, session_timeline

MS = 1_000_000
FRAME = 10 * MS  # a 100 Hz camera
WALL0 = 1_700_000_000_000_000_000


def hops_ms(k: int) -> tuple[float, float, float]:
    """Observer, controller, coil driver hop [ms] of frame k: 1 ms each, but in the second
    second the controller takes 30 ms, in the third the observer waits 20 ms."""
    second = k // 100
    return (20.0 if second == 2 else 1.0, 30.0 if second == 1 else 1.0, 1.0)


def make_bag(path: Path, *, frames: int = 400, with_telemetry: bool = True) -> Path:
    messages: list[tuple[int, str, bytes]] = []
    for k in range(frames):
        stamp = WALL0 + k * FRAME
        t = stamp + MS  # published 1 ms after exposure
        for topic, cls, hop in (
            ("/measured_position", PointStamped, 0.0),
            ("/state_estimate", Odometry, hops_ms(k)[0]),
            ("/gradient_command", Vector3Stamped, hops_ms(k)[1]),
            ("/applied_gradient", Vector3Stamped, hops_ms(k)[2]),
        ):
            t += round(hop * MS)
            msg = cls()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            messages.append((t, topic, serialize_message(msg)))
    if with_telemetry:
        for second in range(frames // 100):
            diag = DiagnosticArray()
            log = WALL0 + MS + second * 1_000_000_000 + 999 * MS
            for name, cb in (("/controller", 25.0 if second == 1 else 0.5), ("/observer", 0.5)):
                values = {"cb_p99_ms": cb, "cb_busy": 0.1, "cpu_s": 0.3 * (second + 1)}
                diag.status.append(
                    DiagnosticStatus(
                        name=name,
                        message="ok",
                        values=[KeyValue(key=k, value=str(v)) for k, v in values.items()],
                    )
                )
            messages.append((log, "/diagnostics", serialize_message(diag)))
    with RawBagWriter(path, custom_data={"log_time_is": "source"}) as bag:
        bag.add_topic("/measured_position", bags.POINT_TYPE)
        bag.add_topic("/state_estimate", bags.ODOMETRY_TYPE)
        bag.add_topic("/gradient_command", bags.VECTOR_TYPE)
        bag.add_topic("/applied_gradient", bags.VECTOR_TYPE)
        bag.add_topic("/diagnostics", bags.DIAGNOSTICS_TYPE)
        for log, topic, data in sorted(messages, key=lambda m: m[0]):
            bag.write(topic, log, data)
    return path


def test_the_node_that_fell_behind_and_why(tmp_path: Path) -> None:
    timeline = session_timeline(bags.read_session(make_bag(tmp_path / "s")))
    assert timeline.frame_period_s == pytest.approx(0.01)
    assert timeline.log_time_is == "source"
    rows = timeline.rows
    assert [r.frames for r in rows] == [100, 100, 100, 100]
    assert rows[0].latency_p50_ms == pytest.approx(3.0) and rows[0].behind is None
    assert rows[1].hop_p99_ms["controller"] == pytest.approx(30.0)
    assert rows[1].latency_p50_ms == pytest.approx(32.0)
    assert rows[1].behind == "controller" and rows[1].why.startswith("its own work")
    assert rows[2].behind == "observer" and rows[2].why.startswith("waiting")
    assert "process CPU 30 %" in rows[2].why
    assert rows[3].behind is None
    text = format_timeline(timeline)
    assert "2 of 4 s with the loop's p99 over a frame period" in text
    assert "controller 1 s" in text and "observer 1 s" in text


def test_without_telemetry_the_hops_still_name_the_node(tmp_path: Path) -> None:
    timeline = session_timeline(bags.read_session(make_bag(tmp_path / "s", with_telemetry=False)))
    assert timeline.rows[1].behind == "controller"
    assert "no telemetry from /controller" in timeline.rows[1].why


def test_cli_timeline_and_its_errors(tmp_path: Path, capsys) -> None:
    bag = make_bag(tmp_path / "s")
    js = tmp_path / "t.json"
    assert cli.main(["timeline", str(bag), "--json", str(js)]) == 0
    assert "behind" in capsys.readouterr().out
    assert json.loads(js.read_text())["rows"][1]["behind"] == "controller"
    assert cli.main(["timeline", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip()
    assert "missing: no such bag" in err and len(err.splitlines()) == 1


def test_too_few_frames_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="fewer than two"):
        session_timeline(bags.read_session(make_bag(tmp_path / "s", frames=1)))
