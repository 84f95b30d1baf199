"""Reading bags: the reference, raw topics, recorded sessions and coil currents."""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2.errors import ReaderError
from rosbags.serde import SerdeError
from rosbags.typesys import TypesysError

from .. import interface as _graph
from ..world.reference import DerivativeConsistency, derivative_consistency
from .cdr import (
    _parse_clock,
    _parse_header_only,
    _parse_joint_state,
    _parse_odometry,
    _parse_point,
    parse_reference,
)
from .errors import BagError
from .types import (
    CLOCK_TYPE,
    DIAGNOSTICS_TYPE,
    JOINT_STATE_TYPE,
    ODOMETRY_TYPE,
    POINT_TYPE,
    REFERENCE_TOPIC,
    REFERENCE_TYPE,
    VECTOR_TYPE,
)

_READ_ERRORS = (AnyReaderError, ReaderError, SerdeError, TypesysError, OSError, ValueError)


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
        (:func:`~microrobot_control.world.reference.derivative_consistency`); None for one
        sample."""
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
        topic = _topic_of_type(reader, path, _graph.REFERENCE, REFERENCE_TYPE)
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
    _graph.GROUND_TRUTH: (ODOMETRY_TYPE, _parse_odometry, ("position", "velocity")),
    _graph.STATE_ESTIMATE: (ODOMETRY_TYPE, _parse_odometry, ("position", "velocity")),
    _graph.MEASURED_POSITION: (POINT_TYPE, _parse_point, ("position",)),
    _graph.REFERENCE: (REFERENCE_TYPE, parse_reference, ("p", "v", "a")),
    _graph.GRADIENT_COMMAND: (VECTOR_TYPE, _parse_point, ("vector",)),
    _graph.APPLIED_GRADIENT: (VECTOR_TYPE, _parse_point, ("vector",)),
    _graph.CLOCK.lstrip("/"): (CLOCK_TYPE, _parse_clock, ()),
}

#: The topics :func:`read_session` knows, by the attribute of :class:`Session` they fill.
SESSION_TOPICS = (*_SESSION_TOPICS, _graph.DIAGNOSTICS)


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
        # Any: a diagnostic_msgs/DiagnosticArray of the typestore (deserialize says object)
        msg: Any = reader.deserialize(raw, connection.msgtype)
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
        topic = _topic_of_type(reader, path, _graph.DIAGNOSTICS, DIAGNOSTICS_TYPE)
        diagnostics = _read_diagnostics(reader, topic) if topic is not None else ()
    session = Session(
        path, topics, counts, diagnostics=diagnostics, custom_data=read_custom_data(path), **series
    )
    session.require(*require)
    return session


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
        topic = _topic_of_type(reader, path, _graph.COIL_CURRENTS, JOINT_STATE_TYPE)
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
    t_ns, current = np.asarray(stamps, dtype=np.int64), np.array(rows).reshape(len(rows), -1)
    if once_per_stamp:
        # A lock-step step published again is answered again, with the same stamp (with most
        # steps repeated, the thermal model's median interval was 0 and the report failed).
        unique, first = np.unique(t_ns, return_index=True)
        return CoilCurrents(unique, names, current[first])
    order = np.argsort(t_ns, kind="stable")
    return CoilCurrents(t_ns[order], names, current[order])
