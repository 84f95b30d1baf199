"""CdrTemplate: the bytes it fills are the bytes rclpy serialises for the same message."""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from microrobot_control.nodes import common
from microrobot_control.nodes.raw_messages import CdrTemplate

POSE = [f"pose.pose.position.{a}" for a in "xyz"] + [f"twist.twist.linear.{a}" for a in "xyz"]


def odometry(stamp_ns: int, values) -> Odometry:
    msg = Odometry()
    msg.header.stamp = common.ns_to_stamp(stamp_ns)
    msg.header.frame_id = common.VESSEL_FRAME
    msg.child_frame_id = "microrobot"
    msg.pose.pose.orientation.w = 1.0
    p, v = msg.pose.pose.position, msg.twist.twist.linear
    p.x, p.y, p.z, v.x, v.y, v.z = (float(x) for x in values)
    return msg


def test_odometry_bytes_match_rclpy() -> None:
    template = CdrTemplate(odometry(0, np.zeros(6)), POSE)
    rng = np.random.default_rng(0)
    for stamp in (0, 1_000_000, 1_797_202_643_793_242_586):
        values = rng.normal(size=6) * 1e-3
        assert template.fill(stamp, values) == bytes(serialize_message(odometry(stamp, values)))


def test_point_and_joint_state_bytes_match_rclpy() -> None:
    point = PointStamped()
    point.header.frame_id = common.VESSEL_FRAME
    template = CdrTemplate(point, ["point.x", "point.y", "point.z"])
    point.header.stamp = common.ns_to_stamp(12_345)
    point.point.x, point.point.y, point.point.z = 1e-3, -2e-3, 3.5e-3
    assert template.fill(12_345, (1e-3, -2e-3, 3.5e-3)) == bytes(serialize_message(point))

    names = [f"coil_{i}" for i in range(8)]
    state = JointState(name=names, effort=[0.0] * 8)
    template = CdrTemplate(state, [f"effort[{i}]" for i in range(8)])
    currents = np.linspace(-5.0, 5.0, 8)
    state.header.stamp = common.ns_to_stamp(7_000_000)
    state.effort = [float(c) for c in currents]
    assert template.fill(7_000_000, currents) == bytes(serialize_message(state))


def test_fields_it_cannot_fill_are_refused() -> None:
    with pytest.raises(ValueError, match=r"effort\[0\]: the template's effort has 0 elements"):
        CdrTemplate(JointState(), ["effort[0]"])
    with pytest.raises(AttributeError):
        CdrTemplate(PointStamped(), ["point.w"])
