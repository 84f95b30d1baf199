"""Falcon driver against the byte-level emulator: firmware upload, the loop, homing, faults."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from microrobot_control.errors import MicrorobotError
from microrobot_control.teleop.falcon import kinematics as kin
from microrobot_control.teleop.falcon.device import FalconDevice, FalconState, HomingState
from microrobot_control.teleop.falcon.emulator import RUNNING, EmulatedFalcon
from microrobot_control.teleop.falcon.errors import (
    DeviceLost,
    FalconNotFound,
    FalconTimeout,
    FirmwareError,
    KinematicsError,
)
from microrobot_control.teleop.falcon.firmware import load_firmware
from microrobot_control.teleop.falcon.protocol import (
    HANDSHAKE_QUERY,
    LED_BLUE,
    LED_GREEN,
    LED_RED,
    NORMAL_BAUD,
    UPLOAD_BAUD,
    encode_status,
)
from microrobot_control.teleop.falcon.transport import PyFtdiTransport, Transport

FIRMWARE_SIZE = 1000  # [bytes] 17 chunks of 62 (the last one short)


class Recorder:
    """A Transport wrapper logging every call, to check the order of the link settings."""

    def __init__(self, inner: EmulatedFalcon) -> None:
        self.inner = inner
        self.calls: list[tuple[str, Any]] = []

    def __getattr__(self, name: str) -> Callable[..., Any]:
        method = getattr(self.inner, name)

        def call(*args: Any) -> Any:
            self.calls.append((name, args[0] if args else None))
            return method(*args)

        return call

    def names(self) -> list[str]:
        return [name for name, _ in self.calls]


@pytest.fixture
def image() -> bytes:
    # random bytes made up here: the real firmware is Novint's and never enters the repo
    return np.random.default_rng(42).bytes(FIRMWARE_SIZE)


@pytest.fixture
def firmware_file(tmp_path: Path, image: bytes) -> Path:
    path = tmp_path / "test_firmware.bin"
    path.write_bytes(image)
    return path


def _emulator(**options: Any) -> EmulatedFalcon:
    falcon = EmulatedFalcon(**options)
    falcon.open()
    return falcon


def _run_until_homed(device: FalconDevice, limit: int = 1000) -> list[FalconState]:
    states = []
    for _ in range(limit):
        states.append(device.cycle())
        if states[-1].is_homed:
            return states
    raise AssertionError("the emulated Falcon never homed")


def _one_line(exc: BaseException) -> bool:
    return isinstance(exc, MicrorobotError) and "\n" not in str(exc) and len(str(exc)) > 10


# -- firmware ----------------------------------------------------------------------------------


def test_firmware_sequence_and_link_settings(firmware_file: Path, image: bytes) -> None:
    falcon = _emulator(expected_firmware=image)
    link = Recorder(falcon)
    report = load_firmware(link, firmware_file)
    assert report.attempts == 1
    assert report.bytes_sent == FIRMWARE_SIZE
    assert report.chunks == 17
    assert report.handshake_tries == 1
    assert report.failures == ()
    setup = link.calls[:6]
    assert setup == [
        ("purge", None),
        ("set_latency_timer", 16),
        ("set_baudrate", 9600),
        ("set_rts", False),
        ("set_dtr", False),
        ("set_dtr", True),
    ]
    after_handshake = link.calls[link.calls.index(("set_dtr", False), 6) :][:4]
    assert after_handshake[:2] == [("set_dtr", False), ("set_baudrate", UPLOAD_BAUD)]
    assert ("write", b"\x41") in after_handshake
    chunks = [arg for name, arg in link.calls if name == "write"][2:]
    assert [len(c) for c in chunks] == [62] * 16 + [8]
    assert b"".join(chunks) == image
    assert link.calls[-3:] == [
        ("set_latency_timer", 1),
        ("set_baudrate", NORMAL_BAUD),
        ("purge", None),
    ]
    assert falcon.mode == RUNNING
    assert bytes(falcon.image) == image


def test_handshake_with_leading_zero_and_silent_queries(firmware_file: Path, image: bytes) -> None:
    falcon = _emulator(leading_zero=True, silent_handshakes=7, expected_firmware=image)
    report = load_firmware(falcon, firmware_file)
    assert report.attempts == 1
    assert report.handshake_tries == 8
    assert falcon.mode == RUNNING


def test_handshake_failure_after_100_tries(firmware_file: Path) -> None:
    falcon = _emulator(silent_handshakes=10_000)
    link = Recorder(falcon)
    with pytest.raises(FirmwareError, match="after 100 tries") as info:
        load_firmware(link, firmware_file)
    assert _one_line(info.value)
    assert [arg for name, arg in link.calls if name == "write"] == [HANDSHAKE_QUERY] * 100
    assert falcon.upload_attempts == 0
    assert falcon.mode != RUNNING


def test_corrupted_chunk_is_retried(firmware_file: Path, image: bytes) -> None:
    falcon = _emulator(corrupt_echo=[(0, 5)], expected_firmware=image)
    report = load_firmware(falcon, firmware_file)
    assert report.attempts == 2
    assert len(report.failures) == 1
    assert "chunk 5" in report.failures[0]
    assert falcon.upload_attempts == 2
    assert falcon.mode == RUNNING
    assert bytes(falcon.image) == image


def test_every_attempt_corrupted_fails_clearly(firmware_file: Path) -> None:
    falcon = _emulator(corrupt_echo=[(n, 3) for n in range(10)])
    with pytest.raises(FirmwareError, match="all 10 attempts; last: chunk 3") as info:
        load_firmware(falcon, firmware_file)
    assert _one_line(info.value)
    assert str(firmware_file) in str(info.value)
    assert falcon.upload_attempts == 10
    assert falcon.mode != RUNNING

    falcon = _emulator(corrupt_echo=[(n, 0) for n in range(3)])
    with pytest.raises(FirmwareError, match="all 3 attempts"):
        load_firmware(falcon, firmware_file, attempts=3)
    assert falcon.upload_attempts == 3
    # a fourth attempt would have worked: the keyword really bounds the retries
    assert load_firmware(falcon, firmware_file, attempts=1).attempts == 1


@pytest.mark.parametrize("kind", ["missing", "empty", "directory"])
def test_bad_firmware_path_errors_before_touching_the_device(tmp_path: Path, kind: str) -> None:
    path = tmp_path / "novint.bin"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "directory":
        path.mkdir()
    link = Recorder(_emulator())
    with pytest.raises(FirmwareError) as info:
        FalconDevice(link).load_firmware(path)
    assert str(path) in str(info.value)
    assert _one_line(info.value)
    assert link.calls == []


def test_device_uploads_then_runs(firmware_file: Path, image: bytes) -> None:
    falcon = EmulatedFalcon(expected_firmware=image, homing_cycles=2)
    with FalconDevice(falcon) as device:
        with pytest.raises(FalconTimeout, match="no status packet"):
            device.cycle()  # bootloader only: nobody answers command packets
        assert not device.firmware_running()
        assert device.load_firmware(firmware_file).attempts == 1
        assert device.firmware_running()
        _run_until_homed(device)
    assert not falcon.is_open
    assert falcon.last_command.torques == (0, 0, 0)  # zero torque on the way out


# -- the loop and homing -----------------------------------------------------------------------


def test_homing_sequence_and_leds() -> None:
    falcon = EmulatedFalcon(firmware_loaded=True, homing_cycles=(5, 8, 12))
    with FalconDevice(falcon, auto_home=False) as device:
        for _ in range(20):  # without homing the flags never come
            state = device.cycle()
            assert state.homing is HomingState.UNHOMED
            assert state.leds == LED_RED
            assert falcon.last_command.homing is False
        assert state.homed == (False, False, False)
        device.start_homing()
        states = [device.cycle() for _ in range(14)]
        assert falcon.last_command.homing is False  # the bit is released once homed
        assert falcon.last_command.leds == LED_GREEN
    homed_at = [[s.cycle for s in states if s.homed[i]][0] - states[0].cycle for i in range(3)]
    assert homed_at == [4, 7, 11]  # the n-th packet with the homing bit homes the encoder
    for s in states[:11]:
        assert s.homing is HomingState.HOMING
        assert s.leds == LED_BLUE
    assert states[11].homing is HomingState.HOMED
    assert states[12].leds == LED_GREEN


def test_auto_home_and_rehoming_after_a_reset() -> None:
    falcon = EmulatedFalcon(firmware_loaded=True, homing_cycles=3)
    with FalconDevice(falcon) as device:
        first = device.cycle()
        assert first.homing is HomingState.HOMING
        assert falcon.last_command.homing is True
        _run_until_homed(device)
        falcon.homed = [False, True, True]  # the Falcon lost its homing (reset, glitch)
        state = device.cycle((0.0, 0.0, 1.0))
        assert state.homing is HomingState.HOMING
        state = device.cycle((0.0, 0.0, 1.0))
        assert state.force_zeroed
        assert state.counts == (0, 0, 0)
        assert _run_until_homed(device)[-1].is_homed


def test_no_force_before_homing() -> None:
    falcon = EmulatedFalcon(firmware_loaded=True, homing_cycles=(10, 20, 30))
    force = (0.5, -0.5, 2.0)
    with FalconDevice(falcon) as device:
        states = []
        while not (states and states[-1].is_homed):
            states.append(device.cycle(force))
            assert falcon.last_command.torques == (0, 0, 0)
        assert all(s.force_zeroed and s.counts == (0, 0, 0) for s in states)
        assert all(s.force == force for s in states)
        state = device.cycle(force)
        assert not state.force_zeroed
        expected = kin.force_to_counts(states[-1].position, force)
        np.testing.assert_array_equal(state.counts, expected)
        assert falcon.last_command.torques == state.counts
        assert device.cycle(None).counts == (0, 0, 0)  # None: zero torque, not an error
        with pytest.raises(KinematicsError, match="3 numbers"):
            device.cycle((1.0, 2.0))
        with pytest.raises(KinematicsError, match="not finite"):
            device.cycle((1.0, 2.0, float("inf")))


def test_force_limit_in_the_loop() -> None:
    falcon = EmulatedFalcon(firmware_loaded=True, homing_cycles=1)
    with FalconDevice(falcon, count_limit=1000) as device:
        _run_until_homed(device)
        rng = np.random.default_rng(0)
        for _ in range(200):
            state = device.cycle(rng.normal(size=3) * 100.0)  # up to several hundred N
            assert max(abs(c) for c in state.counts) <= 1000
            assert max(abs(c) for c in falcon.last_command.torques) <= 1000
        assert state.force_limited


def test_force_moves_a_compliant_hand_the_right_way() -> None:
    """End to end: the emulator turns the counts back into a force on a springy hand."""
    compliance = 1e-3  # [m/N]
    hand = (0.005, -0.004, 0.13)
    falcon = EmulatedFalcon(firmware_loaded=True, homing_cycles=1, hand=hand, compliance=compliance)
    with FalconDevice(falcon) as device:
        _run_until_homed(device)
        for force in [(2.0, 0.0, 0.0), (0.0, -2.0, 0.0), (0.0, 0.0, 3.0), (1.0, 1.0, -1.0)]:
            for _ in range(3):
                state = device.cycle(force)
            moved = np.array(falcon.position) - hand
            np.testing.assert_allclose(moved, compliance * np.array(force), atol=2e-6)
            # the driver sees the displaced grip too (to within encoder quantisation)
            np.testing.assert_allclose(state.position, falcon.position, atol=1e-4)


def _quantisation_bound(position: np.ndarray) -> np.ndarray:
    """Largest error per axis [m] from rounding each encoder to a whole count (first order)."""
    inverse = np.linalg.inv(kin.jacobian(position))
    return np.abs(inverse).sum(axis=1) * 0.5 * kin.RAD_PER_COUNT * 1.01 + 1e-9


def _hand(t: float) -> tuple[float, float, float]:
    """A Lissajous path through the whole workspace box."""
    lo, hi = np.array(kin.WORKSPACE.lower), np.array(kin.WORKSPACE.upper)
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * 0.98
    phase = np.array(
        [np.sin(2 * np.pi * 1.1 * t), np.sin(2 * np.pi * 0.7 * t + 1), np.cos(2.3 * t)]
    )
    x, y, z = mid + half * phase
    return (float(x), float(y), float(z))


@pytest.mark.parametrize("read_chunk", [None, 5])
def test_grip_position_recovered_to_encoder_quantisation(read_chunk: int | None) -> None:
    falcon = EmulatedFalcon(
        firmware_loaded=True,
        homing_cycles=(3, 4, 5),
        unhomed_offsets=(300, -250, 180),
        hand=_hand,
        read_chunk=read_chunk,
    )
    with FalconDevice(falcon) as device:
        before = _run_until_homed(device)[:-1]
        errors = [np.abs(np.array(s.position) - _hand((s.cycle + 1) * 1e-3)) for s in before]
        assert min(e.max() for e in errors) > 1e-3  # unhomed counts: position off by mm
        steps = []
        for _ in range(3000):  # 3 s of simulated time, across the box
            state = device.cycle()
            truth = np.array(falcon.position)
            error = np.abs(np.array(state.position) - truth)
            assert np.all(error <= _quantisation_bound(truth)), (state.cycle, error)
            assert state.encoders == falcon.true_counts()
            steps.append(state.fk_iterations)
    assert max(steps) <= 2


def test_buttons_and_state_fields() -> None:
    falcon = EmulatedFalcon(
        firmware_loaded=True, homing_cycles=1, buttons=lambda t: int(t * 1000) % 16
    )
    with FalconDevice(falcon) as device:
        states = [device.cycle() for _ in range(40)]
    assert [s.buttons for s in states] == [(k + 1) % 16 for k in range(40)]
    assert [s.cycle for s in states] == list(range(40))
    last = states[-1]
    np.testing.assert_allclose(last.angles, kin.encoder_to_angle(last.encoders))
    assert last.position_valid
    assert 0.0 < last.cycle_time < 0.1
    np.testing.assert_allclose(last.position, kin.ORIGIN, atol=1e-4)


def test_resync_in_the_loop_drops_noise_and_stale_packets() -> None:
    falcon = EmulatedFalcon(firmware_loaded=True, homing_cycles=1, hand=(0.01, 0.0, 0.12))
    with FalconDevice(falcon) as device:
        _run_until_homed(device)
        falcon.inject(b"\x00\x13<ABC")  # noise and a broken start
        state = device.cycle()
        np.testing.assert_allclose(state.position, (0.01, 0.0, 0.12), atol=1e-4)
        # a stale packet queued ahead of the reply: the newest one wins
        falcon.inject(encode_status((0, 0, 0), homed=(True, True, True)))
        state = device.cycle()
        np.testing.assert_allclose(state.position, (0.01, 0.0, 0.12), atol=1e-4)


# -- faults ------------------------------------------------------------------------------------


def test_timeout_then_recovery() -> None:
    falcon = EmulatedFalcon(firmware_loaded=True, homing_cycles=1, hand=(0.0, 0.01, 0.14))
    with FalconDevice(falcon) as device:
        _run_until_homed(device)
        falcon.drop_replies(1)
        with pytest.raises(FalconTimeout) as info:
            device.cycle()
        assert _one_line(info.value)
        # a late reply to the lost cycle must not be taken for the next one
        falcon.inject(encode_status((0, 0, 0), homed=(True, True, True)))
        state = device.cycle()
        np.testing.assert_allclose(state.position, (0.0, 0.01, 0.14), atol=1e-4)


def test_endless_line_noise_times_out() -> None:
    class Noise(EmulatedFalcon):
        def read(self, n: int, timeout_s: float) -> bytes:
            self.reads = getattr(self, "reads", 0) + 1
            return b"\x00<AB"

    falcon = Noise(firmware_loaded=True)
    with FalconDevice(falcon) as device:
        with pytest.raises(FalconTimeout):
            device.cycle()
    assert falcon.reads == 256


def test_unplug_raises_device_lost() -> None:
    falcon = EmulatedFalcon(firmware_loaded=True, homing_cycles=1)
    with FalconDevice(falcon) as device:
        _run_until_homed(device)
        falcon.unplug()
        with pytest.raises(DeviceLost, match="unplugged") as info:
            device.cycle((0.0, 0.0, 1.0))
        assert _one_line(info.value)
    assert not falcon.is_open  # closing after the loss still works


def test_transports_follow_the_protocol() -> None:
    assert isinstance(EmulatedFalcon(), Transport)
    assert isinstance(PyFtdiTransport(), Transport)


def test_missing_usb_falcon_is_reported_in_one_line() -> None:
    # no Falcon is plugged into the test machine (and maybe no libusb at all)
    transport = PyFtdiTransport(index=7)
    with pytest.raises(FalconNotFound, match="udev") as info:
        transport.open()
    assert _one_line(info.value)
    assert "0403:cb48" in str(info.value)
    assert not transport.is_open
    with pytest.raises(FalconNotFound):
        with FalconDevice.usb(index=7):
            pass
