"""rosbag2 bags of this project, read and written with ``rosbags`` (no rclpy here).

* Reference bags: one ``trajectory_msgs/msg/MultiDOFJointTrajectory`` per sample on
  ``/reference`` (:func:`write_reference_bag`, :func:`read_reference`), replayed by the
  ``bag_player`` node.
* Recorded sessions: :class:`RawBagWriter` stores the CDR bytes a subscription received, as
  they came, and :func:`read_session` turns a recorded graph session into numpy arrays.
* :func:`synthetic_reference`: a smooth generated 3D reference for the bundled bag.

Bags are rosbag2 directories, MCAP storage by default (sqlite3 on request), metadata version
9 as ROS 2 Jazzy writes it. Topic names are stored fully qualified (``/reference``, as
``ros2 bag record`` stores them); readers accept a relative name too, and a topic recorded
under a namespace (``/robot1/reference``) when it is the only one of that name.

The readers parse the few fields they need straight from the little-endian CDR bytes: a
60 s session at 1 kHz has some 400 000 messages, and this is several times faster than a
full deserialisation (rosbags takes 25 us for an Odometry, 70 us for a trajectory). The tests
check the result against messages serialised by rclpy.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError, WriterError
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, TypesysError, get_typestore

from .errors import MicrorobotError
from .reference import DerivativeConsistency, derivative_consistency

REFERENCE_TYPE = "trajectory_msgs/msg/MultiDOFJointTrajectory"
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
POINT_TYPE = "geometry_msgs/msg/PointStamped"
VECTOR_TYPE = "geometry_msgs/msg/Vector3Stamped"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"

#: The topic a reference bag holds its samples on.
REFERENCE_TOPIC = "/reference"

#: Storage keywords accepted by the writers.
STORAGES = ("mcap", "sqlite3")

_STORAGE_PLUGINS = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
_BAG_VERSION = 9
_READ_ERRORS = (AnyReaderError, ReaderError, SerdeError, TypesysError, OSError, ValueError)


class BagError(MicrorobotError):
    """A bag is missing, is not a rosbag2 bag, or does not hold what is asked of it."""


def typestore():
    """The ROS 2 Jazzy message types, as rosbags knows them."""
    return get_typestore(Stores.ROS2_JAZZY)


# ---------------------------------------------------------------------------------------------
# QoS as stored in metadata.yaml


def offered_qos(
    *,
    depth: int,
    reliable: bool = True,
    transient_local: bool = False,
    keep_all: bool = False,
) -> Qos:
    """A QoS profile to record as a topic's offered profile.

    Parameters
    ----------
    depth : int
        History depth (ignored by DDS when ``keep_all``).
    reliable : bool
        Reliable, else best effort.
    transient_local : bool
        Transient-local durability, else volatile.
    keep_all : bool
        Keep-all history, else keep-last.
    """
    return Qos(
        QosHistory.KEEP_ALL if keep_all else QosHistory.KEEP_LAST,
        int(depth),
        QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        QosTime(0, 0),
        QosTime(0, 0),
        QosLiveliness.AUTOMATIC,
        QosTime(0, 0),
        False,
    )


# ---------------------------------------------------------------------------------------------
# writing


def _open_writer(path: Path, storage: str, *, compress: bool) -> Writer:
    if storage not in _STORAGE_PLUGINS:
        raise BagError(f"{path}: storage {storage!r} must be one of {', '.join(STORAGES)}")
    if path.exists():
        raise BagError(f"{path} exists already; not overwriting it")
    writer = Writer(path, version=_BAG_VERSION, storage_plugin=_STORAGE_PLUGINS[storage])
    if compress:
        if storage != "mcap":
            raise BagError(f"{path}: compression is available with MCAP storage only")
        # zstd inside the MCAP chunks: transparent to every MCAP reader, rosbag2's included.
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    try:
        writer.open()
    except (WriterError, OSError) as exc:
        raise BagError(f"{path}: cannot create the bag ({exc})") from None
    return writer


class RawBagWriter:
    """Write already-serialised (CDR) messages into a new rosbag2 bag, untouched.

    Use as a context manager, or call :meth:`close` (idempotent); only a closed bag has its
    ``metadata.yaml`` and the MCAP summary.

    Parameters
    ----------
    path : str or Path
        Bag directory to create; it must not exist.
    storage : str
        ``mcap`` (default) or ``sqlite3``.
    compress : bool
        zstd-compress the MCAP chunks (MCAP only).
    custom_data : mapping of str to str, optional
        Stored in ``metadata.yaml`` under ``custom_data``.
    flush_period_s : float, optional
        MCAP: close the pending chunk and flush the file once this long [s] has passed since
        the last time, at a write (0: at every write; None: only when the chunk is full, 1 MiB).
        After a crash, what was flushed is recoverable (:mod:`microrobot_control.bag_repair`).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        storage: str = "mcap",
        compress: bool = False,
        custom_data: Mapping[str, str] | None = None,
        flush_period_s: float | None = 1.0,
    ) -> None:
        self.path = Path(path)
        self.flush_period_s = flush_period_s
        self._flushed_at = time.monotonic()
        self._typestore = typestore()
        self._writer: Writer | None = _open_writer(self.path, storage, compress=compress)
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(str(key), str(value))
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    @property
    def closed(self) -> bool:
        return self._writer is None

    @property
    def topics(self) -> dict[str, str]:
        """Topic name to message type, for every topic added so far."""
        return {name: conn.msgtype for name, conn in self._connections.items()}

    def add_topic(self, topic: str, msgtype: str, *, offered_qos: Sequence[Qos] = ()) -> None:
        """Declare a topic.

        Parameters
        ----------
        topic : str
            Topic name as it should appear in the bag (normally fully qualified).
        msgtype : str
            ROS 2 type name, e.g. ``geometry_msgs/msg/PointStamped``; its definition and type
            hash (RIHS01) come from the Jazzy typestore and go into the MCAP schema.
        offered_qos : sequence of Qos
            The profiles the topic's publishers offered (see :func:`offered_qos`).
        """
        writer = self._open()
        if topic in self._connections:
            raise BagError(f"{self.path}: topic {topic} added twice")
        if msgtype not in self._typestore.fielddefs:
            raise BagError(f"{self.path}: topic {topic}: unknown message type {msgtype}")
        try:
            self._connections[topic] = writer.add_connection(
                topic,
                msgtype,
                typestore=self._typestore,
                offered_qos_profiles=list(offered_qos),
            )
        except WriterError as exc:
            raise BagError(f"{self.path}: topic {topic}: {exc}") from None
        self.counts[topic] = 0

    def has_topic(self, topic: str) -> bool:
        return topic in self._connections

    def write(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Append one message.

        Parameters
        ----------
        topic : str
            A topic added with :meth:`add_topic`.
        log_time_ns : int
            The bag's time of the message (rosbag2 records the receive time) [ns].
        data : bytes
            The CDR-serialised message, encapsulation header included.
        """
        writer = self._open()
        connection = self._connections.get(topic)
        if connection is None:
            raise BagError(f"{self.path}: write to topic {topic}, which was never added")
        writer.write(connection, int(log_time_ns), data)
        self.counts[topic] += 1
        if self.flush_period_s is not None:
            now = time.monotonic()
            if now - self._flushed_at >= self.flush_period_s:
                self._flushed_at = now
                self._flush(writer)

    @staticmethod
    def _flush(writer: Writer) -> None:
        """Close rosbags' pending MCAP chunk and push it to the disk. rosbags has no public
        flush: this uses its MCAP writer's own ``close_chunk`` (rosbags 0.10, tested in
        test/test_bag_repair.py); sqlite3 commits on its own."""
        storage = writer.storage
        chunk = getattr(storage, "chunk", None)
        if chunk is None or not chunk.bio.tell():
            return
        storage.close_chunk()
        storage.bio.flush()

    def set_custom_data(self, key: str, value: str) -> None:
        """Store ``key: value`` under ``custom_data`` in ``metadata.yaml`` (before ``close``)."""
        self._open().set_custom_data(str(key), str(value))

    def close(self) -> None:
        """Finish the storage file and write ``metadata.yaml`` (again: no-op)."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close()

    def _open(self) -> Writer:
        if self._writer is None:
            raise BagError(f"{self.path}: the bag is closed")
        return self._writer

    def __enter__(self) -> RawBagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _as_track(
    t_ns: Sequence[int] | np.ndarray, p: np.ndarray, v: np.ndarray, a: np.ndarray, where: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    t = np.asarray(t_ns)
    if t.ndim != 1 or not np.issubdtype(t.dtype, np.integer):
        raise BagError(f"{where}: t_ns must be a 1-D array of integer nanoseconds")
    t = t.astype(np.int64)
    arrays = []
    for name, x in (("p", p), ("v", v), ("a", a)):
        x = np.asarray(x, dtype=float)
        if x.shape != (len(t), 3):
            raise BagError(f"{where}: {name} must have shape ({len(t)}, 3), not {x.shape}")
        if not np.all(np.isfinite(x)):
            raise BagError(f"{where}: {name} has non-finite values")
        arrays.append(x)
    if len(t) == 0:
        raise BagError(f"{where}: no samples")
    if np.any(t < 0) or np.any(np.diff(t) <= 0):
        raise BagError(f"{where}: stamps must be non-negative and increasing")
    return t, arrays[0], arrays[1], arrays[2]


def write_reference_bag(
    path: str | Path,
    t_ns: Sequence[int] | np.ndarray,
    p: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
    *,
    frame_id: str = "vessel",
    storage: str = "mcap",
    compress: bool = True,
    custom_data: Mapping[str, str] | None = None,
) -> Path:
    """Write a reference track as a rosbag2 bag on ``/reference``, one message per sample.

    Each message is a ``trajectory_msgs/msg/MultiDOFJointTrajectory`` with one point:
    ``transforms[0].translation`` = p, ``velocities[0].linear`` = v,
    ``accelerations[0].linear`` = a, ``header.stamp`` = the sample time, which is also the
    log time.

    Parameters
    ----------
    path : str or Path
        Bag directory to create (must not exist).
    t_ns : array_like of int, shape (n,)
        Sample times, increasing [ns].
    p, v, a : array_like, shape (n, 3)
        Desired position [m], velocity [m/s] and acceleration [m/s^2].
    frame_id : str
        ``header.frame_id`` of every message.
    storage : str
        ``mcap`` (default) or ``sqlite3``.
    compress : bool
        zstd chunk compression (MCAP only; ignored for sqlite3).
    custom_data : mapping of str to str, optional
        Provenance notes for ``metadata.yaml``.

    Returns
    -------
    Path
        The bag directory.
    """
    path = Path(path)
    t, p, v, a = _as_track(t_ns, p, v, a, str(path))
    store = typestore()
    msgs = store.types
    Header = msgs["std_msgs/msg/Header"]
    Time = msgs["builtin_interfaces/msg/Time"]
    Duration = msgs["builtin_interfaces/msg/Duration"]
    Vector3 = msgs["geometry_msgs/msg/Vector3"]
    Quaternion = msgs["geometry_msgs/msg/Quaternion"]
    Transform = msgs["geometry_msgs/msg/Transform"]
    Twist = msgs["geometry_msgs/msg/Twist"]
    Point = msgs["trajectory_msgs/msg/MultiDOFJointTrajectoryPoint"]
    Trajectory = msgs[REFERENCE_TYPE]
    zero = Vector3(x=0.0, y=0.0, z=0.0)
    identity = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    with RawBagWriter(
        path,
        storage=storage,
        compress=compress and storage == "mcap",
        custom_data=custom_data,
    ) as bag:
        # Offered as the design's REFERENCE_QOS: reliable, transient local, keep last 2000.
        reference_qos = offered_qos(depth=2000, transient_local=True)
        bag.add_topic(REFERENCE_TOPIC, REFERENCE_TYPE, offered_qos=[reference_qos])
        for k in range(len(t)):
            stamp = int(t[k])
            point = Point(
                transforms=[Transform(translation=Vector3(*map(float, p[k])), rotation=identity)],
                velocities=[Twist(linear=Vector3(*map(float, v[k])), angular=zero)],
                accelerations=[Twist(linear=Vector3(*map(float, a[k])), angular=zero)],
                time_from_start=Duration(sec=0, nanosec=0),
            )
            msg = Trajectory(
                header=Header(
                    stamp=Time(sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000),
                    frame_id=frame_id,
                ),
                joint_names=[],
                points=[point],
            )
            bag.write(REFERENCE_TOPIC, stamp, store.serialize_cdr(msg, REFERENCE_TYPE))
    return path


# ---------------------------------------------------------------------------------------------
# little-endian CDR field extraction

_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_D3 = struct.Struct("<3d")


class _Cdr:
    """Cursor over one CDR_LE message (alignment counted from after the 4-byte header)."""

    __slots__ = ("buf", "pos")

    def __init__(self, buf: bytes | memoryview) -> None:
        if len(buf) < 4 or buf[0] != 0 or buf[1] != 1:
            raise ValueError("not a little-endian CDR message")
        self.buf = buf
        self.pos = 4

    def u32(self) -> int:
        self.pos += -self.pos % 4  # (pos - 4) % 4 == pos % 4
        value = _U32.unpack_from(self.buf, self.pos)[0]
        self.pos += 4
        return value

    def i32(self) -> int:
        self.pos += -self.pos % 4
        value = _I32.unpack_from(self.buf, self.pos)[0]
        self.pos += 4
        return value

    def skip_string(self) -> None:
        n = self.u32()
        self.pos += n

    def string(self) -> str:
        n = self.u32()
        raw = bytes(self.buf[self.pos : self.pos + n])
        self.pos += n
        return raw.rstrip(b"\x00").decode("utf-8", "replace")

    def skip_f64(self, n: int) -> None:
        self.pos += (-(self.pos - 4) % 8) + 8 * n

    def vec3(self) -> tuple[float, float, float]:
        self.pos += -(self.pos - 4) % 8
        value = _D3.unpack_from(self.buf, self.pos)
        self.pos += 24
        return value

    def stamp(self) -> int:
        sec = self.i32()
        return sec * 1_000_000_000 + self.u32()

    def header(self) -> int:
        """Read a std_msgs/Header; return its stamp [ns]."""
        stamp = self.stamp()
        self.skip_string()
        return stamp


def _parse_point(buf: bytes) -> tuple[int, tuple[float, ...]]:
    c = _Cdr(buf)
    stamp = c.header()
    return stamp, c.vec3()


def _parse_odometry(buf: bytes) -> tuple[int, tuple[float, ...]]:
    c = _Cdr(buf)
    stamp = c.header()
    c.skip_string()  # child_frame_id
    position = c.vec3()
    c.skip_f64(4 + 36)  # orientation, pose covariance
    linear = c.vec3()
    return stamp, position + linear


def parse_reference(buf: bytes) -> tuple[int, tuple[float, ...]]:
    """MultiDOFJointTrajectory in CDR: stamp [ns] and (p, v, a) of points[0], 9 floats; v, a
    zero when absent. ValueError when it has no point or transform, struct.error when it is
    truncated."""
    c = _Cdr(buf)
    stamp = c.header()
    for _ in range(c.u32()):  # joint_names
        c.skip_string()
    if c.u32() == 0:
        raise ValueError("no trajectory point")
    n = c.u32()  # transforms: translation (3 doubles), rotation (4)
    if n == 0:
        raise ValueError("points[0] has no transform")
    p = c.vec3()
    c.skip_f64(4 + 7 * (n - 1))
    out = p
    for _ in range(2):  # velocities, accelerations: linear (3 doubles), angular (3)
        n = c.u32()
        if n == 0:
            out += (0.0, 0.0, 0.0)
            continue
        out += c.vec3()
        c.skip_f64(3 + 6 * (n - 1))
    return stamp, out


def _parse_clock(buf: bytes) -> tuple[int, tuple[float, ...]]:
    c = _Cdr(buf)
    return c.stamp(), ()


# ---------------------------------------------------------------------------------------------
# reading


@contextmanager
def open_bag(path: str | Path) -> Iterator[AnyReader]:
    """Open a rosbag2 directory with ``AnyReader`` (a context manager), or raise
    :class:`BagError` naming the path."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    if not path.is_dir() or not (path / "metadata.yaml").is_file():
        raise BagError(f"{path}: not a rosbag2 bag (a directory with metadata.yaml)")
    try:
        reader = AnyReader([path])
        reader.open()
    except _READ_ERRORS as exc:
        raise BagError(f"{path}: cannot read the bag ({exc})") from None
    try:
        yield reader
    finally:
        reader.close()


def read_custom_data(path: str | Path) -> dict[str, str]:
    """``custom_data`` of a bag's ``metadata.yaml`` (empty when it has none or is unreadable:
    it is provenance, not data)."""
    import yaml

    try:
        meta = yaml.safe_load((Path(path) / "metadata.yaml").read_text(encoding="utf-8"))
        data = meta["rosbag2_bagfile_information"].get("custom_data") or {}
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError):
        return {}
    return {str(k): str(v) for k, v in data.items()} if isinstance(data, dict) else {}


def find_topic(topics: Iterable[str], name: str) -> str | None:
    """The bag topic that stands for contract topic ``name`` (``reference``, ``/clock``).

    Exact match first (with or without the leading slash), then the only topic ending in
    ``/name`` (a recording made under a namespace); None when there is none or it is ambiguous.
    """
    want = name.lstrip("/")
    topics = list(topics)
    for topic in topics:
        if topic.lstrip("/") == want:
            return topic
    suffix = [t for t in topics if t.endswith("/" + want)]
    return suffix[0] if len(suffix) == 1 else None


def _topic_of_type(reader: AnyReader, path: Path, name: str, msgtype: str) -> str | None:
    topic = find_topic(reader.topics, name)
    if topic is None:
        return None
    have = reader.topics[topic].msgtype
    if have != msgtype:
        raise BagError(f"{path}: topic {topic} has type {have}, expected {msgtype}")
    return topic


def _read_topics(
    reader: AnyReader, path: Path, wanted: Mapping[str, tuple[Any, int]]
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """One pass over the bag: per topic of ``wanted`` (topic -> (parser, width)), the header
    stamps [ns], log times [ns] and parsed values, shape (n, width), in log-time order."""
    connections = [c for topic in wanted for c in reader.topics[topic].connections]
    stamps: dict[str, list[int]] = {topic: [] for topic in wanted}
    logs: dict[str, list[int]] = {topic: [] for topic in wanted}
    values: dict[str, list[tuple[float, ...]]] = {topic: [] for topic in wanted}
    parsers = {topic: parse for topic, (parse, _) in wanted.items()}
    for connection, log_ns, raw in reader.messages(connections=connections):
        topic = connection.topic
        try:
            stamp, value = parsers[topic](raw)
        except (ValueError, struct.error) as exc:
            i = len(stamps[topic])
            raise BagError(f"{path}: {topic} message {i}: cannot parse it ({exc})") from None
        stamps[topic].append(stamp)
        logs[topic].append(log_ns)
        values[topic].append(value)
    return {
        topic: (
            np.array(stamps[topic], dtype=np.int64),
            np.array(logs[topic], dtype=np.int64),
            np.array(values[topic], dtype=float).reshape(len(values[topic]), width),
        )
        for topic, (_, width) in wanted.items()
    }


@dataclass(frozen=True)
class ReferenceTrack:
    """A reference as read from a bag, in log-time order.

    Attributes
    ----------
    t_ns : ndarray of int64, shape (n,)
        Header stamps [ns], increasing.
    p, v, a : ndarray, shape (n, 3)
        Desired position [m], velocity [m/s], acceleration [m/s^2].
    topic : str
        The bag topic the samples came from.
    """

    t_ns: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    topic: str = REFERENCE_TOPIC

    def __len__(self) -> int:
        return len(self.t_ns)

    def consistency(self) -> DerivativeConsistency | None:
        """How well v is the derivative of p over the stamps, and a of v
        (:func:`~microrobot_control.reference.derivative_consistency`); None for one sample."""
        if len(self) < 2:
            return None
        return derivative_consistency(self.t_ns, self.p, self.v, self.a)


def _check_track(path: Path, topic: str, t: np.ndarray, data: np.ndarray) -> None:
    if len(t) == 0:
        raise BagError(f"{path}: topic {topic} has no messages")
    bad = np.flatnonzero(~np.all(np.isfinite(data), axis=1))
    if len(bad):
        raise BagError(
            f"{path}: {topic} message {bad[0]} (stamp {t[bad[0]]} ns) has a non-finite value"
        )
    back = np.flatnonzero(np.diff(t) <= 0)
    if len(back):
        i = back[0] + 1
        raise BagError(
            f"{path}: {topic} stamps do not increase at message {i} ({t[i - 1]} ns, then {t[i]} ns)"
        )


def read_reference(path: str | Path) -> ReferenceTrack:
    """Read and check the ``reference`` topic of a bag (MCAP or sqlite3).

    Raises
    ------
    BagError
        The path is missing or not a rosbag2 bag; there is no ``reference`` topic or it has
        another type; it is empty; a value is not finite; the header stamps do not increase.
    """
    path = Path(path)
    with open_bag(path) as reader:
        topic = _topic_of_type(reader, path, "reference", REFERENCE_TYPE)
        if topic is None:
            have = ", ".join(sorted(reader.topics)) or "none"
            raise BagError(f"{path}: no reference topic (topics: {have})")
        t, _, data = _read_topics(reader, path, {topic: (parse_reference, 9)})[topic]
    _check_track(path, topic, t, data)
    return ReferenceTrack(t, data[:, 0:3], data[:, 3:6], data[:, 6:9], topic)


@dataclass(frozen=True)
class RawTopic:
    """The serialised messages of one topic, in log-time order, with their header stamps.

    Attributes
    ----------
    topic : str
        Bag topic name.
    msgtype : str
        ROS 2 type name.
    stamp_ns, log_ns : ndarray of int64, shape (n,)
        ``header.stamp`` and log time of each message [ns].
    data : list of bytes
        The CDR bytes as stored.
    """

    topic: str
    msgtype: str
    stamp_ns: np.ndarray
    log_ns: np.ndarray
    data: list[bytes]

    def __len__(self) -> int:
        return len(self.data)


_STAMP = struct.Struct("<iI")


def restamped(data: bytes, stamp_ns: int) -> bytes:
    """A copy of the serialised message ``data`` (CDR_LE, first field a std_msgs/Header) with
    its header stamp set to ``stamp_ns`` [ns]; the rest is untouched, so a replay publishes
    the recorded bytes without deserialising and serialising them again.

    Raises ValueError for anything but a little-endian CDR message long enough for a stamp.
    """
    if len(data) < 12 or data[0] != 0 or data[1] != 1:
        raise ValueError("not a little-endian CDR message with a header")
    stamp_ns = int(stamp_ns)
    if stamp_ns < 0:
        raise ValueError(f"stamp {stamp_ns} ns is negative")
    out = bytearray(data)
    # The stamp is the message's first field: sec (int32) then nanosec (uint32), at offset 4.
    _STAMP.pack_into(out, 4, stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
    return bytes(out)


def _parse_header_only(buf: bytes) -> tuple[int, tuple[float, ...]]:
    return _Cdr(buf).stamp(), ()


def read_raw(path: str | Path, name: str, msgtype: str) -> RawTopic | None:
    """The raw messages of topic ``name`` (any type whose first field is a std_msgs/Header).

    Returns None when the bag has no such topic; raises :class:`BagError` when it has one of
    another type, or is not a bag.
    """
    path = Path(path)
    with open_bag(path) as reader:
        topic = _topic_of_type(reader, path, name, msgtype)
        if topic is None:
            return None
        stamps: list[int] = []
        logs: list[int] = []
        data: list[bytes] = []
        for i, (_, log_ns, raw) in enumerate(
            reader.messages(connections=reader.topics[topic].connections)
        ):
            try:
                stamps.append(_parse_header_only(raw)[0])
            except (ValueError, struct.error) as exc:
                raise BagError(f"{path}: {topic} message {i}: cannot parse it ({exc})") from None
            logs.append(log_ns)
            data.append(bytes(raw))
    return RawTopic(
        topic, msgtype, np.array(stamps, dtype=np.int64), np.array(logs, dtype=np.int64), data
    )


# ---------------------------------------------------------------------------------------------
# recorded sessions


@dataclass(frozen=True)
class Series:
    """The messages of one topic, in log-time order.

    Attributes
    ----------
    topic : str or None
        The bag topic, None when the bag does not have it (then every array is empty).
    stamp_ns : ndarray of int64, shape (n,)
        Header stamps [ns] (``/clock``: the clock value).
    log_ns : ndarray of int64, shape (n,)
        Log times [ns] (the recorder's wall-clock receive times).
    fields : dict of str to ndarray
        Named values, each of shape (n, 3).
    """

    topic: str | None
    stamp_ns: np.ndarray
    log_ns: np.ndarray
    fields: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.stamp_ns)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.fields[name]


@dataclass(frozen=True)
class DiagnosticStatusRecord:
    """One ``diagnostic_msgs/DiagnosticStatus`` (level 0 OK, 1 WARN, 2 ERROR, 3 STALE)."""

    name: str
    level: int
    message: str
    hardware_id: str
    values: dict[str, str]


@dataclass(frozen=True)
class DiagnosticsRecord:
    """One ``diagnostic_msgs/DiagnosticArray`` as recorded."""

    stamp_ns: int
    log_ns: int
    status: tuple[DiagnosticStatusRecord, ...]


#: Session topics: contract name -> (type, parser, field names).
_SESSION_TOPICS: dict[str, tuple[str, Any, tuple[str, ...]]] = {
    "ground_truth": (ODOMETRY_TYPE, _parse_odometry, ("position", "velocity")),
    "state_estimate": (ODOMETRY_TYPE, _parse_odometry, ("position", "velocity")),
    "measured_position": (POINT_TYPE, _parse_point, ("position",)),
    "reference": (REFERENCE_TYPE, parse_reference, ("p", "v", "a")),
    "gradient_command": (VECTOR_TYPE, _parse_point, ("vector",)),
    "applied_gradient": (VECTOR_TYPE, _parse_point, ("vector",)),
    "clock": (CLOCK_TYPE, _parse_clock, ()),
}

#: The topics :func:`read_session` knows, by the attribute of :class:`Session` they fill.
SESSION_TOPICS = (*_SESSION_TOPICS, "diagnostics")


@dataclass(frozen=True)
class Session:
    """A recorded graph session as arrays, one :class:`Series` per topic.

    ``ground_truth`` and ``state_estimate`` have fields ``position`` [m] and ``velocity``
    [m/s]; ``measured_position`` has ``position`` [m]; ``reference`` has ``p`` [m], ``v``
    [m/s], ``a`` [m/s^2]; ``gradient_command`` and ``applied_gradient`` have ``vector``
    [T/m]; ``clock`` has its value in ``stamp_ns``. ``diagnostics`` keeps every status.
    """

    path: Path
    topics: dict[str, str]
    counts: dict[str, int]
    ground_truth: Series
    state_estimate: Series
    measured_position: Series
    reference: Series
    gradient_command: Series
    applied_gradient: Series
    clock: Series
    diagnostics: tuple[DiagnosticsRecord, ...]
    #: ``custom_data`` of ``metadata.yaml`` (the recorder's ``log_time_is``, its lag, ...)
    custom_data: Mapping[str, str] = field(default_factory=dict)

    def require(self, *names: str) -> None:
        """Raise :class:`BagError` naming the first of ``names`` with no messages."""
        for name in names:
            data = getattr(self, name)
            if len(data) == 0:
                shown = "/clock" if name == "clock" else name
                raise BagError(f"{self.path}: topic {shown} is missing or empty")


def _level(value: Any) -> int:
    if isinstance(value, (bytes, bytearray)):
        return value[0] if value else 0
    return int(value)


def _read_diagnostics(reader: AnyReader, topic: str) -> tuple[DiagnosticsRecord, ...]:
    out = []
    for connection, log_ns, raw in reader.messages(connections=reader.topics[topic].connections):
        msg = reader.deserialize(raw, connection.msgtype)
        status = tuple(
            DiagnosticStatusRecord(
                name=s.name,
                level=_level(s.level),
                message=s.message,
                hardware_id=s.hardware_id,
                values={kv.key: kv.value for kv in s.values},
            )
            for s in msg.status
        )
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        out.append(DiagnosticsRecord(int(stamp), int(log_ns), status))
    return tuple(out)


def read_session(path: str | Path, *, require: Sequence[str] = ()) -> Session:
    """Read a recorded graph session (see :data:`SESSION_TOPICS`).

    Parameters
    ----------
    path : str or Path
        rosbag2 directory, MCAP or sqlite3.
    require : sequence of str
        Session attributes (``ground_truth``, ``reference``, ...) that must have messages.

    Raises
    ------
    BagError
        Not a bag; a known topic has another type; a required topic is missing or empty; a
        message cannot be parsed.
    """
    path = Path(path)
    unknown = [r for r in require if r not in SESSION_TOPICS]
    if unknown:
        raise BagError(f"unknown session topic(s): {', '.join(unknown)}")
    series: dict[str, Any] = {}
    with open_bag(path) as reader:
        topics = {name: info.msgtype or "?" for name, info in reader.topics.items()}
        counts = {name: info.msgcount for name, info in reader.topics.items()}
        found: dict[str, str | None] = {
            name: _topic_of_type(reader, path, "/clock" if name == "clock" else name, msgtype)
            for name, (msgtype, _, _) in _SESSION_TOPICS.items()
        }
        wanted = {
            topic: (_SESSION_TOPICS[name][1], 3 * len(_SESSION_TOPICS[name][2]))
            for name, topic in found.items()
            if topic is not None
        }
        data = _read_topics(reader, path, wanted)
        for name, topic in found.items():
            names = _SESSION_TOPICS[name][2]
            if topic is None:
                empty = np.zeros(0, dtype=np.int64)
                fields = {n: np.zeros((0, 3)) for n in names}
                series[name] = Series(None, empty, empty.copy(), fields)
                continue
            stamps, logs, values = data[topic]
            fields = {n: values[:, 3 * i : 3 * i + 3] for i, n in enumerate(names)}
            series[name] = Series(topic, stamps, logs, fields)
        topic = _topic_of_type(reader, path, "diagnostics", DIAGNOSTICS_TYPE)
        diagnostics = _read_diagnostics(reader, topic) if topic is not None else ()
    session = Session(
        path, topics, counts, diagnostics=diagnostics, custom_data=read_custom_data(path), **series
    )
    session.require(*require)
    return session


def _parse_joint_state(buf: bytes) -> tuple[int, tuple[str, ...], np.ndarray]:
    """Stamp [ns], names and efforts of one sensor_msgs/JointState in CDR_LE."""
    c = _Cdr(buf)
    stamp = c.header()
    names = tuple(c.string() for _ in range(c.u32()))
    for _ in range(2):  # position, velocity
        n = c.u32()
        if n:
            c.skip_f64(n)
    n = c.u32()
    effort = np.zeros(0)
    if n:
        c.pos += -(c.pos - 4) % 8
        effort = np.frombuffer(bytes(c.buf[c.pos : c.pos + 8 * n]), dtype="<f8").copy()
        if len(effort) != n:
            raise ValueError(f"{n} efforts announced, {len(effort)} present")
    return stamp, names, effort


@dataclass(frozen=True)
class CoilCurrents:
    """``coil_currents`` as recorded: stamps [ns] (n,), coil names (k,), currents [A] (n, k)."""

    stamp_ns: np.ndarray
    names: tuple[str, ...]
    current: np.ndarray


def read_coil_currents(path: str | Path, *, once_per_stamp: bool = True) -> CoilCurrents | None:
    """The ``coil_currents`` topic of a session (sensor_msgs/JointState, effort = current [A])
    in stamp order, or None when the bag has none. With ``once_per_stamp``, one sample per
    stamp, the first recorded; otherwise every copy. Messages whose names differ from the
    first one's are a :class:`BagError` (one coil set per session)."""
    path = Path(path)
    with open_bag(path) as reader:
        topic = _topic_of_type(reader, path, "coil_currents", JOINT_STATE_TYPE)
        if topic is None:
            return None
        stamps, rows, names = [], [], None
        for _, _, raw in reader.messages(connections=reader.topics[topic].connections):
            # Parsed here, several times faster than a full deserialisation. It also reads the
            # sessions recorded before the coil driver's bytes were exact CDR (8 stray bytes
            # at the end, which rosbags' strict size check refuses).
            try:
                stamp, these, effort = _parse_joint_state(raw)
            except (ValueError, struct.error, UnicodeDecodeError) as exc:
                raise BagError(f"{path}: {topic}: unreadable message ({exc})") from None
            if names is None:
                names = these
            elif these != names:
                raise BagError(f"{path}: {topic}: the coil names changed within the session")
            if len(effort) != len(these):
                raise BagError(f"{path}: {topic}: {len(effort)} efforts for {len(these)} coils")
            stamps.append(stamp)
            rows.append(effort)
    if names is None:
        return None
    stamps, rows = np.asarray(stamps, dtype=np.int64), np.array(rows).reshape(len(rows), -1)
    if once_per_stamp:
        # A lock-step step published again is answered again, with the same stamp (with most
        # steps repeated, the thermal model's median interval was 0 and the report failed).
        unique, first = np.unique(stamps, return_index=True)
        return CoilCurrents(unique, names, rows[first])
    order = np.argsort(stamps, kind="stable")
    return CoilCurrents(stamps[order], names, rows[order])


# ---------------------------------------------------------------------------------------------
# synthetic reference


def _smoothstep5(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic 0 -> 1 on [0, 1] with zero first and second derivatives at both ends."""
    s = np.clip(tau, 0.0, 1.0)
    inside = (tau > 0.0) & (tau < 1.0)
    w = s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
    dw = np.where(inside, 30.0 * s**2 * (1.0 - s) ** 2, 0.0)
    ddw = np.where(inside, 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s), 0.0)
    return w, dw, ddw


def synthetic_reference(
    duration_s: float = 60.0,
    rate_hz: float = 1000.0,
    start: Sequence[float] = (1e-3, 1e-3, 2.5e-3),
    seed: int = 0,
    *,
    box_m: Sequence[float] = (4e-3, 4e-3, 2e-3),
    max_speed_mps: float = 1e-3,
    ramp_s: float = 8.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A smooth generated 3D reference that starts at rest at ``start``.

    Per axis, a sum of three sinusoids with random amplitudes, frequencies (0.05 to 0.3
    rad/s) and phases, each shifted to be zero at t = 0, faded in by a quintic ramp over
    ``ramp_s``: ``p(t) = start + w(t) f(t)`` with ``w(0) = w'(0) = w''(0) = 0``. Position,
    velocity and acceleration are exact (analytic) and continuous; the whole excursion is
    scaled so that it stays within 90 % of ``box_m`` around ``start`` and the 3D speed peaks
    at ``max_speed_mps`` or less. With the defaults |a| stays below 1e-3 m/s^2, and the
    feed-forward ``a |v| + |a|`` (a = 153.6 1/s) below 0.2 m/s^2 per axis. Not
    :class:`microrobot_control.reference.LissajousReference`, so a graph run on it tracks
    something other than the built-in reference.

    Parameters
    ----------
    duration_s : float
        Length [s]; samples at ``k / rate_hz`` for ``k = 0 .. n-1``, ``t < duration_s``.
    rate_hz : float
        Sample rate [Hz].
    start : sequence of 3 float
        Starting point [m] (the robot's injection point by default).
    seed : int
        Seed of the amplitudes, frequencies and phases (same seed, same track).
    box_m : sequence of 3 float
        Half-widths of the allowed box around ``start`` [m].
    max_speed_mps : float
        Cap on the peak 3D speed [m/s].
    ramp_s : float
        Fade-in time [s].

    Returns
    -------
    t_ns : ndarray of int64, shape (n,)
        Sample times [ns].
    p, v, a : ndarray, shape (n, 3)
        Position [m], velocity [m/s], acceleration [m/s^2].
    """
    if not (duration_s > 0 and rate_hz > 0 and max_speed_mps > 0 and ramp_s > 0):
        raise ValueError("duration_s, rate_hz, max_speed_mps and ramp_s must be positive")
    start = np.asarray(start, dtype=float).reshape(3)
    box = np.asarray(box_m, dtype=float).reshape(3)
    n = int(math.ceil(duration_s * rate_hz - 1e-9))
    k = np.arange(n, dtype=np.int64)
    t_ns = np.round(k * (1e9 / rate_hz)).astype(np.int64)
    t = (t_ns * 1e-9)[:, None]

    rng = np.random.default_rng(seed)
    terms = 3
    amplitude = rng.uniform(0.4, 1.0, (terms, 3)) * box / terms
    omega = rng.uniform(0.05, 0.3, (terms, 3))
    phase = rng.uniform(0.0, 2.0 * np.pi, (terms, 3))
    f = np.zeros((n, 3))
    df = np.zeros((n, 3))
    ddf = np.zeros((n, 3))
    for j in range(terms):
        arg = omega[j] * t + phase[j]
        f += amplitude[j] * (np.sin(arg) - np.sin(phase[j]))
        df += amplitude[j] * omega[j] * np.cos(arg)
        ddf -= amplitude[j] * omega[j] ** 2 * np.sin(arg)
    w, dw, ddw = _smoothstep5(t[:, 0] / ramp_s)
    w, dw, ddw = w[:, None], dw[:, None] / ramp_s, ddw[:, None] / ramp_s**2  # d/dt, not d/dtau
    dp = w * f
    v = dw * f + w * df
    a = ddw * f + 2.0 * dw * df + w * ddf

    scale = min(
        1.0,
        float(np.min(0.9 * box / np.maximum(np.max(np.abs(dp), axis=0), 1e-300))),
        max_speed_mps / max(float(np.max(np.linalg.norm(v, axis=1))), 1e-300),
    )
    return t_ns, start + scale * dp, scale * v, scale * a
