"""Node ``observer``: the Luenberger observer of the three axes.

Subscribes ``measured_position`` and ``applied_gradient`` (what really acted); publishes
``state_estimate`` (nav_msgs/Odometry, stamped with the measurement it comes from) and
``diagnostics``. Gains come from the ``observer`` section of a gains file (``--params-file``)
and must pass the numpy verifier (Theorem 1) before anything is published.

The estimate is computed on the measurement's stamp for whatever interval passed since the
last one (:class:`~microrobot_control.control.observer.TimedObserver`): exact prediction through the
gradients as they acted, then the correction gain of that interval, stable for any gap; after
more than ``max_gap`` without a measurement the position restarts at the measurement. On sim
time (lock-step) the estimate for a measurement is computed once the applied gradient of the
previous one is known (it acts from that stamp plus ``actuation_latency`` until the next or
``coast_time`` after its stamp, as the lock-step plant applies it), whatever order the two
arrive in, so a run is reproducible bit for bit. The gains must pass Theorem 1 and the
certificate of every gap up to ``max_gap``. On wall time each applied gradient acts from the
instant it is received (on this node's clock, the stamps' clock on one host) until the next,
and counts as zero once it is older than ``applied_gradient_timeout`` (the coil driver's own
deadline); a measurement stamped more than ``future_tolerance`` ahead of this node's clock is
dropped, so that one bad stamp cannot make every real frame "older than the last".
"""

from __future__ import annotations

import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.node import Node

from .. import interface, ros
from ..config import AXES
from ..control.certificates import gap_check, observer_checks
from ..control.gains import observer_section, section_keys
from ..control.observer import TimedObserver
from ..live.telemetry import LoopTelemetry
from ..world.timing import DEFAULT_MAX_GAP


class ObserverNode(ros.GraphNode, Node):
    def __init__(self, **kwargs) -> None:
        # kwargs go to rclpy.node.Node (context, parameter_overrides, namespace, ...).
        super().__init__("observer", **kwargs)
        self.exit_status = 0
        scenario_file = ros.declare_str(
            self,
            "scenario_file",
            "",
            "scenario YAML for gravity and the initial estimate "
            "('' = the bundled config/scenario_paper.yaml)",
        )
        self.from_first = ros.declare_bool(
            self,
            "initialize_from_measurement",
            False,
            "start the estimate at the first measurement (zero velocity) instead of the "
            "scenario's observer initial state",
        )
        self.timeout = ros.declare_float(
            self,
            "applied_gradient_timeout",
            0.02,
            "wall-time mode: an applied gradient older than this [s] counts as zero",
            low=1e-4,
            high=10.0,
        )
        self.future_tolerance_ns = ros.declare_future_tolerance(self)
        max_gap = ros.declare_float(
            self,
            "max_gap",
            DEFAULT_MAX_GAP,
            "longest interval without a measurement [s] after which the estimate is still "
            "corrected; beyond it the position restarts at the measurement",
            low=1e-4,
            high=1.0,
        )
        latency, coast_time, camera_rate = ros.declare_frame_timing(
            self,
            "lock-step: an applied gradient acts from its measurement's stamp plus this [s] "
            "(the plant's timing model latency)",
        )
        gains, scenario = ros.verified_gains(
            self,
            "observer",
            section_keys("observer"),
            observer_section,
            lambda gains: (
                c
                for name, ax in zip(AXES, gains.axes, strict=True)
                for c in [
                    *observer_checks(name, ax, gains.a, gains.sample_period),
                    # stable for every gap up to this node's max_gap, and the restart beyond
                    gap_check(
                        name, ax, gains.a, gains.sample_period, max(max_gap, gains.sample_period)
                    ),
                ]
            ),
            scenario_file,
        )
        self.dt_ns = round(gains.sample_period * 1e9)
        ros.refuse_other_period(gains.sample_period, camera_rate or scenario.sample_rate)
        self.latency_ns = round(latency * 1e9)
        self.coast_ns = round(coast_time * 1e9)
        if max_gap < gains.sample_period:
            raise ros.NodeConfigError(
                f"parameter max_gap = {max_gap:g} s is shorter than the gains' sample period "
                f"{gains.sample_period:g} s"
            )
        self.observer = TimedObserver(
            gains.a,
            gains.b,
            gains.L,
            gains.sample_period,
            max_gap=max_gap,
            gravity=scenario.gravity,
            position0=scenario.observer_position0,
            velocity0=scenario.observer_velocity0,
        )
        self.lockstep = bool(self.get_parameter("use_sim_time").value)
        self.telemetry = LoopTelemetry(
            frame_period_s=gains.sample_period, wall_stamps=not self.lockstep
        )

        self.pub = self.publisher(Odometry, interface.STATE_ESTIMATE, ros.CHAIN_QOS)
        self.diag_pub = self.publisher(DiagnosticArray, interface.DIAGNOSTICS, ros.DIAGNOSTICS_QOS)
        self.subscription(
            PointStamped,
            interface.MEASURED_POSITION,
            self.on_measurement,
            ros.INPUT_QOS if self.lockstep else ros.LATEST_QOS,
        )
        self.subscription(
            Vector3Stamped,
            interface.APPLIED_GRADIENT,
            self.on_applied,
            ros.CHAIN_QOS if self.lockstep else ros.LATEST_QOS,
        )
        self.pending: dict[int, np.ndarray] = {}
        self.applied: dict[int, np.ndarray] = {}
        self.last_stamp: int | None = None
        self.last_msg: Odometry | None = None
        self.latest_applied: tuple[int, np.ndarray] | None = None
        self.untrusted = False  # another publisher on applied_gradient
        self.count = {
            "estimates": 0,
            "refused_measurements": 0,
            "refused_gradients": 0,
            "future_measurements": 0,
            "foreign_applied": 0,
            "duplicates": 0,
            "skipped_measurements": 0,
            "restarts": 0,
            "longest_gap_ms": 0.0,
        }
        self.create_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(
            f"observer ready ({'lock-step, sim time' if self.lockstep else 'wall time'}), "
            f"dt = {gains.sample_period:g} s"
        )

    # -- inputs ------------------------------------------------------------------------------
    def on_measurement(self, msg: PointStamped) -> None:
        y = np.array([msg.point.x, msg.point.y, msg.point.z])
        stamp = ros.stamp_to_ns(msg.header.stamp)
        if not np.isfinite(y).all():
            self.count["refused_measurements"] += 1
            return
        if self.untrusted:
            return
        if not self.lockstep and stamp - self.get_clock().now().nanoseconds > (
            self.future_tolerance_ns
        ):
            self.count["future_measurements"] += 1
            return
        if self.last_stamp is not None and stamp <= self.last_stamp:
            if stamp == self.last_stamp and self.last_msg is not None:
                self.count["duplicates"] += 1
                self.pub.publish(self.last_msg)  # a retried step: answer it again
            return
        if not self.lockstep:
            if self.latest_applied is not None:
                since, _ = self.latest_applied
                deadline = since + round(self.timeout * 1e9)
                if stamp > deadline:
                    self.observer.apply(deadline, np.zeros(3))
                    self.latest_applied = None
            self.estimate(stamp, y)
            return
        self.pending[stamp] = y
        self.process()

    def on_applied(self, msg: Vector3Stamped) -> None:
        # rclpy gives no publisher per message: with a second publisher on the topic no
        # applied gradient can be trusted, and no estimate is published while it lasts (the
        # controller then has none and stops commanding; the coil driver ramps down).
        if self.count_publishers(interface.APPLIED_GRADIENT) > 1:
            self.count["foreign_applied"] += 1
            self.untrusted = True
            return
        self.untrusted = False
        u = np.array([msg.vector.x, msg.vector.y, msg.vector.z])
        stamp = ros.stamp_to_ns(msg.header.stamp)
        if not np.isfinite(u).all():
            self.count["refused_gradients"] += 1
            u = np.zeros(3)  # the coil driver never applies a non-finite gradient
        if not self.lockstep:
            # It acts from about now (it was just applied): never before the stamp it answers.
            at = max(stamp, self.get_clock().now().nanoseconds)
            self.latest_applied = (at, u)
            self.observer.apply(at, u)
            return
        if self.last_stamp is not None and stamp < self.last_stamp:
            return
        # The first answer of a step is the one the plant advanced with (a step published
        # again is answered again, with the same gradient).
        self.applied.setdefault(stamp, u)
        self.process()

    # -- lock-step ordering -----------------------------------------------------------------
    def process(self) -> None:
        while self.pending:
            stamp = min(self.pending)
            if self.last_stamp is not None:
                u = self.applied.pop(self.last_stamp, None)
                if u is None:
                    return  # the gradient that acted over the last period is not known yet
                self.observer.apply(
                    self.last_stamp + self.latency_ns, u, until=self.last_stamp + self.coast_ns
                )
            elif self.from_first:
                self.observer.reset(self.pending[stamp])
            self.estimate(stamp, self.pending.pop(stamp))
        for old in [s for s in self.applied if self.last_stamp is not None and s < self.last_stamp]:
            del self.applied[old]

    def estimate(self, stamp: int, y: np.ndarray) -> None:
        if self.last_stamp is None and self.from_first and not self.lockstep:
            self.observer.reset(y)
        gap = self.observer.update(stamp, y)
        if self.last_stamp is not None:
            # Measurements that never came (skipped to the newest, or lost) took time.
            self.count["skipped_measurements"] += max(round(gap * 1e9 / self.dt_ns) - 1, 0)
            self.count["longest_gap_ms"] = max(self.count["longest_gap_ms"], gap * 1e3)
        self.count["restarts"] = self.observer.restarts
        p, v = self.observer.position, self.observer.velocity
        msg = Odometry()
        msg.header.stamp = ros.ns_to_stamp(stamp)
        msg.header.frame_id = interface.VESSEL_FRAME
        msg.child_frame_id = "microrobot"
        msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = map(float, p)
        msg.pose.pose.orientation.w = 1.0
        msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.linear.z = map(float, v)
        self.pub.publish(msg)
        self.last_stamp = stamp
        self.last_msg = msg
        self.count["estimates"] += 1

    def publish_diagnostics(self) -> None:
        refused = (
            self.count["refused_measurements"]
            + self.count["refused_gradients"]
            + self.count["future_measurements"]
        )
        level = ros.WARN if refused else ros.OK
        message = (
            f"{refused} inputs refused (non-finite or from the future)" if refused else "estimating"
        )
        if self.untrusted:
            level = ros.ERROR
            message = "another publisher on applied_gradient: no estimate while it lasts"
        self.diag_pub.publish(ros.diagnostics_message(self, level, message, self.count))


def main(args: list[str] | None = None) -> int:
    return ros.run(ObserverNode, "observer", args)


if __name__ == "__main__":
    sys.exit(main())
