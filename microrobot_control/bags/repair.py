"""Recover a bag whose recorder died before closing it (kill -9, a crash, power lost).

The recorder closes its MCAP chunk at least every second (:class:`~microrobot_control.bags.
RawBagWriter`, ``flush_period_s``) and the chunks carry the schemas and channels of their
messages: what is on disk after a crash is a run of complete chunks, perhaps a partial one, and
no summary, footer or ``metadata.yaml``, which every reader (rosbags, rosbag2) refuses.
:func:`repair_bag` reads the records in order with the mcap library's stream reader, stops at
the first incomplete one, and writes what it read into a new, closed bag: every message as it
was on disk (bytes and log time), each topic with its type, definition and the QoS its
publishers offered. What is lost is the chunk that was not closed: at most the last second.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

from ..errors import MicrorobotError


class BagRepairError(MicrorobotError):
    """Nothing to repair, or nothing readable."""


class RepairReport(NamedTuple):
    """What :func:`repair_bag` recovered."""

    source: Path
    output: Path
    messages: int
    topics: dict[str, int]
    truncated: bool  # the file ended inside a record (the unclosed chunk)
    span_s: float  # first to last log time recovered [s]


def _mcap_file(bag: Path) -> Path:
    if bag.is_file() and bag.suffix == ".mcap":
        return bag
    files = sorted(bag.glob("*.mcap")) if bag.is_dir() else []
    if not files:
        raise BagRepairError(f"{bag}: no .mcap file to repair")
    if len(files) > 1:
        raise BagRepairError(f"{bag}: {len(files)} .mcap files; name the one to repair")
    return files[0]


def _records(path: Path) -> Iterator[object]:
    """The records of ``path`` in order; ends quietly at the first incomplete one."""
    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader

    with path.open("rb") as stream:
        reader = StreamReader(stream, validate_crcs=True)
        try:
            yield from reader.records
        except (McapError, EOFError, struct.error, ValueError) as exc:
            yield exc  # the end: a partial record


def repair_bag(bag: str | Path, *, out: str | Path | None = None) -> RepairReport:
    """Write the readable part of an unclosed MCAP bag into a new bag.

    Parameters
    ----------
    bag : str or Path
        The bag directory (or its ``.mcap`` file) the recorder left.
    out : str or Path, optional, keyword-only
        The bag to write; it must not exist. Default: ``<bag>_repaired`` beside it.

    Raises
    ------
    BagRepairError
        No ``.mcap`` file, a bag that is closed already (nothing to repair), or not one
        message readable.
    """
    from mcap.records import Channel, Message, Schema
    from rosbags.rosbag2.metadata import parse_qos

    from .writing import RawBagWriter

    bag = Path(bag)
    source = _mcap_file(bag)
    directory = source.parent
    if (directory / "metadata.yaml").exists() and out is None:
        raise BagRepairError(f"{directory}: has its metadata.yaml: closed, nothing to repair")
    output = Path(out) if out is not None else directory.with_name(directory.name + "_repaired")
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    topics: dict[str, int] = {}
    first = last = None
    truncated = False
    writer: RawBagWriter | None = None
    try:
        for record in _records(source):
            if isinstance(record, Exception):
                truncated = True
                break
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    continue  # its channel was in the lost part: cannot be typed
                if writer is None:
                    writer = RawBagWriter(output, compress=True)
                if not writer.has_topic(channel.topic):
                    schema = schemas[channel.schema_id]
                    qos = channel.metadata.get("offered_qos_profiles", "")
                    writer.add_topic(
                        channel.topic, schema.name, offered_qos=parse_qos(qos) if qos else ()
                    )
                    topics[channel.topic] = 0
                writer.write(channel.topic, record.log_time, record.data)
                topics[channel.topic] += 1
                first = record.log_time if first is None else min(first, record.log_time)
                last = record.log_time if last is None else max(last, record.log_time)
    finally:
        if writer is not None:
            writer.close()
    if writer is None:
        raise BagRepairError(f"{source}: no readable message")
    # the writer is made for a message, and that iteration sets both (or raises out of here)
    assert first is not None and last is not None
    return RepairReport(
        source=source,
        output=output,
        messages=sum(topics.values()),
        topics=topics,
        truncated=truncated,
        span_s=(last - first) * 1e-9,
    )
