#!/usr/bin/env python3
"""The DDS floor of this machine: rclpy ping-pong between two processes (benchmark).

    .venv/bin/python benchmarks/dds_floor.py [--count N] [--executor lean|single|events]
                                             [--qos chain|latest] [--json FILE]

One process publishes a geometry_msgs/PointStamped (the measurement's type) on ``ping``; a
second process answers each with a geometry_msgs/Vector3Stamped (the gradient's type) on
``pong``, stamped like the ping; the first measures the round trip on its steady clock. The
QoS is the graph's: ``chain`` (reliable, keep-last 1000, transient local: lock-step) or
``latest`` (reliable, keep-last 1, volatile: real time). A one-way hop of the graph costs
about half a round trip: the graph's chain (measurement -> observer -> controller -> coil
driver -> plant) is four hops, two round trips. Prints a table and, with --json, writes
``round_trip_p50_s``, ``round_trip_p99_s``, ``round_trip_max_s``, ``hop_p50_s`` and the count.
Discovery stays on this host, in a domain of its own.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np
from _common import machine, write_json


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(150 + os.getpid() % 80)  # its own, whatever the shell's
    return env


def _qos(name: str):
    from microrobot_control import ros

    return ros.CHAIN_QOS if name == "chain" else ros.LATEST_QOS


def _executor(name: str):
    """The executor the graph's nodes would spin for ``MICROROBOT_EXECUTOR=name``."""
    from microrobot_control import ros

    os.environ["MICROROBOT_EXECUTOR"] = name
    return ros.make_executor()


def echo(qos: str, executor: str) -> int:
    """The answering process: every ping back as a pong with the same stamp."""
    import rclpy
    from geometry_msgs.msg import PointStamped, Vector3Stamped
    from rclpy.executors import ExternalShutdownException

    rclpy.init()
    node = rclpy.create_node("dds_floor_echo")
    pub = node.create_publisher(Vector3Stamped, "pong", _qos(qos))

    def answer(msg: PointStamped) -> None:
        out = Vector3Stamped()
        out.header = msg.header
        out.vector.x = msg.point.x
        pub.publish(out)

    node.create_subscription(PointStamped, "ping", answer, _qos(qos))
    ex = _executor(executor)
    ex.add_node(node)
    try:
        while rclpy.ok():  # spin_once, as the graph's nodes do (ros.run)
            ex.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def ping(count: int, qos: str, executor: str) -> np.ndarray:
    """Round trips [s] of ``count`` pings, one at a time, after a warm-up."""
    import rclpy
    from geometry_msgs.msg import PointStamped, Vector3Stamped

    rclpy.init()
    node = rclpy.create_node("dds_floor_ping")
    pub = node.create_publisher(PointStamped, "ping", _qos(qos))
    got: list[int] = []
    node.create_subscription(
        Vector3Stamped, "pong", lambda m: got.append(m.header.stamp.nanosec), _qos(qos)
    )
    ex = _executor(executor)
    ex.add_node(node)
    deadline = time.monotonic() + 30.0
    while pub.get_subscription_count() < 1 or node.count_publishers("pong") < 1:
        ex.spin_once(timeout_sec=0.05)
        if time.monotonic() > deadline:
            raise SystemExit("dds_floor: error: the echo process did not appear within 30 s")
    trips = []
    warm = min(200, count // 5)
    for k in range(warm + count):
        msg = PointStamped()
        msg.header.stamp.nanosec = k % 1_000_000_000
        got.clear()
        start = time.perf_counter()
        pub.publish(msg)
        while not got:
            ex.spin_once(timeout_sec=1.0)
            if time.perf_counter() - start > 5.0:
                raise SystemExit(f"dds_floor: error: no answer to ping {k} within 5 s")
        if k >= warm:
            trips.append(time.perf_counter() - start)
    node.destroy_node()
    rclpy.try_shutdown()
    return np.array(trips)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=5000)
    parser.add_argument("--executor", default="lean", choices=("lean", "single", "events"))
    parser.add_argument("--qos", default="latest", choices=("chain", "latest"))
    parser.add_argument("--json", default=None)
    parser.add_argument("--role", default="ping", choices=("ping", "echo"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "echo":
        return echo(args.qos, args.executor)
    env = _env()
    os.environ.update(env)
    partner = subprocess.Popen(
        [
            sys.executable,
            __file__,
            "--role",
            "echo",
            "--qos",
            args.qos,
            "--executor",
            args.executor,
        ],
        env=env,
    )
    try:
        trips = ping(args.count, args.qos, args.executor)
    finally:
        partner.terminate()
        try:
            partner.wait(timeout=10)
        except subprocess.TimeoutExpired:
            partner.kill()
            partner.wait()
    p50, p99 = (float(np.percentile(trips, q)) for q in (50, 99))
    numbers = {
        "machine": machine(),
        "executor": args.executor,
        "qos": args.qos,
        "count": len(trips),
        "round_trip_p50_s": p50,
        "round_trip_p99_s": p99,
        "round_trip_max_s": float(trips.max()),
        "hop_p50_s": p50 / 2.0,
        "hop_p99_s": p99 / 2.0,
    }
    print(f"machine: {numbers['machine']}; {args.executor} executor, {args.qos} QoS")
    print(
        f"round trip over {len(trips)} pings: p50 {p50 * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms, "
        f"max {trips.max() * 1e3:.3f} ms; one hop about {p50 / 2 * 1e3:.3f} ms (p50)"
    )
    write_json(numbers, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
