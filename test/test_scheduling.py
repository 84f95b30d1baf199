"""Real-time priority and CPU affinity of a node process (run_graph --rt-priority, --cpus).

Each case runs in a child process: a SCHED_FIFO test runner would be a hazard of its own."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

PROBE = """
import os
from microrobot_control.ros import NodeConfigError, apply_scheduling
try:
    said = apply_scheduling()
except NodeConfigError as exc:
    print("error", exc)
else:
    print("said", said)
    print("policy", os.sched_getscheduler(0) == os.SCHED_FIFO, os.sched_getparam(0).sched_priority)
    print("cpus", sorted(os.sched_getaffinity(0)))
"""


def probe(**env: str) -> dict[str, str]:
    full = {k: v for k, v in os.environ.items() if not k.startswith("MICROROBOT_")}
    full.update(env)
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=full, capture_output=True, text=True, check=True
    ).stdout
    return {line.split(" ", 1)[0]: line.split(" ", 1)[1] for line in out.splitlines()}


def test_nothing_asked_nothing_changed() -> None:
    got = probe()
    assert got["said"] == "[]"
    assert got["policy"] == "False 0"


def test_fifo_and_affinity_applied_or_refused_and_said_so() -> None:
    got = probe(MICROROBOT_RT_PRIORITY="5", MICROROBOT_CPUS="0")
    if "scheduling: SCHED_FIFO priority 5" in got["said"]:
        assert got["policy"] == "True 5"
    else:  # the OS refused: the node says so and keeps normal scheduling
        assert "not permitted" in got["said"] and got["policy"] == "False 0"
    if "scheduling: CPUs [0]" in got["said"]:
        assert got["cpus"] == "[0]"
    else:
        assert "warning: CPUs [0] not permitted" in got["said"]


@pytest.mark.parametrize(
    ("env", "message"),
    [
        ({"MICROROBOT_RT_PRIORITY": "0"}, "from 1 to 99"),
        ({"MICROROBOT_RT_PRIORITY": "high"}, "from 1 to 99"),
        ({"MICROROBOT_CPUS": "1-0"}, "like 0,1 or 0-1"),
        ({"MICROROBOT_CPUS": "x"}, "like 0,1 or 0-1"),
    ],
)
def test_malformed_values_are_one_line_errors(env: dict[str, str], message: str) -> None:
    got = probe(**env)
    assert message in got["error"]


def test_a_slow_stop_is_reported_with_its_phases(capsys) -> None:
    from microrobot_control.ros.runtime import SLOW_STOP_S, _report_slow_stop

    quick = [("loop and drain", 10.1), ("flush", 10.3), ("shutdown", 10.4)]
    _report_slow_stop("observer", quick, asked=10.0)
    assert capsys.readouterr().err == ""
    slow = [("loop and drain", 10.5), ("flush", 12.5), ("destroy", 12.6), ("shutdown", 13.0)]
    _report_slow_stop("observer", slow, asked=10.0)
    line = capsys.readouterr().err.strip()
    assert 13.0 - 10.0 > SLOW_STOP_S
    assert line == (
        "observer: slow stop, 3.00 s after the signal: loop and drain 0.50 s, flush 2.00 s, "
        "destroy 0.10 s, shutdown 0.40 s"
    )
