"""CdrTemplate: the bytes it fills are exact CDR: what rclpy puts on the wire for the same
message (its true length), readable by rclpy and by rosbags, and the same every run."""

from __future__ import annotations

import time

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from microrobot_control import interface, ros
from microrobot_control.ros.raw_messages import CdrTemplate, _type_name, serialize_exact

POSE = [f"pose.pose.position.{a}" for a in "xyz"] + [f"twist.twist.linear.{a}" for a in "xyz"]
STORE = get_typestore(Stores.ROS2_JAZZY)


def odometry(stamp_ns: int, values) -> Odometry:
    msg = Odometry()
    msg.header.stamp = ros.ns_to_stamp(stamp_ns)
    msg.header.frame_id = interface.VESSEL_FRAME
    msg.child_frame_id = "microrobot"
    msg.pose.pose.orientation.w = 1.0
    p, v = msg.pose.pose.position, msg.twist.twist.linear
    p.x, p.y, p.z, v.x, v.y, v.z = (float(x) for x in values)
    return msg


def coil_state(stamp_ns: int, currents, names) -> JointState:
    state = JointState(name=list(names), effort=[float(c) for c in currents])
    state.header.stamp = ros.ns_to_stamp(stamp_ns)
    return state


def wire_bytes(ros_context, msg) -> bytes:
    """What a subscriber receives when rclpy publishes ``msg`` the normal way."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node("wire", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    got: list[bytes] = []
    try:
        node.create_subscription(type(msg), "wire", got.append, 10, raw=True)
        pub = node.create_publisher(type(msg), "wire", 10)
        deadline = time.monotonic() + 10.0
        while not got and time.monotonic() < deadline:
            pub.publish(msg)
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.shutdown()
        node.destroy_node()
    assert got, "no sample came back within 10 s"
    return bytes(got[0])


def readable_everywhere(data: bytes, msg) -> None:
    assert deserialize_message(data, type(msg)) == msg
    STORE.deserialize_cdr(data, _type_name(msg))  # rosbags' strict size check


def padding(data: bytes, typename: str) -> set[int]:
    """Byte positions whose value does not change the decoded message (CDR alignment)."""
    out = set()
    for i in range(4, len(data)):  # after the encapsulation header
        flipped = bytearray(data)
        flipped[i] ^= 0xFF
        try:
            decoded = STORE.deserialize_cdr(bytes(flipped), typename)
            same = bytes(STORE.serialize_cdr(decoded, typename)) == data  # data: zero padding
        except Exception:  # noqa: BLE001 - a flipped length or string: not padding
            same = False
        if same:
            out.add(i)
    return out


def test_odometry_bytes_are_exact_cdr() -> None:
    template = CdrTemplate(odometry(0, np.zeros(6)), POSE)
    rng = np.random.default_rng(0)
    for stamp in (0, 1_000_000, 1_797_202_643_793_242_586):
        values = rng.normal(size=6) * 1e-3
        msg = odometry(stamp, values)
        data = template.fill(stamp, values)
        assert data == serialize_exact(msg)
        readable_everywhere(data, msg)


def test_point_and_joint_state_bytes_are_exact_cdr() -> None:
    point = PointStamped()
    point.header.frame_id = interface.VESSEL_FRAME
    template = CdrTemplate(point, ["point.x", "point.y", "point.z"])
    point.header.stamp = ros.ns_to_stamp(12_345)
    point.point.x, point.point.y, point.point.z = 1e-3, -2e-3, 3.5e-3
    data = template.fill(12_345, (1e-3, -2e-3, 3.5e-3))
    readable_everywhere(data, point)

    # coil names of every length mod 4: the padding after them is what went wrong before
    for names in ([f"coil_{i}" for i in range(8)], ["x", "yy", "zzz", "wwww"], ["a"]):
        k = len(names)
        template = CdrTemplate(
            coil_state(0, np.zeros(k), names), [f"effort[{i}]" for i in range(k)]
        )
        currents = np.linspace(-5.0, 5.0, k)
        state = coil_state(7_000_000, currents, names)
        data = template.fill(7_000_000, currents)
        readable_everywhere(data, state)
        assert data == serialize_exact(state)


def test_reference_bytes_of_the_falcon_node_are_exact_cdr() -> None:
    # The Falcon node's 1 kHz reference: a template filled through sequence elements.
    from geometry_msgs.msg import Transform, Twist
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

    from microrobot_control.bags import parse_reference
    from microrobot_control.nodes.falcon_joystick import REFERENCE_FIELDS

    def reference(stamp: int, values) -> MultiDOFJointTrajectory:
        msg = MultiDOFJointTrajectory()
        msg.header.frame_id = interface.VESSEL_FRAME
        msg.header.stamp = ros.ns_to_stamp(stamp)
        point = MultiDOFJointTrajectoryPoint()
        point.transforms = [Transform()]
        point.transforms[0].rotation.w = 1.0
        point.velocities = [Twist()]
        point.accelerations = [Twist()]
        t, v, a = point.transforms[0].translation, point.velocities[0], point.accelerations[0]
        t.x, t.y, t.z = values[0:3]
        v.linear.x, v.linear.y, v.linear.z = values[3:6]
        a.linear.x, a.linear.y, a.linear.z = values[6:9]
        msg.points = [point]
        return msg

    template = CdrTemplate(reference(0, [0.0] * 9), REFERENCE_FIELDS)
    values = [float(x) for x in np.random.default_rng(1).normal(size=9) * 1e-3]
    stamp = 1_797_202_643_793_242_586
    data = template.fill(stamp, values)
    assert data == serialize_exact(reference(stamp, values))
    readable_everywhere(data, reference(stamp, values))
    assert parse_reference(data) == (stamp, tuple(values))


def test_rmw_serialize_pads_a_joint_state_with_stray_bytes() -> None:
    # Why the templates do not come from rclpy.serialization: its length is rmw_fastrtps's
    # estimate, 8 bytes longer than the message for a JointState with empty position and
    # velocity, and rosbags refuses it. If a newer rmw fixes this, this test says so.
    state = coil_state(0, [1.0, 2.0], ["x_loop", "y"])
    exact = serialize_exact(state)
    estimated = bytes(serialize_message(state))
    assert len(estimated) == len(exact) + 8
    with pytest.raises(Exception, match="size mismatch"):
        STORE.deserialize_cdr(estimated, "sensor_msgs/msg/JointState")


def test_template_bytes_equal_the_wire_bytes_of_a_normal_publish(ros_context) -> None:
    # Padding rclpy leaves uninitialised on the wire is zero here: compare all but those bytes.
    names = ["x_loop", "y", "zz", "saddle_a"]
    state = coil_state(5_000_000, [0.5, -1.0, 2.0, -3.5], names)
    template = CdrTemplate(coil_state(0, np.zeros(4), names), [f"effort[{i}]" for i in range(4)])
    ours = template.fill(5_000_000, [0.5, -1.0, 2.0, -3.5])
    wire = wire_bytes(ros_context, state)
    assert len(ours) == len(wire)
    pad = padding(ours, "sensor_msgs/msg/JointState")
    assert 0 < len(pad) < 16  # after the frame id, the names and before the efforts
    assert all(ours[i] == 0 for i in pad)
    assert [b for i, b in enumerate(ours) if i not in pad] == [
        b for i, b in enumerate(wire) if i not in pad
    ]


def test_same_message_same_bytes_in_every_process() -> None:
    # rmw's serialisation left its padding uninitialised: bytes differed from run to run
    import subprocess
    import sys

    script = (
        "from sensor_msgs.msg import JointState\n"
        "from microrobot_control.ros.raw_messages import CdrTemplate\n"
        "t = CdrTemplate(JointState(name=['a', 'bb', 'ccc'], effort=[0.0] * 3),"
        " [f'effort[{i}]' for i in range(3)])\n"
        "print(t.fill(3, [1.0, 2.0, 3.0]).hex())\n"
    )
    runs = {
        subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=60
        ).stdout
        for _ in range(2)
    }
    assert len(runs) == 1 and len(runs.pop()) > 100


def test_fields_it_cannot_fill_are_refused() -> None:
    with pytest.raises(ValueError, match=r"effort\[0\]: the template's effort has 0 elements"):
        CdrTemplate(JointState(), ["effort[0]"])
    with pytest.raises(AttributeError):
        CdrTemplate(PointStamped(), ["point.w"])
