"""bag_player and bag_recorder: in-process with a private rclpy context, and as processes."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from builtin_interfaces.msg import Time
from conftest import fresh_domain
from geometry_msgs.msg import PointStamped, PoseStamped
from nav_msgs.msg import Odometry
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import MultiDOFJointTrajectory

from microrobot_control import bags, interface, ros
from microrobot_control.bags import RawBagWriter
from microrobot_control.nodes.bag_player import BagPlayer
from microrobot_control.nodes.bag_recorder import BagRecorder

REPO = Path(__file__).resolve().parents[1]
SPIN_TIMEOUT = 20.0  # [s] wall: only ever reached when something is broken


def _domain_env() -> dict[str, str]:
    return {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_DOMAIN_ID": str(fresh_domain()),
    }


@pytest.fixture
def ctx(monkeypatch: pytest.MonkeyPatch) -> Iterator[rclpy.context.Context]:
    """A private rclpy context in a domain of its own, discovery on this host only."""
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    for key, value in _domain_env().items():
        monkeypatch.setenv(key, value)
    context = rclpy.context.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


def spin_until(executor, condition: Callable[[], bool], timeout: float = SPIN_TIMEOUT) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.01)
    return True


def spin_for(executor, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)


def make_reference_bag(path: Path, n: int, t0_ns: int, dt_ns: int, *, poses: int = 0) -> tuple:
    t = t0_ns + np.arange(n, dtype=np.int64) * dt_ns
    rng = np.random.default_rng(1)
    p, v, a = (rng.normal(0, 1e-3, (n, 3)) for _ in range(3))
    bags.write_reference_bag(path, t, p, v, a)
    if poses:
        # Add falcon/pose to the same bag: rewrite it with a second topic.
        raw = bags.read_raw(path, "reference", bags.REFERENCE_TYPE)
        combined = path.with_name(path.name + "_with_pose")
        with RawBagWriter(combined) as bag:
            bag.add_topic("/reference", bags.REFERENCE_TYPE)
            bag.add_topic("/falcon/pose", "geometry_msgs/msg/PoseStamped")
            for log, data in zip(raw.log_ns, raw.data, strict=True):
                bag.write("/reference", int(log), data)
            for k in range(poses):
                pose = PoseStamped()
                ns = int(t0_ns + k * 2 * dt_ns + dt_ns // 2)
                pose.header.stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
                pose.header.frame_id = "falcon"
                pose.pose.position.x = float(k)
                bag.write("/falcon/pose", ns, serialize_message(pose))
        path = combined
    return path, t, p


class Probe(Node):
    """Publishes /clock and collects what the player publishes."""

    def __init__(self, context) -> None:
        super().__init__("probe", context=context)
        self.clock_pub = self.create_publisher(Clock, interface.CLOCK, ros.CLOCK_QOS)
        self.references: list[tuple[int, tuple[float, float, float]]] = []
        self.poses: list[tuple[int, float]] = []
        self.ref_sub = self.create_subscription(
            MultiDOFJointTrajectory, interface.REFERENCE, self.on_reference, ros.REFERENCE_QOS
        )
        self.pose_sub = self.create_subscription(
            PoseStamped, interface.FALCON_POSE, self.on_pose, ros.CHAIN_QOS
        )

    def on_reference(self, msg: MultiDOFJointTrajectory) -> None:
        tr = msg.points[0].transforms[0].translation
        self.references.append((ros.stamp_to_ns(msg.header.stamp), (tr.x, tr.y, tr.z)))

    def on_pose(self, msg: PoseStamped) -> None:
        self.poses.append((ros.stamp_to_ns(msg.header.stamp), msg.pose.position.x))

    def tick(self, ns: int) -> None:
        self.clock_pub.publish(Clock(clock=ros.ns_to_stamp(ns)))


@contextlib.contextmanager
def sim_player(ctx, path: Path):
    """A sim-mode player of ``path`` (start_time 2 s, look-ahead 50 ms, no linger) and a probe,
    on one executor; yields (player, probe, executor) and tears all three down."""
    player = BagPlayer(
        context=ctx,
        parameter_overrides=[
            Parameter("bag", value=str(path)),
            Parameter("start_time", value=2.0),
            Parameter("lookahead", value=0.05),
            Parameter("linger", value=0.0),
        ],
    )
    probe = Probe(ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(player)
    executor.add_node(probe)
    try:
        yield player, probe, executor
    finally:
        executor.shutdown()
        player.destroy_node()
        probe.destroy_node()


def test_player_sim_mode_follows_clock_with_lookahead(ctx, tmp_path: Path) -> None:
    # 100 samples 10 ms apart, recorded from 5.0 s on; replayed from start_time 2.0 s.
    path, t, p = make_reference_bag(tmp_path / "ref", 100, 5_000_000_000, 10_000_000, poses=5)
    with sim_player(ctx, path) as (player, probe, executor):
        assert spin_until(
            executor,
            lambda: (
                probe.clock_pub.get_subscription_count() >= 1
                and probe.ref_sub.get_publisher_count() >= 1
                and probe.pose_sub.get_publisher_count() >= 1
            ),
        )
        spin_for(executor, 0.2)
        assert probe.references == []  # nothing before the first /clock

        def received(n: int) -> bool:
            return len(probe.references) >= n

        offset = 2_000_000_000 - 5_000_000_000
        probe.tick(2_000_000_000)  # -> samples re-stamped 2.00 .. 2.05 s
        assert spin_until(executor, lambda: received(6))
        spin_for(executor, 0.3)
        assert len(probe.references) == 6
        probe.tick(2_500_000_000)  # -> up to 2.55 s
        assert spin_until(executor, lambda: received(56))
        spin_for(executor, 0.3)
        assert len(probe.references) == 56
        assert not player.done
        probe.tick(2_000_000_000)  # an older clock changes nothing
        spin_for(executor, 0.2)
        assert len(probe.references) == 56
        probe.tick(3_000_000_000)  # past the last sample (2.99 s): all, then done
        assert spin_until(executor, lambda: received(100) and player.done)
        stamps = [s for s, _ in probe.references]
        assert stamps == [int(x) + offset for x in t]  # re-stamped by one offset, in order
        assert np.array_equal(np.array([v for _, v in probe.references]), p)  # values as recorded
        # falcon/pose replayed too, shifted by the same offset.
        assert probe.poses == [
            (5_000_000_000 + k * 20_000_000 + 5_000_000 + offset, float(k)) for k in range(5)
        ]
        assert player.next == 105


def test_player_sim_mode_bridges_gaps_longer_than_the_lookahead(ctx, tmp_path: Path) -> None:
    # Samples 100 ms apart, look-ahead 50 ms: the next sample past the horizon still goes out,
    # or a controller interpolating at t would wait for it forever (a recorded host-loop stall).
    path, t, _ = make_reference_bag(tmp_path / "gaps", 10, 5_000_000_000, 100_000_000)
    with sim_player(ctx, path) as (player, probe, executor):
        assert spin_until(
            executor,
            lambda: (
                probe.clock_pub.get_subscription_count() >= 1
                and probe.ref_sub.get_publisher_count() >= 1
            ),
        )
        probe.tick(2_000_000_000)  # horizon 2.05 s: 2.0 s, and 2.1 s beyond it
        assert spin_until(executor, lambda: len(probe.references) >= 2)
        spin_for(executor, 0.3)
        assert [s for s, _ in probe.references] == [2_000_000_000, 2_100_000_000]
        probe.tick(2_060_000_000)  # horizon 2.11 s: 2.2 s goes out
        assert spin_until(executor, lambda: len(probe.references) >= 3)
        spin_for(executor, 0.2)
        assert len(probe.references) == 3


def test_player_wall_mode_stamps_with_node_clock(ctx, tmp_path: Path) -> None:
    path, t, p = make_reference_bag(tmp_path / "ref", 20, 0, 10_000_000)
    player = BagPlayer(
        context=ctx,
        parameter_overrides=[
            Parameter("bag", value=str(path)),
            Parameter("mode", value="wall"),
            Parameter("rate", value=4.0),
            Parameter("linger", value=0.0),
            Parameter("min_subscribers", value=1),
        ],
    )
    probe = Probe(ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(player)
    executor.add_node(probe)
    try:
        before = time.time_ns()
        assert spin_until(executor, lambda: len(probe.references) == 20 and player.done)
        after = time.time_ns()
        stamps = np.array([s for s, _ in probe.references])
        # each stamped with the instant it stands for, on the node (system) clock, not the
        # bag's: the recorded 10 ms at rate 4; sent up to the look-ahead (50 ms) before it
        assert np.all(np.diff(stamps) == 10_000_000 // 4)
        assert before <= stamps[0] and stamps[-1] <= after + 50_000_000
        assert np.array_equal(np.array([v for _, v in probe.references]), p)
    finally:
        executor.shutdown()
        player.destroy_node()
        probe.destroy_node()


def test_player_rejects_bad_parameters(ctx, tmp_path: Path) -> None:
    path, _, _ = make_reference_bag(tmp_path / "ref", 3, 0, 10_000_000)
    cases = [
        ([Parameter("bag", value="")], "parameter bag is required"),
        ([Parameter("bag", value=str(path)), Parameter("mode", value="x")], "mode"),
        ([Parameter("bag", value=str(path)), Parameter("rate", value=0.0)], "rate"),
        ([Parameter("bag", value=str(path)), Parameter("lookahead", value=-1.0)], "lookahead"),
        ([Parameter("bag", value=str(path)), Parameter("linger", value="long")], "linger"),
    ]
    for overrides, match in cases:
        with pytest.raises(ros.NodeConfigError, match=match):
            BagPlayer(context=ctx, parameter_overrides=overrides)


def test_drain_takes_what_the_subscriptions_hold_after_a_stop(ctx, tmp_path: Path) -> None:
    # What run() does on SIGINT before closing the bag: samples already delivered (acked, in
    # the reader's history) but not yet taken are written, none lost.
    recorder = BagRecorder(
        context=ctx,
        parameter_overrides=[
            Parameter("out", value=str(tmp_path / "rec")),
            Parameter("topics", value=["measured_position"]),
        ],
    )
    source = Node("source", context=ctx)
    pub = source.create_publisher(PointStamped, interface.MEASURED_POSITION, ros.CHAIN_QOS)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(recorder)
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() >= 1)
        n = 300
        for k in range(n):
            msg = PointStamped()
            msg.header.stamp = ros.ns_to_stamp(1_000_000 * (k + 1))
            pub.publish(msg)
        assert pub.wait_for_all_acked(Duration(seconds=10))
        assert recorder.received == 0  # nothing taken yet: the executor did not spin
        assert ros.drain(executor, [recorder], timeout_s=20.0) == n
        assert recorder.received == n
    finally:
        executor.shutdown()
        recorder.close()
        recorder.destroy_node()
        source.destroy_node()


def test_recorder_writes_a_session(ctx, tmp_path: Path) -> None:
    out = tmp_path / "rec"
    topics = ["measured_position", "ground_truth", "/clock", "reference", "gradient_command"]
    recorder = BagRecorder(
        context=ctx,
        parameter_overrides=[
            Parameter("out", value=str(out)),
            Parameter("topics", value=topics),
        ],
    )
    source = Node("source", context=ctx)
    meas_pub = source.create_publisher(PointStamped, interface.MEASURED_POSITION, ros.CHAIN_QOS)
    truth_pub = source.create_publisher(Odometry, interface.GROUND_TRUTH, ros.CHAIN_QOS)
    # (CHAIN_QOS's depth for the clock too: this test publishes in a burst, the plant does not.)
    clock_pub = source.create_publisher(Clock, interface.CLOCK, ros.CHAIN_QOS)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(recorder)
    executor.add_node(source)
    n = 25
    try:
        assert spin_until(
            executor,
            lambda: all(
                pub.get_subscription_count() >= 1 for pub in (meas_pub, truth_pub, clock_pub)
            ),
        )
        before = time.time_ns()
        sent: list[tuple[int, int]] = []  # around each measurement's publish, wall clock
        for k in range(n):
            ns = 1_000_000 * k
            stamp = ros.ns_to_stamp(ns)
            meas = PointStamped()
            meas.header.stamp = stamp
            meas.point.x = k * 1e-6
            t_before = time.time_ns()
            meas_pub.publish(meas)
            sent.append((t_before, time.time_ns()))
            truth = Odometry()
            truth.header.stamp = stamp
            truth.pose.pose.position.y = -k * 1e-6
            truth.twist.twist.linear.z = k * 1e-3
            truth_pub.publish(truth)
            clock_pub.publish(Clock(clock=stamp))
        assert spin_until(
            executor,
            lambda: (
                recorder.counts
                == {
                    "/measured_position": n,
                    "/ground_truth": n,
                    "/clock": n,
                    "/reference": 0,
                    "/gradient_command": 0,
                }
            ),
        )
        after = time.time_ns()
        recorder.before_exit()
        recorder.before_exit()  # idempotent
    finally:
        executor.shutdown()
        recorder.destroy_node()
        source.destroy_node()

    session = bags.read_session(out)
    assert session.measured_position.stamp_ns.tolist() == [1_000_000 * k for k in range(n)]
    assert session.measured_position["position"][:, 0].tolist() == [k * 1e-6 for k in range(n)]
    assert session.ground_truth["position"][:, 1].tolist() == [-k * 1e-6 for k in range(n)]
    assert session.ground_truth["velocity"][:, 2].tolist() == [k * 1e-3 for k in range(n)]
    assert session.clock.stamp_ns.tolist() == [1_000_000 * k for k in range(n)]
    for series in (session.measured_position, session.ground_truth, session.clock):
        logs = series.log_ns
        assert before <= logs.min() and logs.max() <= after
    # the log time is the publisher's send time (DDS source timestamp), not the receive time
    for log, (t_before, t_after) in zip(session.measured_position.log_ns, sent, strict=True):
        assert t_before <= log <= t_after
    assert session.custom_data["log_time_is"] == "source"
    lag = [float(session.custom_data[f"recorder_lag_{q}_s"]) for q in ("p50", "p99", "max")]
    assert 0.0 <= lag[0] <= lag[1] <= lag[2] <= (after - before) * 1e-9
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == 3 * n
    counts = {
        t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]
    }
    assert counts == {
        "/measured_position": n,
        "/ground_truth": n,
        "/clock": n,
        "/reference": 0,
        "/gradient_command": 0,
    }
    by_name = {
        t["topic_metadata"]["name"]: t["topic_metadata"] for t in meta["topics_with_message_count"]
    }
    # The publisher's offered profile as the graph tells it (DDS discovery carries reliability
    # and durability, not history or depth: rosbag2 records those as unknown and 0 too).
    truth_qos = by_name["/ground_truth"]["offered_qos_profiles"]
    chain = ros.CHAIN_QOS
    assert [(q["reliability"], q["durability"]) for q in truth_qos] == [
        (chain.reliability.name.lower(), chain.durability.name.lower())
    ]
    # A topic without messages: the profile of the design.
    assert by_name["/reference"]["offered_qos_profiles"][0]["depth"] == 2000


# ---------------------------------------------------------------------------------------------
# as processes


def test_recorder_subscribes_to_its_gate_topic_once_the_writers_matched(ctx, tmp_path) -> None:
    # The plant starts once measured_position has its subscribers: with the gate, the recorder
    # is one of them only after it matched the chain's writers, so the bag misses no step.
    recorder = BagRecorder(
        context=ctx,
        parameter_overrides=[
            Parameter("out", value=str(tmp_path / "rec")),
            Parameter("topics", value=["measured_position", "state_estimate"]),
            Parameter("gate_topic", value="measured_position"),
            Parameter("gate_after", value=["state_estimate"]),
        ],
    )
    source = Node("source", context=ctx)
    meas_pub = source.create_publisher(PointStamped, interface.MEASURED_POSITION, ros.CHAIN_QOS)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(recorder)
    executor.add_node(source)
    try:
        spin_for(executor, 1.0)
        assert meas_pub.get_subscription_count() == 0  # no writer of state_estimate yet
        estimate_pub = source.create_publisher(Odometry, interface.STATE_ESTIMATE, ros.CHAIN_QOS)
        assert spin_until(executor, lambda: meas_pub.get_subscription_count() == 1)
        assert estimate_pub.get_subscription_count() == 1
    finally:
        recorder.close()
        executor.shutdown()
        recorder.destroy_node()
        source.destroy_node()


def test_recorder_refuses_a_gate_topic_it_does_not_record(ctx, tmp_path) -> None:
    with pytest.raises(ros.NodeConfigError, match="gate topic 'applied_gradient'"):
        BagRecorder(
            context=ctx,
            parameter_overrides=[
                Parameter("out", value=str(tmp_path / "rec")),
                Parameter("topics", value=["measured_position"]),
                Parameter("gate_topic", value="measured_position"),
                Parameter("gate_after", value=["applied_gradient"]),
            ],
        )


def _run_node(module: str, *params: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop("ROS_LOCALHOST_ONLY", None)
    env.update(_domain_env())
    args = [sys.executable, "-m", f"microrobot_control.nodes.{module}", "--ros-args"]
    for param in params:
        args += ["-p", param]
    return subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True, timeout=60)


def _assert_one_line_error(result: subprocess.CompletedProcess, *needles: str) -> None:
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    for needle in needles:
        assert needle in lines[0]


def test_player_process_missing_bag() -> None:
    result = _run_node("bag_player", "bag:=/nonexistent")
    _assert_one_line_error(result, "bag_player: error:", "/nonexistent")


def test_player_process_bag_without_reference(tmp_path: Path) -> None:
    path = tmp_path / "no_reference"
    with RawBagWriter(path) as bag:
        bag.add_topic("/ground_truth", bags.ODOMETRY_TYPE)
        bag.write("/ground_truth", 1, serialize_message(Odometry()))
    result = _run_node("bag_player", f"bag:={path}")
    _assert_one_line_error(result, str(path), "no reference topic")


def test_recorder_process_refuses_existing_out(tmp_path: Path) -> None:
    (tmp_path / "taken").mkdir()
    result = _run_node("bag_recorder", f"out:={tmp_path / 'taken'}")
    _assert_one_line_error(result, "bag_recorder: error:", str(tmp_path / "taken"), "exists")
    assert list((tmp_path / "taken").iterdir()) == []


def test_recorder_process_closes_the_bag_on_sigint(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    env = dict(os.environ)
    env.pop("ROS_LOCALHOST_ONLY", None)
    env.update(_domain_env())
    args = [sys.executable, "-m", "microrobot_control.nodes.bag_recorder", "--ros-args"]
    args += ["-p", f"out:={out}"]
    proc = subprocess.Popen(args, cwd=REPO, env=env, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()  # the node logs "recording N topics" once it is up
        assert f"recording {len(interface.TOPIC_TYPES)} topics" in line, line
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert len(meta["topics_with_message_count"]) == len(interface.TOPIC_TYPES)
    session = bags.read_session(out)
    assert session.counts["/ground_truth"] == 0


def test_every_bag_player_parameter_of_nodes_yaml_is_declared(
    ctx, assert_declares_nodes_yaml
) -> None:
    """config/nodes.yaml's bag_player section names parameters the player declares, with
    their types (rclpy would ignore a misspelt one)."""
    bag = REPO / "bags" / "synthetic_reference_60s"
    player = BagPlayer(context=ctx, parameter_overrides=[Parameter("bag", value=str(bag))])
    try:
        assert_declares_nodes_yaml(player, "bag_player")
    finally:
        player.destroy_node()
