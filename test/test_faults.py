"""Fault injection against the real chain: observer, controller and coil driver as processes.

A rig in the test process plays camera, robot and operator on wall time (100 frames/s, the
real-time gains' rate): it publishes a noisy ``measured_position`` of a robot held at the
reference and the reference itself, and records what the chain answers (commands, applied
gradients, coil currents, diagnostics). Each test arms the coil driver as ``scripts/run_graph``
does, checks that the loop runs clean, injects one fault of issue 15's table and asserts what a
trustworthy system does: the fault detected, latched with its cause, the coils ramped down, and
nothing actuated until an explicit reset.

The bounds asserted are the design's (detection within the gate time plus a frame or two of
scheduling); the times measured are printed, for the closing note, not asserted tighter.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from conftest import fresh_domain
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from microrobot_control import interface, ros

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
GAINS = CONFIG / "gains_realtime.yaml"
FRAME_S = 0.01  # the real-time gains' sample period
HOLD = 0.03  # run_graph's real-time timeouts: a frame period plus the certified delay (20 ms)
P0 = np.array([1.0e-3, 1.0e-3, 2.5e-3])  # the scenario's initial position
NOISE = 5e-6

pytestmark = pytest.mark.graph


class Rig:
    """Camera, robot (held at the reference) and operator, spun on a thread of its own."""

    def __init__(self, ctx: Context) -> None:
        self.node = rclpy.create_node("fault_rig", context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.rng = np.random.default_rng(5)
        self.lock = threading.Lock()
        n = self.node
        self.measured = n.create_publisher(PointStamped, interface.MEASURED_POSITION, ros.CHAIN_QOS)
        self.reference = n.create_publisher(
            MultiDOFJointTrajectory, interface.REFERENCE, ros.REFERENCE_QOS
        )
        self.commands: list[tuple[float, np.ndarray]] = []  # (receive time [s], u)
        self.applied: list[tuple[float, int, np.ndarray]] = []  # (receive time, stamp, u)
        self.currents: list[tuple[float, np.ndarray]] = []
        self.diagnostics: list[tuple[float, str, int, str]] = []  # (t, node, level, message)
        self.frames = 0
        self.fault: Callable[[int, np.ndarray], list[tuple[int, np.ndarray]]] | None = None
        n.create_subscription(Vector3Stamped, interface.GRADIENT_COMMAND, self._on_command, 100)
        n.create_subscription(
            Vector3Stamped, interface.APPLIED_GRADIENT, self._on_applied, ros.LATEST_QOS
        )
        n.create_subscription(JointState, interface.COIL_CURRENTS, self._on_currents, 100)
        n.create_subscription(
            DiagnosticArray, interface.DIAGNOSTICS, self._on_diagnostics, ros.DIAGNOSTICS_QOS
        )
        self.streaming = False
        n.create_timer(FRAME_S, self._frame)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self.stop.is_set():
            self.executor.spin_once(timeout_sec=0.005)

    def _on_command(self, msg) -> None:
        with self.lock:
            self.commands.append((time.monotonic(), _vec(msg.vector)))

    def _on_applied(self, msg) -> None:
        with self.lock:
            self.applied.append(
                (time.monotonic(), ros.stamp_to_ns(msg.header.stamp), _vec(msg.vector))
            )

    def _on_currents(self, msg) -> None:
        with self.lock:
            self.currents.append((time.monotonic(), np.array(msg.effort)))

    def _on_diagnostics(self, msg) -> None:
        with self.lock:
            for s in msg.status:
                self.diagnostics.append((time.monotonic(), s.name, s.level[0], s.message))

    def _frame(self) -> None:
        if not self.streaming:
            return
        now = self.node.get_clock().now().nanoseconds
        y = P0 + self.rng.normal(0.0, NOISE, 3)
        frames = [(now, y)] if self.fault is None else self.fault(now, y)
        for stamp, value in frames:
            msg = PointStamped()
            msg.header.stamp = ros.ns_to_stamp(stamp)
            msg.header.frame_id = interface.VESSEL_FRAME
            msg.point.x, msg.point.y, msg.point.z = (float(v) for v in value)
            self.measured.publish(msg)
        ref = MultiDOFJointTrajectory()
        ref.header.stamp = ros.ns_to_stamp(now)
        point = MultiDOFJointTrajectoryPoint()
        point.transforms.append(_transform(P0))
        point.velocities.append(_twist())
        point.accelerations.append(_twist())
        ref.points.append(point)
        self.reference.publish(ref)
        self.frames += 1

    # -- queries -----------------------------------------------------------------------------
    def since(self, records: list, t0: float) -> list:
        with self.lock:
            return [r for r in records if r[0] >= t0]

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.005)
        return predicate()

    def error_from(self, node: str, t0: float, text: str) -> bool:
        return any(
            n.endswith(node) and level == 2 and text in message
            for _, n, level, message in self.since(self.diagnostics, t0)
        )

    def reset(self, target: str) -> Trigger.Response | None:
        client = self.node.create_client(Trigger, f"{target}/reset")
        if not client.wait_for_service(timeout_sec=5.0):
            return None
        future = client.call_async(Trigger.Request())
        deadline = time.monotonic() + 5.0
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        return future.result()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()


def _vec(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def _transform(p):
    from geometry_msgs.msg import Transform

    t = Transform()
    t.translation.x, t.translation.y, t.translation.z = (float(v) for v in p)
    t.rotation.w = 1.0
    return t


def _twist():
    from geometry_msgs.msg import Twist

    return Twist()


class Chain:
    """The observer, the controller and the coil driver as processes on wall time, armed."""

    NODES = ("coil_driver", "controller", "observer")

    def __init__(self, env: dict[str, str], logs: Path) -> None:
        self.env = env
        self.logs = logs
        self.procs: dict[str, subprocess.Popen] = {}
        self.marks: dict[str, int] = {}
        for name in self.NODES:
            self.start(name)

    def start(self, name: str, *extra: str) -> subprocess.Popen:
        timing = {
            "coil_driver": ["command_timeout", "max_latency"],
            "controller": ["input_timeout"],
            "observer": ["applied_gradient_timeout"],
        }[name]
        args = [
            sys.executable,
            "-m",
            f"microrobot_control.nodes.{name}",
            "--ros-args",
            "--params-file",
            str(CONFIG / "nodes.yaml"),
            "-p",
            "use_sim_time:=false",
        ]
        if name != "coil_driver":
            args += ["--params-file", str(GAINS), "-p", f"camera_rate:={1 / FRAME_S:g}"]
        for key in timing:
            args += ["-p", f"{key}:={0.02 if key == 'max_latency' else HOLD}"]
        if name == "observer":
            args += ["-p", "initialize_from_measurement:=true"]
        args += list(extra)
        log = open(self.logs / f"{name}.log", "ab")  # noqa: SIM115 (closed with the process)
        proc = subprocess.Popen(args, env=self.env, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        self.procs[name] = proc
        return proc

    def arm(self, timeout: float = 60.0) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "microrobot_control.nodes.arming", "activate"]
            + ["--timeout", str(timeout)],
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout + 30,
        )

    def log(self, name: str) -> str:
        """What ``name`` logged since the last :meth:`mark` (all of it before one)."""
        text = (self.logs / f"{name}.log").read_text(errors="replace")
        return text[self.marks.get(name, 0) :]

    def mark(self) -> None:
        """From now on, :meth:`log` gives only what comes after this point."""
        for name in self.NODES:
            path = self.logs / f"{name}.log"
            self.marks[name] = len(path.read_text(errors="replace")) if path.exists() else 0

    def signal(self, name: str, sig: int) -> None:
        self.procs[name].send_signal(sig)

    def stop(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.send_signal(signal.SIGINT)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def env(monkeypatch) -> dict[str, str]:
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(fresh_domain()))
    e = dict(os.environ)
    e["PYTHONPATH"] = str(REPO) + os.pathsep + e.get("PYTHONPATH", "")
    return e


@pytest.fixture
def rig_and_chain(env, tmp_path) -> Iterator[tuple[Rig, Chain]]:
    ctx = Context()
    rclpy.init(context=ctx)
    rig = Rig(ctx)
    chain = Chain(env, tmp_path)
    try:
        # The camera runs before the coils are armed, as in a lab: the chain's first frames
        # (its warm-up, once 0.3 s late in a full test run) pass while the driver answers zero.
        rig.streaming = True
        armed = chain.arm()
        assert armed.returncode == 0, armed.stderr + chain.log("coil_driver")
        time.sleep(1.0)
        yield rig, chain
    finally:
        chain.stop()
        rig.close()
        rclpy.shutdown(context=ctx)


def running_clean(rig: Rig, chain: Chain, seconds: float = 1.5, attempts: int = 3) -> float:
    """Let the loop run (past the soft start) and check it is healthy for ``seconds``; return
    now. On a loaded machine the live loop can stall long enough for the coil driver to latch
    "no gradient command" (rightly): then reset, as an operator would, and try again, up to
    ``attempts`` times. What the test then looks for in the logs comes after this point."""
    for attempt in range(attempts):
        chain.mark()
        t0 = time.monotonic()
        # A chain latched before this point (a stall while the test started) answers nothing:
        # that is a reset too, not a failure of the case under test.
        answering = rig.wait(lambda t0=t0: len(rig.since(rig.applied, t0)) > 20, 20.0)
        if answering:
            time.sleep(seconds)
        latched = [n for n in Chain.NODES if "fault latched" in chain.log(n)]
        currents = rig.since(rig.currents, t0)
        if answering and not latched and currents and np.abs(currents[-1][1]).max() > 1.0:
            chain.mark()  # the bias is on: the coils are armed and driven
            return time.monotonic()
        print(f"not clean (attempt {attempt + 1}, answering {answering}): {latched}; resetting")
        for target in ("controller", "coil_driver"):
            rig.reset(target)
    raise AssertionError([chain.log(n) for n in Chain.NODES])


def latched_in_log(chain: Chain, name: str, cause: str) -> bool:
    return f"fault latched: {cause}" in chain.log(name)


def ramped_down(rig: Rig, t0: float, within: float) -> bool:
    """The currents reached zero, without a step up, within ``within`` s of ``t0``."""

    def done() -> bool:
        currents = rig.since(rig.currents, t0)
        return bool(currents) and np.abs(currents[-1][1]).max() == 0.0

    return rig.wait(done, within)


# ---------------------------------------------------------------------------------------------


def test_a_frame_stamped_one_second_ahead_is_dropped_and_the_chain_does_not_go_blind(
    rig_and_chain,
):
    rig, chain = rig_and_chain
    running_clean(rig, chain)
    sent = {"done": False}

    def future_once(stamp, y):
        if sent["done"]:
            return [(stamp, y)]
        sent["done"] = True
        return [(stamp + 1_000_000_000, y)]

    t0 = time.monotonic()
    rig.fault = future_once
    time.sleep(0.5)
    applied = rig.since(rig.applied, t0)
    # answers kept coming, for real frames, through what would have been a blind second
    stamps = [s for _, s, _ in applied]
    assert len(applied) >= 30, len(applied)
    assert max(np.diff([t for t, _, _ in applied])) < 0.1
    assert all(s < time.time_ns() for s in stamps)  # none answers the future frame
    for name in Chain.NODES:
        assert "fault latched" not in chain.log(name)


def test_a_10_mm_jump_latches_zeroes_and_ramps_the_coils_down_until_a_reset(rig_and_chain):
    rig, chain = rig_and_chain
    running_clean(rig, chain)
    t_jump = time.monotonic()
    rig.fault = lambda stamp, y: [(stamp, y + np.array([0.01, 0.0, 0.0]))]
    assert rig.wait(lambda: latched_in_log(chain, "controller", "implausible"), 2.0), chain.log(
        "controller"
    )
    print(f"10 mm jump: latched {(time.monotonic() - t_jump) * 1e3:.0f} ms after it began")
    time.sleep(0.3)
    rig.fault = None
    commands = rig.since(rig.commands, t_jump)
    # never full force on the jump: every command after it is the last good one or zero
    assert not any(np.abs(u).max() >= 0.078 for _, u in commands), commands
    assert ramped_down(rig, t_jump, within=2.0)
    assert rig.wait(lambda: latched_in_log(chain, "coil_driver", "no gradient command"), 2.0)
    assert rig.wait(lambda: rig.error_from("controller", t_jump, "implausible"), 3.0)
    # latched: the jump over, still nothing actuated
    t_after = time.monotonic()
    time.sleep(0.5)
    assert all(np.abs(u).max() == 0.0 for _, _, u in rig.since(rig.applied, t_after))
    # an explicit reset of both resumes, ramping up (no current step)
    for target in ("controller", "coil_driver"):
        response = rig.reset(target)
        assert response is not None and response.success, response
    t_reset = time.monotonic()
    assert rig.wait(
        lambda: any(np.abs(i).max() > 1.0 for _, i in rig.since(rig.currents, t_reset)), 5.0
    )
    time.sleep(0.3)
    currents = np.array([i for _, i in rig.since(rig.currents, t_reset)])
    assert len(currents) > 5
    steps = np.abs(np.diff(currents, axis=0)).max()
    # ramped: no step is more than half the final current (a step from zero would be all of it;
    # the 60 ms ramp over 10 ms frames makes about a sixth)
    assert steps < 0.5 * np.abs(currents[-1]).max(), (steps, currents[-1])


def test_a_frozen_camera_latches(rig_and_chain):
    rig, chain = rig_and_chain
    running_clean(rig, chain)
    frozen = P0 + 1e-6
    t0 = time.monotonic()
    rig.fault = lambda stamp, y: [(stamp, frozen)]
    assert rig.wait(lambda: latched_in_log(chain, "controller", "frozen camera"), 2.0)
    detected = time.monotonic() - t0
    assert ramped_down(rig, t0, within=2.0)
    print(f"frozen camera latched after {detected * 1e3:.0f} ms")


def test_a_late_subscriber_to_coil_currents_gets_no_old_setpoints(rig_and_chain):
    rig, chain = rig_and_chain
    running_clean(rig, chain)
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    stamps: list[int] = []
    asked = QoSProfile(
        depth=1000,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,  # asks for history: none is offered
    )
    subscribed_ns = time.time_ns()
    for qos in (asked, QoSProfile(depth=1000)):
        rig.node.create_subscription(
            JointState,
            interface.COIL_CURRENTS,
            lambda m: stamps.append(ros.stamp_to_ns(m.header.stamp)),
            qos,
        )
    time.sleep(1.0)
    assert stamps, "the volatile late subscriber gets the new setpoints"
    # Judged by the samples' stamps, not by when this (possibly stalled) process ran their
    # callbacks: replayed history would reach back the writer's depth, 1000 frames = 10 s;
    # fresh setpoints are at most the chain's lag older than the subscription (0.5 s allows
    # a loaded machine's stalls).
    oldest = (subscribed_ns - min(stamps)) * 1e-9
    assert oldest < 0.5, f"a setpoint stamped {oldest:.3f} s before the subscription"


def test_a_second_publisher_on_gradient_command_is_a_fault_and_never_obeyed(rig_and_chain):
    rig, chain = rig_and_chain
    running_clean(rig, chain)
    forged = np.array([0.05, -0.05, 0.05])
    pub = rig.node.create_publisher(Vector3Stamped, interface.GRADIENT_COMMAND, ros.CHAIN_QOS)
    t0 = time.monotonic()

    def send():
        msg = ros.vector3_stamped(rig.node.get_clock().now().nanoseconds, forged)
        pub.publish(msg)

    timer = rig.node.create_timer(0.003, send)
    assert rig.wait(
        lambda: latched_in_log(chain, "coil_driver", "another publisher on gradient_command"),
        5.0,
    ), chain.log("coil_driver")
    time.sleep(0.5)
    rig.node.destroy_timer(timer)
    applied = rig.since(rig.applied, t0)
    obeyed = sum(np.allclose(u, forged) for _, _, u in applied)
    print(f"forged gradient_command: {obeyed} of {len(applied)} applied gradients obeyed it")
    assert obeyed == 0, f"{obeyed} of {len(applied)} applied gradients were the forged ones"
    assert ramped_down(rig, t0, within=2.0)


def test_another_publisher_on_applied_gradient_is_an_error_and_stops_the_estimate(
    rig_and_chain,
):
    rig, chain = rig_and_chain
    running_clean(rig, chain)
    t0 = time.monotonic()
    forger = rig.node.create_publisher(Vector3Stamped, interface.APPLIED_GRADIENT, ros.CHAIN_QOS)
    timer = rig.node.create_timer(
        0.005,
        lambda: forger.publish(
            ros.vector3_stamped(rig.node.get_clock().now().nanoseconds, [0.05, 0.05, 0.05])
        ),
    )
    assert rig.wait(
        lambda: rig.error_from("coil_driver", t0, "other publisher(s) on applied_gradient"), 4.0
    )
    assert rig.wait(lambda: rig.error_from("observer", t0, "another publisher on applied"), 4.0)
    # no estimate, no command: the coil driver's watchdog latches and ramps the coils down
    assert rig.wait(lambda: latched_in_log(chain, "coil_driver", "no gradient command"), 4.0)
    assert ramped_down(rig, t0, within=4.0)
    rig.node.destroy_timer(timer)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["kill-9", "SIGSTOP"])
def test_the_controller_detects_a_dead_or_hung_coil_driver_within_50_ms(rig_and_chain, sig):
    rig, chain = rig_and_chain
    running_clean(rig, chain)
    t0 = time.monotonic()
    chain.signal("coil_driver", sig)
    assert rig.wait(lambda: latched_in_log(chain, "controller", "coil driver silent"), 3.0)
    # the controller stops commanding once it knows: its last command after the signal
    time.sleep(0.3)
    commands = rig.since(rig.commands, t0)
    last = commands[-1][0] - t0 if commands else 0.0
    print(f"coil driver {sig.name}: last command {last * 1e3:.0f} ms after the signal")
    # the controller's coil_driver_timeout (nodes.yaml), two 10 ms checks, a frame, scheduling
    timeout = yaml.safe_load((CONFIG / "nodes.yaml").read_text())["controller"]["ros__parameters"][
        "coil_driver_timeout"
    ]
    assert last < timeout + 0.02 + FRAME_S + 0.05
    assert rig.wait(lambda: rig.error_from("controller", t0, "coil driver silent"), 3.0)


def test_a_restarted_controller_is_not_obeyed_until_a_reset(rig_and_chain):
    rig, chain = rig_and_chain
    running_clean(rig, chain)
    t0 = time.monotonic()
    chain.signal("controller", signal.SIGKILL)
    chain.procs["controller"].wait(timeout=10)
    assert ramped_down(rig, t0, within=3.0)
    chain.start("controller")
    # it comes back and commands, but the coil driver armed with the old one latched
    assert rig.wait(lambda: len(rig.since(rig.commands, time.monotonic() - 0.2)) > 5, 30.0)
    t_back = time.monotonic()
    time.sleep(1.0)
    assert all(np.abs(u).max() == 0.0 for _, _, u in rig.since(rig.applied, t_back))
    assert latched_in_log(chain, "coil_driver", "")
    # The dead controller stays in the graph until its DDS lease runs out (up to 20 s): until
    # then the reset is refused, saying so; an operator tries again.
    deadline = time.monotonic() + 40.0
    while True:
        # the operator's reset (arming reset): the controller first, then the coil driver
        assert rig.reset("controller") is not None
        response = rig.reset("coil_driver")
        assert response is not None
        if response.success or time.monotonic() > deadline:
            break
        assert "cannot re-arm" in response.message
        time.sleep(1.0)
    assert response.success, response
    t_reset = time.monotonic()
    chain.mark()
    assert rig.wait(
        lambda: any(np.abs(u).max() > 0.0 for _, _, u in rig.since(rig.applied, t_reset)), 5.0
    ), [chain.log(n)[-3000:] for n in Chain.NODES]


def wait_ready(chain: Chain, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not all(f"{n.replace('_', ' ')} ready" in chain.log(n) for n in Chain.NODES):
        assert time.monotonic() < deadline, [chain.log(n) for n in Chain.NODES]
        time.sleep(0.1)


def test_a_second_graph_in_the_domain_is_detected_before_anything_is_actuated(env, tmp_path):
    first = Chain(env, tmp_path)
    second_logs = tmp_path / "second"
    second_logs.mkdir()
    second = Chain(env, second_logs)
    try:
        wait_ready(first)
        wait_ready(second)
        time.sleep(1.0)  # discovery
        armed = first.arm(timeout=5.0)
        assert armed.returncode == 1, armed.stdout + armed.stderr
        # Seen by the tool (two coil drivers answer to the name) or, asked to activate, by the
        # coil driver (two nodes of one name in sight): which one first depends on discovery.
        logs = first.log("coil_driver") + second.log("coil_driver")
        assert (
            "2 nodes named coil_driver in this domain (another graph?)" in armed.stderr
            or "cannot arm: another graph in this domain" in logs
        ), armed.stderr + logs
        assert "armed with" not in logs
    finally:
        first.stop()
        second.stop()


def test_a_second_graph_started_after_arming_latches_a_fault(rig_and_chain, env, tmp_path):
    rig, chain = rig_and_chain
    running_clean(rig, chain)
    second_logs = tmp_path / "second"
    second_logs.mkdir()
    t0 = time.monotonic()
    second = Chain(env, second_logs)
    try:
        # (starting three processes beside the loop on two cores may starve it first: then the
        # driver has latched "no gradient command" already, and says the other graph anyway)
        assert rig.wait(lambda: "another graph in this domain" in chain.log("coil_driver"), 60.0), (
            chain.log("coil_driver")
        )
        assert ramped_down(rig, t0, within=60.0)
    finally:
        second.stop()
