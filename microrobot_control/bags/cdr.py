"""Little-endian CDR of the few messages read on hot paths: parsed and re-stamped in place."""

from __future__ import annotations

import struct

import numpy as np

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
    out: tuple[float, ...] = p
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


_STAMP = struct.Struct("<iI")


def pack_stamp(buf: bytearray, stamp_ns: int) -> None:
    """Write ``stamp_ns`` [ns] as the header stamp of the CDR_LE message in ``buf``, in place.

    The stamp is the message's first field, after the 4-byte encapsulation header: sec (int32)
    then nanosec (uint32), at offset 4. Shared by the replay (:func:`restamped`) and the
    nodes' pre-serialised templates (``ros.raw_messages``).
    """
    _STAMP.pack_into(buf, 4, stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)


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
    pack_stamp(out, stamp_ns)
    return bytes(out)


def _parse_header_only(buf: bytes) -> tuple[int, tuple[float, ...]]:
    return _Cdr(buf).stamp(), ()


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
