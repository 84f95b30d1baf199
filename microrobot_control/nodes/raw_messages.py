"""Messages published as pre-serialised CDR: a template filled in place, no message objects.

Building a nav_msgs/Odometry in Python and publishing it costs about 90 us of CPU on a small
machine; filling the stamp and six doubles of a serialised template and publishing the bytes
(rclpy's ``publish`` takes ``bytes``) about 25 us. Worth it on the 1 kHz path for messages no
node in the process reads as objects (the plant's measurement and ground truth, the coil
currents). The bytes are those rclpy would have produced for the same values (tested).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from functools import reduce
from typing import Any

from rclpy.serialization import serialize_message

_STAMP = struct.Struct("<iI")
_F64 = struct.Struct("<d")


class CdrTemplate:
    """A message serialised once, with the stamp and some float64 fields filled per call.

    Parameters
    ----------
    msg : ROS message
        The template: every field but the stamp and ``fields`` keeps its value (frame ids,
        orientation, joint names, ...). Its first field must be a ``std_msgs/Header``.
    fields : sequence of str
        Dotted paths to float64 fields (``"pose.pose.position.x"``) or to an element of a
        float64 sequence of fixed length in the template (``"effort[3]"``), in the order
        :meth:`fill` takes their values.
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
        data = serialize_message(probe)
        if len(data) < 12 or data[0] != 0 or data[1] != 1:
            raise ValueError("not a little-endian CDR message")
        self.offsets: list[int] = []
        for path, value in zip(fields, sentinels, strict=True):
            pattern = _F64.pack(value)
            at = data.find(pattern)
            if at < 0 or data.find(pattern, at + 1) >= 0:
                raise ValueError(f"field {path}: not found once in the serialised message")
            self.offsets.append(at)
        self._template = bytes(serialize_message(msg))
        if len(self._template) != len(data):
            raise ValueError("the template's size depends on the filled fields")
        self._pack = struct.Struct("<" + "d" * len(fields)) if self._contiguous() else None

    def _contiguous(self) -> bool:
        return all(b - a == 8 for a, b in zip(self.offsets, self.offsets[1:], strict=False))

    def fill(self, stamp_ns: int, values: Sequence[float]) -> bytes:
        """The serialised message stamped ``stamp_ns`` [ns] with ``values`` in ``fields``."""
        buf = bytearray(self._template)
        stamp_ns = int(stamp_ns)
        _STAMP.pack_into(buf, 4, stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
        if self._pack is not None and self.offsets:
            self._pack.pack_into(buf, self.offsets[0], *values)
        else:
            for offset, value in zip(self.offsets, values, strict=True):
                _F64.pack_into(buf, offset, value)
        return bytes(buf)


def _copy(msg: Any) -> Any:
    from rclpy.serialization import deserialize_message

    return deserialize_message(serialize_message(msg), type(msg))


def _assign(msg: Any, path: str, value: float) -> None:
    head, _, last = path.rpartition(".")
    owner = reduce(getattr, head.split("."), msg) if head else msg
    if last.endswith("]"):
        name, _, index = last[:-1].partition("[")
        array = getattr(owner, name)
        if not 0 <= int(index) < len(array):
            raise ValueError(f"field {path}: the template's {name} has {len(array)} elements")
        array[int(index)] = value
        setattr(owner, name, array)
    else:
        setattr(owner, last, value)
