"""Node ``plant_simulator``: the microrobot and its vision system, simulated.

Publishes ``measured_position`` (noisy, frame ``vessel``), ``ground_truth`` (nav_msgs/Odometry)
and, in lock-step, ``/clock``; subscribes ``applied_gradient``.

* **lock-step** (``mode: lockstep``): the physics steps at the scenario's sample rate; the
  camera's frames come from the timing model (:mod:`microrobot_control.world.timing`:
  ``camera_rate``, ``latency``, ``jitter``, ``drop_rate``, ``drop_burst``, ``stalls``, seeded by
  ``timing_seed``; by default a frame every step, no latency). At the exposure of a delivered frame
  the measurement is published, stamped with it; the applied gradient answering it acts from the
  frame's actuation instant (exposure plus latency and jitter) until the next one or ``coast_time``
  after the exposure (then zero: the coils' deadline), exactly as ``microrobot simulate --coast
  hold`` models it. The plant advances freely up to the actuation instant of the oldest unanswered
  frame and waits there. ``ground_truth`` goes out every step, ``/clock`` every ``clock_period`` of
  simulated time (10 ms by default). A frame that gets no answer within ``retry_period`` (wall time)
  is published again (the other nodes answer a repeated stamp idempotently), with ``/clock`` at the
  current step, which also covers the start-up, while discovery completes. This node is the clock:
  it runs on wall time itself (``use_sim_time`` false).
* **real time** (``mode: realtime``): a thread on absolute wall-clock deadlines advances the
  plant one period per step with the latest applied gradient (zero when it is older than
  ``gradient_timeout``); the camera exposes a frame every ``1 / camera_rate`` (a whole number
  of steps; 0: every step) and its measurement and the ground truth go out stamped with the
  exposure's wall-clock time. A late loop still advances the physics through every step it
  missed and publishes only the newest frame (diagnostics count the skipped ones): simulated
  time keeps up with wall time whatever the rest of the graph does. The rest of the timing
  model (latency, losses, stalls) is lock-step only: real time has the graph's own.

With ``phantom_file`` the robot moves inside that vessel phantom: the wall contact and, if the
scenario's ``wall`` settings enable them, the near-wall forces
(:mod:`microrobot_control.world.wall`); the phantom is published once, latched, on
``vessel/markers`` for RViz, and diagnostics report the clearance and the wall contacts.

Diagnostics report steps, rate, and the wall-time latency from publishing a measurement to
receiving the applied gradient that answers it.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from array import array
from collections import deque
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from visualization_msgs.msg import MarkerArray

from .. import interface, ros
from ..config import config_path, load_robot, load_scenario
from ..errors import MicrorobotError
from ..experiments.metrics import ContactCounter
from ..live.retry import RetryBackoff
from ..live.telemetry import LoopTelemetry
from ..ros.raw_messages import CdrTemplate
from ..ros.vessel_markers import phantom_markers
from ..world.plant import ActuationTimeline, MicrorobotPlant, ScenarioSignals, TimelineFullError
from ..world.timing import DEFAULT_COAST_TIME, FrameStream, TimingError, TimingModel, parse_stalls
from ..world.vessel import load_phantom
from ..world.wall import WallModel

#: Lock-step steps advanced in one go while no frame waits for its answer (a stall): a slice
#: per 10 ms tick keeps the recorder's 1000-sample queues from overflowing.
SLICE_STEPS = 200
#: Lock-step retries back off, doubling from ``retry_period`` up to this (or ``retry_period`` if
#: longer) until a new frame goes out: a frame the chain is slow to answer under load is
#: published again a handful of times, not at every ``retry_period`` (2 ms retries on a loaded
#: machine flooded the recorder, whose queues then dropped 345 frames) [s].
RETRY_BACKOFF_CAP_S = 0.1


class PlantSimulator(ros.GraphNode, Node):
    def __init__(self, **kwargs) -> None:
        # kwargs go to rclpy.node.Node (context, parameter_overrides, namespace, ...).
        super().__init__("plant_simulator", **kwargs)
        self.exit_status = 0
        self.done = False
        robot_file = ros.declare_str(
            self, "robot_file", "", "the simulated (true) robot ('' = config/robot.yaml)"
        )
        scenario_file = ros.declare_str(
            self, "scenario_file", "", "scenario YAML ('' = config/scenario_paper.yaml)"
        )
        self.mode = ros.declare_str(
            self, "mode", "lockstep", "how the plant steps", choices=("lockstep", "realtime")
        )
        seed = ros.declare_int(
            self, "seed", -1, "seed of D and of the noise (-1: the scenario's)", low=-1
        )
        self.duration = ros.declare_float(
            self,
            "duration",
            0.0,
            "stop after this much simulated time [s] (0: never)",
            low=0.0,
            high=1e7,
        )
        self.min_subscribers = ros.declare_int(
            self,
            "min_subscribers",
            2,
            "lock-step: start once measured_position has this many subscribers",
            low=0,
            high=100,
        )
        self.start_delay = ros.declare_float(
            self,
            "start_delay",
            0.5,
            "lock-step: wall time to wait after that [s]",
            low=0.0,
            high=60.0,
        )
        self.hold_until_answered = ros.declare_bool(
            self,
            "hold_until_answered",
            True,
            "real time: hold the robot where it starts until the first non-zero applied gradient",
        )
        self.released = False
        self.retry_period = ros.declare_float(
            self,
            "retry_period",
            0.25,
            "lock-step: republish an unanswered step after [s]",
            low=0.001,
            high=60.0,
        )
        clock_period = ros.declare_float(
            self,
            "clock_period",
            0.01,
            "lock-step: publish /clock every this much simulated time [s] (0: every step). "
            "Every node with use_sim_time wakes for each /clock message; the graph's logic runs "
            "on message stamps, so 10 ms of clock resolution costs nothing and saves a tenth of "
            "the traffic",
            low=0.0,
            high=1.0,
        )
        self.gradient_timeout = ros.declare_float(
            self,
            "gradient_timeout",
            0.02,
            "real time: an applied gradient older than this [s] counts as zero",
            low=1e-4,
            high=10.0,
        )
        timing_values = dict(
            camera_rate=ros.declare_float(
                self,
                "camera_rate",
                0.0,
                "camera frames per second, dividing the sample rate (0: a frame every physics "
                "step)",
                low=0.0,
                high=1e6,
            ),
            latency=ros.declare_float(
                self, "latency", 0.0, "lock-step: exposure to actuation [s]", low=0.0, high=1.0
            ),
            jitter=ros.declare_float(
                self,
                "jitter",
                0.0,
                "lock-step: extra latency, uniform in [0, jitter] per frame [s]",
                low=0.0,
                high=1.0,
            ),
            drop_rate=ros.declare_float(
                self, "drop_rate", 0.0, "lock-step: share of frames lost", low=0.0, high=0.999
            ),
            drop_burst=ros.declare_int(
                self, "drop_burst", 1, "lock-step: frames lost in a row", low=1, high=1_000_000
            ),
            stalls=ros.declare_str(
                self,
                "stalls",
                "",
                "lock-step: 'T:S,T:S,...': no frame arrives for S seconds from T ('' = none)",
            ),
        )
        self.coast_time = ros.declare_float(
            self,
            "coast_time",
            DEFAULT_COAST_TIME,
            "lock-step: a gradient acts at most this long after its frame's exposure [s]",
            low=1e-4,
            high=10.0,
        )
        timing_seed = ros.declare_int(
            self, "timing_seed", -1, "seed of the jitter and losses (-1: the run's)", low=-1
        )
        phantom_file = ros.declare_str(
            self,
            "phantom_file",
            "",
            "vessel phantom YAML the robot moves in ('' = free space, no wall)",
        )
        self.latency_file = ros.declare_str(
            self,
            "latency_file",
            "",
            "write every step's measurement-to-applied-gradient latency, measured here, and the "
            "on-time count into this JSON file at shutdown ('' = do not)",
        )
        if self.latency_file and not Path(self.latency_file).parent.is_dir():
            raise ros.NodeConfigError(
                f"latency_file {self.latency_file}: its folder does not exist"
            )
        if self.get_parameter("use_sim_time").value and self.mode == "lockstep":
            raise ros.NodeConfigError(
                "the lock-step plant is the clock: run it with use_sim_time false"
            )
        try:
            robot = load_robot(robot_file or config_path("robot.yaml"))
            self.scenario = load_scenario(scenario_file or config_path("scenario_paper.yaml"))
            self.phantom = load_phantom(phantom_file) if phantom_file else None
        except MicrorobotError as exc:
            raise ros.NodeConfigError(str(exc)) from None
        sc = self.scenario
        self.dt_ns = round(sc.dt * 1e9)
        run_seed = sc.seed if seed < 0 else seed
        try:
            stalls = [t for t in timing_values["stalls"].split(",") if t.strip()]
            self.timing = TimingModel(
                camera_rate_hz=timing_values["camera_rate"] or None,
                latency_s=timing_values["latency"],
                jitter_s=timing_values["jitter"],
                drop_rate=timing_values["drop_rate"],
                drop_burst=timing_values["drop_burst"],
                stalls=parse_stalls(stalls),
                seed=run_seed if timing_seed < 0 else timing_seed,
            )
            self.frame_stream = FrameStream(self.timing, sc.sample_rate)
        except TimingError as exc:
            raise ros.NodeConfigError(f"timing model: {exc}") from None
        frame_period = self.frame_stream.period_steps * sc.dt
        if self.mode == "realtime" and not self.timing.nominal:
            raise ros.NodeConfigError(
                "the timing model's latency, jitter, drop_rate and stalls are for lock-step: "
                "real time has the graph's real timing (camera_rate is for both)"
            )
        self.frame_steps = self.frame_stream.period_steps
        if self.coast_time < frame_period + self.timing.latency_s + self.timing.jitter_s:
            raise ros.NodeConfigError(
                f"parameter coast_time = {self.coast_time:g} s must exceed a frame period plus "
                f"the latency and jitter ({frame_period + self.timing.latency_s:g} s + jitter)"
            )
        self.coast_ns = round(self.coast_time * 1e9)
        self.actuation = ActuationTimeline()
        # Lock-step frames: the next to expose, and those published and not yet in force.
        self._block: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._block_i = 0
        self.next_frame: tuple[int, bool, int] | None = None
        self.pending: deque[list] = deque()  # [stamp, act_ns, y, answer or None]
        self.arrived = -1  # the last step whose clock, frame and truth went out
        self.clock_every = max(1, round(clock_period / sc.dt)) if clock_period > 0 else 1
        wall = WallModel(self.phantom, robot, sc.wall) if self.phantom is not None else None
        try:
            self.plant = MicrorobotPlant(
                robot.a, robot.b, sc.dt, position0=sc.position0, velocity0=sc.velocity0, wall=wall
            )
        except ValueError as exc:  # the robot does not fit in the phantom where it starts
            raise ros.NodeConfigError(f"phantom_file: {exc}") from None
        self.wall = ContactCounter(self.plant.clearance)
        self.signals = ScenarioSignals(sc, seed=None if seed < 0 else seed)
        self.block = 1000
        self.k = 0
        self._load_block()

        self.measure_pub = self.publisher(PointStamped, interface.MEASURED_POSITION, ros.CHAIN_QOS)
        self.truth_pub = self.publisher(Odometry, interface.GROUND_TRUTH, ros.CHAIN_QOS)
        # Both go out as filled CDR templates: a quarter of the cost of message objects.
        point = PointStamped()
        point.header.frame_id = interface.VESSEL_FRAME
        self.measure_cdr = CdrTemplate(point, ["point.x", "point.y", "point.z"])
        truth = Odometry()
        truth.header.frame_id = interface.VESSEL_FRAME
        truth.child_frame_id = "microrobot"
        truth.pose.pose.orientation.w = 1.0
        self.truth_cdr = CdrTemplate(
            truth,
            [f"pose.pose.position.{a}" for a in "xyz"] + [f"twist.twist.linear.{a}" for a in "xyz"],
        )
        self.diag_pub = self.publisher(DiagnosticArray, interface.DIAGNOSTICS, ros.DIAGNOSTICS_QOS)
        self.clock_pub = (
            self.publisher(Clock, interface.CLOCK, ros.CLOCK_QOS)
            if self.mode == "lockstep"
            else None
        )
        if self.phantom is not None:
            self.markers_pub = self.publisher(
                MarkerArray, interface.VESSEL_MARKERS, ros.MARKERS_QOS
            )
            self.markers_pub.publish(
                phantom_markers(
                    self.phantom, stamp=ros.ns_to_stamp(0), frame_id=interface.VESSEL_FRAME
                )
            )
        self.telemetry = LoopTelemetry()  # its applied_gradient callback (no frames come in)
        self.subscription(
            Vector3Stamped,
            interface.APPLIED_GRADIENT,
            self.on_applied,
            ros.CHAIN_QOS if self.mode == "lockstep" else ros.LATEST_QOS,
        )
        self.sent_wall: dict[int, float] = {}
        self.sent_lock = threading.Lock()  # the real-time loop and the executor share it
        self.latencies: list[float] = []
        # The whole run's latencies [s], 8 bytes a step, kept only for latency_file.
        self.all_latencies = array("d")
        self.first_publish_wall: float | None = None
        self.on_time = 0
        self.late = 0
        # Real time: the applied gradients as they arrived (wall time, stamp, value), taken by
        # the loop in order, and the one in force.
        self.arrivals: deque[tuple[float, int, np.ndarray]] = deque(maxlen=4096)
        self.in_force: tuple[int, np.ndarray] | None = None
        self.t0_perf = 0.0
        self.last_stamp: int | None = None
        self.started = False
        self.matched_at: float | None = None
        self.retry = RetryBackoff(self.retry_period, RETRY_BACKOFF_CAP_S)
        self.rate_window = (time.monotonic(), 0)
        self.create_timer(1.0, self.publish_diagnostics)
        if self.mode == "lockstep":
            self.create_timer(0.01, self.lockstep_tick)  # the SLICE_STEPS cadence
            if self.retry_period < 0.01:
                # retries checked as often as they can fall due, stall slices kept at 10 ms
                self.create_timer(self.retry_period, self.retry_unanswered)
        else:
            self.start_timer = self.create_timer(0.01, self.realtime_start)
        self.realtime_loop: threading.Thread | None = None
        self.stop_loop = threading.Event()
        self.t0_ns = 0
        self.published = 0  # measurements published (real time: at most one a step)
        self.skipped = 0  # real time: frames exposed and never published (late loop)
        self.frames_out: deque[int] = deque(maxlen=64)  # real time: stamps of frames published
        self.get_logger().info(
            f"plant ready: {self.mode}, {sc.sample_rate:g} Hz, seed "
            f"{sc.seed if seed < 0 else seed}, robot {robot.source}"
            + (
                ""
                if self.timing.nominal and frame_period == sc.dt
                else f", frames every "
                f"{frame_period * 1e3:g} ms, latency {self.timing.latency_s * 1e3:g} ms, "
                f"jitter {self.timing.jitter_s * 1e3:g} ms, {self.timing.drop_rate * 100:g} % "
                f"lost in runs of {self.timing.drop_burst}, {len(self.timing.stalls)} stalls"
            )
        )

    # -- signals ---------------------------------------------------------------------------------
    def _load_block(self) -> None:
        self.block_start = self.k
        self.w, self.noise = self.signals.window(self.k, self.k + self.block)

    def _signals(self) -> tuple[np.ndarray, np.ndarray]:
        if self.k >= self.block_start + self.block:
            self._load_block()
        i = self.k - self.block_start
        return self.w[i], self.noise[i]

    # -- publishing --------------------------------------------------------------------------------
    def advance(self, u: np.ndarray) -> None:
        w, _ = self._signals()
        self.plant.step(u, w)
        self.k += 1
        self._after_step()

    def _after_step(self) -> None:
        if self.phantom is not None:
            self.wall.add(self.plant.clearance)

    def graph_ready(self, now: float) -> bool:
        """Enough subscribers on measured_position, and ``start_delay`` since they matched."""
        if self.measure_pub.get_subscription_count() < self.min_subscribers:
            return False
        if self.matched_at is None:
            self.matched_at = now
        return now - self.matched_at >= self.start_delay

    # -- lock-step ------------------------------------------------------------------------------
    def lockstep_tick(self) -> None:
        now = time.perf_counter()
        if not self.started:
            if self.graph_ready(now):
                self.started = True
                self.get_logger().info("subscribers matched: starting at t = 0")
                self.pump()
            return
        if self.done:
            return
        if not self.pending:
            self.pump()  # a stretch without frames (a stall) goes on, a slice per tick
            return
        self.retry_unanswered(now)

    def retry_unanswered(self, now: float | None = None) -> None:
        """Publish the unanswered frames again once ``retry_period`` has passed without an
        answer, backing off to ``RETRY_BACKOFF_CAP_S`` while nothing new goes out (lock-step)."""
        if not self.started or self.done or not self.pending:
            return
        now = time.perf_counter() if now is None else now
        if self.retry.due(now):
            # With the frames, the clock: a graph that waits (for a reference that has ended,
            # say) must see the time it waits at. Between clock_period ticks the clock would
            # stay behind, and a bag player waiting for it to pass its last sample never ends.
            self.clock_pub.publish(Clock(clock=ros.ns_to_stamp(self.k * self.dt_ns)))
            for stamp, _, y, answer in self.pending:
                if answer is None:
                    self.publish_frame(stamp, y, again=True)
            self.publish_truth(self.k * self.dt_ns)
            self.retry.retried(now)

    def _frame(self) -> tuple[int, bool, int]:
        """The next frame of the timing model: (exposure step, delivered, actuation [ns])."""
        if self._block is None or self._block_i >= len(self._block[0]):
            self._block = self.frame_stream.next_block()
            self._block_i = 0
        exposure, delivered, act = self._block
        i = self._block_i
        self._block_i += 1
        return int(exposure[i]), bool(delivered[i]), round(float(act[i]) * 1e9)

    def pump(self) -> None:
        """Lock-step: at each step, ``/clock`` (every ``clock_period``), the measurement of a
        frame exposed then, the ground truth; put answered gradients in force in order; advance
        the physics up to the actuation instant of the oldest unanswered frame, at most
        ``SLICE_STEPS`` steps a call while no frame waits (the executor, and the recorder with
        its queue of ground truth, get their turn during a stall)."""
        free = 0
        while not self.done:
            stamp = self.k * self.dt_ns
            if self.arrived != self.k:  # the first time at this step
                self.arrived = self.k
                if self.k % self.clock_every == 0:
                    self.clock_pub.publish(Clock(clock=ros.ns_to_stamp(stamp)))
                while True:
                    if self.next_frame is None:
                        self.next_frame = self._frame()
                    exposure, delivered, act = self.next_frame
                    if exposure != self.k:
                        break
                    self.next_frame = None
                    if delivered:
                        _, noise = self._signals()
                        y = (self.plant.state[:, 0] + noise).tolist()
                        self.pending.append([stamp, act, y, None])
                        self.publish_frame(stamp, y)
                self.publish_truth(stamp)
            while self.pending and self.pending[0][3] is not None:
                f_stamp, f_act, _, u = self.pending.popleft()
                try:
                    self.actuation.push(f_act, f_stamp + self.coast_ns, u)
                except TimelineFullError as exc:
                    self.get_logger().error(f"plant stopped: {exc}")
                    self.exit_status = 1
                    self.done = True
                    return
            if self.pending and self.pending[0][1] < stamp + self.dt_ns:
                return  # the oldest unanswered frame acts within this step: wait for it
            if not self.pending:
                free += 1
                if free > SLICE_STEPS:
                    return  # lockstep_tick goes on
            self.advance_through(stamp)
            if self.duration > 0.0 and self.k * self.dt_ns >= self.duration * 1e9:
                self.publish_truth(self.k * self.dt_ns)
                self.done_at_end()
                return

    def publish_frame(self, stamp_ns: int, y: list[float], *, again: bool = False) -> None:
        now = time.perf_counter()
        with self.sent_lock:
            self.sent_wall.setdefault(stamp_ns, now)
        if self.first_publish_wall is None:
            self.first_publish_wall = now
        self.retry.sent(now, again=again)  # a new frame is progress: retry promptly again
        self.measure_pub.publish(self.measure_cdr.fill(stamp_ns, y))
        self.published += 1

    def publish_truth(self, stamp_ns: int) -> None:
        """The ground truth of the current step (stamped ``stamp_ns``)."""
        state = self.plant.state
        self.truth_pub.publish(
            self.truth_cdr.fill(stamp_ns, [*state[:, 0].tolist(), *state[:, 1].tolist()])
        )

    def advance_through(self, stamp_ns: int) -> None:
        w, _ = self._signals()
        self.plant.step_through(self.actuation, stamp_ns, self.dt_ns, w)
        self.k += 1
        self._after_step()

    def on_applied(self, msg: Vector3Stamped) -> None:
        stamp = ros.stamp_to_ns(msg.header.stamp)
        u = np.array([msg.vector.x, msg.vector.y, msg.vector.z])
        if not np.isfinite(u).all():
            u = np.zeros(3)
        with self.sent_lock:
            sent = self.sent_wall.pop(stamp, None)
        if sent is not None:
            latency = time.perf_counter() - sent
            self.latencies.append(latency)
            if self.latency_file:
                self.all_latencies.append(latency)
        if self.mode == "realtime":
            with self.sent_lock:
                self.arrivals.append((time.perf_counter(), stamp, u))
            return
        if not self.started or self.done:
            return
        for frame in self.pending:
            if frame[0] == stamp:
                if frame[3] is None:  # the first answer of a frame is the one that acts
                    frame[3] = u
                    self.pump()
                return
        # a duplicate answer, or one for a frame already in force

    def done_at_end(self) -> None:
        self.get_logger().info(f"duration reached after {self.k} steps")
        self.done = True

    # -- real time --------------------------------------------------------------------------------
    def realtime_start(self) -> None:
        """Start the wall-clock loop once the graph is there, as in lock-step."""
        if self.realtime_loop is not None:
            return
        if not self.graph_ready(time.perf_counter()):
            return
        self.started = True
        self.destroy_timer(self.start_timer)  # no 100 Hz wake-ups for the rest of the run
        self.get_logger().info(f"subscribers matched: stepping at {self.scenario.sample_rate:g} Hz")
        self.realtime_loop = threading.Thread(
            target=self.run_realtime, name="plant_realtime", daemon=True
        )
        self.realtime_loop.start()

    def run_realtime(self) -> None:
        """The world does not wait: step k happens at t0 + k dt of wall time whatever the
        graph does. A thread on absolute deadlines (an rclpy 1 ms timer fell to about 600 Hz
        on a loaded 2-core machine, and every late tick slowed the simulated world with it).
        When the loop is late it advances the physics through every step it missed, with the
        gradient then in force, and publishes only the newest measurement: a camera that
        drops frames. The executor keeps the applied_gradient subscription."""
        dt_s = self.scenario.dt
        t0 = self.t0_perf = time.perf_counter()
        self.t0_ns = self.get_clock().now().nanoseconds
        while not self.stop_loop.is_set() and not self.done:
            try:
                self.realtime_step(int((time.perf_counter() - t0) / dt_s))
            except Exception as exc:  # noqa: BLE001 - the loop must not die silently
                self.get_logger().error(f"plant real-time loop stopped: {exc}")
                self.exit_status = 1
                self.done = True
                return
            # Late, it still yields: at real-time priority a loop that never slept kept the
            # executor's thread (SIGINT included) from the interpreter for over 10 s.
            time.sleep(max(t0 + (self.k + 1) * dt_s - time.perf_counter(), 0.0))

    def realtime_step(self, due: int) -> None:
        """Advance the plant to step ``due`` and publish the newest camera frame.

        Step j lasts from T_j = t0 + j dt to T_j+1 of wall time. The gradient acting over it
        is the newest one that had arrived by T_j (zero once older than ``gradient_timeout``):
        the coils are updated at the period's boundaries. The camera exposes a frame every
        ``frame_steps`` steps (``camera_rate``); a late loop that passes several exposures
        delivers only the newest, late, stamped with its exposure (a camera that drops
        frames). A frame is on time when its answer arrived before the next exposure."""
        fs = self.frame_steps
        if self.last_stamp is not None:  # every tick but the first advances the plant
            dt_s = self.scenario.dt
            caught: tuple[int, list[float], list[float]] | None = None
            while self.k < due:
                if self.stop_loop.is_set():  # a loop far behind still stops when asked
                    return
                j = self.k
                stamp = self.t0_ns + j * self.dt_ns
                start, end = self.t0_perf + j * dt_s, self.t0_perf + (j + 1) * dt_s
                with self.sent_lock:
                    while self.arrivals and self.arrivals[0][0] <= start:
                        self.in_force = self.arrivals.popleft()[1:]
                    if (j + 1) % fs == 0:  # the end of the interval of the frame at j+1-fs
                        # (a frame the late loop never published counts as late)
                        f_stamp = stamp - (fs - 1) * self.dt_ns
                        if f_stamp in self.frames_out and (
                            any(
                                a_stamp == f_stamp
                                for arrival, a_stamp, _ in self.arrivals
                                if arrival <= end
                            )
                            or (self.in_force is not None and self.in_force[0] == f_stamp)
                        ):
                            self.on_time += 1
                        else:
                            self.late += 1
                u = np.zeros(3)
                if self.in_force is not None:
                    applied_stamp, value = self.in_force
                    if stamp + self.dt_ns - applied_stamp <= self.gradient_timeout * 1e9:
                        u = value
                # released once the coils first push: a driver still waiting for its first
                # position answers with zeros, and the robot is not in its hands yet
                self.released = self.released or bool(np.any(u != 0.0))
                if not self.released and self.hold_until_answered:
                    # Held, as a lab holds the robot until its loop runs: across hosts at
                    # 1 % loss the observer once received no frame for the first 0.4 s, and
                    # the free robot (90 mm/s under the scenario's disturbance) had left
                    # the coils' workspace before the first command.
                    self.k += 1
                    self._after_step()
                else:
                    self.advance(u)
                if self.k % fs == 0 and self.k < due:  # exposed now, delivered below if newest
                    caught = self._frame_now()
                if self.duration > 0.0 and self.k * dt_s >= self.duration:
                    self.done = True
                    return
            if self.k % fs == 0:
                caught = self._frame_now()
            self.skipped = self.k // fs + 1 - self.published
            if caught is None:
                return
            stamp_ns, y, truth = caught
        else:
            stamp_ns, y, truth = self._frame_now()
        self.last_stamp = stamp_ns
        cutoff = stamp_ns - 1_000_000_000
        with self.sent_lock:
            # Unanswered frames older than 1 s go, from the front: stamps go in increasing (the
            # dict keeps insertion order), so this is O(1) a tick, not a scan of 1000 entries.
            while self.sent_wall:
                oldest = next(iter(self.sent_wall))
                if oldest >= cutoff:
                    break
                del self.sent_wall[oldest]
            self.frames_out.append(stamp_ns)
        self.publish_frame(stamp_ns, y)
        self.truth_pub.publish(self.truth_cdr.fill(stamp_ns, truth))

    def _frame_now(self) -> tuple[int, list[float], list[float]]:
        """The camera's frame of the current step: stamp, measurement, ground truth."""
        _, noise = self._signals()
        state = self.plant.state
        y = (state[:, 0] + noise).tolist()
        return (
            self.t0_ns + self.k * self.dt_ns,
            y,
            [*state[:, 0].tolist(), *state[:, 1].tolist()],
        )

    # -- diagnostics -------------------------------------------------------------------------------
    def publish_diagnostics(self) -> None:
        t0, k0 = self.rate_window
        now = time.monotonic()
        rate = (self.k - k0) / max(now - t0, 1e-9)
        self.rate_window = (now, self.k)
        values: dict[str, object] = {
            "steps": self.k,
            "sim_time_s": self.k * self.scenario.dt,
            "rate_hz": round(rate, 1),
            "mode": self.mode,
        }
        if self.latencies:
            lat = np.array(self.latencies) * 1e3
            values.update(
                latency_p50_ms=round(float(np.percentile(lat, 50)), 4),
                latency_p99_ms=round(float(np.percentile(lat, 99)), 4),
                latency_max_ms=round(float(lat.max()), 4),
            )
        if self.mode == "realtime":
            values.update(on_time=self.on_time, late=self.late, skipped_measurements=self.skipped)
        level = ros.OK
        waiting = not self.started
        message = "waiting for subscribers" if waiting else "stepping"
        if self.phantom is not None:
            values.update(
                clearance_um=round(self.plant.clearance * 1e6, 3),
                min_clearance_um=round(self.wall.min_clearance * 1e6, 3),
                wall_contacts=self.wall.contacts,
                contact_time_s=round(self.wall.contact_steps * self.scenario.dt, 3),
            )
            if self.wall.touching:
                level, message = ros.WARN, "robot against the vessel wall"
        self.latencies = []
        self.diag_pub.publish(ros.diagnostics_message(self, level, message, values))

    def before_exit(self) -> None:
        self.stop_realtime_loop()
        self.write_latency_file()

    def stop_realtime_loop(self) -> None:
        self.stop_loop.set()
        if self.realtime_loop is not None and self.realtime_loop.is_alive():
            self.realtime_loop.join(timeout=5.0)

    def destroy_node(self) -> None:
        self.stop_realtime_loop()  # also when before_exit was not called
        super().destroy_node()

    def write_latency_file(self) -> None:
        """The latencies measured at the plant: from publishing measurement k to receiving the
        applied gradient stamped k, on this process's monotonic clock; in real time, also how
        many steps had their gradient before the next step (``on_time``) and how many not."""
        if not self.latency_file:
            return
        record = {
            "mode": self.mode,
            "steps": self.k,
            "target_rate_hz": self.scenario.sample_rate,
            "camera_rate_hz": self.scenario.sample_rate / self.frame_steps,
            # from the first measurement published to the last [s]
            "wall_s": (
                self.retry.last_sent - self.first_publish_wall
                if self.first_publish_wall is not None
                else 0.0
            ),
            "latencies_s": list(self.all_latencies),
        }
        if self.mode == "realtime":
            record.update(
                on_time=self.on_time,
                late=self.late,
                measurements=self.published,
                skipped_measurements=self.skipped,
            )
        try:
            Path(self.latency_file).write_text(json.dumps(record), encoding="utf-8")
        except OSError as exc:
            self.get_logger().error(f"latency_file {self.latency_file}: {exc.strerror}")


def main(args: list[str] | None = None) -> int:
    return ros.run(PlantSimulator, "plant_simulator", args)


if __name__ == "__main__":
    sys.exit(main())
