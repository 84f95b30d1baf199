"""LoopTelemetry: callback times, frames taken and skipped, frame ages, per window."""

from __future__ import annotations

import numpy as np
import pytest

from microrobot_control.live.telemetry import LoopTelemetry

MS = 1_000_000


def test_callback_times_and_overruns_per_window() -> None:
    t = LoopTelemetry(frame_period_s=0.01)
    for d in [0.001] * 98 + [0.002, 0.015]:  # one callback longer than a frame
        t.callback(d)
    w = t.window(now_s=1.0)
    assert w["cb_p50_ms"] == pytest.approx(1.0)
    assert w["cb_max_ms"] == pytest.approx(15.0)
    assert 1.0 < w["cb_p99_ms"] < 15.0
    assert w["overruns"] == 1
    assert "cb_busy" not in w  # the first window has no start
    t.callback(0.25)
    w = t.window(now_s=2.0)
    assert w["cb_busy"] == pytest.approx(0.25)
    assert w["overruns"] == 1 and t.totals["overruns"] == 2
    assert t.window(now_s=3.0) == {"frames": 0, "skipped_frames": 0, "overruns": 0, "cb_busy": 0}


def test_frames_skipped_by_their_stamps_and_aged_on_wall_time() -> None:
    t = LoopTelemetry(frame_period_s=0.01, wall_stamps=True)
    stamps = [0, 10, 20, 50, 60, 60, 55]  # 30 and 40 never seen; a repeat; one out of order
    for s in stamps:
        t.frame(s * MS, (s + 3) * MS)
    w = t.window(now_s=1.0)
    assert w["frames"] == 5 and w["skipped_frames"] == 2
    assert w["age_p50_ms"] == pytest.approx(3.0) and w["age_max_ms"] == pytest.approx(3.0)


def test_frame_period_inferred_from_the_stamps_counts_short_never_long() -> None:
    t = LoopTelemetry()
    t.frame(0, 0)
    t.frame(30 * MS, 0)  # only gap seen so far: taken as the period, nothing counted
    assert t.totals["skipped_frames"] == 0
    t.frame(40 * MS, 0)  # the true period shows
    t.frame(70 * MS, 0)  # two frames missed
    assert t.frame_ns == 10 * MS and t.totals["skipped_frames"] == 2


def test_lockstep_stamps_are_not_aged() -> None:
    t = LoopTelemetry(frame_period_s=0.001)
    t.frame(5 * MS, 10**18)
    assert "age_p50_ms" not in t.window(now_s=0.0)


def test_bad_period_is_refused() -> None:
    with pytest.raises(ValueError, match="frame period"):
        LoopTelemetry(frame_period_s=float("nan"))
    with pytest.raises(ValueError, match="frame period"):
        LoopTelemetry(frame_period_s=-1.0)
    assert np.isfinite(LoopTelemetry(frame_period_s=0.0).frame_ns)
