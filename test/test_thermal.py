"""Coil heating: exact step response, cooling, derating, energy, status thresholds."""

from __future__ import annotations

import numpy as np
import pytest

from microrobot_control.actuation.allocation import Allocator
from microrobot_control.actuation.coils import CoilSystem, FieldCache, load_coils
from microrobot_control.actuation.thermal import ThermalModel
from microrobot_control.config import CONFIG_DIR
from microrobot_control.world.vessel import load_phantom


@pytest.fixture(scope="module")
def coils() -> CoilSystem:
    return load_coils(CONFIG_DIR / "ema_coils.yaml")


def _analytic_rise(model: ThermalModel, currents: np.ndarray, t: float) -> np.ndarray:
    """T(t) - T_amb = I^2 R R_th (1 - exp(-t / tau)) from ambient."""
    rise = currents**2 * model.resistance * model.thermal_resistance
    return rise * -np.expm1(-t / model.time_constant)


@pytest.mark.parametrize(("dt", "steps"), [(1e-3, 20_000), (0.5, 10_000)])
def test_step_response_is_exact(coils: CoilSystem, dt: float, steps: int):
    """1 kHz for 20 s, and 0.5 s steps over ~4 time constants."""
    model = ThermalModel(coils, dt=dt)
    currents = np.array([10.0, 4.45, 2.0, 0.0, 8.0, 1.0, 5.0, 0.3])
    for _ in range(steps):
        out = model.step(currents)
    t = steps * dt
    assert model.elapsed == pytest.approx(t)
    rise = _analytic_rise(model, currents, t)
    heated = currents > 0
    np.testing.assert_allclose((out - model.ambient)[heated], rise[heated], rtol=1e-9)
    np.testing.assert_array_equal(out[~heated], model.ambient[~heated])
    np.testing.assert_allclose(out, model.ambient + rise, rtol=1e-9)


def test_settles_at_steady_state(coils: CoilSystem):
    model = ThermalModel(coils, dt=60.0)
    currents = np.full(len(coils), 2.0)
    for _ in range(1000):  # ~45 time constants
        model.step(currents)
    np.testing.assert_allclose(model.temperatures, model.steady_state(currents), rtol=1e-12)


def test_cooling(coils: CoilSystem):
    hot = np.full(len(coils), 90.0)
    model = ThermalModel(coils, dt=0.1, temperatures=hot)
    for _ in range(3000):
        model.step(np.zeros(len(coils)))
    expected = model.ambient + (hot - model.ambient) * np.exp(-300.0 / model.time_constant)
    np.testing.assert_allclose(model.temperatures, expected, rtol=1e-9)
    np.testing.assert_array_equal(model.peak_temperatures, hot)
    assert model.total_energy == 0.0


def test_energy(coils: CoilSystem):
    model = ThermalModel(coils, dt=1e-3)
    currents = np.array([3.0, -3.0, 1.0, 0.0, 0.5, 0.0, -2.0, 0.0])
    for _ in range(2500):
        model.step(currents)
    expected = currents**2 * model.resistance * 2.5  # I^2 R t [J]
    np.testing.assert_allclose(model.energy, expected, rtol=1e-12)
    assert model.total_energy == pytest.approx(expected.sum(), rel=1e-12)


def test_derating_is_linear(coils: CoilSystem):
    model = ThermalModel(coils, dt=1e-3)
    start, top = model.derate_start, model.max_temperature
    for temperature, factor in [
        (model.ambient - 10.0, 1.0),
        (start, 1.0),
        (start + 0.25 * (top - start), 0.75),
        (0.5 * (start + top), 0.5),
        (top, 0.0),
        (top + 30.0, 0.0),
    ]:
        model.reset(temperature)
        np.testing.assert_allclose(model.derating(), factor, atol=1e-12)
        np.testing.assert_allclose(model.current_limits(), factor * coils.current_limits)


def test_status_thresholds(coils: CoilSystem):
    model = ThermalModel(coils, dt=1e-3)
    assert model.status() == "ok"
    assert model.message().startswith("ok: ")
    t = model.ambient.copy()
    t[6] = model.derate_start[6]  # golay_x at 60 C: derating not started yet
    model.reset(t)
    assert model.status() == "ok"
    t[6] += 0.01
    model.reset(t)
    assert model.status() == "warn"
    assert "golay_x" in model.message() and "\n" not in model.message()
    t[2] = model.max_temperature[2] - 1e-9  # x_pos just under its maximum: still warn
    model.reset(t)
    assert model.status() == "warn"
    assert "x_pos" in model.message()
    t[2] = model.max_temperature[2]
    model.reset(t)
    assert model.status() == "error"
    assert model.message().startswith("error: x_pos")
    assert model.current_limits()[2] == 0.0


def test_time_derated_and_peak(coils: CoilSystem):
    model = ThermalModel(coils, dt=1.0)
    start = model.derate_start[0]
    t = model.ambient.copy()
    t[0] = start - 0.05
    model.reset(t)
    currents = np.zeros(len(coils))
    currents[0] = 10.0  # 140 W: +0.09 K per second near 80 C
    for _ in range(10):
        model.step(currents)
    assert model.status() == "warn"
    assert 0.0 < model.time_derated[0] < 10.0
    assert model.time_derated[1:].sum() == 0.0
    peak = model.peak_temperatures[0]
    for _ in range(100):
        model.step(np.zeros(len(coils)))
    assert model.temperatures[0] < peak == model.peak_temperatures[0]
    assert model.time_derated[0] < model.elapsed


def test_bad_inputs(coils: CoilSystem):
    with pytest.raises(ValueError, match="dt must be positive"):
        ThermalModel(coils, dt=0.0)
    with pytest.raises(ValueError, match="temperatures must be"):
        ThermalModel(coils, dt=1e-3, temperatures=[25.0])
    model = ThermalModel(coils, dt=1e-3)
    with pytest.raises(ValueError, match="finite"):
        model.step([np.nan] * len(coils))
    with pytest.raises(ValueError, match="shape"):
        model.step([1.0, 2.0])


def test_derating_keeps_coils_below_max_in_closed_loop(coils: CoilSystem):
    """Allocation under the thermal limits, a request far beyond reach, for ~3 hours."""
    phantom = load_phantom(CONFIG_DIR / "vessel_phantom.yaml")
    cache = FieldCache.for_phantom(coils, phantom, spacing=4e-3)
    allocator = Allocator(coils, cache, policy="scale", weighting="limits")
    model = ThermalModel(coils, dt=2.0)
    statuses = set()
    for _ in range(5000):
        result = allocator.allocate(coils.center, [1.0, 1.0, 1.0], limits=model.current_limits())
        model.step(result.currents)
        statuses.add(model.status())
    assert "warn" in statuses and "error" not in statuses
    assert np.all(model.peak_temperatures < model.max_temperature)
    derated = {name for name, t in zip(coils.names, model.time_derated, strict=True) if t > 0}
    assert "golay_y" in derated  # the weakest channel for this request binds and heats
    # The bias survives: derating only shrinks the gradient (scale policy).
    np.testing.assert_allclose(result.achieved_field, [0.0, 0.0, 0.015], atol=1e-12)
    assert 0.0 < result.scale < 1.0
