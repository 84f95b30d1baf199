"""The graph's executor: a lean wait-set loop for the 1 kHz path, rclpy's own for the rest.

rclpy's ``SingleThreadedExecutor.spin_once`` rebuilds its whole wait set on every call (every
parameter service and QoS event handler of the node included), creates an rcl timer for the
timeout, and runs each callback as a Task. On this project's benchmark machine that costs about
0.3 ms of CPU per message on top of the DDS work itself (benchmarks/dds_floor.py), which at
1 kHz and two messages per step is more than a core for the graph. ``LeanExecutor`` waits only on
what the control loop needs (subscriptions, timers, the nodes' guard conditions and its own
wake-up guard), takes the ready messages itself and calls the callbacks directly. Everything
else a node has (parameter and other services, QoS event handlers, futures) is handed, every
``housekeeping_period_s``, to the inherited ``spin_once``, so it behaves exactly as under
rclpy's executor, with up to that period of extra delay.

Limits: callbacks must be plain functions (not coroutines), and callback groups are not
consulted (single-threaded, like the executor it replaces).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import InvalidHandle
from rclpy.executors import (
    ExternalShutdownException,
    ShutdownException,
    SingleThreadedExecutor,
    TimeoutException,
)
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription

#: Messages taken from one ready subscription before the loop looks at the others again; a
#: lock-step burst (the bag player's look-ahead) drains in a few waits without starving a timer.
MAX_TAKES_PER_WAIT = 64
#: Callbacks one housekeeping turn runs at most (services, events, ...), so that a flood of
#: requests cannot hold the control loop up.
MAX_HOUSEKEEPING_CALLBACKS = 16


@dataclass(frozen=True)
class _HotSet:
    """What the hot path waits on, gathered once and kept until an entity comes or goes."""

    wait_set: Any
    subscriptions: dict[int, Subscription]
    timers: dict[int, Any]
    guards: dict[int, Any]  # the nodes' guard conditions (``node.create_guard_condition``)
    handles: tuple  # all of theirs, held for each wait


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

    # Anything that changes the set of entities makes the hot path gather them again before
    # it waits next: a node's new or destroyed entity (Node wakes its executor), a node added
    # or removed.
    def wake(self) -> None:
        self._hot = None
        super().wake()

    def add_node(self, node) -> bool:
        self._hot = None
        return super().add_node(node)

    def remove_node(self, node) -> None:
        self._hot = None
        super().remove_node(node)

    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Wait for work up to ``timeout_sec`` (at most until the next housekeeping turn) and
        do all of it: every ready timer, guard condition and subscription (several callbacks
        per call, unlike rclpy's executor)."""
        if self._is_shutdown or self._guard is None:
            return
        now = time.monotonic()
        if now >= self._next_housekeeping:
            self._next_housekeeping = now + self._housekeeping_period_s
            self._housekeeping()
            return
        # Never sleep past the next housekeeping turn, so services answer on time.
        budget = self._next_housekeeping - now
        if timeout_sec is None or timeout_sec < 0.0 or timeout_sec > budget:
            timeout_sec = budget
        self._spin_hot(timeout_sec)

    def _housekeeping(self) -> None:
        """Everything ready now, through rclpy's machinery (services, events, futures...)."""
        self._hot = None
        for _ in range(MAX_HOUSEKEEPING_CALLBACKS):
            try:
                handler, _, _ = self.wait_for_ready_callbacks(timeout_sec=0.0)
            except (TimeoutException, ShutdownException):
                return
            handler()
            exception = handler.exception()
            if exception is not None:
                raise exception

    def _gather(self) -> _HotSet:
        subscriptions = {}
        timers = {}
        guards = {}
        for node in self.get_nodes():
            for sub in node.subscriptions:
                subscriptions[sub.handle.pointer] = sub
            for tmr in node.timers:
                timers[tmr.handle.pointer] = tmr
            for gc in node.guards:
                guards[gc.handle.pointer] = gc
        # Plus the executor's own guard condition (add_node, remove_node, wake, shutdown).
        wait_set = _rclpy.WaitSet(
            len(subscriptions), 1 + len(guards), len(timers), 0, 0, 0, self._context.handle
        )
        handles = tuple(
            e.handle for e in (*subscriptions.values(), *timers.values(), *guards.values())
        )
        return _HotSet(wait_set, subscriptions, timers, guards, handles)

    def _spin_hot(self, timeout_sec: float) -> None:
        if self._hot is None:
            self._hot = self._gather()
        hot = self._hot
        wait_set = hot.wait_set
        wait_set.clear_entities()
        guard = self._guard
        if guard is None:
            return
        # Every handle is held for the wait, so that no other thread destroys it under rcl_wait
        # (the executor's own guard included: shutdown() destroys it). By hand: an ExitStack
        # costs half the hot path.
        handles = (*hot.handles, guard.handle, self._context.handle)
        entered = []
        try:
            try:
                for handle in handles:
                    handle.__enter__()
                    entered.append(handle)
                for sub in hot.subscriptions.values():
                    wait_set.add_subscription(sub.handle)
                for tmr in hot.timers.values():
                    wait_set.add_timer(tmr.handle)
                for gc in hot.guards.values():
                    wait_set.add_guard_condition(gc.handle)
                wait_set.add_guard_condition(guard.handle)
            except (InvalidHandle, RCLError):
                self._hot = None  # destroyed since gathered: gather again next turn
                return
            wait_set.wait(int(timeout_sec * 1e9))
            if self._is_shutdown:
                return
            if not self._context.ok():
                raise ExternalShutdownException()
            ready_guards = wait_set.get_ready_entities("guard_condition")
            ready_timers = wait_set.get_ready_entities("timer")
            ready_subs = wait_set.get_ready_entities("subscription")
        finally:
            for handle in reversed(entered):
                handle.__exit__(None, None, None)
        for pointer in ready_guards:
            gc = hot.guards.get(pointer)
            if gc is None:
                self._hot = None  # the executor's own
            elif gc.callback is not None:
                gc._executor_triggered = False  # handled here, not by the housekeeping turn
                gc.callback()
        for pointer in ready_timers:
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
        for pointer in ready_subs:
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
