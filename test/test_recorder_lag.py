"""RecorderLag: the recorder's own lag, summarised apart from the loop's latency."""

from __future__ import annotations

from microrobot_control.live.recorder_lag import RecorderLag


def test_summary_has_percentiles_and_names_the_worst_topic() -> None:
    lag = RecorderLag()
    assert lag.summary() == {}
    for k in range(100):
        lag.add("measured_position", 1_000_000 * (k + 1))  # 1 .. 100 ms
    lag.add("coil_currents", 2_000_000_000)
    summary = lag.summary()
    assert summary["recorder_lag_max_s"] == "2.000000"
    assert summary["recorder_lag_max_topic"] == "coil_currents"
    assert float(summary["recorder_lag_p50_s"]) == 0.051
