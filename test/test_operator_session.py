"""OperatorSession: the Falcon session's states, without a device or rclpy."""

from __future__ import annotations

from microrobot_control.teleop.session import Engagement, OperatorSession

ENGAGE = 0x4


def test_a_session_starts_disabled_then_engages_once() -> None:
    session = OperatorSession(engage_button=ENGAGE, retry_period=0.5)
    assert session.operating_state() == "DISABLED"
    session.start()
    session.opening(10.0)
    assert not session.connected(10.0)  # a first connection is not a reconnect
    assert session.operating_state() == "ENABLED" and not session.engaged
    assert session.engage(0, 10.001) is Engagement.FIRST  # no button needed the first time
    assert session.engaged


def test_a_loss_holds_retries_and_pauses_until_the_engage_button() -> None:
    session = OperatorSession(engage_button=ENGAGE, retry_period=0.5)
    session.start()
    session.connected(0.0)
    session.engage(0, 0.0)
    assert session.lost("unplugged") and not session.lost("unplugged")  # news once
    assert session.operating_state() == "FAULT" and session.count["lost"] == 1
    session.opening(1.0)
    assert not session.retry_due(1.4) and session.retry_due(1.5)
    assert session.connected(1.5)  # a reconnect
    assert session.operating_state() == "PAUSED" and session.reconnected_at == 1.5
    assert session.engage(0x1, 1.6) is Engagement.HOLD  # another button does not engage
    assert session.engage(ENGAGE | 0x1, 1.7) is Engagement.RE_ENGAGED
    assert session.operating_state() == "ENABLED" and session.re_engaged_at == 1.7
    assert session.count == {"lost": 1, "reconnects": 1, "re_engaged": 1}


def test_another_cause_is_another_loss() -> None:
    session = OperatorSession(engage_button=ENGAGE, retry_period=0.5)
    session.start()
    assert session.lost("usb error") and session.lost("unplugged")
    assert session.count["lost"] == 2 and session.fault == "unplugged"
