"""The reference along the phantom's centerline (the demo's bundled session)."""

from __future__ import annotations

import numpy as np
import pytest

from microrobot_control.bags import read_reference
from microrobot_control.cli import main
from microrobot_control.config import CONFIG_DIR, load_robot
from microrobot_control.world.reference import centerline_reference

REPO = CONFIG_DIR.parent


def test_out_and_back_inside_the_lumen_smooth_and_at_rest(phantom):
    path = phantom.path_to("left_up_b")
    t_ns, p, v, a = centerline_reference(path.points, duration_s=20.0, rate_hz=1000.0, pause_s=2.0)
    dt = 1e-3
    np.testing.assert_allclose(p[0], path.points[0], atol=1e-12)
    np.testing.assert_allclose(p[-1], path.points[0], atol=1e-9)
    np.testing.assert_allclose(v[[0, -1]], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.gradient(p, dt, axis=0)[1:-1], v[1:-1], atol=1e-8)
    # (the spline's third derivative jumps at its knots: a few samples differ by ~2e-6 there)
    np.testing.assert_allclose(np.gradient(v, dt, axis=0)[1:-1], a[1:-1], atol=1e-5)
    assert np.all(phantom.signed_distance(p) < 0.0)
    # it reaches the far end of the branch
    far = np.linalg.norm(p - path.points[-1], axis=1).min()
    assert far < 1e-9
    assert np.all(np.diff(t_ns) == 1_000_000)


@pytest.mark.parametrize(
    ("name", "clearance"), [("falcon_left_up_b_60s", 20e-6), ("falcon_right_b_60s", 20e-6)]
)
def test_bundled_falcon_sessions_keep_the_robot_clear_of_the_wall(phantom, name, clearance):
    robot = load_robot(CONFIG_DIR / "robot.yaml")
    track = read_reference(REPO / "bags" / name)
    duration = (track.t_ns[-1] - track.t_ns[0]) * 1e-9
    assert duration > 59.0 and len(track.t_ns) > 50 * duration  # recorded near 1 kHz
    gap = -phantom.signed_distance(track.p) - robot.radius
    assert gap.min() >= clearance - 1e-6  # the operator's path, filtered, where the robot fits
    np.testing.assert_allclose(track.p[0], [1e-3, 1e-3, 2.5e-3], atol=1e-12)  # the injection point
    np.testing.assert_allclose(track.p[-1], track.p[0], atol=2e-6)  # and back, tremor aside


def test_make_reference_bag_clearance_option(tmp_path, phantom):
    out = tmp_path / "b"
    args = ["make-reference-bag", "--out", str(out), "--duration", "12", "--branch", "left_up_b"]
    assert main([*args, "--clearance", "5e-5"]) == 0
    clearance = -phantom.signed_distance(read_reference(out).p) - 2.5e-4
    assert 5e-5 - 1e-6 <= clearance.min() <= 5e-5 + 2e-6
    # The robot does not fit anywhere with a clearance of a millimetre: one line, exit 2.
    assert main([*args[:2], str(tmp_path / "c"), *args[3:], "--clearance", "1e-3"]) == 2


def test_unknown_branch_is_one_line(tmp_path, capsys):
    assert main(["make-reference-bag", "--out", str(tmp_path / "b"), "--branch", "nowhere"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nowhere" in err[0]
    assert not (tmp_path / "b").exists()
