"""Node-level contract tests: each node in a private rclpy context, driven by a helper node.

Every test gets a fresh ROS_DOMAIN_ID and localhost-only discovery (docs/design.md's network rule),
its own rclpy context and executor, and spins in bounded loops. The nodes' outputs are compared
with the core classes (observer, controller, plant) run on the same inputs. The last tests start
the nodes as processes and check that a bad configuration ends with one line and status 2.
"""

from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
import yaml
from conftest import fresh_domain
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, Transform, Twist, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Joy
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from microrobot_control import interface, ros
from microrobot_control.config import load_robot, load_scenario
from microrobot_control.control.controller import TrackingController
from microrobot_control.control.observer import LuenbergerObserver
from microrobot_control.nodes.coil_driver import CoilDriver
from microrobot_control.nodes.controller import ControllerNode
from microrobot_control.nodes.falcon_joystick import FalconJoystick
from microrobot_control.nodes.observer import ObserverNode
from microrobot_control.nodes.plant_simulator import PlantSimulator
from microrobot_control.teleop.reference_filter import discretize
from microrobot_control.world.plant import MicrorobotPlant, ScenarioSignals
from microrobot_control.world.reference import derivative_consistency
from microrobot_control.world.vessel import load_phantom

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
GAINS = CONFIG / "gains.yaml"
PAPER_GAINS = CONFIG / "paper_gains.yaml"
U_MAX = 0.0783532  # T/m, F_max / (V M) of config/robot.yaml
MS = 1_000_000  # ns
SIM_TIME = Parameter("use_sim_time", Parameter.Type.BOOL, True)
WINDOW = 0.3  # s of spinning before asserting that nothing came


# ---------------------------------------------------------------------------------------------
# helpers


def spin_until(
    executor: SingleThreadedExecutor, predicate: Callable[[], bool], timeout: float = 5.0
) -> bool:
    """Spin until ``predicate()`` holds or ``timeout`` [s] of wall time passed; return it."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return bool(predicate())
        executor.spin_once(timeout_sec=0.01)
    return True


def to_parameter(name: str, value: Any) -> Parameter:
    """A gains-file entry as the typed parameter the nodes declare."""
    if isinstance(value, bool):
        return Parameter(name, Parameter.Type.BOOL, value)
    if isinstance(value, str):
        return Parameter(name, Parameter.Type.STRING, value)
    if isinstance(value, list | tuple):
        return Parameter(name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in value])
    if isinstance(value, int | float):
        return Parameter(name, Parameter.Type.DOUBLE, float(value))
    raise TypeError(f"{name}: cannot pass {value!r} as a parameter")


def section(path: Path, node: str) -> dict[str, Any]:
    return yaml.safe_load(path.read_text(encoding="utf-8"))[node]["ros__parameters"]


def gains_parameters(path: Path, node: str, **changes: Any) -> list[Parameter]:
    values = dict(section(path, node), **changes)
    return [to_parameter(k, v) for k, v in values.items()]


def vec3(x: Any) -> np.ndarray:
    return np.array([x.x, x.y, x.z])


def vector_msg(stamp_ns: int, u: Any) -> Vector3Stamped:
    msg = Vector3Stamped()
    msg.header.stamp = ros.ns_to_stamp(stamp_ns)
    msg.header.frame_id = interface.VESSEL_FRAME
    msg.vector.x, msg.vector.y, msg.vector.z = (float(v) for v in u)
    return msg


def point_msg(stamp_ns: int, y: Any) -> PointStamped:
    msg = PointStamped()
    msg.header.stamp = ros.ns_to_stamp(stamp_ns)
    msg.header.frame_id = interface.VESSEL_FRAME
    msg.point.x, msg.point.y, msg.point.z = (float(v) for v in y)
    return msg


def odometry_msg(stamp_ns: int, p: Any, v: Any) -> Odometry:
    msg = Odometry()
    msg.header.stamp = ros.ns_to_stamp(stamp_ns)
    msg.header.frame_id = interface.VESSEL_FRAME
    msg.child_frame_id = "microrobot"
    pos, vel = msg.pose.pose.position, msg.twist.twist.linear
    pos.x, pos.y, pos.z = (float(x) for x in p)
    msg.pose.pose.orientation.w = 1.0
    vel.x, vel.y, vel.z = (float(x) for x in v)
    return msg


def reference_msg(stamp_ns: int, p: Any, v: Any, a: Any) -> MultiDOFJointTrajectory:
    msg = MultiDOFJointTrajectory()
    msg.header.stamp = ros.ns_to_stamp(stamp_ns)
    msg.header.frame_id = interface.VESSEL_FRAME
    transform = Transform()
    tr = transform.translation
    tr.x, tr.y, tr.z = (float(x) for x in p)
    transform.rotation.w = 1.0
    velocity, acceleration = Twist(), Twist()
    velocity.linear.x, velocity.linear.y, velocity.linear.z = (float(x) for x in v)
    acceleration.linear.x, acceleration.linear.y, acceleration.linear.z = (float(x) for x in a)
    msg.points = [
        MultiDOFJointTrajectoryPoint(
            transforms=[transform], velocities=[velocity], accelerations=[acceleration]
        )
    ]
    return msg


def stamp_ns(msg: Any) -> int:
    return ros.stamp_to_ns(msg.header.stamp)


def stamped(inbox: list, ns: int) -> list:
    return [m for m in inbox if stamp_ns(m) == ns]


class Graph:
    """A private context, its executor, the nodes under test and a helper node."""

    def __init__(self, ctx: Context) -> None:
        self.ctx = ctx
        self.executor = SingleThreadedExecutor(context=ctx)
        self.nodes: list[Any] = []
        self.helper = self.add(rclpy.create_node("contract_test_helper", context=ctx))

    def add(self, node: Any) -> Any:
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def publisher(self, msg_type: Any, topic: str, qos: Any = ros.CHAIN_QOS) -> Any:
        return self.helper.create_publisher(msg_type, topic, qos)

    def inbox(self, msg_type: Any, topic: str, qos: Any = ros.CHAIN_QOS) -> list:
        received: list = []
        self.helper.create_subscription(msg_type, topic, received.append, qos)
        return received

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 5.0) -> bool:
        return spin_until(self.executor, predicate, timeout)

    def spin_for(self, duration: float) -> None:
        spin_until(self.executor, lambda: False, duration)

    def matched(self, *publishers: Any) -> None:
        assert self.spin_until(lambda: all(p.get_subscription_count() > 0 for p in publishers))

    def now_ns(self) -> int:
        return self.helper.get_clock().now().nanoseconds

    def close(self) -> None:
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Localhost discovery and a fresh domain of this test's own (set before any init)."""
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(fresh_domain()))
    return dict(os.environ)


@pytest.fixture
def graph(ros_env: dict[str, str]) -> Iterator[Graph]:
    ctx = Context()
    rclpy.init(context=ctx)
    g = Graph(ctx)
    try:
        yield g
    finally:
        g.close()
        rclpy.shutdown(context=ctx)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(CONFIG / "scenario_paper.yaml")


# ---------------------------------------------------------------------------------------------
# coil_driver


GRADIENT_ONLY = Parameter("actuation", Parameter.Type.STRING, "gradient")
NO_RAMP = Parameter("ramp_time", Parameter.Type.DOUBLE, 0.0)


def armed(graph: Graph, driver: CoilDriver) -> CoilDriver:
    """Configure and activate the coil driver (a lifecycle node) once it sees the one
    publisher of gradient_command it is to obey."""
    from rclpy.lifecycle import TransitionCallbackReturn

    assert driver.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert graph.spin_until(lambda: driver.count_publishers(interface.GRADIENT_COMMAND) == 1)
    assert driver.trigger_activate() == TransitionCallbackReturn.SUCCESS
    return driver


def test_coil_driver_clips_refuses_and_zeroes_on_shutdown(graph: Graph) -> None:
    driver = graph.add(CoilDriver(context=graph.ctx, parameter_overrides=[SIM_TIME, GRADIENT_ONLY]))
    applied = graph.inbox(Vector3Stamped, interface.APPLIED_GRADIENT)
    command = graph.publisher(Vector3Stamped, interface.GRADIENT_COMMAND)
    measured = graph.publisher(PointStamped, interface.MEASURED_POSITION)
    graph.matched(command, measured)
    armed(graph, driver)
    # Lock-step decides by stamps: no /clock at all (the node's clock stays at 0), a step 2.5 s
    # ahead of it is applied once the plant's measurement of that step is there.
    t = 2_500 * MS
    where = [1e-3, 1e-3, 2.5e-3]
    for k, u in enumerate(([1.0, -1.0, 0.01], [math.nan, 0.01, 0.01], [0.01, 0.02, -0.03])):
        command.publish(vector_msg(t + k * MS, u))
        measured.publish(point_msg(t + k * MS, where))
    assert graph.spin_until(lambda: len(applied) == 3)
    assert driver.get_clock().now().nanoseconds == 0
    assert [stamp_ns(m) for m in applied] == [t, t + MS, t + 2 * MS]
    assert applied[0].header.frame_id == interface.VESSEL_FRAME
    np.testing.assert_allclose(vec3(applied[0].vector), [U_MAX, -U_MAX, 0.01], rtol=1e-6)
    # a non-finite command latches a fault: zero, and zero after it until a reset
    np.testing.assert_allclose(vec3(applied[1].vector), np.zeros(3), atol=0.0)
    np.testing.assert_allclose(vec3(applied[2].vector), np.zeros(3), atol=0.0)
    assert driver.latched.cause == "non-finite gradient command"
    response = driver.on_reset(None, Trigger.Response())
    assert response.success and "non-finite" in response.message
    command.publish(vector_msg(t + 3 * MS, [0.01, 0.02, -0.03]))
    measured.publish(point_msg(t + 3 * MS, where))
    assert graph.spin_until(lambda: len(applied) == 4)
    # the ramp down had gone 2 ms of its 0.5 s (on the stamps) and comes back up as fast
    np.testing.assert_allclose(vec3(applied[3].vector), [0.01, 0.02, -0.03], rtol=1e-12)
    assert driver.level.level == 1.0

    driver.before_exit()
    assert graph.spin_until(lambda: len(applied) == 5)
    np.testing.assert_allclose(vec3(applied[4].vector), np.zeros(3), atol=0.0)
    # after the last step's answer, and not a step's stamp
    assert stamp_ns(applied[4]) == t + 3 * MS + 1


def test_coil_driver_lockstep_command_waits_for_its_measurement(graph: Graph) -> None:
    driver = graph.add(CoilDriver(context=graph.ctx, parameter_overrides=[SIM_TIME, GRADIENT_ONLY]))
    applied = graph.inbox(Vector3Stamped, interface.APPLIED_GRADIENT)
    command = graph.publisher(Vector3Stamped, interface.GRADIENT_COMMAND)
    measured = graph.publisher(PointStamped, interface.MEASURED_POSITION)
    graph.matched(command, measured)
    armed(graph, driver)
    # a command of a step the plant never published is not applied
    command.publish(vector_msg(10 * MS, [0.01, 0.0, 0.0]))
    graph.spin_for(WINDOW)
    assert applied == []
    # its measurement first, then the command: the same answer either way
    measured.publish(point_msg(11 * MS, [0.0, 0.0, 0.0]))
    graph.spin_for(WINDOW)
    assert applied == []
    command.publish(vector_msg(11 * MS, [0.02, 0.0, 0.0]))
    assert graph.spin_until(lambda: len(applied) == 1)
    assert stamp_ns(applied[0]) == 11 * MS
    assert vec3(applied[0].vector)[0] == 0.02
    # the step before the last answered one came too late: the plant has moved on
    measured.publish(point_msg(10 * MS, [0.0, 0.0, 0.0]))
    graph.spin_for(WINDOW)
    assert len(applied) == 1
    assert driver.get_clock().now().nanoseconds == 0  # all of it without a clock


def test_coil_driver_answers_a_repeated_step_again_without_redoing_it(graph: Graph) -> None:
    from sensor_msgs.msg import JointState

    driver = graph.add(CoilDriver(context=graph.ctx, parameter_overrides=[SIM_TIME]))
    applied = graph.inbox(Vector3Stamped, interface.APPLIED_GRADIENT)
    currents = graph.inbox(JointState, interface.COIL_CURRENTS, ros.ACTUATION_QOS)
    command = graph.publisher(Vector3Stamped, interface.GRADIENT_COMMAND)
    measured = graph.publisher(PointStamped, interface.MEASURED_POSITION)
    graph.matched(command, measured)
    armed(graph, driver)
    where = [1e-3, 1e-3, 2.5e-3]
    command.publish(vector_msg(5 * MS, [0.01, -0.02, 0.03]))
    measured.publish(point_msg(5 * MS, where))
    assert graph.spin_until(lambda: len(applied) == 1 and len(currents) == 1)
    energy = driver.thermal.total_energy
    assert energy > 0.0
    # the plant publishes step 5 again (no answer in time), and the chain answers it again:
    # the driver sends the same gradient and currents, and the coils do not heat twice
    measured.publish(point_msg(5 * MS, where))
    command.publish(vector_msg(5 * MS, [0.01, -0.02, 0.03]))
    assert graph.spin_until(lambda: len(applied) == 2 and len(currents) == 2)
    assert applied[1] == applied[0]
    assert currents[1].effort == currents[0].effort and stamp_ns(currents[1]) == 5 * MS
    assert driver.thermal.total_energy == energy
    assert driver.count["repeated_steps"] == 1 and driver.count["applied"] == 1


def test_coil_driver_scale_keeps_direction(graph: Graph) -> None:
    driver = graph.add(
        CoilDriver(
            context=graph.ctx,
            parameter_overrides=[
                SIM_TIME,
                GRADIENT_ONLY,
                Parameter("saturation", Parameter.Type.STRING, "scale"),
            ],
        )
    )
    applied = graph.inbox(Vector3Stamped, interface.APPLIED_GRADIENT)
    command = graph.publisher(Vector3Stamped, interface.GRADIENT_COMMAND)
    measured = graph.publisher(PointStamped, interface.MEASURED_POSITION)
    graph.matched(command, measured)
    armed(graph, driver)
    t = 40 * MS
    u = np.array([1.0, -1.0, 0.01])
    command.publish(vector_msg(t, u))
    measured.publish(point_msg(t, [0.0, 0.0, 0.0]))
    assert graph.spin_until(lambda: len(applied) == 1)
    assert stamp_ns(applied[0]) == t
    np.testing.assert_allclose(vec3(applied[0].vector), u * U_MAX / 1.0, rtol=1e-6)


def test_coil_driver_rejects_bad_saturation(graph: Graph) -> None:
    with pytest.raises(ros.NodeConfigError, match="saturation"):
        CoilDriver(
            context=graph.ctx,
            parameter_overrides=[Parameter("saturation", Parameter.Type.STRING, "bogus")],
        )


def test_coil_driver_wall_time_stale_and_watchdog(graph: Graph) -> None:
    timeout = 0.5  # s; long enough that a fresh command is never stale on a loaded machine
    driver = graph.add(
        CoilDriver(
            context=graph.ctx,
            parameter_overrides=[
                GRADIENT_ONLY,
                NO_RAMP,
                Parameter("command_timeout", Parameter.Type.DOUBLE, timeout),
            ],
        )
    )
    applied = graph.inbox(Vector3Stamped, interface.APPLIED_GRADIENT)
    command = graph.publisher(Vector3Stamped, interface.GRADIENT_COMMAND)
    graph.matched(command)
    armed(graph, driver)

    old = graph.now_ns() - 1_000 * MS
    command.publish(vector_msg(old, [0.01, 0.01, 0.01]))
    assert graph.spin_until(lambda: len(applied) == 1)
    assert stamp_ns(applied[0]) == old
    np.testing.assert_allclose(vec3(applied[0].vector), np.zeros(3), atol=0.0)

    fresh = graph.now_ns()
    command.publish(vector_msg(fresh, [0.01, -0.02, 0.03]))
    assert graph.spin_until(lambda: len(applied) == 2)
    assert stamp_ns(applied[1]) == fresh
    np.testing.assert_allclose(vec3(applied[1].vector), [0.01, -0.02, 0.03], rtol=1e-12)

    # No further command: the watchdog must bring the coils to zero by itself.
    assert graph.spin_until(lambda: len(applied) >= 3, timeout=5.0)
    assert stamp_ns(applied[2]) > fresh
    np.testing.assert_allclose(vec3(applied[2].vector), np.zeros(3), atol=0.0)


def test_coil_driver_wall_time_refuses_the_future_and_stamps_its_last_zero_now(
    graph: Graph,
) -> None:
    driver = graph.add(
        CoilDriver(
            context=graph.ctx,
            parameter_overrides=[
                GRADIENT_ONLY,
                NO_RAMP,
                Parameter("command_timeout", Parameter.Type.DOUBLE, 0.5),
                Parameter("future_tolerance", Parameter.Type.DOUBLE, 0.05),
            ],
        )
    )
    applied = graph.inbox(Vector3Stamped, interface.APPLIED_GRADIENT)
    command = graph.publisher(Vector3Stamped, interface.GRADIENT_COMMAND)
    graph.matched(command)
    armed(graph, driver)
    ahead = graph.now_ns() + 1_000 * MS  # a second ahead of the node's (wall) clock
    command.publish(vector_msg(ahead, [0.01, 0.01, 0.01]))
    assert graph.spin_until(lambda: len(applied) == 1)
    assert stamp_ns(applied[0]) == ahead
    np.testing.assert_allclose(vec3(applied[0].vector), np.zeros(3), atol=0.0)
    assert driver.count["refused"] == 1 and "future" in driver.fault
    before = graph.now_ns()
    driver.before_exit()
    assert graph.spin_until(lambda: len(applied) == 2)
    assert before <= stamp_ns(applied[1]) <= graph.now_ns()  # the clock's now, not a stamp seen
    np.testing.assert_allclose(vec3(applied[1].vector), np.zeros(3), atol=0.0)


def wall_time_driver(graph: Graph) -> tuple[CoilDriver, list, Any, Any]:
    """An armed wall-time coil driver (no ramp, 0.5 s command timeout), its applied_gradient
    inbox and publishers of gradient_command and measured_position."""
    driver = graph.add(
        CoilDriver(
            context=graph.ctx,
            parameter_overrides=[NO_RAMP, Parameter("command_timeout", Parameter.Type.DOUBLE, 0.5)],
        )
    )
    applied = graph.inbox(Vector3Stamped, interface.APPLIED_GRADIENT)
    command = graph.publisher(Vector3Stamped, interface.GRADIENT_COMMAND)
    measured = graph.publisher(PointStamped, interface.MEASURED_POSITION)
    graph.matched(command, measured)
    armed(graph, driver)
    return driver, applied, command, measured


def test_coil_driver_wall_time_never_allocates_at_a_stale_position(graph: Graph) -> None:
    driver, applied, command, measured = wall_time_driver(graph)
    where = [1e-3, 1e-3, 2.5e-3]
    seen = graph.now_ns() - 800 * MS  # the last frame before vision was lost
    measured.publish(point_msg(seen, where))
    assert graph.spin_until(lambda: driver.position is not None)
    fresh = graph.now_ns()
    command.publish(vector_msg(fresh, [0.01, 0.0, 0.0]))
    assert graph.spin_until(lambda: len(applied) == 1)
    np.testing.assert_allclose(vec3(applied[0].vector), np.zeros(3), atol=1e-12)
    assert "measured position stale" in driver.fault
    # a frame stamped a second ahead does not become the position either
    measured.publish(point_msg(graph.now_ns() + 1_000 * MS, where))
    graph.spin_for(0.2)
    assert driver.position_stamp == seen


def test_coil_driver_waits_for_its_first_position_without_latching(graph: Graph) -> None:
    """Commands before the first frame reached the driver (its start, across hosts) are
    refused with zero, for longer than refusals may last, and latch nothing; once a position
    has come, refusing for the want of one counts again."""
    driver, applied, command, measured = wall_time_driver(graph)
    deadline = time.monotonic() + 2.0 * driver.refusal_fault_ns * 1e-9
    while time.monotonic() < deadline:
        command.publish(vector_msg(graph.now_ns(), [0.01, 0.0, 0.0]))
        graph.spin_for(0.02)
    assert applied and all(np.abs(vec3(m.vector)).max() == 0.0 for m in applied)
    assert driver.latched is None and "no measured position" in driver.fault
    measured.publish(point_msg(graph.now_ns(), [1e-3, 1e-3, 2.5e-3]))
    assert graph.spin_until(lambda: driver.position is not None)
    command.publish(vector_msg(graph.now_ns(), [0.01, 0.0, 0.0]))
    assert graph.spin_until(lambda: np.abs(vec3(applied[-1].vector)).max() > 0.0)
    assert driver.latched is None


def sim_time_driver(graph: Graph) -> tuple[CoilDriver, list, Any, Any]:
    """An armed lock-step coil driver, its coil_currents inbox and publishers of
    gradient_command and measured_position."""
    from sensor_msgs.msg import JointState

    driver = graph.add(CoilDriver(context=graph.ctx, parameter_overrides=[SIM_TIME]))
    currents = graph.inbox(JointState, interface.COIL_CURRENTS, ros.ACTUATION_QOS)
    command = graph.publisher(Vector3Stamped, interface.GRADIENT_COMMAND)
    measured = graph.publisher(PointStamped, interface.MEASURED_POSITION)
    graph.matched(command, measured)
    armed(graph, driver)
    return driver, currents, command, measured


def test_coil_driver_allocates_currents_at_the_measured_position(graph: Graph) -> None:
    from microrobot_control.actuation.coils import load_coils

    coils = load_coils(CONFIG / "ema_coils.yaml")
    applied = graph.inbox(Vector3Stamped, interface.APPLIED_GRADIENT)
    driver, currents, command, measured = sim_time_driver(graph)
    t = 40 * MS
    where = np.array([1e-3, 1e-3, 2.5e-3])
    u = np.array([0.01, -0.02, 0.03])
    # Lock-step: the command of step k waits for the measurement stamped k.
    command.publish(vector_msg(t, u))
    graph.spin_for(0.3)
    assert applied == []
    measured.publish(point_msg(t, where))
    assert graph.spin_until(lambda: len(applied) == 1 and len(currents) == 1)
    assert stamp_ns(applied[0]) == t and stamp_ns(currents[0]) == t
    assert list(currents[0].name) == list(coils.names)
    i = np.array(currents[0].effort)
    assert np.all(np.abs(i) <= coils.current_limits * (1 + 1e-9))
    # The applied gradient is what those currents make, checked against magpylib directly.
    b = coils.field_per_ampere(where.reshape(1, 3))[0]  # (k, 3)
    jac = coils.jacobian_per_ampere(where.reshape(1, 3))[0]  # (k, 3, 3)
    field = i @ b
    grad = np.einsum("k,kij,j->i", i, jac, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(field, [0.0, 0.0, 0.015], atol=2e-5)
    np.testing.assert_allclose(vec3(applied[0].vector), u, atol=2e-4)
    np.testing.assert_allclose(grad, u, atol=5e-4)
    # A non-finite command latches a fault: the gradient goes to zero as fast as the coils'
    # slew allows, the bias with the level, from the fault's stamp, over ramp_time.
    slew_step = (coils.supply_voltages - coils.resistances * np.abs(i)) * 1e-3 / coils.inductances
    for k in range(1, 4):
        measured.publish(point_msg(t + k * MS, where))
        command.publish(vector_msg(t + k * MS, [math.nan, 0.0, 0.0] if k == 1 else u))
    assert graph.spin_until(lambda: len(currents) == 4)
    assert driver.latched.cause == "non-finite gradient command"
    steps = np.diff([np.array(c.effort) for c in currents], axis=0)
    assert np.all(np.abs(steps[0]) <= slew_step * (1 + 1e-9))  # held back by the slew limit
    bias_only = driver.allocator.allocate(where, np.zeros(3)).currents
    ramp = driver.level.ramp_time
    np.testing.assert_allclose(currents[3].effort, bias_only * (1 - 2e-3 / ramp), atol=1e-9)
    assert np.abs(vec3(applied[3].vector)).max() < 1e-9
    driver.before_exit()
    assert graph.spin_until(lambda: len(currents) == 5)
    assert np.all(np.array(currents[4].effort) == 0.0)


def test_coil_driver_ramps_down_a_robot_that_left_the_field_model(graph: Graph) -> None:
    """A fault with the robot outside the field cache: the currents still slew to zero, and
    the driver says why it reports no gradient, instead of dying with the currents on."""
    driver, currents, command, measured = sim_time_driver(graph)
    t = 40 * MS
    where = np.array([1e-3, 1e-3, 2.5e-3])
    measured.publish(point_msg(t, where))
    command.publish(vector_msg(t, [0.01, -0.02, 0.03]))
    assert graph.spin_until(lambda: len(currents) == 1)
    before = np.abs(currents[0].effort).max()
    assert before > 0.0
    # the robot is seen far outside the coils' field cache, with a bad command: the fault
    # zeroes the gradient through the slew limit at a position the field model cannot evaluate
    far = np.array([3.6e-3, 3.7e-3, 29.6e-3])
    measured.publish(point_msg(t + MS, far))
    command.publish(vector_msg(t + MS, [math.nan, 0.0, 0.0]))
    assert graph.spin_until(lambda: len(currents) == 2)
    assert driver.latched.cause == "non-finite gradient command"
    assert np.abs(currents[1].effort).max() < before  # going down, not held
    assert "outside the field cache" in driver.fault


def test_coil_driver_shutdown_transition_zeroes_the_coils_for_good(graph: Graph) -> None:
    """The lifecycle's shutdown (an armed driver, coils on): zero at once, bias included, the
    process told to end, and no current after it; the process's exit does not zero again."""
    from rclpy.lifecycle import TransitionCallbackReturn
    from sensor_msgs.msg import JointState

    driver = graph.add(CoilDriver(context=graph.ctx, parameter_overrides=[SIM_TIME]))
    currents = graph.inbox(JointState, interface.COIL_CURRENTS, ros.ACTUATION_QOS)
    command = graph.publisher(Vector3Stamped, interface.GRADIENT_COMMAND)
    measured = graph.publisher(PointStamped, interface.MEASURED_POSITION)
    graph.matched(command, measured)
    armed(graph, driver)
    where, u = np.array([1e-3, 1e-3, 2.5e-3]), np.array([0.01, -0.02, 0.03])
    measured.publish(point_msg(40 * MS, where))
    command.publish(vector_msg(40 * MS, u))
    assert graph.spin_until(lambda: len(currents) == 1)
    assert np.abs(currents[0].effort).max() > 0.1  # driving, the bias field on
    assert driver.trigger_shutdown() == TransitionCallbackReturn.SUCCESS
    assert graph.spin_until(lambda: len(currents) == 2)
    assert np.all(np.array(currents[1].effort) == 0.0) and driver.done
    measured.publish(point_msg(41 * MS, where))
    command.publish(vector_msg(41 * MS, u))
    graph.spin_for(0.3)
    assert all(np.all(np.array(c.effort) == 0.0) for c in currents[1:])
    before = len(currents)
    driver.before_exit()
    graph.spin_for(0.2)
    assert len(currents) == before


# ---------------------------------------------------------------------------------------------
# observer


def reference_observer(scenario) -> LuenbergerObserver:
    g = section(GAINS, "observer")
    return LuenbergerObserver(
        g["a"],
        g["b"],
        np.array([g["L_x"], g["L_y"], g["L_z"]]),
        g["sample_period"],
        gravity=scenario.gravity,
        position0=scenario.observer_position0,
        velocity0=scenario.observer_velocity0,
    )


def observer_node(graph: Graph, **changes: Any) -> ObserverNode:
    overrides = [SIM_TIME, *gains_parameters(GAINS, "observer", **changes)]
    return ObserverNode(context=graph.ctx, parameter_overrides=overrides)


def assert_estimate(msg: Odometry, p: np.ndarray, v: np.ndarray) -> None:
    np.testing.assert_allclose(vec3(msg.pose.pose.position), p, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(vec3(msg.twist.twist.linear), v, rtol=1e-12, atol=1e-12)


def test_observer_lockstep_matches_the_class(graph: Graph, scenario) -> None:
    node = graph.add(observer_node(graph))
    estimates = graph.inbox(Odometry, interface.STATE_ESTIMATE)
    measured = graph.publisher(PointStamped, interface.MEASURED_POSITION)
    applied = graph.publisher(Vector3Stamped, interface.APPLIED_GRADIENT)
    graph.matched(measured, applied)
    expected = reference_observer(scenario)
    y0 = np.array([1.01e-3, 0.99e-3, 2.49e-3])
    y1 = np.array([1.02e-3, 0.98e-3, 2.47e-3])
    y2 = np.array([1.03e-3, 0.97e-3, 2.46e-3])
    u0 = np.array([0.02, -0.01, -0.03])
    u1 = np.array([-0.01, 0.03, 0.005])

    measured.publish(point_msg(0, y0))
    assert graph.spin_until(lambda: len(estimates) == 1)
    assert stamp_ns(estimates[0]) == 0
    assert estimates[0].header.frame_id == interface.VESSEL_FRAME
    p, v = expected.update(y0)
    assert_estimate(estimates[0], p, v)
    assert not np.allclose(p, scenario.observer_position0)  # the measurement did count

    # Measurement 1 ms first: it must wait for the gradient that acted over [0, 1 ms).
    measured.publish(point_msg(MS, y1))
    assert graph.spin_until(lambda: MS in node.pending)  # it did arrive before the gradient
    graph.spin_for(WINDOW)
    assert len(estimates) == 1
    applied.publish(vector_msg(0, u0))
    assert graph.spin_until(lambda: len(estimates) == 2)
    assert stamp_ns(estimates[1]) == MS
    expected.apply(u0)
    p1, v1 = expected.update(y1)
    assert_estimate(estimates[1], p1, v1)

    # A retried step: the same stamp again gets the same answer, without a second update.
    measured.publish(point_msg(MS, y1))
    assert graph.spin_until(lambda: len(estimates) == 3)
    assert stamp_ns(estimates[2]) == MS
    assert_estimate(estimates[2], p1, v1)

    # A non-finite measurement is refused; the finite one of the same stamp is still answered.
    applied.publish(vector_msg(MS, u1))
    measured.publish(point_msg(2 * MS, [math.nan, 1e-3, 2e-3]))
    graph.spin_for(WINDOW)
    assert len(estimates) == 3
    measured.publish(point_msg(2 * MS, y2))
    assert graph.spin_until(lambda: len(estimates) == 4)
    assert stamp_ns(estimates[3]) == 2 * MS
    expected.apply(u1)
    assert_estimate(estimates[3], *expected.update(y2))
    assert len(stamped(estimates, 0)) == 1


def test_observer_refuses_unverified_gains(graph: Graph) -> None:
    with pytest.raises(ros.NodeConfigError, match="verification"):
        observer_node(graph, Po_x=[1.0, 0.0, 0.0, -1.0])


def test_observer_without_gains(graph: Graph) -> None:
    with pytest.raises(ros.NodeConfigError, match="--params-file"):
        ObserverNode(context=graph.ctx, parameter_overrides=[SIM_TIME])


# ---------------------------------------------------------------------------------------------
# controller


def reference_controller(scenario) -> TrackingController:
    g = section(GAINS, "controller")
    return TrackingController(
        g["a"],
        g["b"],
        np.array([g["K_x"], g["K_y"], g["K_z"]]),
        g["u_max"],
        scenario.dt,
        gravity=scenario.gravity,
        feed_gravity=g["feed_gravity"],
        integrate_measurement=True,
    )


def controller_node(graph: Graph, path: Path = GAINS, extra: tuple = (SIM_TIME,)) -> Any:
    overrides = [*extra, *gains_parameters(path, "controller")]
    return ControllerNode(context=graph.ctx, parameter_overrides=overrides)


def test_controller_lockstep_matches_the_class_and_interpolates(graph: Graph, scenario) -> None:
    node = graph.add(controller_node(graph))
    commands = graph.inbox(Vector3Stamped, interface.GRADIENT_COMMAND)
    estimate = graph.publisher(Odometry, interface.STATE_ESTIMATE)
    measured = graph.publisher(PointStamped, interface.MEASURED_POSITION)
    reference = graph.publisher(MultiDOFJointTrajectory, interface.REFERENCE, ros.REFERENCE_QOS)
    graph.matched(estimate, measured, reference)
    expected = reference_controller(scenario)

    # Small errors: the command must stay inside u_max, or the comparison would be trivial.
    ref0 = np.array([[1.0e-3, 1.0e-3, 2.5e-3], [1e-4, -2e-4, 3e-4], [0.01, 0.02, -0.01]])
    ref2 = np.array([[1.02e-3, 0.98e-3, 2.53e-3], [3e-4, -1e-4, 1e-4], [0.03, -0.02, 0.01]])
    p0, v0, y0 = ref0[0] + [2e-6, -3e-6, 1e-6], np.array([2e-4, -1e-4, 1e-4]), ref0[0] + 1e-6
    s = 0
    reference.publish(reference_msg(s, *ref0))
    estimate.publish(odometry_msg(s, p0, v0))
    measured.publish(point_msg(s, y0))
    assert graph.spin_until(lambda: len(commands) == 1)
    assert stamp_ns(commands[0]) == s
    u0 = expected.update(p0, v0, y0, *ref0)
    assert np.all(np.abs(u0) < U_MAX) and np.all(np.abs(u0) > 1e-4)
    np.testing.assert_allclose(vec3(commands[0].vector), u0, rtol=1e-9, atol=1e-15)

    # Step 1 ms with the reference only up to 0 ms = s - 1 ms: no command until a later sample.
    s = MS
    p1, v1, y1 = ref0[0] + [4e-6, -1e-6, 3e-6], np.array([1e-4, 2e-4, -1e-4]), ref0[0] + 3e-6
    estimate.publish(odometry_msg(s, p1, v1))
    measured.publish(point_msg(s, y1))
    assert graph.spin_until(lambda: s in node.estimates and s in node.measurements)
    graph.spin_for(WINDOW)
    assert len(commands) == 1
    reference.publish(reference_msg(2 * MS, *ref2))
    assert graph.spin_until(lambda: len(commands) == 2)
    assert stamp_ns(commands[1]) == s
    mid = 0.5 * (ref0 + ref2)
    held_0, held_2 = copy.deepcopy(expected), copy.deepcopy(expected)
    u1 = expected.update(p1, v1, y1, *mid)
    np.testing.assert_allclose(vec3(commands[1].vector), u1, rtol=1e-9, atol=1e-15)
    for other in (held_0.update(p1, v1, y1, *ref0), held_2.update(p1, v1, y1, *ref2)):
        assert not np.allclose(other, u1, rtol=1e-6, atol=1e-9)  # interpolation is visible


def test_controller_refuses_paper_gains(graph: Graph) -> None:
    with pytest.raises(ros.NodeConfigError, match="LMI 38"):
        controller_node(graph, PAPER_GAINS)


def wall_time_controller(graph: Graph, input_timeout: float) -> tuple:
    """A wall-time controller with this test's inbox on its commands and publishers on its
    inputs, matched: (node, commands, estimate, measured, reference)."""
    extra = (Parameter("input_timeout", Parameter.Type.DOUBLE, input_timeout),)
    node = graph.add(controller_node(graph, extra=extra))
    commands = graph.inbox(Vector3Stamped, interface.GRADIENT_COMMAND)
    estimate = graph.publisher(Odometry, interface.STATE_ESTIMATE)
    measured = graph.publisher(PointStamped, interface.MEASURED_POSITION)
    reference = graph.publisher(MultiDOFJointTrajectory, interface.REFERENCE, ros.REFERENCE_QOS)
    graph.matched(estimate, measured, reference)
    return node, commands, estimate, measured, reference


def test_controller_wall_time_stale_reference_gives_zero(graph: Graph) -> None:
    node, commands, estimate, measured, reference = wall_time_controller(graph, 5.0)
    ref = np.array([[1.0e-3, 1.0e-3, 2.5e-3], np.zeros(3), np.zeros(3)])
    p, v = ref[0] + 2e-6, np.array([1e-4, 1e-4, 1e-4])

    def step(ref_stamp: int, *, age_ns: int = 0) -> int:
        now = graph.now_ns()
        reference.publish(reference_msg(ref_stamp if ref_stamp else now, *ref))
        measured.publish(point_msg(now - age_ns, p))
        assert graph.spin_until(
            lambda: now - age_ns in node.measurements and node.reference.newest() is not None
        )
        estimate.publish(odometry_msg(now - age_ns, p, v))
        count = len(commands)
        assert graph.spin_until(lambda: len(commands) == count + 1)
        assert stamp_ns(commands[-1]) == now - age_ns
        return now

    step(graph.now_ns() - 1_000 * MS)  # reference_timeout is 0.1 s
    np.testing.assert_allclose(vec3(commands[-1].vector), np.zeros(3), atol=0.0)
    assert "reference stale" in node.fault
    # A fresh reference: a real command (gravity feed-forward alone makes it nonzero), once
    # the estimate reaches the node within the certified delay (16 ms: a loaded machine may
    # take longer now and then, and is refused for it, as it must be).
    for _ in range(20):
        step(0)
        if "latency" not in node.fault:
            break
    assert node.fault == ""
    assert np.any(np.abs(vec3(commands[-1].vector)) > 1e-3)


def test_controller_watches_the_coil_driver_from_its_first_answer(graph: Graph) -> None:
    # Before the coil driver's first answer none of this controller's commands has been applied
    # (the driver not yet discovered): no fault. From it on, a command left unanswered
    # for coil_driver_timeout is "coil driver silent", latched, and after a reset too.
    node, commands, estimate, measured, reference = wall_time_controller(graph, 5.0)
    applied = graph.publisher(Vector3Stamped, interface.APPLIED_GRADIENT, ros.LATEST_QOS)
    graph.matched(applied)
    ref = np.array([[1.0e-3, 1.0e-3, 2.5e-3], np.zeros(3), np.zeros(3)])
    position = ref[0].copy()

    def command() -> None:
        now = graph.now_ns()
        position[0] += 1e-9  # a camera's centroid never repeats
        reference.publish(reference_msg(now, *ref))
        measured.publish(point_msg(now, position))
        assert graph.spin_until(lambda: now in node.measurements)
        count = len(commands)
        estimate.publish(odometry_msg(now, position, np.zeros(3)))
        assert graph.spin_until(lambda: len(commands) == count + 1)

    timeout = node.coil_driver_timeout_ns * 1e-9
    command()
    graph.spin_for(2 * timeout + 0.05)  # unanswered: nobody answers yet
    assert node.supervisor.ok and node.supervisor.latched is None
    applied.publish(ros.vector3_stamped(graph.now_ns(), np.zeros(3)))  # the first answer
    assert graph.spin_until(lambda: node.driver_answered)
    for _ in range(2):  # and after a reset, the watch is still on
        command()
        assert graph.spin_until(lambda: node.supervisor.latched is not None, timeout=5.0)
        assert node.supervisor.latched.cause == "coil driver silent"
        response = node.on_reset(Trigger.Request(), Trigger.Response())
        assert response.success and node.supervisor.latched is None


def test_controller_wall_time_keeps_a_measurement_that_came_after_its_estimate(
    graph: Graph,
) -> None:
    # Measurement and estimate of a frame come from two publishers, in no fixed order. Each
    # frame's estimate first here, its measurement second: the estimate waits for its frame's
    # measurement (which the supervisor must see first), and every command is a real one (the
    # controller once dropped the late measurements and zeroed for "no fresh measurement").
    node, commands, estimate, measured, reference = wall_time_controller(graph, 0.025)
    ref = np.array([[1.0e-3, 1.0e-3, 2.5e-3], np.zeros(3), np.zeros(3)])
    p = ref[0] + 2e-6
    first = graph.now_ns()
    measured.publish(point_msg(first - 10 * MS, p))
    assert graph.spin_until(lambda: first - 10 * MS in node.measurements)
    faults = []
    for k in range(8):  # frames 10 ms apart on the stamps (25 ms input timeout)
        stamp = first + k * 10 * MS
        reference.publish(reference_msg(graph.now_ns(), *ref))
        assert graph.spin_until(lambda: node.reference.newest() is not None)
        count = len(commands)
        estimate.publish(odometry_msg(stamp, p, np.zeros(3)))
        assert graph.spin_until(lambda stamp=stamp: node.waiting is not None)
        assert len(commands) == count  # not before the supervisor has seen its measurement
        measured.publish(point_msg(stamp, p + k * 1e-9))  # a camera's centroid never repeats
        assert graph.spin_until(lambda count=count: len(commands) == count + 1)
        faults.append(node.fault)
    # (a loaded machine may refuse one for its latency, never for a missing measurement)
    assert not any("no fresh measurement" in f for f in faults), faults
    assert len(node.measurements) <= 2


def test_controller_wall_time_refuses_latency_beyond_the_certified_delay(graph: Graph) -> None:
    node, commands, estimate, measured, reference = wall_time_controller(graph, 5.0)
    assert node.certified_delay == pytest.approx(16e-3)  # config/gains.yaml
    ref = np.array([[1.0e-3, 1.0e-3, 2.5e-3], np.zeros(3), np.zeros(3)])
    stamp = graph.now_ns() - 50 * MS  # 50 ms old, far beyond 16 ms
    reference.publish(reference_msg(graph.now_ns(), *ref))
    measured.publish(point_msg(stamp, ref[0]))
    assert graph.spin_until(lambda: stamp in node.measurements)
    estimate.publish(odometry_msg(stamp, ref[0], np.zeros(3)))
    assert graph.spin_until(lambda: len(commands) == 1)
    np.testing.assert_allclose(vec3(commands[-1].vector), np.zeros(3), atol=0.0)
    assert "latency beyond the certified delay" in node.fault
    assert node.count["late_estimates"] == 1


def test_controller_refuses_a_latency_above_the_certified_one(graph: Graph) -> None:
    with pytest.raises(ros.NodeConfigError, match="max_latency"):
        controller_node(graph, extra=(Parameter("max_latency", Parameter.Type.DOUBLE, 0.05),))


# ---------------------------------------------------------------------------------------------
# plant_simulator


def plant_node(graph: Graph, *extra: Parameter) -> PlantSimulator:
    overrides = [
        Parameter("min_subscribers", Parameter.Type.INTEGER, 0),
        Parameter("start_delay", Parameter.Type.DOUBLE, 0.0),
        Parameter("retry_period", Parameter.Type.DOUBLE, 0.05),
        Parameter("clock_period", Parameter.Type.DOUBLE, 0.0),  # /clock with every step
        *extra,
    ]
    return PlantSimulator(context=graph.ctx, parameter_overrides=overrides)


def test_plant_lockstep_steps_and_retries(graph: Graph, scenario) -> None:
    truths = graph.inbox(Odometry, interface.GROUND_TRUTH)
    measurements = graph.inbox(PointStamped, interface.MEASURED_POSITION)
    clocks = graph.inbox(Clock, interface.CLOCK, ros.CLOCK_QOS)
    applied = graph.publisher(Vector3Stamped, interface.APPLIED_GRADIENT)
    graph.add(plant_node(graph))
    graph.matched(applied)

    def clock_at(ns: int) -> bool:
        return any(ros.stamp_to_ns(c.clock) == ns for c in clocks)

    assert graph.spin_until(lambda: clock_at(0) and stamped(truths, 0) and stamped(measurements, 0))
    truth0, y0 = stamped(truths, 0)[0], stamped(measurements, 0)[0]
    assert truth0.header.frame_id == interface.VESSEL_FRAME
    assert y0.header.frame_id == interface.VESSEL_FRAME
    np.testing.assert_allclose(vec3(truth0.pose.pose.position), scenario.position0, rtol=1e-12)
    np.testing.assert_allclose(vec3(truth0.twist.twist.linear), scenario.velocity0, atol=1e-15)
    noise = vec3(y0.point) - scenario.position0
    assert np.all(np.abs(noise) <= 10.0 * scenario.noise_std)

    u = np.array([0.03, -0.02, 0.05])
    applied.publish(vector_msg(0, u))
    assert graph.spin_until(lambda: clock_at(MS) and stamped(truths, MS))
    robot = load_robot(CONFIG / "robot.yaml")  # the robot the node simulates
    expected = MicrorobotPlant(
        robot.a, robot.b, scenario.dt, position0=scenario.position0, velocity0=scenario.velocity0
    )
    w, _ = ScenarioSignals(scenario).window(0, 1)
    expected.step(u, w[0])
    truth1 = stamped(truths, MS)[0]
    np.testing.assert_allclose(vec3(truth1.pose.pose.position), expected.position, rtol=1e-12)
    np.testing.assert_allclose(vec3(truth1.twist.twist.linear), expected.velocity, rtol=1e-12)
    assert not np.allclose(expected.velocity, scenario.velocity0)

    # Answers with the wrong stamp do not advance it; with no answer, step 1 is published again.
    applied.publish(vector_msg(0, u))
    applied.publish(vector_msg(5 * MS, u))
    assert graph.spin_until(
        lambda: len(stamped(truths, MS)) >= 3 and len(stamped(measurements, MS)) >= 3
    )
    assert all(stamp_ns(m) <= MS for m in truths)
    for again in stamped(truths, MS)[1:]:
        assert vec3(again.pose.pose.position).tolist() == vec3(truth1.pose.pose.position).tolist()

    applied.publish(vector_msg(MS, np.zeros(3)))
    assert graph.spin_until(lambda: stamped(truths, 2 * MS))


def test_plant_lockstep_republishes_the_clock_with_a_waiting_step(graph: Graph) -> None:
    # /clock every 10 ms of sim time; the graph stops answering at step 3 (as it does after a
    # bag's last reference sample): the clock must still reach 3 ms, with the step published
    # again, or a player waiting for the clock to pass its last sample never ends
    clocks = graph.inbox(Clock, interface.CLOCK, ros.CLOCK_QOS)
    measurements = graph.inbox(PointStamped, interface.MEASURED_POSITION)
    applied = graph.publisher(Vector3Stamped, interface.APPLIED_GRADIENT)
    graph.add(plant_node(graph, Parameter("clock_period", Parameter.Type.DOUBLE, 0.01)))
    graph.matched(applied)
    for k in range(3):
        assert graph.spin_until(lambda k=k: stamped(measurements, k * MS))
        applied.publish(vector_msg(k * MS, np.zeros(3)))
    assert graph.spin_until(
        lambda: (
            any(ros.stamp_to_ns(c.clock) == 3 * MS for c in clocks)
            and len(stamped(measurements, 3 * MS)) >= 2
        )  # published again, with the clock
    )
    # every clock off the 10 ms grid is that of a step published again (the test itself may
    # have been slow to answer steps 1 and 2)
    for stamp in {ros.stamp_to_ns(c.clock) for c in clocks} - {0}:
        assert len(stamped(measurements, stamp)) >= 2, stamp


def test_plant_realtime_world_keeps_wall_time_and_answers_count(
    graph: Graph, tmp_path: Path
) -> None:
    """Real time: the physics advances a step per period of wall time whether or not anyone
    answers; measurements are stamped on the step grid; a gradient that answers the step's own
    measurement before the next step counts as on time, a missing one as late."""
    measurements = graph.inbox(PointStamped, interface.MEASURED_POSITION, ros.LATEST_QOS)
    applied = graph.publisher(Vector3Stamped, interface.APPLIED_GRADIENT, ros.LATEST_QOS)
    latency_file = tmp_path / "latency.json"
    node = graph.add(
        plant_node(
            graph,
            Parameter("mode", Parameter.Type.STRING, "realtime"),
            Parameter("latency_file", Parameter.Type.STRING, str(latency_file)),
        )
    )
    graph.matched(applied)
    answered: set[int] = set()

    def answer_some() -> bool:
        # answer every measurement seen so far, but only those of even steps
        for m in list(measurements):
            stamp = stamp_ns(m)
            if stamp not in answered and ((stamp - node.t0_ns) // MS) % 2 == 0:
                answered.add(stamp)
                applied.publish(vector_msg(stamp, np.zeros(3)))
        return node.k >= 400

    start = time.monotonic()
    assert graph.spin_until(answer_some, timeout=10.0)
    elapsed = time.monotonic() - start
    steps = node.k
    # the answers sent are on their way to the plant: let them arrive (under load they lag)
    graph.spin_until(lambda: len(node.all_latencies) >= len(answered), timeout=5.0)
    node.before_exit()
    # the world kept wall time: about a step a millisecond since it started
    assert 400 <= steps <= 1000 * elapsed + 50
    stamps = np.array([stamp_ns(m) for m in measurements])
    assert np.all((stamps - node.t0_ns) % MS == 0) and np.all(np.diff(stamps) > 0)
    record = json.loads(latency_file.read_text())
    assert record["mode"] == "realtime" and record["steps"] == node.k
    assert record["on_time"] + record["late"] == record["steps"]
    assert record["late"] >= record["steps"] // 2 - 5  # the odd steps were never answered
    assert record["measurements"] == node.published >= len(measurements)
    # one latency per answer received: the plant's keep-last-1 subscription drops an answer a
    # newer one overtook (this test answers in bursts, as often as its spin loop comes round),
    # and the last few may still be in flight at shutdown
    assert len(answered) // 2 <= len(record["latencies_s"]) <= len(answered)
    assert len(answered) >= 20


def test_plant_realtime_camera_exposes_a_frame_every_period(graph: Graph, tmp_path: Path) -> None:
    """Real time with a 100 Hz camera: the physics steps at 1 kHz, frames (measurement and
    truth) go out every 10 ms on the step grid, and every frame interval that ended is on time
    (answered before the next exposure) or late."""
    measurements = graph.inbox(PointStamped, interface.MEASURED_POSITION, ros.LATEST_QOS)
    truths = graph.inbox(Odometry, interface.GROUND_TRUTH, ros.LATEST_QOS)
    applied = graph.publisher(Vector3Stamped, interface.APPLIED_GRADIENT, ros.LATEST_QOS)
    latency_file = tmp_path / "latency.json"
    node = graph.add(
        plant_node(
            graph,
            Parameter("mode", Parameter.Type.STRING, "realtime"),
            Parameter("camera_rate", Parameter.Type.DOUBLE, 100.0),
            Parameter("latency_file", Parameter.Type.STRING, str(latency_file)),
        )
    )
    graph.matched(applied)
    answered: set[int] = set()

    def answer_all() -> bool:
        for m in list(measurements):
            stamp = stamp_ns(m)
            if stamp not in answered:
                answered.add(stamp)
                applied.publish(vector_msg(stamp, np.zeros(3)))
        return node.k >= 500

    assert graph.spin_until(answer_all, timeout=10.0)
    graph.spin_until(lambda: len(node.all_latencies) >= len(answered), timeout=5.0)
    node.before_exit()
    stamps = np.array([stamp_ns(m) for m in measurements])
    assert len(stamps) >= 20
    assert np.all((stamps - node.t0_ns) % (10 * MS) == 0) and np.all(np.diff(stamps) > 0)
    assert {stamp_ns(t) for t in truths} <= set((node.t0_ns + 10 * MS * np.arange(node.k)).tolist())
    record = json.loads(latency_file.read_text())
    assert record["camera_rate_hz"] == 100.0
    assert record["on_time"] + record["late"] == node.k // 10
    assert record["measurements"] == node.published <= node.k // 10 + 1


def test_plant_in_the_phantom_latches_markers_and_holds_the_wall(graph: Graph, scenario) -> None:
    phantom = load_phantom(CONFIG / "vessel_phantom.yaml")
    truths = graph.inbox(Odometry, interface.GROUND_TRUTH)
    diagnostics = graph.inbox(DiagnosticArray, interface.DIAGNOSTICS, ros.DIAGNOSTICS_QOS)
    applied = graph.publisher(Vector3Stamped, interface.APPLIED_GRADIENT)
    graph.add(
        plant_node(
            graph,
            Parameter("phantom_file", Parameter.Type.STRING, str(CONFIG / "vessel_phantom.yaml")),
        )
    )
    # A subscriber that joins late still gets the phantom (transient local, published once).
    graph.spin_for(0.3)
    markers = graph.inbox(MarkerArray, interface.VESSEL_MARKERS, ros.MARKERS_QOS)
    assert graph.spin_until(lambda: len(markers) == 1)
    array = markers[0].markers
    assert array[0].action == Marker.DELETEALL
    kinds = {m.ns: m.type for m in array[1:]}
    assert kinds == {
        "lumen": Marker.CYLINDER,
        "joints": Marker.SPHERE,
        "centerline": Marker.LINE_STRIP,
        "labels": Marker.TEXT_VIEW_FACING,
    }
    assert all(m.header.frame_id == interface.VESSEL_FRAME for m in array)
    assert {m.text for m in array if m.ns == "labels"} == set(phantom.branches)
    assert len({m.id for m in array}) == len(array)
    joints = [m for m in array if m.ns == "joints"]
    radii = np.concatenate([phantom.branch(b).radii for b in phantom.branches])
    np.testing.assert_allclose(sorted(m.scale.x for m in joints), sorted(2 * radii))

    # Full force along -y: the robot ends on the trunk's wall, never through it.
    robot = load_robot(CONFIG / "robot.yaml")
    graph.matched(applied)
    push = np.array([0.0, -robot.u_max, 0.0])
    for k in range(300):
        assert graph.spin_until(lambda k=k: stamped(truths, k * MS)), k
        applied.publish(vector_msg(k * MS, push))
    assert graph.spin_until(lambda: stamped(truths, 300 * MS))
    positions = np.array([vec3(m.pose.pose.position) for m in truths])
    clearance = -phantom.signed_distance(positions) - robot.radius
    assert clearance.min() >= -1e-12
    assert clearance[-1] <= 1e-9  # resting on the wall
    assert graph.spin_until(
        lambda: any(
            kv.key == "wall_contacts" and int(kv.value) >= 1
            for d in diagnostics
            for st in d.status
            for kv in st.values
        ),
        timeout=3.0,
    )


def test_plant_refuses_a_start_outside_the_phantom(graph: Graph, tmp_path: Path) -> None:
    narrow = tmp_path / "narrow.yaml"
    narrow.write_text(
        "frame: vessel\nsegments:\n  - name: tube\n    parent: null\n"
        "    points: [[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]]\n    radii: [1.0e-4, 1.0e-4]\n"
    )
    with pytest.raises(ros.NodeConfigError, match="phantom_file: the robot .* does not fit"):
        plant_node(graph, Parameter("phantom_file", Parameter.Type.STRING, str(narrow)))


def test_plant_lockstep_refuses_sim_time(graph: Graph) -> None:
    with pytest.raises(ros.NodeConfigError, match="use_sim_time"):
        plant_node(graph, SIM_TIME, Parameter("mode", Parameter.Type.STRING, "lockstep"))


def test_parameters_cannot_change_at_run_time_and_a_set_is_refused(graph: Graph) -> None:
    # Every node reads its parameters once, at start: a set at run time is refused, not
    # accepted and ignored.
    driver = graph.add(CoilDriver(context=graph.ctx, parameter_overrides=[GRADIENT_ONLY]))
    results = driver.set_parameters(
        [
            Parameter("u_max", Parameter.Type.DOUBLE, 100.0),
            Parameter("command_timeout", Parameter.Type.DOUBLE, 10.0),
        ]
    )
    assert [r.successful for r in results] == [False, False]
    assert all("read-only" in r.reason for r in results)
    assert driver.get_parameter("command_timeout").value == 0.02
    assert driver.u_max == pytest.approx(U_MAX)


# ---------------------------------------------------------------------------------------------
# exit codes of the processes


@pytest.mark.parametrize(
    ("node", "args", "named"),
    [
        ("coil_driver", ["-p", "saturation:=bogus"], "saturation"),
        ("observer", [], "--params-file"),
        ("controller", ["--params-file", str(PAPER_GAINS)], "LMI 38"),
        ("plant_simulator", ["-p", "scenario_file:=/nonexistent.yaml"], "/nonexistent.yaml"),
        ("coil_driver", ["-p", "command_timeout:=-1.0"], "command_timeout"),
        # issue 15: bounds from physics, and rclpy's own type check as one line
        ("coil_driver", ["-p", "u_max:=100.0"], "u_max"),
        ("coil_driver", ["-p", "command_timeout:=10.0"], "command_timeout"),
        ("coil_driver", ["-p", "max_latency:=0.02", "-p", "command_timeout:=0.5"], "0.12"),
        ("observer", ["-p", "use_sim_time:=maybe"], "use_sim_time"),
    ],
    ids=[
        "bad-saturation",
        "no-gains",
        "paper-gains",
        "no-scenario",
        "negative-timeout",
        "u_max-beyond-the-robot",
        "timeout-of-10-s",
        "timeout-beyond-the-certified-delay",
        "use_sim_time-maybe",
    ],
)
def test_bad_configuration_exits_2(
    ros_env: dict[str, str], node: str, args: list[str], named: str
) -> None:
    result = subprocess.run(
        [sys.executable, "-m", f"microrobot_control.nodes.{node}", "--ros-args", *args],
        cwd=REPO,
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = result.stderr.strip().splitlines()
    assert result.returncode == ros.EXIT_CONFIG, result.stderr
    assert "Traceback" not in result.stderr
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"{node}: error:")
    assert named in lines[0]


# ---------------------------------------------------------------------------------------------
# falcon_joystick (emulated Falcon, scripted operator)


def test_falcon_joystick_streams_a_bounded_reference_and_survives_an_unplug(graph: Graph) -> None:
    references = graph.inbox(MultiDOFJointTrajectory, interface.REFERENCE, ros.REFERENCE_QOS)
    poses = graph.inbox(PoseStamped, interface.FALCON_POSE, ros.INPUT_QOS)
    buttons = graph.inbox(Joy, interface.FALCON_BUTTONS, ros.INPUT_QOS)
    diagnostics = graph.inbox(DiagnosticArray, interface.DIAGNOSTICS, ros.DIAGNOSTICS_QOS)
    from diagnostic_msgs.msg import DiagnosticStatus

    states = graph.inbox(DiagnosticStatus, interface.FALCON_STATE, ros.LATCHED_QOS)
    node = graph.add(
        FalconJoystick(
            context=graph.ctx,
            parameter_overrides=[
                Parameter("emulated_unplug_at", Parameter.Type.DOUBLE, 1.5),
                Parameter("emulated_unplug_for", Parameter.Type.DOUBLE, 0.6),
                Parameter("retry_period", Parameter.Type.DOUBLE, 0.1),
                Parameter("duration", Parameter.Type.DOUBLE, 3.5),
                # stream once this test's subscriptions matched, not while discovery runs
                # (on a loaded machine it took seconds, and the poses counted below with it)
                Parameter("min_subscribers", Parameter.Type.INTEGER, 1),
            ],
        )
    )
    assert graph.spin_until(lambda: node.done, timeout=20.0)
    graph.spin_for(0.5)  # what the last cycles published is still on its way
    assert len(poses) > 100 and len(buttons) > 100
    assert all(m.header.frame_id == interface.FALCON_FRAME for m in poses[:10])
    assert all(len(b.buttons) == 4 for b in buttons[:10])
    p = np.array([vec3(m.points[0].transforms[0].translation) for m in references])
    v = np.array([vec3(m.points[0].velocities[0].linear) for m in references])
    a = np.array([vec3(m.points[0].accelerations[0].linear) for m in references])
    t_ns = np.array([stamp_ns(m) for m in references])
    t = t_ns * 1e-9
    assert np.all(np.diff(t) > 0)
    # Stamped on the loop's 1 ms deadline grid; a cycle the machine did not run is a longer
    # step, and p, v, a agree with the stamps (derivative_consistency's docstring: order 1
    # when they do not). The quadrature rules are held to intervals where their own error is
    # small: up to 20 ms for the position (corrected trapezoid, (omega h)^4 / 720 = 2e-6), the
    # regular 1 ms steps for the velocity (trapezoid); this test's own executor thread stalls
    # the loop for 100 ms and more at times, where the rules alone reach 1 % and 10 %.
    assert np.all(np.diff(t_ns) % MS == 0)
    assert (np.diff(t_ns) // MS - 1).sum() == node.count["missed_cycles"]
    assert derivative_consistency(t_ns, p, v, a, max_interval_s=0.02).position < 1e-3
    assert derivative_consistency(t_ns, p, v, a, max_interval_s=1e-3).velocity < 1e-2
    # Bounded by the filter's limits (from the force limit), smooth, and it starts at the robot.
    assert np.linalg.norm(v, axis=1).max() <= node.filter.v_max * (1 + 1e-9)
    assert np.linalg.norm(a, axis=1).max() <= node.filter.a_max * (1 + 1e-9)
    np.testing.assert_allclose(p[0], load_scenario(CONFIG / "scenario_paper.yaml").position0)
    # No jump, whatever the interval: each step within the filter's speed limit over its own
    # interval (a fixed 0.1 mm failed on a loaded machine, where a 13 ms stall at the speed
    # limit is 0.22 mm; the jump this guards against was 1.8 mm). 1 % for the velocity's
    # excursion inside a step: the filter enforces its limits at the step's ends.
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert np.all(step <= node.filter.v_max * np.diff(t_ns) * 1e-9 * 1.01 + 1e-12)
    # Unplugged from 1.5 to about 2.1 s: the reference kept coming, on the filter's hold. Every
    # step of the gap is the filter's exact linear step, over its own interval, toward one
    # target held throughout, so it comes to rest there (the filter is stable). The target is
    # solved from each pair of samples (s' = Phi(dt) s + Gamma(dt) x, least squares per axis).
    # 1 nm: float rounding is some 1e-18 m here, and a reference that kept following the
    # operator moves its target with the operator (0.5 mm for a 1 mm, 0.3 Hz sway). (Comparing
    # the speed at the gap's ends assumed a cruising operator; one turning at the unplug sped
    # up again toward the target, 22 -> 26 um/s, and failed.)
    gap = np.flatnonzero((t > t[0] + 1.55) & (t < t[0] + 2.05))
    assert gap.size > 50
    targets = []
    for k in gap[:-1]:
        phi, gamma = discretize(node.filter.bandwidth, (t_ns[k + 1] - t_ns[k]) * 1e-9)
        before = np.stack([p[k], v[k], a[k]])  # rows p, v, a; one column per axis
        after = np.stack([p[k + 1], v[k + 1], a[k + 1]])
        targets.append(gamma @ (after - phi @ before) / (gamma @ gamma))
    targets = np.array(targets)
    assert np.abs(targets - targets[0]).max() < 1e-9, np.abs(targets - targets[0]).max()
    assert node.session.count["lost"] == 1 and node.session.count["reconnects"] == 1
    # Back, the device was paused: the reference held until the (emulated) operator pressed
    # the engage button 0.5 s later, and it went on from where it was, without a jump.
    assert node.session.count["re_engaged"] == 1
    sequence = [st.message for st in states]
    seen = [m for k, m in enumerate(sequence) if k == 0 or m != sequence[k - 1]]
    assert seen[-4:] == ["ENABLED", "FAULT", "PAUSED", "ENABLED"], seen
    assert all(kv.key in ("is_homed", "is_busy") for st in states for kv in st.values)

    def said(message: str) -> bool:
        return any(message in st.message for d in diagnostics for st in d.status)

    assert said("device lost: emulated device unplugged")
    assert any(
        kv.key == "rate_hz" and float(kv.value) > 100.0
        for d in diagnostics
        for st in d.status
        for kv in st.values
    )


def test_falcon_joystick_without_firmware_file_for_a_real_device(graph: Graph, tmp_path) -> None:
    with pytest.raises(ros.NodeConfigError, match="firmware_file: .*no such file"):
        FalconJoystick(
            context=graph.ctx,
            parameter_overrides=[
                Parameter("device", Parameter.Type.STRING, "falcon"),
                Parameter("firmware_file", Parameter.Type.STRING, str(tmp_path / "none.bin")),
            ],
        )


# ---------------------------------------------------------------------------------------------
# config/nodes.yaml against the nodes' declarations


@pytest.mark.parametrize("name", ["plant_simulator", "observer", "controller", "coil_driver"])
def test_every_parameter_of_nodes_yaml_is_declared_by_its_node(
    graph: Graph, name: str, assert_declares_nodes_yaml
) -> None:
    """rclpy ignores a parameter-file entry that no node declares, so a misspelt key in
    config/nodes.yaml would pass silently: each must be one its node declares, of its type."""
    build = {
        "plant_simulator": lambda: plant_node(graph),
        "observer": lambda: observer_node(graph),
        "controller": lambda: controller_node(graph),
        "coil_driver": lambda: CoilDriver(
            context=graph.ctx, parameter_overrides=[SIM_TIME, GRADIENT_ONLY]
        ),
    }
    assert_declares_nodes_yaml(graph.add(build[name]()), name)


def test_fresh_domains_do_not_repeat_until_every_safe_domain_was_used() -> None:
    """A graph never lands in the domain of one of the graphs just before it."""
    from conftest import _SAFE_DOMAINS, SUITE_DOMAIN

    n = len(_SAFE_DOMAINS)
    drawn = [fresh_domain() for _ in range(n + 1)]
    assert len(set(drawn[:n])) == n and drawn[n] == drawn[0]
    assert all(1 <= d <= 101 or 215 <= d <= 232 for d in drawn)
    assert SUITE_DOMAIN not in {str(d) for d in drawn}
