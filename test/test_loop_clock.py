"""The host loop's time base: cycles on absolute deadlines, stamped on them, stalls stepped over."""

from __future__ import annotations

import doctest

import pytest

from microrobot_control.live import loop_clock
from microrobot_control.live.loop_clock import DeadlineGrid

MS = 1_000_000


def test_doctests() -> None:
    assert doctest.testmod(loop_clock).failed == 0


def test_on_time_cycles_are_one_period_apart_on_the_grid() -> None:
    grid = DeadlineGrid(1e-3, origin_s=100.0, stamp_origin_ns=7 * MS)
    # wake-ups a little after (or a hair before) each deadline, as a sleeping loop makes them
    wakes = [100.0 + k * 1e-3 + jitter for k, jitter in enumerate([0, 2e-4, -1e-10, 9e-4, 1e-5])]
    cycles = [grid.take(t) for t in wakes]
    assert [c.index for c in cycles] == [0, 1, 2, 3, 4]
    assert [c.stamp_ns for c in cycles] == [7 * MS + k * MS for k in range(5)]
    assert all(c.elapsed_s == pytest.approx(1e-3) and c.missed == 0 for c in cycles)
    assert grid.missed == 0


def test_a_stall_is_one_longer_step_not_a_burst() -> None:
    grid = DeadlineGrid(1e-3, origin_s=0.0, stamp_origin_ns=0)
    grid.take(0.0)
    stalled = grid.take(0.0553)  # 55 ms asleep: cycles 1 to 54 never ran
    assert (stalled.index, stalled.missed) == (55, 54)
    assert stalled.elapsed_s == pytest.approx(0.055) and stalled.stamp_ns == 55 * MS
    # the next cycle is due at 56 ms, not at once
    assert grid.wait_s(0.0553) == pytest.approx(0.0007)
    again = grid.take(0.056)
    assert (again.index, again.missed, again.stamp_ns) == (56, 0, 56 * MS)
    assert grid.missed == 54


def test_a_cycle_run_early_takes_the_next_slot() -> None:
    # a loop that runs again before the next deadline (no sleep) still moves one cycle on
    grid = DeadlineGrid(1e-3, origin_s=0.0, stamp_origin_ns=0)
    assert [grid.take(0.0).index for _ in range(3)] == [0, 1, 2]
    assert grid.wait_s(0.0) == pytest.approx(0.003)


@pytest.mark.parametrize("period", [0.0, -1.0, float("nan")])
def test_bad_period_refused(period: float) -> None:
    with pytest.raises(ValueError, match="period_s must be positive"):
        DeadlineGrid(period, origin_s=0.0, stamp_origin_ns=0)
