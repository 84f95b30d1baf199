"""Node ``falcon_joystick``: the operator's Novint Falcon as the source of the reference.

Runs the Falcon's host loop at ``rate_hz`` (wall time; 1 kHz by default): one command packet
out, one status packet in per cycle (:class:`microrobot_control.teleop.falcon.FalconDevice`). The
grip position is mapped into the vessel
(:class:`~microrobot_control.teleop.joystick.WorkspaceMapping`: scale, offset, clutch button to
re-index, dead-band) and smoothed by the third-order reference filter
(:class:`~microrobot_control.teleop.reference_filter.ReferenceFilter`), whose velocity and
acceleration bounds follow from the force limit. Publishes ``reference`` (p_d, p_d', p_d''),
``falcon/pose`` (grip, frame ``falcon``), ``falcon/buttons`` and ``diagnostics`` (achieved rate,
missed cycles, homing, device state, haptic force).

Time base: the loop's cycles lie on a grid of absolute deadlines (1 ms apart at 1 kHz,
:class:`~microrobot_control.live.loop_clock.DeadlineGrid`); each sample is stamped with its
cycle's deadline, and the filter advances by the time since the last cycle that ran. A cycle
the machine did not run (a stall) makes the next step longer, so p_d, p_d' and p_d'' always
agree with the stamps they carry. The grid keeps the ROS clock's value at its origin and then
advances on the steady clock, as the real-time plant does: over a long session the stamps can
drift from the system clock by whatever NTP slews it meanwhile (parts per million).

The force on the grip is the haptic guidance
(:class:`~microrobot_control.teleop.haptics.HapticGuidance`: a spring toward the centerline as the
desired point nears the wall, and a cue of the robot's tracking lag from ``state_estimate``) plus
``falcon/force_command`` from outside (clamped to ``max_force``, ignored once older than
``force_timeout``). No force before the Falcon is homed.

``device: emulated`` replaces the USB device by the byte-level emulator, whose grip is moved by
the scripted synthetic operator
(:class:`~microrobot_control.teleop.synthetic_operator.SyntheticOperator`) in wall time. ``device:
falcon`` opens a real Falcon over pyftdi and uploads ``firmware_file`` (the user's copy of Novint's
firmware; never shipped here) if the firmware is not running.

Loss of the device (unplugged, timeouts, USB errors): the reference is held and brought to rest
smoothly by the filter, diagnostics report the fault, and the connection is retried every
``retry_period``; no traceback. Back from a loss, the device is **paused**: the reference stays
where it came to rest until the operator re-engages by pressing ``engage_button``; the mapping
is then re-indexed so that the grip, wherever it is now, maps to that point (the reference does
not jump). ``falcon/state`` (diagnostic_msgs/DiagnosticStatus, latched) gives the operating
state in the CRTK manner: ``message`` DISABLED (not streaming yet), ENABLED, PAUSED or FAULT,
and the values ``is_homed`` and ``is_busy`` (homing). Before the first homed sample the
reference is the filter's start, ``start_position`` (the robot's injection point): the desired
point then moves from the robot to the grip's mapped point within the filter's bounds, never by
a jump.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, PoseStamped, Transform, Twist, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Joy
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from .. import interface, ros
from ..config import config_path, load_robot, load_scenario
from ..errors import MicrorobotError
from ..live.loop_clock import Cycle, DeadlineGrid
from ..ros.raw_messages import CdrTemplate
from ..teleop.falcon import EmulatedFalcon, FalconDevice, FalconError, HomingState
from ..teleop.haptics import HapticGuidance, HapticSettings
from ..teleop.joystick import BUTTON_MASK, CENTER_BUTTON, WorkspaceMapping
from ..teleop.reference_filter import ReferenceFilter, bounds_from_force_limit
from ..teleop.session import Engagement, OperatorSession
from ..teleop.synthetic_operator import SyntheticOperator
from ..world.vessel import load_phantom

FALCON_BUTTONS = 4  # the grip's four buttons, bits 0-3 of the status packet
#: p_d, p_d', p_d'' in the reference message (docs/design.md's contract), as the template fills them
REFERENCE_FIELDS = [
    *(f"points[0].transforms[0].translation.{c}" for c in "xyz"),
    *(f"points[0].velocities[0].linear.{c}" for c in "xyz"),
    *(f"points[0].accelerations[0].linear.{c}" for c in "xyz"),
]


class FalconJoystick(ros.GraphNode, Node):
    def __init__(self, **kwargs) -> None:
        # kwargs go to rclpy.node.Node (context, parameter_overrides, namespace, ...).
        super().__init__("falcon_joystick", **kwargs)
        self.exit_status = 0
        self.done = False
        self.device_kind = ros.declare_str(
            self, "device", "emulated", "the Falcon to use", choices=("falcon", "emulated")
        )
        self.firmware_file = ros.declare_str(
            self,
            "firmware_file",
            "",
            "Novint firmware to upload when it is not running (the user's own copy; "
            "'' = expect it loaded)",
        )
        self.usb_index = ros.declare_int(
            self, "usb_index", 0, "which Falcon when several are plugged in", low=0, high=15
        )
        self.rate_hz = ros.declare_float(
            self,
            "rate_hz",
            1000.0,
            "host loop rate [Hz] (one packet each way per cycle)",
            low=10.0,
            high=2000.0,
        )
        self.duration = ros.declare_float(
            self,
            "duration",
            0.0,
            "stop after this much wall time [s] (0: never)",
            low=0.0,
            high=1e7,
        )
        phantom_file = ros.declare_str(
            self, "phantom_file", "", "vessel phantom ('' = config/vessel_phantom.yaml)"
        )
        robot_file = ros.declare_str(
            self, "robot_file", "", "robot: radius and force limit ('' = config/robot.yaml)"
        )
        scenario_file = ros.declare_str(
            self,
            "scenario_file",
            "",
            "scenario: start position and gravity ('' = config/scenario_paper.yaml)",
        )
        scale = ros.declare_float(
            self,
            "scale",
            0.0,
            "vessel metres per grip metre (0: fit the Falcon workspace to the phantom)",
            low=0.0,
            high=10.0,
        )
        deadband = ros.declare_float(
            self,
            "deadband",
            0.0,
            "backlash dead-band radius of the grip [m] (0: none)",
            low=0.0,
            high=0.01,
        )
        clutch_button = ros.declare_int(
            self,
            "clutch_button",
            CENTER_BUTTON,
            "bitmask of the grip buttons that hold the clutch (0: no clutch)",
            low=0,
            high=15,
        )
        bandwidth_hz = ros.declare_float(
            self,
            "filter_bandwidth_hz",
            1.5,
            "reference filter triple pole [Hz] (tremor at 8-12 Hz is attenuated 160-520x "
            "at 1.5 Hz)",
            low=0.05,
            high=50.0,
        )
        v_max = ros.declare_float(
            self,
            "v_max",
            0.0,
            "bound on |p_d'| [m/s] (0: from the force limit)",
            low=0.0,
            high=1.0,
        )
        a_max = ros.declare_float(
            self,
            "a_max",
            0.0,
            "bound on |p_d''| [m/s^2] (0: from the force limit)",
            low=0.0,
            high=100.0,
        )
        self.haptics_on = ros.declare_bool(
            self, "haptics", True, "haptic guidance (wall spring, lag cue) on the grip"
        )
        margin = ros.declare_float(
            self,
            "guidance_margin",
            100e-6,
            "robot-to-wall clearance below which the wall spring pushes [m]",
            low=0.0,
            high=0.01,
        )
        stiffness = ros.declare_float(
            self,
            "wall_stiffness",
            1000.0,
            "wall spring [N/m of grip travel]",
            low=0.0,
            high=1e5,
        )
        lag_gain = ros.declare_float(
            self,
            "lag_gain",
            1000.0,
            "tracking-lag cue [N per m of vessel lag]",
            low=0.0,
            high=1e6,
        )
        self.max_force = ros.declare_float(
            self, "max_force", 2.0, "hard bound on the grip force [N]", low=0.0, high=9.0
        )
        self.force_timeout = ros.declare_float(
            self,
            "force_timeout",
            0.05,
            "falcon/force_command older than this [s] is ignored",
            low=1e-3,
            high=10.0,
        )
        self.estimate_timeout = ros.declare_float(
            self,
            "estimate_timeout",
            0.1,
            "state_estimate older than this [s] gives no lag cue",
            low=1e-3,
            high=10.0,
        )
        self.retry_period = ros.declare_float(
            self,
            "retry_period",
            1.0,
            "reconnect to a lost Falcon every [s]",
            low=0.05,
            high=60.0,
        )
        self.engage_button = ros.declare_int(
            self,
            "engage_button",
            0x01,
            "bitmask of the grip button that re-engages the operator after a reconnect (not "
            "the clutch's)",
            low=1,
            high=BUTTON_MASK,
        )
        self.emulated_engage_after = ros.declare_float(
            self,
            "emulated_engage_after",
            0.5,
            "emulated: the scripted operator presses engage_button this long after a "
            "reconnect [s] (0: never)",
            low=0.0,
            high=60.0,
        )
        self.index_on_start = ros.declare_bool(
            self,
            "index_on_start",
            False,
            "re-index at the first homed sample so the grip maps to start_position",
        )
        branch = ros.declare_str(
            self, "operator_branch", "left_up_b", "emulated: the synthetic operator's target"
        )
        operator_seed = ros.declare_int(
            self, "operator_seed", 0, "emulated: seed of the operator's tremor", low=0
        )
        operator_duration = ros.declare_float(
            self,
            "operator_duration",
            60.0,
            "emulated: length of the scripted session [s]",
            low=5.0,
            high=3600.0,
        )
        tremor = ros.declare_float(
            self,
            "tremor_amplitude",
            1e-4,
            "emulated: tremor amplitude at the grip [m]",
            low=0.0,
            high=0.005,
        )
        self.grip_every = ros.declare_int(
            self,
            "grip_publish_every",
            10,
            "publish falcon/pose and falcon/buttons every this many cycles (monitoring; "
            "1 = every cycle)",
            low=1,
            high=1000,
        )
        self.min_subscribers = ros.declare_int(
            self,
            "min_subscribers",
            0,
            "start streaming once reference has this many subscribers",
            low=0,
            high=100,
        )
        self.wait_for_plant = ros.declare_bool(
            self,
            "wait_for_plant",
            False,
            "start streaming once measured_position flows (the plant is stepping)",
        )
        self.unplug_at = ros.declare_float(
            self,
            "emulated_unplug_at",
            0.0,
            "emulated: unplug the device this long after start [s] (0: never; for tests)",
            low=0.0,
            high=1e6,
        )
        self.unplug_for = ros.declare_float(
            self,
            "emulated_unplug_for",
            1.0,
            "emulated: how long it stays unplugged [s]",
            low=0.0,
            high=1e6,
        )
        try:
            self.phantom = load_phantom(phantom_file or config_path("vessel_phantom.yaml"))
            robot = load_robot(robot_file or config_path("robot.yaml"))
            scenario = load_scenario(scenario_file or config_path("scenario_paper.yaml"))
        except MicrorobotError as exc:
            raise ros.NodeConfigError(str(exc)) from None
        if self.device_kind == "falcon" and self.firmware_file:
            if not Path(self.firmware_file).is_file():
                raise ros.NodeConfigError(
                    f"firmware_file: {self.firmware_file}: no such file (supply your own copy "
                    "of the Novint firmware)"
                )
        try:
            if scale > 0.0:
                lower, upper = self.phantom.bounds()
                self.mapping = WorkspaceMapping(
                    scale=scale,
                    vessel_center=(lower + upper) / 2,
                    deadband=deadband,
                    clutch_button=clutch_button,
                )
            else:
                self.mapping = WorkspaceMapping.fit_to_phantom(
                    self.phantom, deadband=deadband, clutch_button=clutch_button
                )
            bandwidth = 2.0 * math.pi * bandwidth_hz
            bounds = bounds_from_force_limit(
                robot,
                gravity=scenario.gravity,
                disturbance=scenario.disturbance_bound,
                bandwidth=bandwidth,
            )
            self.filter = ReferenceFilter(
                dt=1.0 / self.rate_hz,
                bandwidth=bandwidth,
                v_max=v_max or bounds.v_max,
                a_max=a_max or bounds.a_max,
                initial=scenario.position0,
            )
            self.guidance = HapticGuidance(
                self.phantom,
                self.mapping,
                robot.radius,
                HapticSettings(
                    guidance_margin=margin,
                    wall_stiffness=stiffness,
                    lag_gain=lag_gain,
                    max_force=self.max_force,
                    period=1.0 / self.rate_hz,
                ),
            )
            self.operator = (
                SyntheticOperator(
                    self.phantom,
                    self.mapping,
                    branch,
                    duration_s=operator_duration,
                    tremor_amplitude=tremor,
                    seed=operator_seed,
                    robot_radius=robot.radius,
                )
                if self.device_kind == "emulated"
                else None
            )
        except (ValueError, MicrorobotError) as exc:
            raise ros.NodeConfigError(str(exc)) from None
        self.start_position = np.asarray(scenario.position0, dtype=float)
        if self.operator is not None:
            self.hand = self.operator.sampled_hand(rate_hz=1000.0)

        self.ref_pub = self.publisher(
            MultiDOFJointTrajectory, interface.REFERENCE, ros.REFERENCE_QOS
        )
        self.pose_pub = self.publisher(PoseStamped, interface.FALCON_POSE, ros.INPUT_QOS)
        self.buttons_pub = self.publisher(Joy, interface.FALCON_BUTTONS, ros.INPUT_QOS)
        self.diag_pub = self.publisher(DiagnosticArray, interface.DIAGNOSTICS, ros.DIAGNOSTICS_QOS)
        self.subscription(
            WrenchStamped, interface.FALCON_FORCE_COMMAND, self.on_force, ros.LATEST_QOS
        )
        self.subscription(Odometry, interface.STATE_ESTIMATE, self.on_estimate, ros.LATEST_QOS)
        self.plant_seen = False
        if self.wait_for_plant:
            self.plant_sub = self.subscription(
                PointStamped,
                interface.MEASURED_POSITION,
                self.on_measurement,
                ros.LATEST_QOS,
            )
        self.external_force: tuple[float, np.ndarray] | None = None
        self.robot_estimate: tuple[float, np.ndarray] | None = None
        self.device: FalconDevice | None = None
        self.session = OperatorSession(
            engage_button=self.engage_button, retry_period=self.retry_period
        )
        self.started_wall = time.monotonic()
        self.unplugged_until: float | None = None
        self.force = np.zeros(3)
        self.last_grip: np.ndarray | None = None
        self.last_buttons = 0
        self._ref_cdr: CdrTemplate | None = None
        self.state_pub = self.publisher(DiagnosticStatus, interface.FALCON_STATE, ros.LATCHED_QOS)
        self.published_state = ""
        self.count = {
            "cycles": 0,
            "held": 0,
            "overruns": 0,  # cycles that ran after one or more were missed
            "missed_cycles": 0,  # deadlines that passed without a cycle (a longer step)
        }
        self.rate_window = (time.monotonic(), 0)
        self.grid: DeadlineGrid | None = None  # the loop's time base, once streaming
        # The host loop runs in a thread of its own on absolute deadlines, as a USB driver's
        # loop would: an rclpy wall timer at 1 ms reached about 920 Hz here. The executor keeps
        # the subscriptions and the diagnostics timer.
        self.stop_loop = threading.Event()
        # At the end of a session, wait this long for every subscriber to have the reference
        # (ros.run): a recorder niced under load lagged 9 s behind, and the 2 s default
        # lost the last 3 s of a 15 s session.
        self.flush_s = 10.0
        self.loop = threading.Thread(target=self.run_loop, name="falcon_loop", daemon=True)
        self.create_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(
            f"falcon joystick ready: {self.device_kind}, {self.rate_hz:g} Hz, scale "
            f"{self.mapping.scale:.4g}, filter {bandwidth_hz:g} Hz, |v| <= "
            f"{self.filter.v_max * 1e3:.3g} mm/s, |a| <= {self.filter.a_max * 1e3:.3g} mm/s^2"
        )
        self.loop.start()  # last: the loop's first cycles must not wait for the constructor

    # -- the device ------------------------------------------------------------------------------
    def _new_device(self) -> FalconDevice:
        if self.device_kind == "emulated":
            emulator = EmulatedFalcon(
                hand=self.hand,
                buttons=self._emulated_buttons,
                # The operator's script runs on wall time from the start of streaming.
                clock=lambda: time.monotonic() - self.started_wall,
                firmware_loaded=not self.firmware_file,
            )
            return FalconDevice(emulator)
        return FalconDevice.usb(index=self.usb_index)

    def _emulated_buttons(self, t: float) -> int:
        """The scripted operator's buttons, and the engage button pressed
        ``emulated_engage_after`` after a reconnect and held until 0.1 s after the node
        re-engaged (what an operator does: press until the system answers; a fixed 0.1 s press
        was missed when a loaded machine stalled the cycle through it)."""
        buttons = int(self.operator.buttons(t))
        at = self.session.reconnected_at
        if at is not None and self.emulated_engage_after > 0.0:
            now = time.monotonic()
            answered = (
                self.session.re_engaged_at is not None and now - self.session.re_engaged_at >= 0.1
            )
            if now - at >= self.emulated_engage_after and not answered:
                buttons |= self.engage_button
        return buttons

    def connect(self) -> None:
        """Open the device (and load the firmware if needed); on failure, retry later."""
        now = time.monotonic()
        self.session.opening(now)
        if self.unplugged_until is not None and now < self.unplugged_until:
            self.lose("emulated device unplugged")
            return
        device = None
        try:
            device = self._new_device()
            device.open()
            if not device.firmware_running():
                if not self.firmware_file:
                    raise FalconError(
                        "the Falcon's firmware is not running: set firmware_file to your copy "
                        "of the Novint firmware"
                    )
                report = device.load_firmware(self.firmware_file)
                self.get_logger().info(
                    f"firmware loaded: {report.bytes_sent} bytes, {report.attempts} attempt(s)"
                )
        except FalconError as exc:
            if device is not None:
                device.close()
            self.lose(str(exc))
            return
        self.device = device  # first: the diagnostics never see the fault cleared, no device
        if self.session.connected(time.monotonic()):
            self.get_logger().info(
                "Falcon reconnected: paused, the reference held until the operator presses "
                f"the engage button (0x{self.engage_button:x})"
            )
        self.guidance.reset()

    def lose(self, why: str) -> None:
        if self.device is not None:
            self.device.close()
            self.device = None
        if self.session.lost(why):
            self.get_logger().error(f"Falcon lost: {why}; holding the reference, retrying")

    # -- inputs ----------------------------------------------------------------------------------
    def on_force(self, msg: WrenchStamped) -> None:
        f = np.array([msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z])
        if np.all(np.isfinite(f)):
            self.external_force = (time.monotonic(), f)

    def on_measurement(self, msg: PointStamped) -> None:
        self.plant_seen = True

    def on_estimate(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        position = np.array([p.x, p.y, p.z])
        if np.all(np.isfinite(position)):
            self.robot_estimate = (time.monotonic(), position)

    # -- the loop --------------------------------------------------------------------------------
    def run_loop(self) -> None:
        """Cycles on absolute deadlines (:class:`~microrobot_control.live.loop_clock.DeadlineGrid`):
        each sample is stamped with its cycle's deadline and the filter advances by the time
        since the last cycle that ran, so a stall is one longer step, never a burst."""
        while not self.stop_loop.is_set() and not self.done:
            now = time.monotonic()
            try:
                if self.grid is None:
                    self.wait_for_graph(now)
                else:
                    self.tick(self.grid.take(now), now)
            except Exception as exc:  # noqa: BLE001 - the loop must not die silently
                self.get_logger().error(f"falcon loop stopped: {exc}")
                self.exit_status = 1
                self.done = True
                return
            wait = 1.0 / self.rate_hz if self.grid is None else self.grid.wait_s(time.monotonic())
            if wait > 0.0:
                time.sleep(wait)

    def wait_for_graph(self, now: float) -> None:
        """Before streaming: start once the subscribers (and the plant) are there."""
        if self.ref_pub.get_subscription_count() < self.min_subscribers:
            return
        if self.wait_for_plant and not self.plant_seen:
            return
        self.session.start()
        # read again: the thread may have waited for the interpreter since ``now``
        self.started_wall = time.monotonic()
        self.grid = DeadlineGrid(
            1.0 / self.rate_hz,
            origin_s=self.started_wall,
            stamp_origin_ns=self.get_clock().now().nanoseconds,
        )
        self.get_logger().info("streaming")
        self.connect()

    def tick(self, cycle: Cycle, now: float) -> None:
        self.publish_state()
        elapsed = now - self.started_wall
        if self.duration > 0.0 and elapsed >= self.duration:
            self.done = True
            return
        if cycle.missed:
            self.count["overruns"] += 1
            self.count["missed_cycles"] += cycle.missed
        if (
            self.device_kind == "emulated"
            and self.unplug_at > 0.0
            and self.unplugged_until is None
            and elapsed >= self.unplug_at
        ):
            self.unplugged_until = now + self.unplug_for
            self.lose("emulated device unplugged")
        stamp, dt = cycle.stamp_ns, cycle.elapsed_s
        if self.device is None:
            if self.session.retry_due(now):
                self.connect()
            self.hold(stamp, dt)
            return
        try:
            state = self.device.cycle(self.force)
        except FalconError as exc:
            self.lose(str(exc))
            self.hold(stamp, dt)
            return
        self.count["cycles"] += 1
        grip = np.asarray(state.position, dtype=float)
        if self.count["cycles"] % self.grip_every == 0 or state.buttons != self.last_buttons:
            self.publish_grip(stamp, grip, state.buttons)
        self.last_buttons = state.buttons
        if not state.is_homed or not np.all(np.isfinite(grip)):
            self.force = np.zeros(3)
            self.hold(stamp, dt)
            return
        if not self.session.engaged:
            step = self.session.engage(state.buttons, time.monotonic())
            if step is Engagement.HOLD:
                self.force = np.zeros(3)
                self.hold(stamp, dt)
                return
            if step is Engagement.RE_ENGAGED:
                # The grip, wherever the operator holds it now, maps to where the reference
                # came to rest.
                self.mapping.index(grip, self.filter.state[0])
                self.get_logger().info("operator re-engaged")
            elif self.index_on_start:
                self.mapping.index(grip, self.start_position)
            # The filter goes on from its own state (at rest at the start; after a loss,
            # wherever its hold has brought it): no jump in p_d' or p_d'' on re-engaging.
        target = self.mapping.update(grip, state.buttons)
        p, v, a = self.filter.step(target, dt)
        self.publish_reference(stamp, p, v, a)
        self.force = self.grip_force(p, target, grip, now, dt)

    def hold(self, stamp: int, dt: float) -> None:
        """No usable grip: the filter brings the reference to rest where it is heading."""
        p, v, a = self.filter.hold(dt)
        self.count["held"] += 1
        self.last_grip = None
        self.publish_reference(stamp, p, v, a)

    def grip_force(self, p_d, target, grip, now: float, dt: float) -> np.ndarray:
        velocity = None
        if self.last_grip is not None:
            velocity = (grip - self.last_grip) / dt
        self.last_grip = grip
        force = np.zeros(3)
        if self.haptics_on:
            robot = None
            if (
                self.robot_estimate is not None
                and now - self.robot_estimate[0] <= self.estimate_timeout
            ):
                robot = self.robot_estimate[1]
            force = self.guidance.force(p_d, velocity, robot, p_guide=target, dt=dt)
        if self.external_force is not None and now - self.external_force[0] <= self.force_timeout:
            force = force + self.external_force[1]
        norm = float(np.linalg.norm(force))
        if not math.isfinite(norm):
            return np.zeros(3)
        if norm > self.max_force:
            force = force * (self.max_force / norm)
        return force

    # -- outputs ---------------------------------------------------------------------------------
    def publish_reference(self, stamp: int, p, v, a) -> None:
        # A pre-serialised template, filled every cycle: rclpy's publish of the message object
        # cost 87 us of the 1 ms cycle here (profiled, 2026-12-17), the filled bytes about 10.
        if self._ref_cdr is None:
            msg = MultiDOFJointTrajectory()
            msg.header.frame_id = interface.VESSEL_FRAME
            point = MultiDOFJointTrajectoryPoint()
            point.transforms = [Transform()]
            point.transforms[0].rotation.w = 1.0
            point.velocities = [Twist()]
            point.accelerations = [Twist()]
            msg.points = [point]
            self._ref_cdr = CdrTemplate(msg, REFERENCE_FIELDS)
        self.ref_pub.publish(
            self._ref_cdr.fill(
                stamp,
                (
                    float(p[0]),
                    float(p[1]),
                    float(p[2]),
                    float(v[0]),
                    float(v[1]),
                    float(v[2]),
                    float(a[0]),
                    float(a[1]),
                    float(a[2]),
                ),
            )
        )

    def publish_grip(self, stamp: int, grip: np.ndarray, buttons: int) -> None:
        pose = PoseStamped()
        pose.header.stamp = ros.ns_to_stamp(stamp)
        pose.header.frame_id = interface.FALCON_FRAME
        if np.all(np.isfinite(grip)):
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (
                float(x) for x in grip
            )
        pose.pose.orientation.w = 1.0
        self.pose_pub.publish(pose)
        joy = Joy()
        joy.header = pose.header
        joy.buttons = [int(buttons >> i & 1) for i in range(FALCON_BUTTONS)]
        self.buttons_pub.publish(joy)

    def before_exit(self) -> None:
        """Leave the grip free: stop the loop, zero torque, then close the device."""
        self.stop_loop.set()
        if self.loop.is_alive():
            self.loop.join(timeout=1.0)
        if self.device is not None:
            self.device.close()
            self.device = None
        self.get_logger().info("falcon joystick stopped: zero force sent")

    def operating_state(self) -> tuple[str, bool, bool]:
        """CRTK-style: (DISABLED | ENABLED | PAUSED | FAULT, is_homed, is_busy)."""
        device = self.device
        homed = device is not None and device.homing is HomingState.HOMED
        busy = device is not None and not homed
        return self.session.operating_state(), homed, busy

    def publish_state(self, *, force: bool = False) -> None:
        state, homed, busy = self.operating_state()
        key = f"{state}/{homed}/{busy}"
        if key == self.published_state and not force:
            return
        self.published_state = key
        level = {"FAULT": ros.ERROR, "PAUSED": ros.WARN}.get(state, ros.OK)
        self.state_pub.publish(
            DiagnosticStatus(
                level=bytes([level]) if isinstance(level, int) else level,
                name=self.get_fully_qualified_name(),
                message=state,
                hardware_id="novint_falcon",
                values=[
                    KeyValue(key="is_homed", value=str(homed).lower()),
                    KeyValue(key="is_busy", value=str(busy).lower()),
                ],
            )
        )

    def publish_diagnostics(self) -> None:
        self.publish_state()
        t0, k0 = self.rate_window
        now = time.monotonic()
        rate = (self.count["cycles"] - k0) / max(now - t0, 1e-9)
        self.rate_window = (now, self.count["cycles"])
        device = self.device  # once: the loop thread may drop it meanwhile
        homing = device.homing.value if device is not None else "no device"
        values = dict(
            self.count,
            **self.session.count,
            rate_hz=round(rate, 1),
            target_rate_hz=self.rate_hz,
            homing=homing,
            force_N=round(float(np.linalg.norm(self.force)), 4),
            clutched=self.mapping.clutched,
            filter_limited_steps=self.filter.limited_steps,
        )
        if not self.session.ready:
            level, message = ros.OK, "waiting for the graph"
        elif self.session.fault:
            level, message = ros.ERROR, f"device lost: {self.session.fault}"
        elif self.session.paused:
            level, message = ros.WARN, "paused: press the engage button to go on"
        elif device is not None and device.homing is not HomingState.HOMED:
            level, message = ros.WARN, "homing: move the grip through its range"
        elif rate < 0.9 * self.rate_hz:
            level, message = ros.WARN, f"loop at {rate:.0f} Hz of {self.rate_hz:g}"
        else:
            level, message = ros.OK, "streaming"
        self.diag_pub.publish(ros.diagnostics_message(self, level, message, values))


def main(args: list[str] | None = None) -> int:
    return ros.run(FalconJoystick, "falcon_joystick", args)


if __name__ == "__main__":
    sys.exit(main())
