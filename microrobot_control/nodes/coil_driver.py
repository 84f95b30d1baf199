"""Node ``coil_driver``: the electromagnetic actuation stage (gradient saturation for now).

Subscribes ``gradient_command``; publishes ``applied_gradient`` (what the coils really produce,
stamped like the command) and ``diagnostics``. The gradient is limited per axis (``clip``, as in
the paper) or along its direction (``scale``). A command that is non-finite, stale, or from the
future is refused and zero gradient is applied; on wall time a watchdog applies zero when
commands stop; on shutdown zero is published before the process exits.
"""

from __future__ import annotations

import sys

import numpy as np
from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node

from ..config import config_path, load_robot
from ..errors import MicrorobotError
from . import common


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
            "a command older than this [s], or none for this long on wall time, gives zero "
            "gradient",
            low=1e-4,
            high=10.0,
        )
        self.future_tolerance = common.declare_float(
            self,
            "future_tolerance",
            0.05,
            "a command stamped further ahead than this [s] of the node's clock is refused",
            low=0.0,
            high=10.0,
        )
        if u_max == 0.0:
            try:
                u_max = load_robot(robot_file or config_path("robot.yaml")).u_max
            except MicrorobotError as exc:
                raise common.NodeConfigError(str(exc)) from None
        self.u_max = u_max
        self.lockstep = bool(self.get_parameter("use_sim_time").value)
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
        self.count = {"applied": 0, "saturated": 0, "refused": 0, "watchdog_zeros": 0}
        self.fault = ""
        self.last_stamp: int | None = None
        self.last_command_wall = None
        self.applied_nonzero = False
        self.create_timer(1.0, self.publish_diagnostics)
        if not self.lockstep:
            # Wall time only: on sim time the clock stands still between steps by design.
            self.create_timer(self.timeout / 2.0, self.watchdog)
        self.get_logger().info(f"coil driver ready: |u| <= {self.u_max:.5g} T/m ({self.policy})")

    def on_command(self, msg: Vector3Stamped) -> None:
        stamp = common.stamp_to_ns(msg.header.stamp)
        u = np.array([msg.vector.x, msg.vector.y, msg.vector.z])
        now = self.get_clock().now().nanoseconds
        self.last_command_wall = self.get_clock().now()
        fault = ""
        if not np.all(np.isfinite(u)):
            fault = "non-finite gradient command"
        elif stamp - now > self.future_tolerance * 1e9:
            fault = f"command from the future ({(stamp - now) * 1e-9:.3f} s ahead)"
        elif not self.lockstep and now - stamp > self.timeout * 1e9:
            fault = f"stale command ({(now - stamp) * 1e-9:.4f} s old)"
        if fault:
            self.count["refused"] += 1
            self.fail(fault)
            self.publish(stamp, np.zeros(3))
            return
        applied = saturate(u, self.u_max, self.policy)
        if np.any(applied != u):
            self.count["saturated"] += 1
        self.fault = ""
        self.publish(stamp, applied)

    def watchdog(self) -> None:
        if self.last_command_wall is None or not self.applied_nonzero:
            return
        age = (self.get_clock().now() - self.last_command_wall).nanoseconds
        if age > self.timeout * 1e9:
            self.count["watchdog_zeros"] += 1
            self.fail(f"no gradient command for {age * 1e-9:.3f} s")
            self.publish(self.get_clock().now().nanoseconds, np.zeros(3))

    def fail(self, fault: str) -> None:
        if fault != self.fault:
            self.get_logger().error(f"zero gradient: {fault}")
        self.fault = fault

    def publish(self, stamp: int, u: np.ndarray) -> None:
        msg = common.vector3_stamped(stamp, u)
        self.pub.publish(msg)
        self.last_stamp = stamp
        self.applied_nonzero = bool(np.any(u != 0.0))
        self.count["applied"] += 1

    def on_shutdown(self) -> None:
        """Leave the coils at zero: the last word of the driver is a zero gradient."""
        stamp = self.last_stamp if self.last_stamp is not None else 0
        self.publish(stamp, np.zeros(3))
        self.get_logger().info("coil driver stopped: zero gradient published")

    def publish_diagnostics(self) -> None:
        # WARN while saturating (in the last period), ERROR while refusing inputs.
        saturating = self.count["saturated"] > getattr(self, "_saturated_reported", 0)
        self._saturated_reported = self.count["saturated"]
        level = common.ERROR if self.fault else (common.WARN if saturating else common.OK)
        message = self.fault or ("saturating" if saturating else "applying")
        values = dict(self.count, u_max_Tpm=self.u_max, saturation=self.policy)
        self.diag_pub.publish(common.diagnostics_message(self, level, message, values))


def main(args: list[str] | None = None) -> int:
    return common.run(CoilDriver, "coil_driver", args)


if __name__ == "__main__":
    sys.exit(main())
