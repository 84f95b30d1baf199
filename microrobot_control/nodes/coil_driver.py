"""Node ``coil_driver``: the electromagnetic actuation stage, from gradient to coil currents.

Subscribes ``gradient_command`` and ``measured_position``; publishes ``applied_gradient`` (what
the coils really produce, stamped like the command), ``coil_currents`` (sensor_msgs/JointState:
one name per coil, effort = current [A]) and ``diagnostics``. The commanded gradient is first
held to the force limit u_max = F_max / (V M), per axis (``clip``, as in the paper) or along its
direction (``scale``). Then, with ``actuation: coils`` (default), the coil model allocates
currents at the robot's measured position (:mod:`microrobot_control.allocation`: the bias field
B0 and the gradient, within each coil's current limit, derated as it heats,
:mod:`microrobot_control.thermal`), with the same policy where the coils cannot reach the
request; the applied gradient is the one those currents produce. ``actuation: gradient`` keeps
the gradient-only stage (the paper's model).

**Lock-step** (``use_sim_time``): every decision is made by stamps. The command of step k is
joined with the measurement stamped k (:class:`~microrobot_control.stamps.StampJoin`), which
says the plant really published that step and, with the coil model, where to allocate; a
command waits for it, whatever order the two arrive in. Each step is worked out once: a step
the plant publishes again is answered with the same gradient and currents, without allocating
or heating the coils again (:class:`~microrobot_control.stamps.StepAnswers`). No decision
here reads the node's clock (only the diagnostics timer runs on it): it comes from a ``/clock``
subscription, which under load lags (the "command from the future" check against it once
zeroed one step's gradient of a loaded run).

**Wall time**: a command that is non-finite, stale or from the future (against the node's
clock) is refused and zero gradient (zero current) is applied; a watchdog applies zero when
commands stop. In both modes a non-finite command is refused, and on shutdown zero is published
before the process exits (in lock-step stamped 1 ns after the last step answered, or 1 ns if
none was, so that it is never taken for a step's answer). Diagnostics warn while a coil
derates and report an error at its maximum temperature.
"""

from __future__ import annotations

import sys

import numpy as np
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from ..config import config_path, load_robot
from ..errors import MicrorobotError
from ..stamps import StampJoin, StepAnswers, StepKind
from ..telemetry import LoopTelemetry
from . import common
from .raw_messages import CdrTemplate


def saturate(u: np.ndarray, u_max: float, policy: str) -> np.ndarray:
    """Limit a gradient [T/m]: per axis (``clip``) or keeping its direction (``scale``)."""
    if policy == "scale":
        peak = float(np.max(np.abs(u)))
        return u * (u_max / peak) if peak > u_max else u.copy()
    return np.clip(u, -u_max, u_max)


class CoilDriver(Node):
    def __init__(self, **kwargs) -> None:
        # kwargs go to rclpy.node.Node (context, parameter_overrides, namespace, ...).
        super().__init__("coil_driver", **kwargs)
        self.exit_status = 0
        robot_file = common.declare_str(
            self,
            "robot_file",
            "",
            "robot YAML whose force limit sets u_max when u_max is 0 "
            "('' = the bundled config/robot.yaml)",
        )
        u_max = common.declare_float(
            self,
            "u_max",
            0.0,
            "gradient limit per axis [T/m]; 0 = F_max / (V M) of robot_file",
            low=0.0,
            high=100.0,
        )
        self.policy = common.declare_str(
            self, "saturation", "clip", "how the limit applies", choices=("clip", "scale")
        )
        self.timeout = common.declare_float(
            self,
            "command_timeout",
            0.02,
            "wall time: a command older than this [s], or none for this long, gives zero "
            "gradient (lock-step decides by stamps)",
            low=1e-4,
            high=10.0,
        )
        self.max_latency = common.declare_float(
            self,
            "max_latency",
            0.0,
            "wall time: refuse a command whose measurement is older than this [s], the delay "
            "the gains are certified for (run_graph sets it from the gains file); 0 = "
            "command_timeout only",
            low=0.0,
            high=10.0,
        )
        self.future_tolerance = common.declare_float(
            self,
            "future_tolerance",
            0.05,
            "wall time: a command stamped further ahead than this [s] of the node's clock is "
            "refused (lock-step: a command waits for the measurement of its step)",
            low=0.0,
            high=10.0,
        )
        self.actuation = common.declare_str(
            self,
            "actuation",
            "coils",
            "coils: allocate coil currents with the coil model; gradient: the gradient-only "
            "stage of the paper",
            choices=("coils", "gradient"),
        )
        coils_file = common.declare_str(
            self, "coils_file", "", "coil set YAML ('' = config/ema_coils.yaml)"
        )
        phantom_file = common.declare_str(
            self,
            "phantom_file",
            "",
            "workspace of the field cache: this phantom's box ('' = config/vessel_phantom.yaml)",
        )
        bias_field = common.declare_float(
            self,
            "bias_field",
            0.015,
            "field B0 that magnetises the robot, along +z [T]",
            low=0.0,
            high=1.0,
        )
        sample_period = common.declare_float(
            self,
            "sample_period",
            0.001,
            "period each command is held for, for the heat [s]",
            low=1e-5,
            high=1.0,
        )
        if u_max == 0.0:
            try:
                u_max = load_robot(robot_file or config_path("robot.yaml")).u_max
            except MicrorobotError as exc:
                raise common.NodeConfigError(str(exc)) from None
        self.u_max = u_max
        self.lockstep = bool(self.get_parameter("use_sim_time").value)
        # (the frame period from the stamps: the coil driver is not told the camera's rate)
        self.telemetry = LoopTelemetry(wall_stamps=not self.lockstep)
        self.allocator = self.thermal = None
        if self.actuation == "coils":
            self._load_coils(coils_file, phantom_file, bias_field, sample_period)
        self.position: np.ndarray | None = None  # wall time: the newest measurement
        self.join = StampJoin(("command", "position"))  # lock-step
        self.answers = StepAnswers()  # lock-step
        self.pub = common.make_publisher(
            self, Vector3Stamped, common.APPLIED_GRADIENT, common.CHAIN_QOS
        )
        self.diag_pub = common.make_publisher(
            self, common.DiagnosticArray, common.DIAGNOSTICS, common.DIAGNOSTICS_QOS
        )
        common.make_subscription(
            self,
            Vector3Stamped,
            common.GRADIENT_COMMAND,
            self.on_command,
            common.CHAIN_QOS if self.lockstep else common.LATEST_QOS,
        )
        if self.allocator is not None:
            self.currents_pub = common.make_publisher(
                self, JointState, common.COIL_CURRENTS, common.CHAIN_QOS
            )
        if self.allocator is not None or self.lockstep:
            # Lock-step needs the measurement of every step, with or without the coil model.
            common.make_subscription(
                self,
                PointStamped,
                common.MEASURED_POSITION,
                self.on_measurement,
                common.CHAIN_QOS if self.lockstep else common.LATEST_QOS,
            )
        self.count = {"applied": 0, "saturated": 0, "refused": 0, "watchdog_zeros": 0}
        if self.lockstep:
            self.count["repeated_steps"] = 0
            self.count["unmatched_inputs"] = 0  # dropped by the join: their partner never came
        if self.allocator is not None:
            self.count["coil_limited"] = 0
        self.fault = ""
        self.fault_log = common.FaultLog(self.get_logger(), prefix="zero gradient: ")
        self.last_stamp: int | None = None
        self.last_command_wall = None
        self.applied_nonzero = False
        self.create_timer(1.0, self.publish_diagnostics)
        if not self.lockstep:
            # Wall time only: on sim time the clock stands still between steps by design.
            self.create_timer(self.timeout / 2.0, self.watchdog)
        what = (
            f"{len(self.coils)} coils of {self.coils.source}, B0 {bias_field * 1e3:g} mT"
            if self.allocator is not None
            else "gradient only"
        )
        self.get_logger().info(
            f"coil driver ready: |u| <= {self.u_max:.5g} T/m ({self.policy}), {what}"
        )

    def _load_coils(self, coils_file, phantom_file, bias_field, sample_period) -> None:
        from ..allocation import Allocator
        from ..coils import FieldCache, load_coils
        from ..thermal import ThermalModel
        from ..vessel import load_phantom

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
            raise common.NodeConfigError(str(exc)) from None
        self.zero_currents = np.zeros(len(self.coils))
        self.currents = self.zero_currents

    def on_command(self, msg: Vector3Stamped) -> None:
        stamp = common.stamp_to_ns(msg.header.stamp)
        u = np.array([msg.vector.x, msg.vector.y, msg.vector.z])
        if self.lockstep:
            self.on_step_input("command", stamp, u)
            return
        now = self.get_clock().now().nanoseconds
        self.last_command_wall = self.get_clock().now()
        fault = detail = ""
        if not np.isfinite(u).all():
            fault = "non-finite gradient command"
        elif stamp - now > self.future_tolerance * 1e9:
            fault, detail = "command from the future", f"{(stamp - now) * 1e-9:.3f} s ahead"
        elif now - stamp > self.timeout * 1e9:
            fault, detail = "stale command", f"{(now - stamp) * 1e-9:.4f} s old"
        elif self.max_latency and now - stamp > self.max_latency * 1e9:
            fault = "latency beyond the certified delay"
            detail = f"{(now - stamp) * 1e-6:.2f} ms > {self.max_latency * 1e3:g} ms"
        if fault:
            self.refuse(stamp, fault, detail)
            return
        if self.allocator is None:
            self.apply(stamp, u, None)
        elif self.position is None:
            self.refuse(stamp, "no measured position to allocate currents at")
        else:
            self.apply(stamp, u, self.position)

    def on_measurement(self, msg: PointStamped) -> None:
        p = np.array([msg.point.x, msg.point.y, msg.point.z])
        if not self.lockstep:
            if np.isfinite(p).all():
                self.position = p
            return
        self.on_step_input("position", common.stamp_to_ns(msg.header.stamp), p)

    # -- lock-step -------------------------------------------------------------------------------
    def on_step_input(self, name: str, stamp: int, value: np.ndarray) -> None:
        """Lock-step: the command or the measurement of step ``stamp``; answer the step once
        both are in, or again if it is the last step answered."""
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
        u, position = joined["command"], joined["position"]
        if not np.isfinite(u).all():
            self.refuse(stamp, "non-finite gradient command")
        elif self.allocator is not None and not np.isfinite(position).all():
            self.refuse(stamp, "non-finite measured position: no currents can be allocated")
        else:
            self.apply(stamp, u, position)
        self.join.forget_through(stamp)

    # -- working out a step ----------------------------------------------------------------------
    def refuse(self, stamp: int, kind: str, detail: str = "") -> None:
        """Zero gradient and zero current for this step, with the fault counted and logged."""
        self.count["refused"] += 1
        self.fail(kind, detail)
        self.publish(stamp, np.zeros(3))

    def apply(self, stamp: int, u: np.ndarray, position: np.ndarray | None) -> None:
        """The force limit, then (with the coil model) the currents at ``position``."""
        applied = saturate(u, self.u_max, self.policy)
        if (applied != u).any():
            self.count["saturated"] += 1
        if self.allocator is not None:
            self.allocate(stamp, position, applied)
            return
        self.fault = ""
        self.publish(stamp, applied)

    def allocate(self, stamp: int, position: np.ndarray, gradient: np.ndarray) -> None:
        """Currents for ``gradient`` at ``position``; publish them and what they produce."""
        try:
            result = self.allocator.allocate(
                position, gradient, limits=self.thermal.current_limits()
            )
        except (ValueError, MicrorobotError) as exc:
            self.refuse(stamp, "allocation failed", str(exc))
            return
        if result.saturated:
            self.count["coil_limited"] += 1
        self.fault = ""
        self.publish(stamp, result.achieved_gradient, result.currents)

    def watchdog(self) -> None:
        if self.last_command_wall is None or not self.applied_nonzero:
            return
        age = (self.get_clock().now() - self.last_command_wall).nanoseconds
        if age > self.timeout * 1e9:
            self.count["watchdog_zeros"] += 1
            self.fail("no gradient command", f"{age * 1e-9:.3f} s")
            self.publish(self.get_clock().now().nanoseconds, np.zeros(3))

    def fail(self, kind: str, detail: str = "") -> None:
        self.fault = self.fault_log(kind, detail)

    def publish(self, stamp: int, u: np.ndarray, currents: np.ndarray | None = None) -> None:
        """Publish the applied gradient (and, with the coil model, the currents behind it:
        zero unless given) and heat the coils for one period with those currents.

        The gradient goes first: the plant waits for it, the currents are a record. In
        lock-step the step's answer is kept, for a repeat of the step."""
        self.pub.publish(common.vector3_stamped(stamp, u))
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
        self.pub.publish(common.vector3_stamped(stamp, u))
        if currents is not None:
            self.currents_pub.publish(self.currents_cdr.fill(stamp, currents.tolist()))

    def on_shutdown(self) -> None:
        """Leave the coils at zero: the last word of the driver is a zero gradient. In
        lock-step it is stamped 1 ns after the last step answered: after everything it
        follows, and never a step's stamp, so never taken for a step's answer."""
        if self.lockstep:
            stamp = self.last_stamp + 1 if self.last_stamp is not None else 1
        else:
            stamp = self.get_clock().now().nanoseconds
        self.publish(stamp, np.zeros(3))
        self.get_logger().info("coil driver stopped: zero gradient published")

    def publish_diagnostics(self) -> None:
        # WARN while saturating (in the last period), ERROR while refusing inputs.
        saturating = self.count["saturated"] > getattr(self, "_saturated_reported", 0)
        self._saturated_reported = self.count["saturated"]
        level = common.ERROR if self.fault else (common.WARN if saturating else common.OK)
        message = self.fault or ("saturating" if saturating else "applying")
        if self.lockstep:
            self.count["unmatched_inputs"] = self.join.dropped
        values = dict(self.count, u_max_Tpm=self.u_max, saturation=self.policy)
        if self.thermal is not None:
            status = self.thermal.status()
            if status != "ok" and not self.fault:
                level = common.ERROR if status == "error" else common.WARN
                message = self.thermal.message()
            values.update(
                actuation=self.actuation,
                max_temperature_C=round(float(np.max(self.thermal.temperatures)), 3),
                energy_J=round(self.thermal.total_energy, 6),
                max_current_A=round(float(np.max(np.abs(self.currents))), 4),
            )
        self.diag_pub.publish(common.diagnostics_message(self, level, message, values))


def main(args: list[str] | None = None) -> int:
    return common.run(CoilDriver, "coil_driver", args)


if __name__ == "__main__":
    sys.exit(main())
