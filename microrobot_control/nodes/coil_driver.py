"""Node ``coil_driver``: the electromagnetic actuation stage, from gradient to coil currents.

Subscribes ``gradient_command`` and ``measured_position``; publishes ``applied_gradient`` (what
the coils really produce, stamped like the command), ``coil_currents`` (sensor_msgs/JointState:
one name per coil, effort = current [A]) and ``diagnostics``. The commanded gradient is first
held to the force limit u_max = F_max / (V M), per axis (``clip``, as in the paper) or along its
direction (``scale``). Then, with ``actuation: coils`` (default), the coil model allocates
currents at the robot's measured position (:mod:`microrobot_control.actuation.allocation`: the bias
field B0 and the gradient, within each coil's current limit, derated as it heats,
:mod:`microrobot_control.actuation.thermal`), with the same policy where the coils cannot reach the
request; the applied gradient is the one those currents produce. ``actuation: gradient`` keeps
the gradient-only stage (the paper's model).

**Lock-step** (``use_sim_time``): every decision is made by stamps. The command of step k is
joined with the measurement stamped k (:class:`~microrobot_control.live.stamps.StampJoin`), which
says the plant really published that step and, with the coil model, where to allocate; a
command waits for it, whatever order the two arrive in. Each step is worked out once: a step
the plant publishes again is answered with the same gradient and currents, without allocating
or heating the coils again (:class:`~microrobot_control.live.stamps.StepAnswers`). No decision
here reads the node's clock (only the diagnostics timer runs on it): it comes from a ``/clock``
subscription, which under load lags (the "command from the future" check against it once
zeroed one step's gradient of a loaded run).

**Wall time**: a command that is non-finite, stale or from the future (against the node's
clock) is refused and zero gradient (zero current) is applied; a watchdog applies zero when
commands stop. In both modes a non-finite command is refused, and on shutdown zero is published
before the process exits (in lock-step stamped 1 ns after the last step answered, or 1 ns if
none was, so that it is never taken for a step's answer). Diagnostics warn while a coil
derates and report an error at its maximum temperature.

**Arming** (a lifecycle node): unconfigured and inactive mean no current (wall time: every
command is answered with zero; lock-step: steps are not answered, so the simulation waits for
arming). Activation arms the driver with the one publisher of ``gradient_command`` there is
then (refused if there are none or several, or if another graph shares the domain: two nodes of
one name) and ramps the level s from 0 to 1 in ``ramp_time``; s scales the bias field and the
gradient limit, so the currents rise from zero. A lock-step session activated before its first
step starts armed (s = 1 at the first step, as the in-process simulation and the paper's
experiments start). Deactivation ramps s down.

**Latched faults** (``diagnostics`` ERROR with the cause; ``~/reset`` (std_srvs/Trigger)
clears one and ramps back up): a non-finite command; another publisher on ``gradient_command``
(checked at every command) or the armed one gone; commands refused in a row for
``refusal_fault_time``; wall time, no command for ``silence_fault_time`` (a dead or hung
controller, or one that latched its own fault and stopped commanding); a coil at its maximum
temperature. A fault ramps s to zero: the gradient limit and the bias go down together, within
the slew limits. A single stale or late command is refused, not latched: zero gradient for that
command, the bias held (no current step on resume). Another publisher on ``applied_gradient`` or
``coil_currents`` is reported as an ERROR (those are outputs: the driver cannot be fooled by
them, the observer can).

**Slew limits**: each coil's current moves at most (V - R |I|) dt / L per interval dt (its
``inductance`` and ``supply_voltage`` in the coil file), and the applied gradient reported is
the one the held-back currents produce; in the gradient-only stage, ``gradient_slew_rate``
bounds the gradient's rate.
"""

from __future__ import annotations

import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.lifecycle import LifecycleNode, State, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from .. import interface, ros
from ..actuation.ramp import ArmingLevel, limit_rate, slew_limit
from ..actuation.saturation import POLICIES, saturate
from ..config import config_path, load_robot
from ..errors import MicrorobotError
from ..live.fault_log import FaultLog
from ..live.stamps import StampJoin, StepAnswers, StepKind
from ..live.supervisor import Fault
from ..live.telemetry import LoopTelemetry
from ..ros.raw_messages import CdrTemplate

#: The slowest camera the loop is designed for (10 frames/s): a command may wait one frame
#: period beyond the certified delay before it is stale, no more.
SLOWEST_FRAME_S = 0.1
#: Nodes of the graph: two of one name in the domain means another graph shares it.
GRAPH_NODES = ("coil_driver", "controller", "observer", "plant_simulator")


#: A command refused because no measured position has arrived to allocate currents at.
NO_POSITION = "no measured position to allocate currents at"


class CoilDriver(ros.GraphNode, LifecycleNode):
    def __init__(self, **kwargs) -> None:
        # kwargs go to rclpy.node.Node (context, parameter_overrides, namespace, ...).
        super().__init__("coil_driver", **kwargs)
        self.exit_status = 0
        robot_file = ros.declare_str(
            self,
            "robot_file",
            "",
            "robot YAML whose force limit sets u_max when u_max is 0 "
            "('' = the bundled config/robot.yaml)",
        )
        u_max = ros.declare_float(
            self,
            "u_max",
            0.0,
            "gradient limit per axis [T/m], at most the robot's F_max / (V M); 0 = that limit",
            low=0.0,
            high=100.0,
        )
        self.policy = ros.declare_str(
            self, "saturation", "clip", "how the limit applies", choices=POLICIES
        )
        self.timeout = ros.declare_float(
            self,
            "command_timeout",
            0.02,
            "wall time: a command older than this [s], or none for this long, gives zero "
            "gradient (lock-step decides by stamps); at most max_latency plus the slowest "
            "frame period supported (0.1 s)",
            low=1e-4,
            high=1.0,
        )
        self.max_latency = ros.declare_float(
            self,
            "max_latency",
            0.0,
            "wall time: refuse a command whose measurement is older than this [s], the delay "
            "the gains are certified for (run_graph sets it from the gains file); 0 = "
            "command_timeout only",
            low=0.0,
            high=10.0,
        )
        # (lock-step: a command waits for the measurement of its step instead)
        self.future_tolerance_ns = ros.declare_future_tolerance(self)
        self.actuation = ros.declare_str(
            self,
            "actuation",
            "coils",
            "coils: allocate coil currents with the coil model; gradient: the gradient-only "
            "stage of the paper",
            choices=("coils", "gradient"),
        )
        coils_file = ros.declare_str(
            self, "coils_file", "", "coil set YAML ('' = config/ema_coils.yaml)"
        )
        phantom_file = ros.declare_str(
            self,
            "phantom_file",
            "",
            "workspace of the field cache: this phantom's box ('' = config/vessel_phantom.yaml)",
        )
        bias_field = ros.declare_float(
            self,
            "bias_field",
            0.015,
            "field B0 that magnetises the robot, along +z [T]",
            low=0.0,
            high=1.0,
        )
        sample_period = ros.declare_float(
            self,
            "sample_period",
            0.001,
            "period each command is held for, for the heat [s]",
            low=1e-5,
            high=1.0,
        )
        ramp_time = ros.declare_float(
            self,
            "ramp_time",
            0.06,
            "soft start and ramp down: seconds for the bias and the gradient limit to go from "
            "zero to full (activation, reset) and back (deactivation, fault); default: five "
            "time constants L/R of the slowest bundled coil (11 ms), the currents' own settling",
            low=0.0,
            high=60.0,
        )
        self.silence_fault_ns = ros.declare_duration_ns(
            self,
            "silence_fault_time",
            0.25,
            "wall time: no gradient command for this long while armed latches a fault [s]",
            low=1e-3,
        )
        self.refusal_fault_ns = ros.declare_duration_ns(
            self,
            "refusal_fault_time",
            0.25,
            "commands refused in a row for this long latch a fault [s]",
            low=1e-3,
        )
        self.gradient_slew_rate = ros.declare_float(
            self,
            "gradient_slew_rate",
            0.0,
            "gradient-only stage: largest rate of the gradient [T/m/s] (0: none; with the coil "
            "model the coils' own slew limit applies)",
            low=0.0,
            high=1e6,
        )
        robot_path = robot_file or config_path("robot.yaml")
        try:
            robot_u_max = load_robot(robot_path).u_max
        except MicrorobotError as exc:
            raise ros.NodeConfigError(str(exc)) from None
        if u_max > robot_u_max * (1.0 + 1e-9):
            raise ros.NodeConfigError(
                f"parameter u_max = {u_max:g} T/m exceeds the robot's force limit "
                f"F_max / (V M) = {robot_u_max:.5g} T/m ({robot_path})"
            )
        if self.max_latency and self.timeout > self.max_latency + SLOWEST_FRAME_S + 1e-12:
            raise ros.NodeConfigError(
                f"parameter command_timeout = {self.timeout:g} s exceeds max_latency "
                f"{self.max_latency:g} s (the certified delay) plus the slowest frame period "
                f"supported, {SLOWEST_FRAME_S:g} s: {self.max_latency + SLOWEST_FRAME_S:g} s"
            )
        self.u_max = u_max or robot_u_max
        self.lockstep = bool(self.get_parameter("use_sim_time").value)
        # (the frame period from the stamps: the coil driver is not told the camera's rate)
        self.telemetry = LoopTelemetry(wall_stamps=not self.lockstep)
        self.allocator = self.thermal = None
        self.sample_period_ns = round(sample_period * 1e9)
        if self.actuation == "coils":
            self._load_coils(coils_file, phantom_file, bias_field, sample_period)
        self.position: np.ndarray | None = None  # wall time: the newest measurement
        self.position_stamp = -(2**62)  # [ns] its stamp
        self.join = StampJoin(("command", "position"))  # lock-step
        self.answers = StepAnswers()  # lock-step
        self.level = ArmingLevel(ramp_time)
        self.ramp_pending = False
        self.stopped = False  # before_exit has zeroed the coils
        self.seen_other_graph = ""
        self.active = False
        self.armed_gid: tuple[int, ...] | None = None
        self.latched: Fault | None = None
        self.refusing_since: int | None = None
        self.last_actuated: int | None = None  # time [ns] of the last actuation (slew limits)
        self.gradient = np.zeros(3)
        self.pub = self.publisher(Vector3Stamped, interface.APPLIED_GRADIENT, ros.CHAIN_QOS)
        self.diag_pub = self.publisher(DiagnosticArray, interface.DIAGNOSTICS, ros.DIAGNOSTICS_QOS)
        self.subscription(
            Vector3Stamped,
            interface.GRADIENT_COMMAND,
            self.on_command,
            ros.CHAIN_QOS if self.lockstep else ros.LATEST_QOS,
        )
        if self.allocator is not None:
            # Volatile: a hardware bridge matched late must not get a second of old
            # setpoints (transient local replayed up to 1000 of them).
            self.currents_pub = self.publisher(
                JointState, interface.COIL_CURRENTS, ros.ACTUATION_QOS
            )
        if self.allocator is not None or self.lockstep:
            # Lock-step needs the measurement of every step, with or without the coil model.
            self.subscription(
                PointStamped,
                interface.MEASURED_POSITION,
                self.on_measurement,
                ros.CHAIN_QOS if self.lockstep else ros.LATEST_QOS,
            )
        self.count = {
            "applied": 0,
            "saturated": 0,
            "refused": 0,
            "watchdog_zeros": 0,
            "inactive_commands": 0,
            "slew_limited": 0,
            "faults": 0,
            "resets": 0,
            "foreign_publishers": 0,
        }
        if self.lockstep:
            self.count["repeated_steps"] = 0
            self.count["unmatched_inputs"] = 0  # dropped by the join: their partner never came
        if self.allocator is not None:
            self.count["coil_limited"] = 0
        self.fault = ""
        self.foreign = ""
        self.fault_log = FaultLog(self.get_logger(), prefix="zero gradient: ")
        self.last_stamp: int | None = None
        self.last_command_wall: int | None = None
        self.silent_since: int | None = None
        self.applied_nonzero = False
        self.create_service(Trigger, "~/reset", self.on_reset)
        self.create_timer(1.0, self.publish_diagnostics)
        self.create_timer(0.05, self.check_graph)
        if not self.lockstep:
            # Wall time only: on sim time the clock stands still between steps by design.
            self.create_timer(self.timeout / 2.0, self.watchdog)
        what = (
            f"{len(self.coils)} coils of {self.coils.source}, B0 {bias_field * 1e3:g} mT"
            if self.allocator is not None
            else "gradient only"
        )
        self.get_logger().info(
            f"coil driver ready, inactive until activated: |u| <= {self.u_max:.5g} T/m "
            f"({self.policy}), {what}, ramp {ramp_time:g} s"
        )

    def _load_coils(self, coils_file, phantom_file, bias_field, sample_period) -> None:
        from ..actuation.allocation import Allocator
        from ..actuation.coils import FieldCache, load_coils
        from ..actuation.thermal import ThermalModel
        from ..world.vessel import load_phantom

        try:
            self.coils = load_coils(coils_file or config_path("ema_coils.yaml"))
            phantom = load_phantom(phantom_file or config_path("vessel_phantom.yaml"))
            cache = FieldCache.for_phantom(self.coils, phantom)
            self.allocator = Allocator(self.coils, cache, bias_field=bias_field, policy=self.policy)
            self.thermal = ThermalModel(self.coils, dt=sample_period)
            # Published as a filled CDR template (no node reads it in the process).
            self.currents_cdr = CdrTemplate(
                JointState(name=list(self.coils.names), effort=[0.0] * len(self.coils)),
                [f"effort[{i}]" for i in range(len(self.coils))],
            )
        except (MicrorobotError, ValueError) as exc:
            raise ros.NodeConfigError(str(exc)) from None
        self.zero_currents = np.zeros(len(self.coils))
        self.currents = self.zero_currents
        self.slew = {
            "inductance": np.nan_to_num(self.coils.inductances, nan=0.0),
            "supply_voltage": np.nan_to_num(self.coils.supply_voltages, nan=0.0),
            "resistance": self.coils.resistances,
        }

    # -- arming (lifecycle) ----------------------------------------------------------------------
    def on_configure(self, state: State) -> TransitionCallbackReturn:
        # Everything was loaded and checked at construction, before anything was published.
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        why = self.arm()
        if why:
            self.get_logger().error(f"cannot arm: {why}")
            return TransitionCallbackReturn.FAILURE
        self.active = True
        self.get_logger().info(f"armed with the controller {self._gid_text(self.armed_gid)}")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        self.active = False
        self.level.aim(0.0, self.ramp_origin())
        self.get_logger().info("deactivated: ramping down")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        # The lifecycle's shutdown transition (from any primary state): the node is finalized
        # and never drives again. Disarmed with the level at zero at once (no bias left to
        # ramp), the coils zeroed as when the process exits, and the process ends.
        self.active = False
        self.ramp_pending = False
        self.level.jump(0.0)
        self.before_exit()
        self.done = True
        return TransitionCallbackReturn.SUCCESS

    def arm(self) -> str:
        """Take the one publisher of ``gradient_command`` as the one to obey; '' when armed,
        else why not."""
        others = self.other_graph()
        if others:
            return others
        infos = self.get_publishers_info_by_topic(self.command_topic())
        if len(infos) != 1:
            names = ", ".join(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos)
            return (
                f"{len(infos)} publishers on {self.command_topic()} ({names or 'none'}); "
                "exactly one controller is obeyed"
            )
        self.armed_gid = tuple(infos[0].endpoint_gid)
        self.latched = None
        self.fault = ""
        self.refusing_since = None
        self.ramp_pending = False
        if self.lockstep and self.last_stamp is None:
            self.level.jump(1.0)  # a lock-step session armed before its first step starts armed
        elif not self.lockstep and self.allocator is not None and self.position is None:
            # No current without a position to allocate it at: the ramp starts at the first
            # command that comes with one (armed before the camera, say).
            self.ramp_pending = True
        else:
            self.level.aim(1.0, self.ramp_origin())
        return ""

    def ramp_origin(self) -> int:
        """When a ramp ordered now starts [ns]: lock-step decides by stamps (the last step
        answered; the node's clock may stand anywhere), wall time by the clock."""
        if self.lockstep:
            return self.last_stamp if self.last_stamp is not None else 0
        return self.now_ns()

    def other_graph(self) -> str:
        """'' unless another graph shares the domain (two nodes of one of our names)."""
        names = [n for n, ns in self.get_node_names_and_namespaces() if ns == self.get_namespace()]
        twice = sorted({n for n in names if n in GRAPH_NODES and names.count(n) > 1})
        if twice:
            return f"another graph in this domain: {len(twice)} node name(s) twice ({twice})"
        return ""

    def command_topic(self) -> str:
        return self.resolve_topic_name(interface.GRADIENT_COMMAND)

    @staticmethod
    def _gid_text(gid) -> str:
        return ".".join(f"{b:02x}" for b in gid[-6:]) if gid else "none"

    def latch(self, cause: str, detail: str, at: int) -> None:
        """Latch a fault: ramp down, ERROR, until ``~/reset``."""
        if self.latched is not None:
            return
        self.latched = Fault(cause, detail, at)
        self.count["faults"] += 1
        self.fault = f"fault latched: {self.latched.message()}"
        self.get_logger().error(f"{self.fault}; ramping down, waiting for a reset")
        self.level.aim(0.0, at)

    def on_reset(self, request, response):
        if not self.active:
            response.success, response.message = False, "not active: activate to arm"
            return response
        cleared = self.latched
        why = self.arm()
        response.success = not why
        if why:
            response.message = f"cannot re-arm: {why}"
        else:
            self.count["resets"] += 1
            what = cleared.message() if cleared else "no fault was latched"
            response.message = f"reset ({what}); ramping up"
            self.get_logger().info(response.message)
        return response

    def check_graph(self) -> None:
        """Exclusive actuation: the armed controller still there, nobody else on our topics,
        no other graph in the domain."""
        if not self.active:
            return
        others = self.other_graph()
        if others and others != self.seen_other_graph:
            self.get_logger().error(others)  # said even when another fault latched first
        self.seen_other_graph = others
        if others:
            self.latch("another graph", others, self.ramp_origin())
        infos = self.get_publishers_info_by_topic(self.command_topic())
        gids = [tuple(i.endpoint_gid) for i in infos]
        if self.armed_gid is not None and self.armed_gid not in gids:
            self.latch(
                "the armed controller is gone",
                f"{len(gids)} other publisher(s) on gradient_command",
                self.ramp_origin(),
            )
        elif len(gids) > 1:
            self.foreign_command(self.ramp_origin())
        foreign = []
        for topic, mine in ((interface.APPLIED_GRADIENT, 1), (interface.COIL_CURRENTS, 1)):
            if topic == interface.COIL_CURRENTS and self.allocator is None:
                continue
            n = self.count_publishers(topic)
            if n > mine:
                foreign.append(f"{n - mine} other publisher(s) on {topic}")
        foreign = "; ".join(foreign)
        if foreign and foreign != self.foreign:
            self.get_logger().error(foreign)  # said once, in the log too
        self.foreign = foreign
        if self.foreign:
            self.count["foreign_publishers"] += 1

    def foreign_command(self, at: int) -> None:
        infos = self.get_publishers_info_by_topic(self.command_topic())
        names = ", ".join(
            f"{i.node_namespace.rstrip('/')}/{i.node_name}"
            for i in infos
            if tuple(i.endpoint_gid) != self.armed_gid
        )
        self.latch("another publisher on gradient_command", names or "unnamed", at)

    def now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    # -- inputs ----------------------------------------------------------------------------------
    def on_command(self, msg: Vector3Stamped) -> None:
        stamp = ros.stamp_to_ns(msg.header.stamp)
        u = np.array([msg.vector.x, msg.vector.y, msg.vector.z])
        # Exclusive actuation: rclpy gives no publisher GID per message, so a second publisher
        # anywhere on the topic is a fault, checked before the command is used.
        if self.active and self.count_publishers(interface.GRADIENT_COMMAND) > 1:
            self.foreign_command(stamp if self.lockstep else self.now_ns())
        if self.lockstep:
            self.on_step_input("command", stamp, u)
            return
        now = self.now_ns()
        self.last_command_wall = now
        self.silent_since = None
        if not self.active:
            self.count["inactive_commands"] += 1
            self.actuate(stamp, now, np.zeros(3), self.position)
            return
        fault = detail = ""
        if not np.isfinite(u).all():
            self.latch("non-finite gradient command", str(u.tolist()), now)
        elif stamp - now > self.future_tolerance_ns:
            fault, detail = "command from the future", f"{(stamp - now) * 1e-9:.3f} s ahead"
        elif now - stamp > self.timeout * 1e9:
            fault, detail = "stale command", f"{(now - stamp) * 1e-9:.4f} s old"
        elif self.max_latency and now - stamp > self.max_latency * 1e9:
            fault = "latency beyond the certified delay"
            detail = f"{(now - stamp) * 1e-6:.2f} ms > {self.max_latency * 1e3:g} ms"
        elif self.allocator is not None and self.position is None:
            fault = NO_POSITION
        elif self.allocator is not None and stamp - self.position_stamp > self.timeout * 1e9:
            # Currents are allocated where the robot is: a position older than its command by
            # more than the timeout is no longer that (vision lost, the command forged).
            fault = "measured position stale"
            detail = f"{(stamp - self.position_stamp) * 1e-9:.3f} s older than the command"
        if fault:
            self.refuse(stamp, now, fault, detail)
            return
        self.refusing_since = None
        self.actuate(stamp, now, u, self.position)

    def on_measurement(self, msg: PointStamped) -> None:
        p = np.array([msg.point.x, msg.point.y, msg.point.z])
        if not self.lockstep:
            stamp = ros.stamp_to_ns(msg.header.stamp)
            ahead = stamp - self.now_ns() > self.future_tolerance_ns
            if np.isfinite(p).all() and not ahead and stamp >= self.position_stamp:
                self.position, self.position_stamp = p, stamp
            return
        self.on_step_input("position", ros.stamp_to_ns(msg.header.stamp), p)

    # -- lock-step -------------------------------------------------------------------------------
    def on_step_input(self, name: str, stamp: int, value: np.ndarray) -> None:
        """Lock-step: the command or the measurement of step ``stamp``; answer the step once
        both are in, or again if it is the last step answered. Not armed: no answer (the
        simulation waits)."""
        kind = self.answers.kind(stamp)
        if kind is StepKind.OLD:
            return  # the plant has taken that step's answer and moved on
        if kind is StepKind.REPEAT:
            if name == "command":  # one answer per repeated command, not per input
                self.count["repeated_steps"] += 1
                self.publish_answer(stamp, *self.answers.answer)
            return
        joined = self.join.add(name, stamp, value)
        if joined is None:
            return
        if not self.active and self.latched is None and self.level.level == 0.0:
            self.count["inactive_commands"] += 1
            return  # kept by the join: answered once armed, when the plant sends it again
        u, position = joined["command"], joined["position"]
        if not np.isfinite(u).all():
            self.latch("non-finite gradient command", str(u.tolist()), stamp)
        if self.allocator is not None and not np.isfinite(position).all():
            self.refuse(stamp, stamp, "non-finite measured position: no currents allocated")
        else:
            self.actuate(stamp, stamp, u, position)
        self.join.forget_through(stamp)

    # -- working out a command -------------------------------------------------------------------
    def refuse(self, stamp: int, at: int, kind: str, detail: str = "") -> None:
        """Zero gradient for this command, the bias held; refused in a row for too long is a
        fault. Before the first measured position ever arrived, refusing for the want of one
        is the loop's start, not a fault: across hosts the coil driver's subscription matched
        the camera 0.26 s after the controller's commands began, and latched on it."""
        self.count["refused"] += 1
        self.fault = self.fault_log(kind, detail) if self.latched is None else self.fault
        if self.position is None and kind == NO_POSITION:
            self.actuate(stamp, at, np.zeros(3), None)
            return
        if self.refusing_since is None:
            self.refusing_since = at
        elif at - self.refusing_since >= self.refusal_fault_ns:
            self.latch(
                "commands refused",
                f"{kind} for {(at - self.refusing_since) * 1e-9:.3f} s",
                at,
            )
        self.actuate(stamp, at, np.zeros(3), self.position if not self.lockstep else None)

    def actuate(self, stamp: int, at: int, u: np.ndarray, position: np.ndarray | None) -> None:
        """Apply ``u`` [T/m] at time ``at`` [ns] within the level's limit, the coils' slew and
        current limits; publish it stamped ``stamp``. Latched, deactivated or without a
        position: zero gradient (and the bias as the level allows)."""
        if self.ramp_pending and position is not None and self.latched is None and self.active:
            self.ramp_pending = False
            self.level.aim(1.0, at)
        level = self.level.advance(at)
        if self.latched is not None or not self.active or not np.isfinite(u).all():
            u = np.zeros(3)
        limit = self.u_max * level
        applied = saturate(u, limit, self.policy)
        if (applied != u).any() and level == 1.0:
            self.count["saturated"] += 1
        dt = (at - self.last_actuated) * 1e-9 if self.last_actuated is not None else None
        self.last_actuated = at
        if self.allocator is None:
            if dt is not None:
                applied, held = limit_rate(self.gradient, applied, dt, self.gradient_slew_rate)
                self.count["slew_limited"] += held
            if level == 1.0 and self.latched is None:
                self.fault = "" if self.refusing_since is None else self.fault
            self.publish(stamp, applied)
            return
        currents = self.zero_currents
        gradient = np.zeros(3)
        if level > 0.0 and position is not None and np.isfinite(position).all():
            try:
                # Linear in the currents: the level scales bias and gradient alike.
                result = self.allocator.allocate(
                    position, applied / level, limits=self.thermal.current_limits()
                )
            except (ValueError, MicrorobotError) as exc:
                self.count["refused"] += 1
                self.fault = self.fault_log("allocation failed", str(exc))
                result = None
            if result is not None:
                if result.saturated:
                    self.count["coil_limited"] += 1
                currents = result.currents * level
                gradient = result.achieved_gradient * level
        if dt is not None:
            limited, held = slew_limit(self.currents, currents, dt, **self.slew)
            if held:
                self.count["slew_limited"] += 1
                currents = limited
                gradient = self._gradient_of(currents, position)
        if self.thermal.status() == "error":
            self.latch("coil at its maximum temperature", self.thermal.message(), at)
        if level == 1.0 and self.latched is None and self.refusing_since is None:
            self.fault = ""
        self.publish(stamp, gradient, currents)

    def _gradient_of(self, currents: np.ndarray, position: np.ndarray | None) -> np.ndarray:
        """The gradient [T/m] ``currents`` make at ``position``; zero where the field model has
        no value (no position, or one outside the field cache: a robot that ran off). Zeroing
        must not fail there: across hosts a watchdog zero of a runaway robot raised here and
        killed the driver with currents still on."""
        if position is None or not np.isfinite(position).all():
            return np.zeros(3)
        assert self.allocator is not None
        try:
            return self.allocator.matrix(position)[3:] @ currents
        except (ValueError, MicrorobotError) as exc:
            self.count["refused"] += 1
            self.fault = self.fault_log("allocation failed", str(exc))
            return np.zeros(3)

    def watchdog(self) -> None:
        """Wall time: zero when commands stop (the bias held), a fault when they stay away;
        and the ramp down of a fault or a deactivation, command or not."""
        now = self.now_ns()
        silent = (
            self.last_command_wall is not None and now - self.last_command_wall > self.timeout * 1e9
        )
        if silent and self.active and self.latched is None:
            if self.silent_since is None:
                self.silent_since = self.last_command_wall
                self.count["watchdog_zeros"] += 1
                self.fail("no gradient command", f"{(now - self.last_command_wall) * 1e-9:.3f} s")
            elif now - self.silent_since >= self.silence_fault_ns:
                self.latch(
                    "no gradient command",
                    f"for {(now - self.silent_since) * 1e-9:.3f} s (controller dead, hung or "
                    "faulted)",
                    now,
                )
        energised = self.level.level > 0.0 or not self.level.settled or self.applied_nonzero
        if self.allocator is not None:
            energised = energised or bool((self.currents != 0.0).any())
        if (silent or self.latched is not None or not self.active) and energised:
            self.actuate(now, now, np.zeros(3), self.position)

    def fail(self, kind: str, detail: str = "") -> None:
        if self.latched is None:
            self.fault = self.fault_log(kind, detail)

    def publish(self, stamp: int, u: np.ndarray, currents: np.ndarray | None = None) -> None:
        """Publish the applied gradient (and, with the coil model, the currents behind it:
        zero unless given) and heat the coils for one period with those currents.

        The gradient goes first: the plant waits for it, the currents are a record. In
        lock-step the step's answer is kept, for a repeat of the step."""
        self.pub.publish(ros.vector3_stamped(stamp, u))
        self.gradient = np.asarray(u, dtype=float)
        if self.allocator is not None:
            self.currents = self.zero_currents if currents is None else currents
            self.thermal.step(self.currents)
            self.currents_pub.publish(self.currents_cdr.fill(stamp, self.currents.tolist()))
        self.last_stamp = stamp
        self.applied_nonzero = bool((u != 0.0).any())
        self.count["applied"] += 1
        if self.lockstep:
            self.answers.record(stamp, (u, self.currents if self.allocator is not None else None))

    def publish_answer(self, stamp: int, u: np.ndarray, currents: np.ndarray | None) -> None:
        """Lock-step: a repeated step's answer, sent again as it was."""
        self.pub.publish(ros.vector3_stamped(stamp, u))
        if currents is not None:
            self.currents_pub.publish(self.currents_cdr.fill(stamp, currents.tolist()))

    def before_exit(self) -> None:
        """Leave the coils at zero: the last word of the driver is a zero gradient. In
        lock-step it is stamped 1 ns after the last step answered: after everything it
        follows, and never a step's stamp, so never taken for a step's answer. Once: a
        shutdown transition says it, and the process's exit does not say it again."""
        if self.stopped:
            return
        self.stopped = True
        if self.lockstep:
            stamp = self.last_stamp + 1 if self.last_stamp is not None else 1
        else:
            stamp = self.now_ns()
        self.publish(stamp, np.zeros(3))
        self.get_logger().info("coil driver stopped: zero gradient published")

    def publish_diagnostics(self) -> None:
        # ERROR latched or refusing; WARN saturating (in the last period), inactive or ramping.
        saturating = self.count["saturated"] > getattr(self, "_saturated_reported", 0)
        self._saturated_reported = self.count["saturated"]
        level = ros.ERROR if self.fault or self.foreign else ros.OK
        message = "; ".join(m for m in (self.fault, self.foreign) if m)
        if not message:
            if not self.active:
                level, message = ros.WARN, "inactive: not armed, no current"
            elif not self.level.settled:
                level, message = ros.WARN, f"ramping up ({self.level.level:.2f})"
            elif saturating:
                level, message = ros.WARN, "saturating"
            else:
                message = "applying"
        if self.lockstep:
            self.count["unmatched_inputs"] = self.join.dropped
        values = dict(
            self.count,
            u_max_Tpm=self.u_max,
            saturation=self.policy,
            active=self.active,
            level=round(self.level.level, 4),
            armed_publisher=self._gid_text(self.armed_gid),
            fault=self.latched.message() if self.latched else "",
        )
        if self.thermal is not None:
            status = self.thermal.status()
            if status != "ok" and not self.fault:
                level = ros.ERROR if status == "error" else ros.WARN
                message = self.thermal.message()
            values.update(
                actuation=self.actuation,
                max_temperature_C=round(float(np.max(self.thermal.temperatures)), 3),
                energy_J=round(self.thermal.total_energy, 6),
                max_current_A=round(float(np.max(np.abs(self.currents))), 4),
            )
        self.diag_pub.publish(ros.diagnostics_message(self, level, message, values))


def main(args: list[str] | None = None) -> int:
    return ros.run(CoilDriver, "coil_driver", args)


if __name__ == "__main__":
    sys.exit(main())
