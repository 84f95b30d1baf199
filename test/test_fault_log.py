"""FaultLog: faults are logged at once when they change, and not at the loop's rate."""

from __future__ import annotations

import re

import pytest

from microrobot_control.live import fault_log


class _Logger:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def error(self, text: str) -> None:
        self.lines.append(text)


@pytest.fixture
def clock(monkeypatch):
    now = [1000.0]
    monkeypatch.setattr(fault_log.time, "monotonic", lambda: now[0])
    return now


def test_a_fault_repeated_at_1_khz_is_logged_once_a_second(clock) -> None:
    logger = _Logger()
    log = fault_log.FaultLog(logger, prefix="zero gradient: ", period_s=1.0)
    for k in range(2500):
        message = log("stale command", f"{k} ms old")
        clock[0] += 0.001
    assert message == "stale command: 2499 ms old"
    assert logger.lines[0] == "zero gradient: stale command: 0 ms old"
    assert len(logger.lines) == 3  # at 0, 1 and 2 s
    # (999 or 1000: the steps of 1 ms add up in floating point)
    assert re.search(r"\((999|1000) more not logged\)$", logger.lines[1])


def test_another_kind_is_logged_at_once_but_not_faster_than_ten_a_second(clock) -> None:
    logger = _Logger()
    log = fault_log.FaultLog(logger, period_s=1.0)
    log("stale command")
    clock[0] += 0.2
    log("allocation failed", "outside the field cache")
    assert logger.lines == ["stale command", "allocation failed: outside the field cache"]
    for k in range(150):  # two kinds alternating at 1 kHz for 0.15 s: one more line
        log("stale command" if k % 2 else "no measured position")
        clock[0] += 0.001
    assert len(logger.lines) == 3
