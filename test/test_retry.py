"""RetryBackoff: unanswered lock-step frames go out again, less and less often, until progress."""

from __future__ import annotations

import pytest

from microrobot_control.live.retry import RetryBackoff


def test_retries_double_up_to_the_cap_and_a_new_frame_restores_the_period() -> None:
    retry = RetryBackoff(0.002, 0.1)
    retry.sent(0.0)
    assert not retry.due(0.002) and retry.due(0.0021)
    times, now = [], 0.0
    while now < 1.0:
        now += 0.0005
        if retry.due(now):
            retry.retried(now)
            times.append(now)
    gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert max(gaps) == pytest.approx(0.1, abs=1e-3)  # capped
    assert all(b >= a - 1e-12 for a, b in zip(gaps, gaps[1:], strict=False))  # never sooner
    assert len(times) < 20  # about 6 doublings then 0.1 s apart, not 500 at 2 ms
    retry.sent(now)  # progress
    assert retry.wait == 0.002
    retry.sent(now + 0.001, again=True)  # a copy is not progress
    assert retry.last_sent == now + 0.001


def test_a_period_longer_than_the_cap_is_the_cap() -> None:
    retry = RetryBackoff(0.25, 0.1)
    retry.retried(1.0)
    assert retry.wait == 0.25
    with pytest.raises(ValueError, match="retry period"):
        RetryBackoff(0.0, 0.1)
