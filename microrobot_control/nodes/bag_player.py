"""Node ``bag_player``: replays a reference bag into the graph, re-stamped.

Replays ``reference`` (required) and, when the bag has them, ``falcon/pose`` and
``falcon/buttons``. Every header stamp is shifted by one offset so that the bag's first sample
lands on ``start_time``; the other fields go out as recorded (each message is deserialised,
its stamp changed, and published).

* ``mode: sim`` (default, lock-step): the player follows ``/clock`` (its own subscription,
  reliable, :data:`ros.CLOCK_QOS`; it does not use its node clock) and publishes every
  sample whose re-stamped time is at most the latest clock + ``lookahead``, and on through the
  first reference sample beyond that, so the controller always has a sample at or after the
  step it is computing, however far apart the recorded samples are. ``lookahead`` must exceed
  the interval at which the plant publishes ``/clock`` (its ``clock_period``).
* ``mode: wall``: sample k goes out ``lookahead`` before ``(t_k - t_0) / rate`` seconds
  (steady clock) after the start, stamped with the node's clock at the start plus that
  offset: the instant it stands for (``use_sim_time`` as the node is given).
  The start (in both modes) is immediate, or once ``reference`` has ``min_subscribers``
  subscribers: a volatile subscription matched late would miss the first samples.

When the last sample is out (and, in sim mode, ``/clock`` has reached its stamp) the player
waits ``linger`` seconds of wall time and exits with status 0. Diagnostics at 1 Hz: samples
sent, total, done. A missing bag, no ``reference`` topic, a topic of the wrong type or a bad
parameter: one line on stderr, exit status 2, nothing published.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Joy
from trajectory_msgs.msg import MultiDOFJointTrajectory

from .. import bags, interface, ros
from ..world.reference import DerivativeConsistency

#: Replayed topics (reference required, the others when the bag has them): contract name ->
#: (message class, publisher QoS).
REPLAYED: dict[str, tuple[Any, Any]] = {
    interface.REFERENCE: (MultiDOFJointTrajectory, ros.REFERENCE_QOS),
    interface.FALCON_POSE: (PoseStamped, ros.CHAIN_QOS),
    interface.FALCON_BUTTONS: (Joy, ros.CHAIN_QOS),
}


@dataclass(frozen=True)
class _Sample:
    t_ns: int  # re-stamped time
    topic: str  # contract name
    data: bytes


def load_samples(
    path: str, start_time_ns: int
) -> tuple[list[_Sample], dict[str, int], DerivativeConsistency | None]:
    """Read and check the bag; return the re-stamped samples in time order, the count per
    topic and how well the reference's derivatives agree with its stamps. Raises
    :class:`~microrobot_control.bags.BagError` (naming the bag) on bad input."""
    track = bags.read_reference(path)  # checks: present, type, finite, stamps increasing
    raw: dict[str, bags.RawTopic] = {}
    for name in REPLAYED:
        msgtype = interface.TOPIC_TYPES[name]
        topic = bags.read_raw(path, name, msgtype)
        if topic is not None and len(topic):
            raw[name] = topic
    offset = start_time_ns - min(int(r.stamp_ns.min()) for r in raw.values())
    samples = [
        _Sample(int(stamp) + offset, name, data)
        for name, topic in raw.items()
        for stamp, data in zip(topic.stamp_ns, topic.data, strict=True)
    ]
    for sample in samples:
        if sample.t_ns < 0:
            raise bags.BagError(f"{path}: {sample.topic}: a sample falls before time zero")
    order = {name: i for i, name in enumerate(REPLAYED)}
    samples.sort(key=lambda s: (s.t_ns, order[s.topic]))
    return samples, {name: len(topic) for name, topic in raw.items()}, track.consistency()


#: Relative RMS disagreement between a bag's p_d' and the derivative of its p_d over the stamps
#: beyond which the player warns: a consistent reference shows only the quadrature rule's error
#: (1e-4 or less), one whose values advanced on another time base than its stamps order 1.
CONSISTENCY_WARNING = 0.01


class BagPlayer(ros.GraphNode, Node):
    """See the module docstring. ``kwargs`` go to :class:`rclpy.node.Node` (``context``,
    ``parameter_overrides``, ...)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("bag_player", **kwargs)
        self.done = False
        self.exit_status = 0
        bag = ros.declare_str(self, "bag", "", "rosbag2 directory to replay")
        self.mode = ros.declare_str(self, "mode", "sim", "time base", choices=("sim", "wall"))
        lookahead = ros.declare_float(
            self,
            "lookahead",
            0.05,
            "sim mode: publish samples up to the latest /clock + this [s]",
            low=0.0,
            high=3600.0,
        )
        self.rate = ros.declare_float(
            self,
            "rate",
            1.0,
            "wall mode: speed factor",
            low=1e-6,
            high=1e6,
        )
        start_time = ros.declare_float(
            self,
            "start_time",
            0.0,
            "the first sample is re-stamped to this time [s]",
            low=0.0,
            high=1e9,
        )
        self.linger = ros.declare_float(
            self,
            "linger",
            0.5,
            "wall time to stay up after the last sample [s]",
            low=0.0,
            high=3600.0,
        )
        self.min_subscribers = ros.declare_int(
            self,
            "min_subscribers",
            0,
            "wall mode: start once reference has this many subscribers",
            low=0,
            high=1000,
        )
        self.wait_for_plant = ros.declare_bool(
            self,
            "wait_for_plant",
            False,
            "wall mode: start only once measured_position flows (the plant is stepping), so the "
            "session is not half over before the robot exists",
        )
        self.plant_seen = False
        if not bag:
            raise ros.NodeConfigError("parameter bag is required (-p bag:=DIRECTORY)")
        self.lookahead_ns = round(lookahead * 1e9)
        try:
            self.samples, self.counts, consistency = load_samples(bag, round(start_time * 1e9))
        except bags.BagError as exc:
            raise ros.NodeConfigError(str(exc)) from None
        self.bag = bag
        if consistency is not None and consistency.position > CONSISTENCY_WARNING:
            by = (
                f"by {consistency.position:.0%} (RMS)"
                if math.isfinite(consistency.position)
                else "(it is zero while the position moves)"
            )
            self.get_logger().warning(
                f"{bag}: the reference velocity disagrees with the derivative of its position "
                f"over the stamps {by}: the replayed p_d and its feed-forward p_d', p_d'' do not "
                "describe the same motion"
            )

        self.pubs = {
            name: self.publisher(REPLAYED[name][0], name, REPLAYED[name][1]) for name in self.counts
        }
        self.diag_pub = self.publisher(DiagnosticArray, interface.DIAGNOSTICS, ros.DIAGNOSTICS_QOS)
        self.next = 0  # index of the next sample to publish
        self.reference_ns = -(2**63)  # re-stamped time of the last reference sample published
        self.sent = dict.fromkeys(self.counts, 0)
        self.clock_ns: int | None = None
        self.finished_at: float | None = None  # time.monotonic() when the replay ended
        self.flush_s = 10.0  # as the Falcon node: a recorder niced under load lags seconds
        self.wall_start_ns: int | None = None
        self.wall_clock0_ns = 0  # the node clock at the wall-mode start [ns]
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.mode == "sim":
            self.subscription(ClockMsg, interface.CLOCK, self.on_clock, ros.CLOCK_QOS)
        else:
            self.create_timer(0.001, self.wall_tick, clock=steady)
            if self.wait_for_plant:
                from geometry_msgs.msg import PointStamped

                self.subscription(
                    PointStamped, interface.MEASURED_POSITION, self.on_plant, ros.LATEST_QOS
                )
        self.create_timer(0.02, self.check_done, clock=steady)
        self.create_timer(1.0, self.publish_diagnostics, clock=steady)
        span = (self.samples[-1].t_ns - self.samples[0].t_ns) * 1e-9
        burst = sum(1 for x in self.samples if x.t_ns <= self.samples[0].t_ns + self.lookahead_ns)
        if self.mode == "sim" and burst > ros.REFERENCE_QOS.depth:
            self.get_logger().warning(
                f"lookahead {lookahead:g} s covers {burst} samples, more than the reference "
                f"QoS depth {ros.REFERENCE_QOS.depth}: a slow subscriber may miss some"
            )
        topics = ", ".join(f"{name} ({n})" for name, n in self.counts.items())
        self.get_logger().info(f"replaying {bag}: {topics}, {span:.3f} s, {self.mode} mode")

    # -- publishing --------------------------------------------------------------------------
    def _publish(self, sample: _Sample, *, stamp: int | None = None) -> None:
        """Publish one sample, stamped with its re-stamped time or ``stamp`` [ns]: the recorded
        bytes with a new stamp, never deserialised (a tenth of the cost per sample)."""
        stamp = sample.t_ns if stamp is None else stamp
        self.pubs[sample.topic].publish(bags.restamped(sample.data, stamp))
        self.sent[sample.topic] += 1

    def _end_if_finished(self, clock_ns: int) -> None:
        if self.next == len(self.samples) and self.finished_at is None:
            if clock_ns >= self.samples[-1].t_ns:
                self.finished_at = time.monotonic()

    def on_clock(self, msg: ClockMsg) -> None:
        stamp = ros.stamp_to_ns(msg.clock)
        self.clock_ns = stamp if self.clock_ns is None else max(self.clock_ns, stamp)
        if self.next == 0 and (
            self.pubs[interface.REFERENCE].get_subscription_count() < self.min_subscribers
        ):
            return  # hold the first samples until the subscribers matched (the plant retries)
        horizon = self.clock_ns + self.lookahead_ns
        # Everything up to the horizon, and on through the first reference sample past it: in
        # a recorded session two samples can lie further apart than the look-ahead (a 55 ms
        # stall of the host loop in a Falcon session), and the controller, which interpolates,
        # would wait for a sample the player holds back: lock-step would stall.
        while self.next < len(self.samples):
            sample = self.samples[self.next]
            if sample.t_ns > horizon and self.reference_ns >= horizon:
                break
            self._publish(sample)
            if sample.topic == interface.REFERENCE:
                self.reference_ns = sample.t_ns
            self.next += 1
        self._end_if_finished(self.clock_ns)

    def on_plant(self, msg: Any) -> None:
        self.plant_seen = True

    def wall_tick(self) -> None:
        if self.wall_start_ns is None:
            if self.pubs[interface.REFERENCE].get_subscription_count() < self.min_subscribers:
                return
            if self.wait_for_plant and not self.plant_seen:
                return
            self.wall_start_ns = time.monotonic_ns()
            self.wall_clock0_ns = self.get_clock().now().nanoseconds
        elapsed = (time.monotonic_ns() - self.wall_start_ns) * self.rate
        # Sent ``lookahead`` ahead of its time, as in sim mode: a controller whose input queue
        # or whose player was starved for 100 ms (7 processes on 2 cores at a 1 kHz camera)
        # found its newest reference "stale" and zeroed the coils; with samples ahead it has
        # the reference of the instant its command acts.
        due = self.samples[0].t_ns + elapsed + self.lookahead_ns * self.rate
        t0 = self.samples[0].t_ns
        while self.next < len(self.samples) and self.samples[self.next].t_ns <= due:
            sample = self.samples[self.next]
            # stamped with the instant it stands for on this clock, not the moment it was sent
            self._publish(sample, stamp=self.wall_clock0_ns + round((sample.t_ns - t0) / self.rate))
            self.next += 1
        self._end_if_finished(self.samples[-1].t_ns)

    def check_done(self) -> None:
        if self.finished_at is not None and time.monotonic() - self.finished_at >= self.linger:
            self.done = True

    # -- diagnostics -------------------------------------------------------------------------
    def publish_diagnostics(self) -> None:
        finished = self.finished_at is not None
        if finished:
            message = "replay finished"
        elif self.mode == "sim" and self.clock_ns is None:
            message = "waiting for /clock"
        elif self.mode == "wall" and self.wall_start_ns is None:
            message = "waiting for subscribers"
        else:
            message = "replaying"
        values: dict[str, object] = {
            "bag": self.bag,
            "mode": self.mode,
            "samples_sent": self.next,
            "samples_total": len(self.samples),
            "done": finished,
        }
        values.update({f"sent_{name}": n for name, n in self.sent.items()})
        if self.clock_ns is not None:
            values["clock_s"] = self.clock_ns * 1e-9
        self.diag_pub.publish(ros.diagnostics_message(self, ros.OK, message, values))

    def before_exit(self) -> None:
        self.publish_diagnostics()


def main(args: list[str] | None = None) -> int:
    return ros.run(BagPlayer, "bag_player", args)


if __name__ == "__main__":
    sys.exit(main())
