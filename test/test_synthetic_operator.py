"""Synthetic operator: reproducible, inside the Falcon box, where the robot fits, pauses, tremor."""

from __future__ import annotations

import numpy as np
import pytest

from microrobot_control.teleop.falcon import EmulatedFalcon
from microrobot_control.teleop.falcon.kinematics import WORKSPACE
from microrobot_control.teleop.joystick import WorkspaceMapping
from microrobot_control.teleop.synthetic_operator import SyntheticOperator
from microrobot_control.world.reference import fitting_path
from microrobot_control.world.vessel import VesselError

ROBOT_RADIUS = 0.25e-3
RATE = 1000.0


@pytest.fixture(scope="module")
def operator(phantom, mapping):
    return SyntheticOperator(phantom, mapping, "left_up_b", seed=3)


def _times(op: SyntheticOperator) -> np.ndarray:
    return np.arange(int(round(op.duration * RATE)) + 1) / RATE


def test_reproducible_from_the_seed(phantom, mapping, operator):
    t = _times(operator)
    again = SyntheticOperator(phantom, mapping, "left_up_b", seed=3)
    np.testing.assert_array_equal(again.hand(t), operator.hand(t))
    other = SyntheticOperator(phantom, mapping, "left_up_b", seed=4)
    np.testing.assert_array_equal(other.hand_path(t), operator.hand_path(t))
    assert np.max(np.abs(other.tremor(t) - operator.tremor(t))) > 1e-5


def test_scalar_and_vector_time_agree_and_drive_the_emulator(operator):
    t = np.array([0.0, 3.3, 17.01, 45.5])
    many = operator.hand(t)
    assert many.shape == (4, 3)
    for ti, row in zip(t, many, strict=True):
        one = operator.hand(float(ti))
        assert one.shape == (3,)
        np.testing.assert_allclose(one, row, atol=0)
    assert isinstance(operator.buttons(1.0), int)
    falcon = EmulatedFalcon(hand=operator.hand, buttons=operator.buttons, firmware_loaded=True)
    np.testing.assert_allclose(falcon.position, operator.hand(0.0), atol=0)


@pytest.mark.parametrize("clutch", [False, True])
def test_stays_inside_the_falcon_workspace(phantom, mapping, clutch):
    for branch in phantom.branches:
        op = SyntheticOperator(phantom, mapping, branch, seed=1, clutch=clutch)
        hand = op.hand(_times(op))
        assert WORKSPACE.contains(hand).all(), branch


@pytest.mark.parametrize("clearance", [0.0, 20e-6, 50e-6, 100e-6])
def test_mapped_noise_free_path_stays_where_the_robot_fits(phantom, mapping, clearance):
    for branch in phantom.branches:
        op = SyntheticOperator(
            phantom, mapping, branch, clearance=clearance, robot_radius=ROBOT_RADIUS
        )
        t = _times(op)[::5]
        vessel = mapping.forward(op.hand_path(t), offset=np.zeros(3))
        np.testing.assert_allclose(vessel, op.path(t), atol=1e-15)
        # and the polyline's own vertices, between which the path runs straight
        corners = mapping.forward(mapping.inverse(op.points), offset=np.zeros(3))
        gap = -phantom.signed_distance(np.vstack([vessel, corners])) - ROBOT_RADIUS
        assert gap.min() >= clearance - 1e-9, (branch, gap.min())


def test_junction_uses_the_narrower_child_radius(phantom, mapping):
    # left_up_a starts at 0.34 mm: with 0.1 mm clearance the robot does not fit past B4.
    # Path_to's radii (the parent's 0.5 mm at the junction) would run 0.8 mm into left_up_a.
    path = phantom.path_to("left_up_a")
    naive = fitting_path(path.points, path.radii, robot_radius=ROBOT_RADIUS, clearance=100e-6)
    naive_gap = -phantom.signed_distance(naive) - ROBOT_RADIUS
    assert naive_gap.min() < 100e-6 - 1e-5  # the naive path does not keep the clearance
    op = SyntheticOperator(phantom, mapping, "left_up_a", clearance=100e-6)
    assert op.bifurcations == ("trunk", "left")  # B4 (end of left_up) is not reached
    assert op.length < np.sum(np.linalg.norm(np.diff(path.points[:7], axis=0), axis=1))


def test_pauses_at_the_bifurcations(phantom, operator):
    pauses = operator.pauses()
    assert operator.bifurcations == ("trunk", "left", "left_up")
    assert len(pauses) == 4  # three bifurcations and the far end
    for event, name in zip(pauses[:3], operator.bifurcations, strict=True):
        assert event.t_end - event.t_start == pytest.approx(operator.pause_s)
        t = np.linspace(event.t_start, event.t_end, 200)
        junction = np.broadcast_to(phantom.branch(name).points[-1], (len(t), 3))
        np.testing.assert_allclose(operator.path(t), junction, atol=1e-15)
        np.testing.assert_array_equal(operator.path_velocity(t), 0.0)
        hand = operator.hand_path(t)
        np.testing.assert_allclose(np.diff(hand, axis=0), 0.0, atol=1e-15)
    # the speed ramps down to zero into each pause, and is not zero between them
    for event in pauses:
        before = operator.path_velocity(np.array([event.t_start - 0.5, event.t_start - 1e-4]))
        speed = np.linalg.norm(before, axis=1)
        assert speed[0] > 1e-5 and speed[1] < 1e-9
    t = _times(operator)
    np.testing.assert_allclose(operator.path(t[[0, -1]]), phantom.branch("trunk").points[[0, 0]])
    speed = np.linalg.norm(operator.path_velocity(t), axis=1)
    assert speed.max() == pytest.approx(operator.peak_speed, rel=1e-3)
    # the finite-difference velocity of the path agrees with path_velocity, away from the
    # polyline's corners (where the direction turns at once)
    p = operator.path(t)
    v = operator.path_velocity(t)
    straight = np.all(np.abs(np.diff(v / np.maximum(speed, 1e-30)[:, None], axis=0)) < 1e-9, 1)
    assert straight.mean() > 0.99
    fd = np.diff(p, axis=0) * RATE
    mid = operator.path_velocity(t[:-1] + 0.5 / RATE)
    np.testing.assert_allclose(fd[straight], mid[straight], atol=1e-9)


def test_tremor_spectrum_peaks_in_the_band(operator):
    t = np.arange(20000) / RATE
    tremor = operator.tremor(t)
    assert np.max(np.abs(tremor)) <= operator.tremor_amplitude
    assert np.max(np.abs(tremor)) > 0.5 * operator.tremor_amplitude
    np.testing.assert_allclose(operator.hand(t) - operator.hand_path(t), tremor, atol=1e-15)
    freq = np.fft.rfftfreq(len(t), 1 / RATE)
    band = (freq >= 8.0) & (freq <= 12.0)
    for axis in range(3):
        power = np.abs(np.fft.rfft(tremor[:, axis])) ** 2
        assert 8.0 <= freq[np.argmax(power)] <= 12.0
        assert power[band].sum() > 0.99 * power.sum()
    quiet = SyntheticOperator(
        operator.phantom, operator.mapping, "trunk", tremor_amplitude=0.0, seed=3
    )
    np.testing.assert_array_equal(quiet.tremor(t), 0.0)


def test_clutch_press_reindexes_and_the_mapped_path_is_unchanged(phantom):
    mapping = WorkspaceMapping.fit_to_phantom(phantom)
    op = SyntheticOperator(phantom, mapping, "left_up_b", clutch=True)
    t = _times(op)
    buttons = op.buttons(t)
    a, b = op.clutch_interval
    far = op.pauses()[-1]
    assert far.t_start < a < b < far.t_end
    np.testing.assert_array_equal(buttons != 0, (t >= a) & (t < b))
    assert np.all(buttons[buttons != 0] == mapping.clutch_button)
    assert np.linalg.norm(op.clutch_shift) > 3e-3  # the hand moves by millimetres meanwhile
    hand = op.hand_path(t)
    mapping.reset()
    out = np.array([mapping.update(h, k) for h, k in zip(hand, buttons, strict=True)])
    np.testing.assert_allclose(out, op.path(t), atol=1e-15)
    # without re-indexing the way back would be off by the shift
    unindexed = mapping.forward(hand[-1], offset=np.zeros(3))
    off = np.linalg.norm(unindexed - op.path(t[-1]))
    assert off == pytest.approx(mapping.scale * np.linalg.norm(op.clutch_shift))
    assert "clutch" in op.describe()


def test_describe_says_synthetic(operator):
    text = operator.describe()
    for word in ("Synthetic", "not a human", "left_up_b", "seed 3", "8-12 Hz", "60 s"):
        assert word in text
    assert operator.duration == 60.0
    assert operator.events[-1].t_end == pytest.approx(operator.duration)


def test_invalid_scripts_rejected(phantom, mapping):
    with pytest.raises(ValueError, match="duration_s"):
        SyntheticOperator(phantom, mapping, "left_up_b", duration_s=8.0)
    with pytest.raises(ValueError, match="workspace"):
        SyntheticOperator(phantom, WorkspaceMapping(scale=0.1), "left_up_b")
    with pytest.raises(VesselError, match="unknown branch"):
        SyntheticOperator(phantom, mapping, "aorta")
    with pytest.raises(ValueError, match="tremor_band"):
        SyntheticOperator(phantom, mapping, "trunk", tremor_band=(12.0, 8.0))
    with pytest.raises(ValueError, match="clearance"):
        SyntheticOperator(phantom, mapping, "trunk", clearance=-1e-6)
    with pytest.raises(ValueError, match="pause_s"):
        SyntheticOperator(phantom, mapping, "trunk", pause_s=0.0, clutch=True)
    with pytest.raises(ValueError, match="narrower"):
        SyntheticOperator(phantom, mapping, "trunk", clearance=0.7e-3)
