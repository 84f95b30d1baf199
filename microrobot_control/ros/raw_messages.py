"""Messages published as pre-serialised CDR: a template filled in place, no message objects.

Building a nav_msgs/Odometry in Python and publishing it costs about 90 us of CPU on a small
machine; filling the stamp and six doubles of a serialised template and publishing the bytes
(rclpy's ``publish`` takes ``bytes``) about 25 us. Worth it on the 1 kHz path for messages no
node in the process reads as objects (the plant's measurement and ground truth, the coil
currents).

The template is serialised by ``rosbags``, not by ``rclpy.serialization.serialize_message``:
that function returns rmw_fastrtps's *estimated* size, not the serialised length, so for a
message with empty float64 sequences (a ``JointState`` with only ``effort``) its bytes end in
8 bytes of whatever was in memory, and padding bytes are left uninitialised too. Published, such
bytes are what a subscriber (and the recorder) receives; rosbags refuses them ("CDR message size
mismatch"). The bytes here are exact CDR with zero padding: the same bytes a normal rclpy
publish puts on the wire, up to the padding's content, and the same every run (tested).
"""

from __future__ import annotations

import struct
from array import array
from collections.abc import Sequence
from functools import reduce
from typing import Any

import numpy as np
from rclpy.serialization import deserialize_message

from ..bags import pack_stamp, typestore

_F64 = struct.Struct("<d")
_STORE = typestore()


def serialize_exact(msg: Any) -> bytes:
    """A ROS message as exact little-endian CDR (its true length, zero padding)."""
    return bytes(_STORE.serialize_cdr(_to_rosbags(msg), _type_name(msg)))


def _type_name(msg: Any) -> str:
    package = type(msg).__module__.split(".", 1)[0]
    return f"{package}/msg/{type(msg).__name__}"


def _to_rosbags(msg: Any) -> Any:
    """The same message as an instance of rosbags' class for its type."""
    fields = {}
    for name in msg.get_fields_and_field_types():
        fields[name] = _value(getattr(msg, name))
    return _STORE.types[_type_name(msg)](**fields)


def _value(value: Any) -> Any:
    if hasattr(value, "get_fields_and_field_types"):
        return _to_rosbags(value)
    if isinstance(value, list):
        return [_value(item) for item in value]
    if isinstance(value, (array, np.ndarray)):
        return np.asarray(value)  # the element type is kept ('d' -> float64, ...)
    return value


class CdrTemplate:
    """A message serialised once, with the stamp and some float64 fields filled per call.

    Parameters
    ----------
    msg : ROS message
        The template: every field but the stamp and ``fields`` keeps its value (frame ids,
        orientation, joint names, ...). Its first field must be a ``std_msgs/Header``.
    fields : sequence of str
        Dotted paths to float64 fields (``"pose.pose.position.x"``, through elements of
        sequences the template holds: ``"points[0].transforms[0].translation.x"``) or to an
        element of a float64 sequence of fixed length in the template (``"effort[3]"``), in the
        order :meth:`fill` takes their values.
    """

    def __init__(self, msg: Any, fields: Sequence[str]) -> None:
        probe = _copy(msg)
        # Each field gets a distinct sentinel whose 8 bytes occur nowhere else; its position in
        # the serialised probe is the field's offset (CDR alignment included).
        sentinels = [
            _F64.unpack(bytes([0x5A, 0xA5, i + 1, 0x3C, 0xC3, 0x69, 0x96, 0x7F]))[0]
            for i in range(len(fields))
        ]
        for path, value in zip(fields, sentinels, strict=True):
            _assign(probe, path, value)
        data = serialize_exact(probe)
        if len(data) < 12 or data[0] != 0 or data[1] != 1:
            raise ValueError("not a little-endian CDR message")
        self.offsets: list[int] = []
        for path, value in zip(fields, sentinels, strict=True):
            pattern = _F64.pack(value)
            at = data.find(pattern)
            if at < 0 or data.find(pattern, at + 1) >= 0:
                raise ValueError(f"field {path}: not found once in the serialised message")
            self.offsets.append(at)
        self._template = serialize_exact(msg)
        if len(self._template) != len(data):
            raise ValueError("the template's size depends on the filled fields")
        self._pack = struct.Struct("<" + "d" * len(fields)) if self._contiguous() else None

    def _contiguous(self) -> bool:
        return all(b - a == 8 for a, b in zip(self.offsets, self.offsets[1:], strict=False))

    def fill(self, stamp_ns: int, values: Sequence[float]) -> bytes:
        """The serialised message stamped ``stamp_ns`` [ns] with ``values`` in ``fields``."""
        buf = bytearray(self._template)
        stamp_ns = int(stamp_ns)
        pack_stamp(buf, stamp_ns)
        if self._pack is not None and self.offsets:
            self._pack.pack_into(buf, self.offsets[0], *values)
        else:
            for offset, value in zip(self.offsets, values, strict=True):
                _F64.pack_into(buf, offset, value)
        return bytes(buf)


def _copy(msg: Any) -> Any:
    return deserialize_message(serialize_exact(msg), type(msg))


def _step(owner: Any, segment: str) -> Any:
    """``owner.segment``, where the segment may index a sequence (``points[0]``)."""
    if segment.endswith("]"):
        name, _, index = segment[:-1].partition("[")
        return getattr(owner, name)[int(index)]
    return getattr(owner, segment)


def _assign(msg: Any, path: str, value: float) -> None:
    head, _, last = path.rpartition(".")
    owner = reduce(_step, head.split("."), msg) if head else msg
    if last.endswith("]"):
        name, _, index = last[:-1].partition("[")
        array = getattr(owner, name)
        if not 0 <= int(index) < len(array):
            raise ValueError(f"field {path}: the template's {name} has {len(array)} elements")
        array[int(index)] = value
        setattr(owner, name, array)
    else:
        setattr(owner, last, value)
