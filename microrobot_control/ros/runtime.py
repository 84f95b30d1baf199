"""A node's process: the executor, scheduling, flushing, and ``main()`` with its exit status."""

from __future__ import annotations

import faulthandler
import gc
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from ..errors import MicrorobotError
from .executor import LeanExecutor
from .graph_node import GraphNode
from .parameters import EXIT_CONFIG, NodeConfigError
from .security import security_check

# ---------------------------------------------------------------------------------------------
# main


def make_executor(*, context: Any = None):
    """The executor of every node, chosen by ``MICROROBOT_EXECUTOR``: ``lean`` (default,
    :class:`~microrobot_control.ros.executor.LeanExecutor`), ``single`` (rclpy's
    SingleThreadedExecutor) or ``events`` (rclpy's experimental EventsExecutor). docs/nodes.md
    (Executor) has the measured difference."""
    kind = os.environ.get("MICROROBOT_EXECUTOR", "lean")
    if kind == "lean":
        return LeanExecutor(context=context)
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if kind == "single":
        return SingleThreadedExecutor(context=context)
    raise NodeConfigError(f"MICROROBOT_EXECUTOR={kind!r}: must be 'lean', 'single' or 'events'")


def flush_publishers(nodes: Sequence[Node], *, timeout_s: float = 2.0) -> bool:
    """Wait until every reliable sample the nodes published is acknowledged by every matched
    subscription (in its history), for at most ``timeout_s`` [s] in all; True if it was.

    A process that exits right after publishing loses what DDS has not delivered yet: the coil
    driver's last zero, or the end of a session a recorder that lags under load still has to
    receive (in lock-step a missing step in the bag reads as a missing step of the run).
    """
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    acked = True
    for node in nodes:
        for publisher in node.publishers:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return False
            try:
                done = publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
            except (_rclpy.InvalidHandle, _rclpy.RCLError):  # gone, or the RMW cannot tell
                continue
            acked = acked and done
    return acked


def drain(executor: Any, nodes: Sequence[Node], *, timeout_s: float, quiet_s: float = 0.3) -> int:
    """Keep taking what the subscriptions already hold after a stop was asked for, until
    nothing new came for ``quiet_s`` [s] or ``timeout_s`` [s] passed; the messages taken.

    A recorder that lags under load (nice 10, 7 processes on 2 cores) still held the last 6 s
    of a 15 s Falcon session in its DDS history when SIGINT came; stopping there lost them.
    Progress is each node's ``received`` count.
    """

    def received() -> int:
        return sum(int(getattr(node, "received", 0)) for node in nodes)

    start = received()
    deadline = time.monotonic() + timeout_s
    last, quiet_since = start, time.monotonic()
    while executor.context.ok() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        now, count = time.monotonic(), received()
        if count != last:
            last, quiet_since = count, now
        elif now - quiet_since >= quiet_s:
            break
    return last - start


def _cpu_list(text: str) -> set[int]:
    """``0,1`` or ``0-3`` or a mix, as taskset takes them."""
    cpus: set[int] = set()
    for part in text.split(","):
        lo, _, hi = part.strip().partition("-")
        first, last = int(lo), int(hi or lo)
        if first < 0 or last < first:
            raise ValueError(part)
        cpus.update(range(first, last + 1))
    return cpus


def apply_scheduling() -> list[str]:
    """Real-time priority and CPU affinity of this process, from ``MICROROBOT_RT_PRIORITY``
    (SCHED_FIFO, 1-99) and ``MICROROBOT_CPUS`` (``0,1``, ``0-1``), set before rclpy starts its
    threads so that the middleware's inherit them. Where the OS refuses, a warning and the
    normal scheduling: the returned lines say what was applied or refused (the node logs
    them). A malformed value is a :class:`NodeConfigError`.
    """
    said: list[str] = []
    priority = os.environ.get("MICROROBOT_RT_PRIORITY", "").strip()
    if priority:
        try:
            level = int(priority)
            if not 1 <= level <= 99:
                raise ValueError
        except ValueError:
            raise NodeConfigError(
                f"MICROROBOT_RT_PRIORITY = {priority!r} must be a priority from 1 to 99"
            ) from None
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(level))
            said.append(f"scheduling: SCHED_FIFO priority {level}")
        except (PermissionError, OSError) as exc:
            said.append(
                f"warning: SCHED_FIFO priority {level} not permitted ({exc.strerror}): "
                "normal scheduling"
            )
    cpus = os.environ.get("MICROROBOT_CPUS", "").strip()
    if cpus:
        try:
            wanted = _cpu_list(cpus)
        except ValueError:
            raise NodeConfigError(
                f"MICROROBOT_CPUS = {cpus!r} must be CPUs like 0,1 or 0-1"
            ) from None
        try:
            os.sched_setaffinity(0, wanted)
            said.append(f"scheduling: CPUs {sorted(wanted)}")
        except OSError as exc:
            said.append(f"warning: CPUs {sorted(wanted)} not permitted ({exc.strerror}): all CPUs")
    return said


def run(
    node_factory: Callable[[], GraphNode | list[GraphNode]],
    name: str,
    args: list[str] | None = None,
) -> int:
    """Init, build the node (or nodes: composed in one process, one executor), spin until
    SIGINT/SIGTERM or a node is done, then clean up.

    rclpy's own signal handlers are replaced by ours: they only ask the loop to stop, so the
    context is still valid when the node's ``before_exit`` runs (the coil driver publishes its
    zero gradient there). A bad parameter, gains file or bag prints one line and returns 2.
    A node sets ``done = True`` to end by itself and ``exit_status`` to fail.
    """
    stop = threading.Event()
    stop_asked: list[float | None] = [None]

    def request_stop(signum: int, frame: Any) -> None:
        if stop_asked[0] is None:
            stop_asked[0] = time.monotonic()
            # Where a stop hangs: every thread's stack into the log, before run_graph's 10 s
            # KILL leaves nothing to read (a controller across hosts was killed so).
            faulthandler.dump_traceback_later(STUCK_STOP_DUMP_S, exit=False)
        stop.set()

    try:
        scheduling = apply_scheduling()
    except NodeConfigError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    for line in scheduling:
        print(f"{name}: {line}", file=sys.stderr if line.startswith("warning") else sys.stdout)

    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except rclpy._rclpy_pybind11.RCLError as exc:
        # A malformed --ros-args or parameter file: rcl's message, first line only; or security
        # asked of a middleware without it (rcl says only "error not set").
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "bad --ros-args"
        line, _ = security_check()
        print(f"{name}: error: {line or first}", file=sys.stderr)
        return EXIT_CONFIG
    line, go_on = security_check()
    if line:
        print(f"{name}: {'warning' if go_on else 'error'}: {line}", file=sys.stderr)
        if not go_on:
            rclpy.try_shutdown()
            return EXIT_CONFIG
    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    nodes: list[GraphNode] = []
    status = 0
    try:
        built = node_factory()
        nodes = list(built) if isinstance(built, list) else [built]
        if os.environ.get("MICROROBOT_GC_FREEZE", "1") != "0":
            # What start-up made (modules, numba, magpylib, the field cache) goes to the
            # permanent generation, so the collector's full passes in the 1 kHz loop do not
            # walk it: they stalled the loop for tens of milliseconds.
            gc.collect()
            gc.freeze()
        executor = make_executor()
        for node in nodes:
            executor.add_node(node)
        while not stop.is_set() and rclpy.ok() and not any(node.done for node in nodes):
            executor.spin_once(timeout_sec=0.05)
        drain_s = max((node.drain_s for node in nodes), default=0.0)
        if drain_s > 0.0 and rclpy.ok():
            drain(executor, nodes, timeout_s=drain_s)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except MicrorobotError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        status = EXIT_CONFIG
    except rclpy.exceptions.ParameterException as exc:
        # rclpy's own parameters (use_sim_time:=maybe) are declared before ours can say so.
        print(f"{name}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        status = EXIT_CONFIG
    finally:
        # Every node's last words first (the coil driver's zero gradient reaches a composed
        # observer that still exists), then the nodes go.
        phases = [("loop and drain", time.monotonic())]
        for node in nodes:
            if rclpy.ok():
                node.before_exit()
        phases.append(("last words", time.monotonic()))
        if rclpy.ok():
            flush_s = max((node.flush_s for node in nodes), default=2.0)
            flush_publishers(nodes, timeout_s=flush_s)
        phases.append(("flush", time.monotonic()))
        for node in nodes:
            status = status or int(node.exit_status)
            node.destroy_node()
        phases.append(("destroy", time.monotonic()))
        rclpy.try_shutdown()
        phases.append(("shutdown", time.monotonic()))
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        faulthandler.cancel_dump_traceback_later()
        _report_slow_stop(name, phases, asked=stop_asked[0])
    return status


#: After this long [s] still stopping, every thread's stack is written to stderr.
STUCK_STOP_DUMP_S = 6.0
#: A stop longer than this [s] is reported with its phases: run_graph gives a node 10 s after
#: SIGINT, and one observer under load once took longer, for a cause its log did not say.
SLOW_STOP_S = 2.0


def _report_slow_stop(name: str, phases: list[tuple[str, float]], *, asked: float | None) -> None:
    """One line on stderr when stopping took longer than SLOW_STOP_S, with each phase's time."""
    start = phases[0][1] if asked is None else asked
    if phases[-1][1] - start <= SLOW_STOP_S:
        return
    steps = [(phases[0][0], phases[0][1] - start)] + [
        (label, t - before) for (label, t), (_, before) in zip(phases[1:], phases, strict=False)
    ]
    print(
        f"{name}: slow stop, {phases[-1][1] - start:.2f} s after the signal: "
        + ", ".join(f"{label} {seconds:.2f} s" for label, seconds in steps),
        file=sys.stderr,
        flush=True,
    )
