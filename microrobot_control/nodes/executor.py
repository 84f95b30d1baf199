"""The graph's executor: a lean wait-set loop for the 1 kHz path, rclpy's own for the rest.

rclpy's ``SingleThreadedExecutor.spin_once`` rebuilds its whole wait set on every call (every
parameter service and QoS event handler of the node included), creates an rcl timer for the
timeout, and runs each callback as a Task. On this project's benchmark machine that costs about
0.3 ms of CPU per message on top of the DDS work itself (benchmarks/dds_floor.py), which at
1 kHz and two messages per step is more than a core for the graph. ``LeanExecutor`` waits only on
what the control loop needs (subscriptions, timers and the executor's wake-up guard), takes the
ready messages itself and calls the callbacks directly. Everything else a node has (parameter
and other services, QoS event handlers, futures, node guard conditions) is handed, every
``housekeeping_period_s``, to the inherited ``spin_once``, so it behaves exactly as under
rclpy's executor, with up to that period of extra delay.

Limits: callbacks must be plain functions (not coroutines), and callback groups are not
consulted (single-threaded, like the executor it replaces).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, ShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription

#: Messages taken from one ready subscription before the loop looks at the others again; a
#: lock-step burst (the bag player's look-ahead) drains in a few waits without starving a timer.
MAX_TAKES_PER_WAIT = 64


@dataclass(frozen=True)
class _HotSet:
    """What the hot path waits on, gathered once and kept until an entity comes or goes."""

    wait_set: Any
    subscriptions: dict[int, Subscription]
    timers: dict[int, Any]


class LeanExecutor(SingleThreadedExecutor):
    """A single-threaded executor whose hot path is one rcl wait set and direct callbacks.

    Parameters
    ----------
    housekeeping_period_s : float, keyword-only
        How often [s] services, QoS events and other waitables get a turn (through rclpy's own
        ``spin_once``). Default 0.02 s.
    context : rclpy.context.Context, optional, keyword-only
    """

    def __init__(self, *, housekeeping_period_s: float = 0.02, context=None) -> None:
        super().__init__(context=context)
        if not housekeeping_period_s > 0.0:
            raise ValueError(f"housekeeping_period_s={housekeeping_period_s!r}: must be > 0")
        self._housekeeping_period_s = float(housekeeping_period_s)
        self._next_housekeeping = 0.0
        self._hot: _HotSet | None = None

    def spin_once(self, timeout_sec: float | None = None) -> None:
        now = time.monotonic()
        if now >= self._next_housekeeping:
            self._next_housekeeping = now + self._housekeeping_period_s
            self._hot = None  # entities may have come and gone: gather them again
            super().spin_once(timeout_sec=0.0)
            return
        # Never sleep past the next housekeeping turn, so services answer on time.
        budget = self._next_housekeeping - now
        if timeout_sec is None or timeout_sec < 0.0 or timeout_sec > budget:
            timeout_sec = budget
        self._spin_hot(timeout_sec)

    def _gather(self) -> _HotSet:
        subscriptions = {}
        timers = {}
        for node in self.get_nodes():
            for sub in node.subscriptions:
                subscriptions[sub.handle.pointer] = sub
            for tmr in node.timers:
                timers[tmr.handle.pointer] = tmr
        # One guard condition: the executor's own, which add_node, remove_node, a node's new or
        # destroyed entity and shutdown trigger; it makes the next wait gather again.
        wait_set = _rclpy.WaitSet(len(subscriptions), 1, len(timers), 0, 0, 0, self._context.handle)
        return _HotSet(wait_set, subscriptions, timers)

    def _spin_hot(self, timeout_sec: float) -> None:
        if self._hot is None:
            self._hot = self._gather()
        hot = self._hot
        wait_set = hot.wait_set
        wait_set.clear_entities()
        try:
            for sub in hot.subscriptions.values():
                wait_set.add_subscription(sub.handle)
            for tmr in hot.timers.values():
                wait_set.add_timer(tmr.handle)
            wait_set.add_guard_condition(self._guard.handle)
        except InvalidHandle:
            self._hot = None
            return
        wait_set.wait(int(timeout_sec * 1e9))
        if self._is_shutdown:
            raise ShutdownException()
        if not self._context.ok():
            raise ExternalShutdownException()
        if wait_set.get_ready_entities("guard_condition"):
            self._hot = None
        for pointer in wait_set.get_ready_entities("timer"):
            tmr = hot.timers[pointer]
            try:
                with tmr.handle:
                    # rcl re-checks: a timer cancelled or reset meanwhile is skipped.
                    if not tmr.handle.is_timer_ready():
                        continue
                    tmr.handle.call_timer()
            except InvalidHandle:
                continue
            tmr.callback()
        for pointer in wait_set.get_ready_entities("subscription"):
            self._drain(hot.subscriptions[pointer])

    @staticmethod
    def _drain(sub: Subscription) -> None:
        message_only = sub._callback_type is Subscription.CallbackType.MessageOnly
        for _ in range(MAX_TAKES_PER_WAIT):
            try:
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
            except InvalidHandle:
                return
            if taken is None:
                return
            if message_only:
                sub.callback(taken[0])
            else:
                sub.callback(*taken)
