"""Bags: reference bags, raw recording, sessions, the synthetic reference and the bundled bag."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PointStamped, Transform, Twist
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from microrobot_control import bags
from microrobot_control.bags import BagError, RawBagWriter
from microrobot_control.world.reference import LissajousReference

REPO = Path(__file__).resolve().parents[1]
BUNDLED = REPO / "bags" / "synthetic_reference_60s"


def _track(n: int = 50, t0_ns: int = 1_000_000_000) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(3)
    t = t0_ns + np.arange(n, dtype=np.int64) * 1_000_000 + rng.integers(0, 1000, n)
    p = rng.normal(0.0, 1e-3, (n, 3))
    v = rng.normal(0.0, 1e-4, (n, 3)) * np.pi  # values with all mantissa bits in use
    a = rng.normal(0.0, 1e-6, (n, 3)) / 3.0
    return t, p, v, a


def _stamp(msg, ns: int) -> None:
    msg.header.stamp.sec = ns // 1_000_000_000
    msg.header.stamp.nanosec = ns % 1_000_000_000


def reference_cdr(ns: int, p, v=None, a=None, frame_id: str = "vessel") -> bytes:
    """A reference message as rclpy serialises it (the player's and controller's view)."""
    msg = MultiDOFJointTrajectory()
    _stamp(msg, ns)
    msg.header.frame_id = frame_id
    point = MultiDOFJointTrajectoryPoint()
    tr = Transform()
    tr.translation.x, tr.translation.y, tr.translation.z = (float(x) for x in p)
    point.transforms = [tr]
    for values, target in ((v, point.velocities), (a, point.accelerations)):
        if values is not None:
            tw = Twist()
            tw.linear.x, tw.linear.y, tw.linear.z = (float(x) for x in values)
            target.append(tw)
    msg.points = [point]
    return serialize_message(msg)


def raw_reference_bag(path: Path, stamps, values) -> Path:
    with RawBagWriter(path) as bag:
        bag.add_topic("/reference", bags.REFERENCE_TYPE)
        for ns, p in zip(stamps, values, strict=True):
            bag.write("/reference", ns, reference_cdr(ns, p, p, p))
    return path


# ---------------------------------------------------------------------------------------------
# reference bags


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_reference_round_trip_to_full_precision(tmp_path: Path, storage: str) -> None:
    t, p, v, a = _track()
    path = bags.write_reference_bag(tmp_path / "ref", t, p, v, a, storage=storage)
    track = bags.read_reference(path)
    assert track.t_ns.dtype == np.int64
    assert np.array_equal(track.t_ns, t)
    assert np.array_equal(track.p, p)
    assert np.array_equal(track.v, v)
    assert np.array_equal(track.a, a)
    assert track.topic == "/reference"
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == storage
    # Every message as rosbags (a full deserialiser) sees it: the contract's fields.
    with AnyReader([path]) as reader:
        msgs = [(c, ts, reader.deserialize(raw, c.msgtype)) for c, ts, raw in reader.messages()]
    assert [c.msgtype for c, _, _ in msgs] == [bags.REFERENCE_TYPE] * len(t)
    assert [ts for _, ts, _ in msgs] == list(t)  # log time = sample time
    last = msgs[-1][2]
    assert last.header.frame_id == "vessel"
    assert last.header.stamp.sec * 10**9 + last.header.stamp.nanosec == t[-1]
    assert len(last.points) == 1
    assert last.points[0].transforms[0].translation.x == p[-1, 0]
    assert last.points[0].velocities[0].linear.y == v[-1, 1]
    assert last.points[0].accelerations[0].linear.z == a[-1, 2]


def test_reference_reads_what_rclpy_serialised(tmp_path: Path) -> None:
    """The CDR field reader agrees with rclpy's serialisation, extra joints and points too."""
    msg = MultiDOFJointTrajectory()
    _stamp(msg, 7_000_000_123)
    msg.header.frame_id = "a frame name of odd length"
    msg.joint_names = ["j", "joint_two"]
    first, second = MultiDOFJointTrajectoryPoint(), MultiDOFJointTrajectoryPoint()
    for point, base in ((first, 1.0), (second, 100.0)):
        trs = [Transform(), Transform()]
        trs[0].translation.x, trs[0].translation.y, trs[0].translation.z = base, base + 1, base + 2
        trs[1].translation.x = -9.0
        point.transforms = trs
        tw = Twist()
        tw.linear.x, tw.linear.y, tw.linear.z = base + 3, base + 4, base + 5
        tw.angular.x = -7.0
        point.velocities = [tw, Twist()]
        acc = Twist()
        acc.linear.x, acc.linear.y, acc.linear.z = base + 6, base + 7, base + 8
        point.accelerations = [acc]
    msg.points = [first, second]
    path = tmp_path / "odd"
    with RawBagWriter(path) as bag:
        bag.add_topic("reference", bags.REFERENCE_TYPE)
        bag.write("reference", 5, serialize_message(msg))
        bag.write("reference", 6, reference_cdr(7_000_000_124, (1, 2, 3)))  # no v, a
    track = bags.read_reference(path)
    assert track.t_ns.tolist() == [7_000_000_123, 7_000_000_124]
    assert track.p.tolist() == [[1, 2, 3], [1, 2, 3]]
    assert track.v.tolist() == [[4, 5, 6], [0, 0, 0]]
    assert track.a.tolist() == [[7, 8, 9], [0, 0, 0]]


def test_write_reference_bag_refuses_bad_input(tmp_path: Path) -> None:
    t, p, v, a = _track(5)
    with pytest.raises(BagError, match="shape"):
        bags.write_reference_bag(tmp_path / "a", t, p[:4], v, a)
    bad = p.copy()
    bad[2, 1] = np.nan
    with pytest.raises(BagError, match="non-finite"):
        bags.write_reference_bag(tmp_path / "b", t, bad, v, a)
    with pytest.raises(BagError, match="increasing"):
        bags.write_reference_bag(tmp_path / "c", t[::-1], p, v, a)
    (tmp_path / "exists").mkdir()
    with pytest.raises(BagError, match="exists already"):
        bags.write_reference_bag(tmp_path / "exists", t, p, v, a)
    with pytest.raises(BagError, match="storage"):
        bags.write_reference_bag(tmp_path / "d", t, p, v, a, storage="rosbag1")


# ---------------------------------------------------------------------------------------------
# read_reference errors


def test_read_reference_missing_path(tmp_path: Path) -> None:
    with pytest.raises(BagError, match=f"{tmp_path / 'nope'}: no such bag"):
        bags.read_reference(tmp_path / "nope")


def test_read_reference_not_a_bag(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="empty: not a rosbag2 bag"):
        bags.read_reference(tmp_path / "empty")
    file = tmp_path / "file.mcap"
    file.write_bytes(b"not a bag")
    with pytest.raises(BagError, match="file.mcap: not a rosbag2 bag"):
        bags.read_reference(file)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    with pytest.raises(BagError, match="broken: cannot read the bag"):
        bags.read_reference(broken)


def test_read_reference_without_reference_topic(tmp_path: Path) -> None:
    path = tmp_path / "other"
    with RawBagWriter(path) as bag:
        bag.add_topic("/measured_position", bags.POINT_TYPE)
        bag.write("/measured_position", 1, serialize_message(PointStamped()))
    with pytest.raises(BagError, match=r"other: no reference topic \(topics: /measured_position"):
        bags.read_reference(path)


def test_read_reference_wrong_type(tmp_path: Path) -> None:
    path = tmp_path / "wrong"
    with RawBagWriter(path) as bag:
        bag.add_topic("/reference", bags.POINT_TYPE)
        bag.write("/reference", 1, serialize_message(PointStamped()))
    with pytest.raises(BagError, match="/reference has type geometry_msgs/msg/PointStamped"):
        bags.read_reference(path)


def test_read_reference_empty(tmp_path: Path) -> None:
    path = tmp_path / "empty_topic"
    with RawBagWriter(path) as bag:
        bag.add_topic("/reference", bags.REFERENCE_TYPE)
    with pytest.raises(BagError, match="/reference has no messages"):
        bags.read_reference(path)


def test_read_reference_non_finite(tmp_path: Path) -> None:
    path = raw_reference_bag(tmp_path / "nan", [1, 2, 3], [(0, 0, 0), (0, np.inf, 0), (0, 0, 0)])
    with pytest.raises(BagError, match=r"/reference message 1 \(stamp 2 ns\) has a non-finite"):
        bags.read_reference(path)


def test_read_reference_stamps_not_increasing(tmp_path: Path) -> None:
    path = raw_reference_bag(tmp_path / "back", [10, 20, 20], [(0, 0, 0)] * 3)
    with pytest.raises(BagError, match=r"stamps do not increase at message 2 \(20 ns, then 20"):
        bags.read_reference(path)


# ---------------------------------------------------------------------------------------------
# RawBagWriter and sessions


def _venv_type_hash(msgtype: str) -> str:
    """The RIHS01 hash of a type as its installed interface package states it."""
    path = Path(sys.prefix) / "share" / f"{msgtype}.json"
    return json.loads(path.read_text())["type_hashes"][0]["hash_string"]


def test_raw_writer_bag_is_a_jazzy_bag(tmp_path: Path) -> None:
    path = tmp_path / "raw"
    points, odoms = [], []
    for k in range(5):
        point = PointStamped()
        _stamp(point, 1_000 + k)
        point.header.frame_id = "vessel"
        point.point.x, point.point.y, point.point.z = k * 0.1, -k * 0.2, k / 3
        points.append(serialize_message(point))
        odom = Odometry()
        _stamp(odom, 1_000 + k)
        odom.child_frame_id = "microrobot"
        odom.pose.pose.position.x = k / 7
        odom.twist.twist.linear.z = -k / 9
        odoms.append(serialize_message(odom))
    qos = bags.offered_qos(depth=100)
    with RawBagWriter(path) as bag:
        bag.add_topic("/measured_position", bags.POINT_TYPE, offered_qos=[qos])
        bag.add_topic("/ground_truth", bags.ODOMETRY_TYPE, offered_qos=[qos])
        for k in range(5):
            bag.write("/measured_position", 5_000 + 10 * k, points[k])
            bag.write("/ground_truth", 5_001 + 10 * k, odoms[k])
        with pytest.raises(BagError, match="never added"):
            bag.write("/nope", 1, points[0])
    assert bag.closed
    with pytest.raises(BagError, match="closed"):
        bag.write("/ground_truth", 1, odoms[0])

    with AnyReader([path]) as reader:
        assert {n: t.msgcount for n, t in reader.topics.items()} == {
            "/measured_position": 5,
            "/ground_truth": 5,
        }
        got = [(c.topic, ts, bytes(raw)) for c, ts, raw in reader.messages()]
        last = reader.deserialize(got[-1][2], bags.ODOMETRY_TYPE)
    expected = []
    for k in range(5):
        expected += [("/measured_position", 5_000 + 10 * k, points[k])]
        expected += [("/ground_truth", 5_001 + 10 * k, odoms[k])]
    assert got == expected  # the bytes as written, in log-time order
    assert last.child_frame_id == "microrobot"

    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9
    assert meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == ["raw.mcap"]
    assert meta["starting_time"] == {"nanoseconds_since_epoch": 5_000}
    assert meta["duration"] == {"nanoseconds": 41}
    assert meta["message_count"] == 10
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert {n: t["message_count"] for n, t in topics.items()} == {
        "/measured_position": 5,
        "/ground_truth": 5,
    }
    point_meta = topics["/measured_position"]["topic_metadata"]
    assert point_meta["type"] == "geometry_msgs/msg/PointStamped"
    assert point_meta["serialization_format"] == "cdr"
    assert point_meta["type_description_hash"] == _venv_type_hash("geometry_msgs/msg/PointStamped")
    # Version 9 stores the offered profiles as a YAML list with the policies' names (rosbag2
    # 0.26, Jazzy); the MCAP channel keeps them as a YAML string, as Jazzy's MCAP plugin does.
    assert point_meta["offered_qos_profiles"] == [
        {
            "history": "keep_last",
            "depth": 100,
            "reliability": "reliable",
            "durability": "volatile",
            "deadline": {"sec": 0, "nsec": 0},
            "lifespan": {"sec": 0, "nsec": 0},
            "liveliness": "automatic",
            "liveliness_lease_duration": {"sec": 0, "nsec": 0},
            "avoid_ros_namespace_conventions": False,
        }
    ]
    mcap = (path / "raw.mcap").read_bytes()
    assert b"offered_qos_profiles" in mcap
    assert b"- avoid_ros_namespace_conventions: false\n  deadline:" in mcap
    assert b"geometry_msgs/Point point" in mcap  # the schema: the message definition


def test_raw_writer_refuses_unknown_type_and_existing_dir(tmp_path: Path) -> None:
    with RawBagWriter(tmp_path / "a") as bag:
        with pytest.raises(BagError, match="unknown message type"):
            bag.add_topic("/x", "no_msgs/msg/Nothing")
        bag.add_topic("/x", bags.POINT_TYPE)
        with pytest.raises(BagError, match="added twice"):
            bag.add_topic("/x", bags.POINT_TYPE)
    with pytest.raises(BagError, match="exists already"):
        RawBagWriter(tmp_path / "a")


def test_read_session_missing_topics_are_empty(tmp_path: Path) -> None:
    path = tmp_path / "partial"
    with RawBagWriter(path, storage="sqlite3") as bag:
        bag.add_topic("/robot1/measured_position", bags.POINT_TYPE)
        msg = PointStamped()
        _stamp(msg, 42)
        msg.point.x = 0.5
        bag.write("/robot1/measured_position", 7, serialize_message(msg))
    session = bags.read_session(path)
    assert session.measured_position.topic == "/robot1/measured_position"
    assert session.measured_position.stamp_ns.tolist() == [42]
    assert session.measured_position.log_ns.tolist() == [7]
    assert session.measured_position["position"].tolist() == [[0.5, 0.0, 0.0]]
    assert session.ground_truth.topic is None
    assert session.ground_truth["position"].shape == (0, 3)
    assert session.diagnostics == ()
    with pytest.raises(BagError, match="partial: topic ground_truth is missing or empty"):
        bags.read_session(path, require=("measured_position", "ground_truth"))


def test_read_session_wrong_type(tmp_path: Path) -> None:
    path = tmp_path / "wrong"
    with RawBagWriter(path) as bag:
        bag.add_topic("/ground_truth", bags.POINT_TYPE)
    with pytest.raises(BagError, match="/ground_truth has type geometry_msgs/msg/PointStamped"):
        bags.read_session(path)


# ---------------------------------------------------------------------------------------------
# synthetic reference and the bundled bag


def test_synthetic_reference_is_smooth_bounded_and_deterministic() -> None:
    start = np.array([1e-3, 1e-3, 2.5e-3])
    t, p, v, a = bags.synthetic_reference()
    dt = 1e-3
    assert len(t) == 60_000
    assert np.array_equal(t, np.arange(60_000) * 1_000_000)
    # Derivatives consistent with the position (central differences, error O(dt^2)).
    fd_v = (p[2:] - p[:-2]) / (2 * dt)
    fd_a = (v[2:] - v[:-2]) / (2 * dt)
    assert np.max(np.abs(fd_v - v[1:-1])) < 1e-9  # m/s, of |v| up to 1e-3
    assert np.max(np.abs(fd_a - a[1:-1])) < 1e-7  # m/s^2, of |a| up to 1e-3
    # Continuity: no jump larger than a smooth signal makes in one sample.
    assert np.max(np.abs(np.diff(p, axis=0))) < 1.1e-3 * dt
    assert np.max(np.abs(np.diff(a, axis=0))) < 1e-6
    # From rest at the start point, inside the box, slow.
    assert np.array_equal(p[0], start)
    assert np.all(v[0] == 0) and np.all(a[0] == 0)
    assert np.all(np.abs(p - start) <= [4e-3, 4e-3, 2e-3])
    assert np.max(np.abs(p - start)) > 1e-3  # it does go somewhere
    speed = np.linalg.norm(v, axis=1)
    assert 0.5e-3 < speed.max() <= 1e-3 + 1e-15
    assert np.max(153.6 * np.abs(v) + np.abs(a)) < 0.3
    # Deterministic from the seed, different across seeds, not the built-in reference.
    again = bags.synthetic_reference()
    assert all(np.array_equal(x, y) for x, y in zip((t, p, v, a), again, strict=True))
    other = bags.synthetic_reference(seed=1)[1]
    assert not np.allclose(other, p)
    lissajous = LissajousReference(start).sample(t * 1e-9)[0]
    assert np.max(np.abs(lissajous - p)) > 1e-3


def test_synthetic_reference_other_rates() -> None:
    t, p, v, a = bags.synthetic_reference(duration_s=2.0, rate_hz=250.0, seed=4)
    assert len(t) == 500
    assert t[1] == 4_000_000
    assert p.shape == v.shape == a.shape == (500, 3)


def test_bundled_bag_is_the_synthetic_reference() -> None:
    # The bundled bag was generated by another install than this one may be: numpy's
    # vectorised float64 sin and cos are accurate to a few ulp (the SIMD paths differ between
    # releases and CPUs), and each coordinate sums three of them times an amplitude. So the
    # regenerated samples may differ from the bundled ones by a few ulp of each column's
    # largest magnitude (seen: 1 ulp in 0.3 % of the samples across numpy releases), never by
    # more: another seed, rate or ramp moves them by orders of magnitude more. Stamps are
    # integers and must be equal. Within one install the generator is bit for bit (below).
    track = bags.read_reference(BUNDLED)
    t, p, v, a = bags.synthetic_reference(duration_s=60.0, rate_hz=1000.0, seed=0)
    assert np.array_equal(track.t_ns, t)
    for bundled, fresh in ((track.p, p), (track.v, v), (track.a, a)):
        for axis in range(3):
            ulp = np.spacing(np.abs(fresh[:, axis]).max())
            np.testing.assert_allclose(bundled[:, axis], fresh[:, axis], rtol=0.0, atol=8 * ulp)
    again = bags.synthetic_reference(duration_s=60.0, rate_hz=1000.0, seed=0)
    assert all(np.array_equal(x, y) for x, y in zip((t, p, v, a), again, strict=True))
    meta = yaml.safe_load((BUNDLED / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    assert "synthetic" in meta["custom_data"]["generator"]
    size = sum(f.stat().st_size for f in BUNDLED.iterdir())
    assert size < 8e6


def test_typestore_hashes_match_installed_interfaces() -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    for msgtype in (bags.REFERENCE_TYPE, bags.ODOMETRY_TYPE, bags.VECTOR_TYPE, bags.CLOCK_TYPE):
        assert store.hash_rihs01(msgtype) == _venv_type_hash(msgtype)


def test_restamped_changes_the_stamp_and_nothing_else():
    msg = MultiDOFJointTrajectory()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 5, 7
    msg.header.frame_id = "vessel"
    point = MultiDOFJointTrajectoryPoint()
    transform = Transform()
    transform.translation.x, transform.translation.z = 1e-3, -2e-3
    point.transforms = [transform]
    point.velocities = [Twist()]
    msg.points = [point]
    data = serialize_message(msg)
    out = deserialize_message(bags.restamped(data, 12_345_678_901), MultiDOFJointTrajectory)
    assert (out.header.stamp.sec, out.header.stamp.nanosec) == (12, 345_678_901)
    msg.header.stamp = out.header.stamp
    assert out == msg
    assert deserialize_message(data, MultiDOFJointTrajectory).header.stamp.sec == 5  # a copy


def test_restamped_refuses_what_it_cannot_restamp():
    data = serialize_message(PointStamped())
    with pytest.raises(ValueError, match="little-endian CDR"):
        bags.restamped(b"\x00\x00" + data[2:], 0)  # big-endian encapsulation
    with pytest.raises(ValueError, match="little-endian CDR"):
        bags.restamped(data[:8], 0)
    with pytest.raises(ValueError, match="negative"):
        bags.restamped(data, -1)


@pytest.mark.parametrize("name", sorted(p.name for p in (REPO / "bags").iterdir() if p.is_dir()))
def test_bundled_bags_are_readable_by_rosbags_and_mcap(name, decode_every_message) -> None:
    bag = REPO / "bags" / name
    counts = decode_every_message(bag)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    recorded = {
        t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]
    }
    assert counts == {topic: n for topic, n in recorded.items() if n}


@pytest.mark.parametrize("name", sorted(p.name for p in (REPO / "bags").iterdir() if p.is_dir()))
def test_bundled_references_agree_with_their_stamps(name) -> None:
    # p_d' must be the derivative of p_d over the stamps, and p_d'' of p_d': the player
    # interpolates p_d by stamp and feeds p_d', p_d'' forward, so a session whose values
    # advanced on another time base than its stamps (as the Falcon sessions once did: 137 % and
    # 102 %) drives the robot with a feed-forward of another motion. A consistent session
    # shows only the quadrature rules' error: below 1e-6 for the position (corrected
    # trapezoid) and 1e-2 for the velocity (trapezoid) over these bags' longest gaps (13 ms).
    track = bags.read_reference(REPO / "bags" / name)
    consistency = track.consistency()
    assert consistency.position < 1e-6, consistency
    assert consistency.velocity < 1e-2, consistency
    if name.startswith("falcon_"):
        # stamped on the Falcon loop's 1 ms deadline grid (a missed cycle: a longer step)
        assert np.all(np.diff(track.t_ns) % 1_000_000 == 0)
