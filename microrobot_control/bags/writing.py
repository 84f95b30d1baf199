"""Writing bags: a raw-bytes recorder's writer and reference bags (MCAP or SQLite3)."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError

from .errors import BagError
from .types import REFERENCE_TOPIC, REFERENCE_TYPE, typestore

#: Storage keywords accepted by the writers.
STORAGES = ("mcap", "sqlite3")

_STORAGE_PLUGINS = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
_BAG_VERSION: Final = 9  # Final: the literal 9 that Writer's Literal[8, 9] wants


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
        After a crash, what was flushed is recoverable (:mod:`microrobot_control.bags.repair`).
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
        storage.close_chunk()  # type: ignore[union-attr]  # rosbags internal: MCAP writer only
        storage.bio.flush()  # type: ignore[union-attr]  # rosbags internal: MCAP writer only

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
