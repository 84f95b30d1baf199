"""Soft start, ramp down and slew limits (microrobot_control.actuation.ramp)."""

from __future__ import annotations

import numpy as np
import pytest

from microrobot_control.actuation.coils import load_coils
from microrobot_control.actuation.ramp import ArmingLevel, RampError, limit_rate, slew_limit
from microrobot_control.config import config_path

MS = 1_000_000


def test_the_level_ramps_up_and_down_at_its_rate_on_any_interval():
    level = ArmingLevel(0.5)
    assert level.advance(0) == 0.0
    level.aim(1.0, 0)
    assert level.advance(100 * MS) == pytest.approx(0.2)
    assert level.advance(137 * MS) == pytest.approx(0.274)  # any interval, not a period
    assert level.advance(137 * MS) == pytest.approx(0.274)
    assert level.advance(900 * MS) == 1.0 and level.settled
    level.aim(0.0, 900 * MS)
    assert level.advance(1_000 * MS) == pytest.approx(0.8)
    assert level.advance(800 * MS) == pytest.approx(0.8)  # an older time does not move it
    assert level.advance(2_000 * MS) == 0.0


def test_zero_ramp_time_jumps_and_jump_sets_at_once():
    level = ArmingLevel(0.0)
    level.aim(1.0, 5)
    assert level.advance(5) == 1.0
    level = ArmingLevel(0.5)
    level.jump(1.0)
    assert level.advance(123) == 1.0 and level.settled
    with pytest.raises(RampError):
        ArmingLevel(-1.0)


def test_slew_limit_follows_the_voltage_left_over_the_inductance():
    previous = np.array([0.0, 5.0, -2.0])
    wanted = np.array([10.0, -5.0, -2.0])
    inductance = np.array([0.015, 0.01, 0.0])  # the third has none: free
    voltage = np.array([30.0, 24.0, 20.0])
    resistance = np.array([1.4, 1.0, 2.0])
    got, held = slew_limit(
        previous,
        wanted,
        1e-3,
        inductance=inductance,
        supply_voltage=voltage,
        resistance=resistance,
    )
    assert held
    # (V - R |I|) dt / L: 30 V at 0 A -> 2 A per ms; 24 - 5 = 19 V -> 1.9 A per ms
    np.testing.assert_allclose(got, [2.0, 3.1, -2.0])


def test_the_bundled_coils_cannot_step_to_the_bias_current_in_one_millisecond():
    coils = load_coils(config_path("ema_coils.yaml"))
    bias = np.zeros(len(coils))
    bias[:2] = 4.45  # the z pair at the bias current
    got, held = slew_limit(
        np.zeros(len(coils)),
        bias,
        1e-3,
        inductance=coils.inductances,
        supply_voltage=coils.supply_voltages,
        resistance=coils.resistances,
    )
    assert held and np.all(got[:2] == pytest.approx(2.0))
    # and within 3 ms it gets there
    current = np.zeros(len(coils))
    for _ in range(3):
        current, _ = slew_limit(
            current,
            bias,
            1e-3,
            inductance=coils.inductances,
            supply_voltage=coils.supply_voltages,
            resistance=coils.resistances,
        )
    np.testing.assert_allclose(current, bias)


def test_limit_rate():
    got, held = limit_rate(np.zeros(3), np.array([0.157, -0.01, 0.0]), 1e-3, 10.0)
    assert held
    np.testing.assert_allclose(got, [0.01, -0.01, 0.0])
    got, held = limit_rate(np.zeros(3), np.ones(3), 1e-3, 0.0)
    assert not held and (got == 1.0).all()
