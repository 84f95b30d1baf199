"""Node ``controller``: state feedback with integral action and feed-forward (Eq. 33, 55-57).

Subscribes ``state_estimate``, ``measured_position`` (the integral is of the measured error) and
``reference``; publishes ``gradient_command`` stamped with the measurement it answers, and
``diagnostics``. Gains come from the ``controller`` section of a gains file and must pass the
numpy verifier (Theorem 2, LMIs 51-52) before anything is published.

The reference at a measurement's stamp is interpolated linearly between the two samples around
it. On sim time (lock-step) the controller waits until it has the estimate, the measurement and
a reference sample at or after the stamp, and subscribes to ``reference`` transient local, so
that samples published before it matched the source still arrive (a volatile subscription
matched late lost them, and the held reference then depended on discovery timing). A step
before the reference's first sample holds that sample's position at rest, said in the log and
counted in diagnostics (``held_before_reference``). On wall time it uses the latest of each,
and commands zero gradient (with a diagnostics error) when an input is stale or non-finite,
or when the estimate's latency (from its measurement's stamp to the instant the command acts:
now plus ``actuation_latency``) exceeds the delay the gains
are certified for (``certified_delay`` of the gains file, which ``microrobot verify`` checks
against the sampled loop's delay margin; ``max_latency`` may only lower it). Otherwise the
estimate is predicted from its stamp to the instant the command acts (now plus
``actuation_latency``) through the commands this node sent, and the reference is taken there:
the latency measured on the stamps is compensated.

**Supervision** (:class:`~microrobot_control.live.supervisor.Supervisor`, in both modes, by the
stamps): every measurement passes the plausibility gate, the frozen-camera check and, with
``phantom_file``, the lumen check; a frame stamped in the future is dropped (wall time). Every
command is preceded by the estimate bound, the runaway check and (wall time) the latency check.
A fault latches: diagnostics ERROR with its cause; on wall time the controller sends one zero
and then no command at all, so that the coil driver's watchdog zeroes the gradient at once and
latches its own fault, ramping the coils down (lock-step answers every step with zero, the
simulation must go on). ``~/reset`` (std_srvs/Trigger) clears the fault and restarts the
integral. Wall time also watches the coil driver: a command left without its
``applied_gradient`` for ``coil_driver_timeout`` (100 ms), at two checks 10 ms apart (a driver
dead or hung: kill -9, SIGSTOP), is a fault, reported (the coils are then
beyond software's reach: the amplifiers need a watchdog of their own). The watch starts at the
driver's first answer (a driver answers every command, zero while inactive or latched): before
it, none of this controller's commands has been applied, and diagnostics WARN that it waits. A
reset keeps the watch on.
"""

from __future__ import annotations

import struct
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory

from .. import interface, ros
from ..bags import parse_reference
from ..config import AXES
from ..control.certificates import controller_checks
from ..control.controller import TrackingController
from ..control.gains import controller_section, section_keys
from ..control.observer import InputTimeline
from ..errors import MicrorobotError
from ..live.fault_log import FaultLog
from ..live.reference_buffer import ReferenceBuffer
from ..live.supervisor import Supervisor, SupervisorError, SupervisorLimits
from ..live.telemetry import LoopTelemetry


class ControllerNode(ros.GraphNode, Node):
    def __init__(self, **kwargs) -> None:
        # kwargs go to rclpy.node.Node (context, parameter_overrides, namespace, ...).
        super().__init__("controller", **kwargs)
        self.exit_status = 0
        scenario_file = ros.declare_str(
            self,
            "scenario_file",
            "",
            "scenario YAML for the known gravity ('' = the bundled config/scenario_paper.yaml)",
        )
        integrate_measurement = ros.declare_bool(
            self,
            "integrate_measurement",
            True,
            "integrate the measured error y - p_d (true) or the estimated one (false)",
        )
        self.input_timeout = ros.declare_float(
            self,
            "input_timeout",
            0.02,
            "wall-time mode: estimate or measurement older than this [s] is stale",
            low=1e-4,
            high=10.0,
        )
        self.reference_timeout = ros.declare_float(
            self,
            "reference_timeout",
            0.1,
            "wall-time mode: newest reference older than this [s] is stale",
            low=1e-3,
            high=60.0,
        )
        max_latency = ros.declare_float(
            self,
            "max_latency",
            0.0,
            "wall-time mode: refuse (zero gradient) an estimate whose measurement is older than "
            "this [s]; 0 = the delay margin the gains are certified for, larger is refused",
            low=0.0,
            high=1.0,
        )
        self.actuation_latency, coast_time, camera_rate = ros.declare_frame_timing(
            self,
            "from the estimate to the coils acting [s], to which the estimate is predicted: "
            "lock-step, from the measurement's stamp (the plant's timing model latency); wall "
            "time, from publishing the command",
        )
        supervision = {
            name: ros.declare_float(self, name, default, text, low=0.0, high=high)
            for name, default, text, high in (
                ("runaway_error", 5e-3, "supervisor: tracking error bound [m]", 1.0),
                ("runaway_time", 0.2, "supervisor: beyond runaway_error this long: fault [s]", 60),
                ("gate_time", 0.03, "supervisor: implausible frames this long: fault [s]", 10.0),
                ("n_sigma", 8.0, "supervisor: noise allowance of the gate [std devs]", 100.0),
                ("estimate_bound", 1e-3, "supervisor: estimate to measurement bound [m]", 1.0),
                ("max_flow_speed", 0.0, "supervisor: fastest flow expected [m/s]", 10.0),
                ("late_time", 0.1, "supervisor: late in every frame this long: fault [s]", 60),
                ("coil_driver_timeout", 0.1, "wall time: unanswered command: fault [s]", 10.0),
            )
        }
        supervision["future_tolerance_ns"] = ros.declare_future_tolerance(self)
        frozen_frames = ros.declare_int(
            self,
            "frozen_frames",
            5,
            "supervisor: this many identical positions in a row are a frozen camera (0: off)",
            low=0,
            high=1000,
        )
        phantom_file = ros.declare_str(
            self,
            "phantom_file",
            "",
            "supervisor: vessel phantom whose lumen the robot must stay in ('' = no lumen check)",
        )
        gains, scenario = ros.verified_gains(
            self,
            "controller",
            section_keys("controller"),
            controller_section,
            lambda gains: (
                c
                for name, ax in zip(AXES, gains.axes, strict=True)
                for c in controller_checks(name, ax, gains.a)
            ),
            scenario_file,
        )
        ros.refuse_other_period(gains.sample_period, camera_rate or scenario.sample_rate)
        self.dt = gains.sample_period
        self.latency_ns = round(self.actuation_latency * 1e9)
        self.coast_ns = round(coast_time * 1e9)
        self.certified_delay = gains.certified_delay
        if max_latency > self.certified_delay + 1e-12:
            raise ros.NodeConfigError(
                f"parameter max_latency = {max_latency:g} s exceeds the delay the gains are "
                f"certified for, {self.certified_delay:g} s"
            )
        self.max_latency_ns = round((max_latency or self.certified_delay) * 1e9)
        self.model = (gains.a, gains.b, np.asarray(scenario.gravity, dtype=float))
        self.sent = InputTimeline()
        self.controller = TrackingController(
            gains.a,
            gains.b,
            gains.K,
            gains.u_max,
            scenario.dt,
            gravity=scenario.gravity,
            feed_gravity=gains.feed_gravity,
            integrate_measurement=integrate_measurement,
        )
        self.lockstep = bool(self.get_parameter("use_sim_time").value)
        self.telemetry = LoopTelemetry(frame_period_s=self.dt, wall_stamps=not self.lockstep)
        self.supervisor = self._supervisor(
            gains, scenario, supervision, frozen_frames, phantom_file
        )
        self.coil_driver_timeout_ns = round(supervision["coil_driver_timeout"] * 1e9)

        self.pub = self.publisher(Vector3Stamped, interface.GRADIENT_COMMAND, ros.CHAIN_QOS)
        self.diag_pub = self.publisher(DiagnosticArray, interface.DIAGNOSTICS, ros.DIAGNOSTICS_QOS)
        self.subscription(
            Odometry,
            interface.STATE_ESTIMATE,
            self.on_estimate,
            ros.CHAIN_QOS if self.lockstep else ros.LATEST_QOS,
        )
        self.subscription(
            PointStamped,
            interface.MEASURED_POSITION,
            self.on_measurement,
            ros.INPUT_QOS if self.lockstep else ros.LATEST_QOS,
        )
        # Raw bytes, parsed for the three vectors used: the reference comes at 1 kHz from the
        # Falcon, and rclpy's deserialisation of a MultiDOFJointTrajectory cost 80 us here
        # against 7.6 us for the parse (microbenchmark, 2026-12-17).
        self.subscription(
            MultiDOFJointTrajectory,
            interface.REFERENCE,
            self.on_reference,
            ros.REFERENCE_QOS if self.lockstep else ros.REFERENCE_INPUT_QOS,
            raw=True,
        )
        self.reference = ReferenceBuffer(keep_ns=int(1e9))
        self.estimates: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.dropped: set[int] = set()  # wall time: stamps of frames the supervisor dropped
        self.waiting: tuple[int, tuple[np.ndarray, np.ndarray]] | None = None  # wall time
        self.measurements: dict[int, np.ndarray] = {}
        self.last_stamp: int | None = None
        self.last_msg: Vector3Stamped | None = None
        self.count = {
            "commands": 0,
            "saturated": 0,
            "zero_commands": 0,
            "refused_inputs": 0,
            "duplicates": 0,
            "reference_out_of_order": 0,
            "held_before_reference": 0,
            "late_estimates": 0,
            "latency_p_max_ms": 0.0,
        }
        self.fault = ""
        self.fault_log = FaultLog(self.get_logger(), prefix="zero gradient: ")
        self.input_log = FaultLog(self.get_logger())
        self.hold: np.ndarray | None = None
        self.count.update(supervisor_dropped=0, faults=0, resets=0)
        # monotonic [ns]: the oldest command sent since the coil driver last answered
        self.unanswered_since: int | None = None
        self.overdue = False
        # Whether the coil driver has ever answered: the watch starts there (at start, a command
        # sent before the driver's endpoints matched once latched "silent" while the driver was
        # still arming, and the chain sat latched until a reset). Kept across a reset: a driver
        # that hangs while this controller is latched must still be found after the reset.
        self.driver_answered = False
        self.create_service(Trigger, "~/reset", self.on_reset)
        if not self.lockstep:
            self.subscription(
                Vector3Stamped, interface.APPLIED_GRADIENT, self.on_applied, ros.LATEST_QOS
            )
            self.create_timer(0.01, self.watch_coil_driver)
        self.create_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(
            f"controller ready ({'lock-step, sim time' if self.lockstep else 'wall time'}), "
            f"u_max = {gains.u_max:.5g} T/m, certified delay {self.certified_delay * 1e3:g} ms"
        )

    def _supervisor(self, gains, scenario, opts, frozen_frames, phantom_file) -> Supervisor:
        """The gates, from the physics: the noise of the scenario; the fastest the robot can
        move, its terminal speed a v = b u_max + |g| under the largest force and gravity (plus
        the flow the lab expects); the certified delay."""
        gravity = float(np.max(np.abs(scenario.gravity)))
        lumen = workspace = None
        if phantom_file:
            from ..world.vessel import load_phantom

            try:
                phantom = load_phantom(phantom_file)
            except MicrorobotError as exc:
                raise ros.NodeConfigError(str(exc)) from None
            lumen = phantom.signed_distance
            low, high = phantom.bounds()
            margin = opts["runaway_error"]
            workspace = (np.asarray(low) - margin, np.asarray(high) + margin)
        try:
            return Supervisor(
                SupervisorLimits(
                    noise_std=scenario.noise_std,
                    max_speed=(gains.b * gains.u_max + gravity) / gains.a + opts["max_flow_speed"],
                    n_sigma=opts["n_sigma"],
                    gate_time=opts["gate_time"],
                    frozen_frames=frozen_frames,
                    estimate_bound=opts["estimate_bound"],
                    workspace=workspace,
                    lumen=lumen,
                    lumen_tolerance=opts["n_sigma"] * scenario.noise_std,
                    runaway_error=opts["runaway_error"],
                    runaway_time=opts["runaway_time"],
                    latency_limit=self.max_latency_ns * 1e-9,
                    late_time=opts["late_time"],
                    future_tolerance=opts["future_tolerance_ns"] * 1e-9,
                )
            )
        except SupervisorError as exc:
            raise ros.NodeConfigError(str(exc)) from None

    def on_reset(self, request, response):
        cleared = self.supervisor.reset()
        self.controller.reset()
        self.estimates.clear()
        self.measurements.clear()
        self.unanswered_since = None
        self.fault = ""
        self.count["resets"] += 1
        what = cleared.message() if cleared else "no fault was latched"
        response.success, response.message = True, f"reset ({what}); integral restarted"
        self.get_logger().info(response.message)
        return response

    def on_applied(self, msg: Vector3Stamped) -> None:
        self.unanswered_since = None  # the driver is alive and answering
        self.driver_answered = True

    def watch_coil_driver(self) -> None:
        """Wall time: a command unanswered for ``coil_driver_timeout`` is a fault."""
        since = self.unanswered_since
        if since is None or not self.supervisor.ok:
            self.overdue = False
            return
        if time.monotonic_ns() - since <= self.coil_driver_timeout_ns:
            self.overdue = False
            return
        # Overdue at two checks in a row: this timer can run before an answer already waiting
        # in the subscription's queue (timers are served first), which once raised a false
        # "silent" 42 ms after a command on a quiet machine.
        if not self.overdue:
            self.overdue = True
            return
        waited = (time.monotonic_ns() - since) * 1e-6
        self.latched("coil driver silent", f"no applied_gradient {waited:.0f} ms after a command")

    def latched(self, cause: str, detail: str) -> None:
        self.supervisor.latch(cause, detail, self.get_clock().now().nanoseconds)
        self.report_fault()

    def report_fault(self) -> None:
        message = f"fault latched: {self.supervisor.latched.message()}"
        if message != self.fault:
            self.get_logger().error(f"{message}; commanding zero, waiting for a reset")
            self.fault = message

    # -- inputs ------------------------------------------------------------------------------
    def on_reference(self, data: bytes) -> None:
        try:
            stamp, values = parse_reference(data)
        except (ValueError, struct.error):  # no point, no transform, or truncated
            self.count["refused_inputs"] += 1
            return
        value = np.array(values).reshape(3, 3)
        if not np.isfinite(value).all():
            self.count["refused_inputs"] += 1
            return
        if not self.reference.add(stamp, value):
            self.count["reference_out_of_order"] += 1
            self.input_log("reference sample older than the newest one, ignored", f"{stamp} ns")
            return
        if self.lockstep:
            self.process()

    def on_measurement(self, msg: PointStamped) -> None:
        stamp = ros.stamp_to_ns(msg.header.stamp)
        if self.lockstep and self.last_stamp is not None and stamp <= self.last_stamp:
            return
        # Wall time: kept even when its estimate came first and was answered. Measurement and
        # estimate come from two publishers, in no fixed order; dropping a measurement that
        # came second left the controller with older and older ones until it zeroed the coils
        # for "no fresh measurement" (47 times in 15 s of a loaded 100 Hz run).
        y = np.array([msg.point.x, msg.point.y, msg.point.z])
        if not self.lockstep:
            if not self.supervisor.admit(stamp, y, now=self.get_clock().now().nanoseconds):
                if not self.supervisor.ok:
                    self.report_fault()
                    return
                self.count["supervisor_dropped"] += 1
                self.dropped.add(stamp)
                if len(self.dropped) > 64:
                    self.dropped.discard(min(self.dropped))
                if self.waiting is not None and self.waiting[0] == stamp:
                    self.estimates[stamp] = self.waiting[1]
                    self.waiting = None
                    self.command_latest(stamp)  # zero: its frame was dropped
                return
        self.measurements[stamp] = y
        if self.lockstep:
            self.process()
        elif self.waiting is not None and self.waiting[0] == stamp:
            self.estimates[stamp] = self.waiting[1]
            self.waiting = None
            self.command_latest(stamp)

    def on_estimate(self, msg: Odometry) -> None:
        stamp = ros.stamp_to_ns(msg.header.stamp)
        if self.last_stamp is not None and stamp <= self.last_stamp:
            if stamp == self.last_stamp and self.last_msg is not None:
                self.count["duplicates"] += 1
                self.pub.publish(self.last_msg)  # a retried step: answer it again
            return
        pos = msg.pose.pose.position
        vel = msg.twist.twist.linear
        estimate = (np.array([pos.x, pos.y, pos.z]), np.array([vel.x, vel.y, vel.z]))
        if self.lockstep:
            self.estimates[stamp] = estimate
            self.process()
        elif stamp in self.measurements or stamp in self.dropped:
            self.estimates[stamp] = estimate
            self.command_latest(stamp)
        else:
            # Its measurement is not here yet (two publishers, no fixed order): the estimate is
            # used once the supervisor has seen that measurement, never before (an implausible
            # frame's estimate once went out at full force ahead of its frame's refusal).
            self.waiting = (stamp, estimate)

    # -- computing ---------------------------------------------------------------------------
    def process(self) -> None:
        """Lock-step: answer every estimate whose measurement and reference are both known."""
        while self.estimates:
            stamp = min(self.estimates)
            y = self.measurements.get(stamp)
            newest = self.reference.newest()
            act = stamp + self.latency_ns
            if y is None or newest is None or newest < act:
                return
            p_hat, v_hat = self.estimates.pop(stamp)
            self.measurements.pop(stamp)
            if not self.supervisor.admit(stamp, y):
                self.count["supervisor_dropped"] += self.supervisor.ok
                self.zero(stamp, "measurement dropped by the supervisor")
                continue
            if not self.supervisor.check(stamp, y, p_hat, self.reference.at(stamp)[0]):
                self.zero(stamp, "fault latched")
                continue
            # The estimate at the instant the command acts, through the commands on their way;
            # the integral over the time since the last frame, at most a period (a frame that
            # never came adds nothing).
            state = np.column_stack([p_hat, v_hat])
            if np.isfinite(state).all():
                self.sent.forget_before(stamp)
                a, b, gravity = self.model
                self.sent.propagate(state, stamp, act, a, b, gravity)
            frame_ns = round(self.dt * 1e9)
            gap = frame_ns if self.last_stamp is None else stamp - self.last_stamp
            self.command(
                stamp,
                state[:, 0],
                state[:, 1],
                y,
                self.reference.at(act),
                dt=min(gap, frame_ns) * 1e-9,
                p_d_measured=self.reference.at(stamp)[0],
                act=act,
            )
        for old in [
            s for s in self.measurements if self.last_stamp is not None and s <= self.last_stamp
        ]:
            del self.measurements[old]

    def command_latest(self, stamp: int) -> None:
        """Wall time: the newest estimate with the newest measurement and reference."""
        p_hat, v_hat = self.estimates.pop(stamp)
        self.estimates.clear()
        if not self.supervisor.ok:
            return  # latched: silent, so that the coil driver ramps the coils down
        if stamp in self.dropped:
            self.zero(stamp, "measurement dropped by the supervisor")
            return
        fault = ""
        y = None
        if self.measurements:
            # the estimate's own frame if it is here, else the newest before it
            before = [m for m in self.measurements if m <= stamp]
            m_stamp = stamp if stamp in self.measurements else max(before or self.measurements)
            if abs(stamp - m_stamp) <= self.input_timeout * 1e9:
                y = self.measurements[m_stamp]
            # keep the newest one and any not yet answered
            newest_m = max(self.measurements)
            self.measurements = {
                m: v for m, v in self.measurements.items() if m > stamp or m == newest_m
            }
        newest = self.reference.newest()
        if y is not None and newest is None:
            # Engaged before the reference source: hold the robot where it was first seen
            # (at rest) rather than let it fall; a stream that stops is another matter (below).
            if self.hold is None:
                self.hold = np.zeros((3, 3))
                self.hold[0] = y
                self.get_logger().warning("no reference yet: holding the first measured position")
        detail = ""
        if y is None:
            fault = "no fresh measurement"
        elif newest is None:
            pass
        elif stamp - newest > self.reference_timeout * 1e9:
            fault, detail = "reference stale", f"{(stamp - newest) * 1e-9:.3f} s"
        now = self.get_clock().now().nanoseconds
        latency = now - stamp
        self.count["latency_p_max_ms"] = max(self.count["latency_p_max_ms"], latency * 1e-6)
        if not fault and latency > self.input_timeout * 1e9:
            fault, detail = "estimate stale", f"{latency * 1e-9:.4f} s"
        # The certificate covers the delay from the measurement to the coils acting.
        to_act = latency + self.latency_ns
        if not fault and not self.supervisor.timely(stamp, to_act * 1e-9):
            self.count["late_estimates"] += 1
            fault = "latency beyond the certified delay"
            detail = f"{to_act * 1e-6:.2f} ms > {self.max_latency_ns * 1e-6:g} ms"
        if fault:
            self.zero(stamp, fault, detail)
            return
        ref_measured = self.hold if newest is None else self.reference.at(stamp)
        if not self.supervisor.check(stamp, y, p_hat, ref_measured[0]):
            self.zero(stamp, "fault latched")
            return
        # The integral advances by one period per command whatever the time since the last one
        # (frames skipped or lost add nothing: no windup from inputs that never came).
        dt = self.dt
        act = now + round(self.actuation_latency * 1e9)
        state = np.column_stack([p_hat, v_hat])
        if np.isfinite(state).all():
            a, b, gravity = self.model
            self.sent.propagate(state, stamp, act, a, b, gravity)
        ref = self.hold if newest is None else self.reference.at(act)
        self.command(
            stamp, state[:, 0], state[:, 1], y, ref, dt=dt, p_d_measured=ref_measured[0], act=act
        )

    def command(self, stamp, p_hat, v_hat, y, ref, *, dt=None, p_d_measured=None, act=None) -> None:
        if not (np.isfinite(p_hat).all() and np.isfinite(v_hat).all() and np.isfinite(y).all()):
            self.count["refused_inputs"] += 1
            self.zero(stamp, "non-finite estimate or measurement")
            return
        if self.reference.begins_after(stamp):
            if not self.count["held_before_reference"]:
                self.get_logger().warning(
                    f"the reference begins at {self.reference.first * 1e-9:.6f} s, after this "
                    f"step ({stamp * 1e-9:.6f} s): holding its first position until then"
                )
            self.count["held_before_reference"] += 1
        u = self.controller.update(
            p_hat, v_hat, y, ref[0], ref[1], ref[2], dt=dt, p_d_measured=p_d_measured
        )
        if self.controller.saturated.any():
            self.count["saturated"] += 1
        self.fault = ""
        self.publish(stamp, u)
        if act is not None:
            self.sent.record(act, u, until=stamp + self.coast_ns if self.lockstep else None)
            if not self.lockstep:
                self.sent.forget_before(stamp)
        self.reference.forget_before(stamp)

    def zero(self, stamp: int, kind: str, detail: str = "") -> None:
        if self.supervisor.ok:
            self.fault = self.fault_log(kind, detail)
        else:
            self.report_fault()
        self.count["zero_commands"] += 1
        self.publish(stamp, np.zeros(3))
        if not self.lockstep:
            now = self.get_clock().now().nanoseconds
            self.sent.record(now + round(self.actuation_latency * 1e9), np.zeros(3))

    def publish(self, stamp: int, u: np.ndarray) -> None:
        msg = ros.vector3_stamped(stamp, u)
        self.pub.publish(msg)
        self.last_stamp = stamp
        self.last_msg = msg
        self.count["commands"] += 1
        if not self.lockstep and self.driver_answered and self.unanswered_since is None:
            self.unanswered_since = time.monotonic_ns()

    def publish_diagnostics(self) -> None:
        # WARN while saturating (in the last period), ERROR while refusing inputs.
        saturating = self.count["saturated"] > getattr(self, "_saturated_reported", 0)
        self._saturated_reported = self.count["saturated"]
        level = ros.ERROR if self.fault else (ros.WARN if saturating else ros.OK)
        message = self.fault or ("saturating" if saturating else "tracking")
        if not self.fault and not self.lockstep and not self.driver_answered:
            level, message = ros.WARN, "waiting for the coil driver's first answer"
        latched = self.supervisor.latched
        if latched is not None:
            level, message = ros.ERROR, f"fault latched: {latched.message()}"
        values = dict(
            self.count, **self.supervisor.counts, fault=latched.message() if latched else ""
        )
        self.diag_pub.publish(ros.diagnostics_message(self, level, message, values))


def main(args: list[str] | None = None) -> int:
    return ros.run(ControllerNode, "controller", args)


if __name__ == "__main__":
    sys.exit(main())
