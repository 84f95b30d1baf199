"""The operator's session on the Falcon: enabled, lost, paused, re-engaged (no rclpy, no USB).

What the Falcon node decides, apart from the device and the messages:

- *DISABLED* until the graph is ready (``start``).
- *ENABLED* while the device answers. The first engagement of a session may index the grip
  onto the start position.
- *FAULT* when the device is lost (unplugged, a USB error): the reference is held and the
  device reopened every ``retry_period``.
- *PAUSED* after a reconnect, until the operator presses the engage button: the grip, wherever
  it is held then, maps to where the reference came to rest, so the robot never jumps to the
  grip's new place.
"""

from __future__ import annotations

import enum


class Engagement(enum.Enum):
    """What a cycle with a usable grip does while the session is not engaged."""

    HOLD = "hold"  # paused, no engage button: hold the reference
    RE_ENGAGED = "re_engaged"  # the operator pressed engage after a reconnect: index, go on
    FIRST = "first"  # the session's first engagement (index onto the start if asked)


class OperatorSession:
    """The session's state machine.

    Parameters
    ----------
    engage_button : int, keyword-only
        Bit mask of the grip's button that re-engages after a reconnect.
    retry_period : float, keyword-only
        Seconds between attempts to reopen a lost device.
    """

    def __init__(self, *, engage_button: int, retry_period: float) -> None:
        self.engage_button = int(engage_button)
        self.retry_period = float(retry_period)
        self.ready = False
        self.fault = ""  # why the device was lost; "" while it answers
        self.engaged = False
        self.paused = False  # back from a loss, until the operator re-engages
        self.reconnected_at: float | None = None
        self.re_engaged_at: float | None = None
        self.next_retry = 0.0
        self.count = {"lost": 0, "reconnects": 0, "re_engaged": 0}

    def start(self) -> None:
        """The graph is ready: the session begins (and the device is opened)."""
        self.ready = True

    def opening(self, now: float) -> None:
        """An attempt to open the device at ``now`` [s]; the next one is due a period later."""
        self.next_retry = now + self.retry_period

    def retry_due(self, now: float) -> bool:
        return now >= self.next_retry

    def lost(self, why: str) -> bool:
        """The device is lost for ``why``; True if that is news (a loss to count and log)."""
        news = why != self.fault
        if news:
            self.count["lost"] += 1
        self.fault = why
        return news

    def connected(self, now: float) -> bool:
        """The device answers again (or for the first time) at ``now`` [s]; True if that is a
        reconnect, after which the session pauses until the operator re-engages."""
        reconnect = self.count["lost"] > 0
        if reconnect:
            self.count["reconnects"] += 1
            self.paused = True
            self.reconnected_at = now
            self.re_engaged_at = None
        self.engaged = False
        self.fault = ""
        return reconnect

    def engage(self, buttons: int, now: float) -> Engagement:
        """A cycle with a usable grip while not engaged, ``buttons`` held, at ``now`` [s]."""
        if self.paused:
            if not buttons & self.engage_button:
                return Engagement.HOLD
            self.paused = False
            self.count["re_engaged"] += 1
            self.re_engaged_at = now
            self.engaged = True
            return Engagement.RE_ENGAGED
        self.engaged = True
        return Engagement.FIRST

    def operating_state(self) -> str:
        """CRTK-style: DISABLED, FAULT, PAUSED or ENABLED."""
        if not self.ready:
            return "DISABLED"
        if self.fault:
            return "FAULT"
        if self.paused:
            return "PAUSED"
        return "ENABLED"
