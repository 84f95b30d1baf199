"""A bag whose recorder died (kill -9) is read back: at most its last second is lost."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from conftest import fresh_domain
from geometry_msgs.msg import PointStamped
from rclpy.context import Context
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader

from microrobot_control import interface, ros
from microrobot_control.bags import RawBagWriter
from microrobot_control.bags.repair import BagRepairError, repair_bag

REPO = Path(__file__).resolve().parents[1]


def point(stamp_ns: int, x: float) -> bytes:
    msg = PointStamped()
    msg.header.stamp = ros.ns_to_stamp(stamp_ns)
    msg.header.frame_id = interface.VESSEL_FRAME
    msg.point.x = x
    return serialize_message(msg)


def count_messages(bag: Path) -> dict[str, int]:
    with AnyReader([bag]) as reader:
        counts: dict[str, int] = {}
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)  # every message decodes
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
        return counts


def test_repair_keeps_every_closed_chunk_and_drops_only_the_partial_one(tmp_path):
    bag = tmp_path / "crashed"
    writer = RawBagWriter(bag, compress=True, flush_period_s=0.0)  # a chunk per message
    writer.add_topic("/measured_position", "geometry_msgs/msg/PointStamped")
    writer.add_topic("/applied_gradient", "geometry_msgs/msg/Vector3Stamped")
    for k in range(50):
        writer.write("/measured_position", (k + 1) * 10_000_000, point((k + 1) * 10_000_000, k))
    # The process dies here: no close, no metadata.yaml, no summary; and the disk holds part of
    # one more record.
    on_disk = tmp_path / "on_disk"
    on_disk.mkdir()
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    (on_disk / mcap.name).write_bytes(data[:-7])
    assert not (on_disk / "metadata.yaml").exists()
    with pytest.raises(Exception):  # noqa: B017 - rosbags refuses it, whatever it raises
        count_messages(on_disk)
    report = repair_bag(on_disk)
    assert report.truncated
    assert report.output == tmp_path / "on_disk_repaired"
    counts = count_messages(report.output)
    # every chunk but the cut one: 49 or 50 of 50 messages (the cut fell in the last record)
    assert counts["/measured_position"] >= 49 and report.messages == counts["/measured_position"]
    assert "/applied_gradient" not in counts  # no message: nothing to type, nothing kept
    writer.close()


def test_repair_refuses_a_closed_bag_and_a_folder_without_mcap(tmp_path):
    bag = tmp_path / "closed"
    with RawBagWriter(bag) as writer:
        writer.add_topic("/measured_position", "geometry_msgs/msg/PointStamped")
        writer.write("/measured_position", 1, point(1, 0.0))
    with pytest.raises(BagRepairError, match="closed, nothing to repair"):
        repair_bag(bag)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(BagRepairError, match="no .mcap file"):
        repair_bag(empty)


@pytest.mark.graph
def test_kill_9_of_the_recorder_loses_at_most_the_last_second(tmp_path, monkeypatch):
    # the recorder and this test's own context (which reads the environment at init) in one
    # fresh domain; monkeypatch gives the suite its own environment back afterwards
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(fresh_domain()))
    env = dict(os.environ)
    out = tmp_path / "bag"
    recorder = subprocess.Popen(
        [sys.executable, "-m", "microrobot_control.nodes.bag_recorder", "--ros-args"]
        + ["-p", f"out:={out}", "-p", "topics:=[measured_position]"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("camera", context=ctx)
    pub = node.create_publisher(PointStamped, interface.MEASURED_POSITION, ros.CHAIN_QOS)
    try:
        deadline = time.monotonic() + 60.0
        while pub.get_subscription_count() < 1:
            assert time.monotonic() < deadline, "the recorder never subscribed"
            time.sleep(0.05)
        t0 = time.monotonic()
        sent = 0
        while time.monotonic() - t0 < 3.0:  # 3 s at 100 frames/s
            msg = PointStamped()
            msg.header.stamp = node.get_clock().now().to_msg()
            msg.point.x = float(sent)
            pub.publish(msg)
            sent += 1
            time.sleep(0.01)
        time.sleep(0.2)  # delivered
        recorder.send_signal(signal.SIGKILL)
        recorder.wait(timeout=10)
    finally:
        if recorder.poll() is None:
            recorder.kill()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert not (out / "metadata.yaml").exists()
    result = subprocess.run(
        [sys.executable, "-m", "microrobot_control.cli", "bag-repair", str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    repaired = Path(str(out) + "_repaired")
    assert str(repaired) in result.stdout
    kept = count_messages(repaired)["/measured_position"]
    print(f"recorder killed after {sent} frames over 3 s: {kept} recovered")
    assert kept >= sent - 100 * 1.0 - 10  # at most the last second (100 frames), and slack
    shutil.rmtree(repaired)
