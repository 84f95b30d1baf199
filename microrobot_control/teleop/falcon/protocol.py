"""Wire format of the Novint Falcon (Novint SDK firmware): constants and the 16-byte codec.

Every packet, in both directions, is 16 bytes: ``'<'``, 14 payload bytes, ``'>'``. A payload
byte is ``0x41 + value``. Payload bytes 0-11 carry one nibble each (``'A'`` .. ``'P'``), four
per int16, least significant nibble first; payload byte 12 carries a whole flags byte; payload
byte 13 is reserved:

=============  ====================================  ===========================================
payload bytes  host -> Falcon (command)              Falcon -> host (status)
=============  ====================================  ===========================================
0 - 3          motor 1 torque, int16                 encoder 1 count, int16
4 - 7          motor 2 torque, int16                 encoder 2 count, int16
8 - 11         motor 3 torque, int16                 encoder 3 count, int16
12             flags (0-15): bit 0 homing mode,      bits 0-3 grip buttons, bits 4-6 "homed"
               bit 1 green, 2 blue, 3 red LED        flags of encoders 1-3 (so up to 0xC0)
13             reserved, sent as 0 (``'A'``)         reserved (0); ignored when decoding
=============  ====================================  ===========================================

No payload byte can be ``'<'`` (0x3C) or ``'>'`` (0x3E), so a byte stream can be
re-synchronised on the framing: a USB read can return part of a packet or several packets at
once, and `resync` picks the newest complete packet out of a byte buffer.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from .errors import PacketError

# -- USB and serial link -----------------------------------------------------------------------

VENDOR_ID = 0x0403  # FTDI
PRODUCT_ID = 0xCB48  # Novint Falcon (FT232R with Novint's product id)

HANDSHAKE_BAUD = 9600  # [baud] bootloader handshake
UPLOAD_BAUD = 142857  # [baud] firmware upload: 3 MHz / 21, what libftdi's "140000" really gives
NORMAL_BAUD = 1_500_000  # [baud] firmware running
FIRMWARE_LATENCY_MS = 16  # [ms] FTDI latency timer for the bootloader (1 ms makes it fail)
NORMAL_LATENCY_MS = 1  # [ms] FTDI latency timer when running, for a 1 kHz loop

HANDSHAKE_QUERY = b"\x0a\x43\x0d"
HANDSHAKE_REPLY = b"\x0a\x44\x2c\x0d"
UPLOAD_SYNC = b"\x41"  # sent after the handshake at UPLOAD_BAUD; echoed by the bootloader
FIRMWARE_CHUNK = 62  # [bytes] firmware is sent in chunks of this size, each echoed back

# -- packets -----------------------------------------------------------------------------------

PACKET_SIZE = 16
START = 0x3C  # '<'
END = 0x3E  # '>'
NIBBLE_BASE = 0x41  # 'A' encodes nibble 0

FLAG_HOMING = 0x01
LED_GREEN = 0x02
LED_BLUE = 0x04
LED_RED = 0x08
LED_MASK = LED_GREEN | LED_BLUE | LED_RED

BUTTON_MASK = 0x0F
HOMED_SHIFT = 4  # status byte bits 4, 5, 6: encoders 1, 2, 3 homed

INT16_MIN = -32768
INT16_MAX = 32767

# Byte value -> its two payload bytes, least significant nibble first.
_BYTE_TO_NIBBLES: tuple[bytes, ...] = tuple(
    bytes((NIBBLE_BASE + (v & 0x0F), NIBBLE_BASE + (v >> 4))) for v in range(256)
)
_NIBBLE_CHARS = bytes(range(NIBBLE_BASE, NIBBLE_BASE + 16))
_FLAG_CHARS = bytes(range(NIBBLE_BASE, 256))  # payload byte 12: 0x41 + a byte value
# bytes.translate table taking a payload byte to its value (other bytes are rejected before
# the table is used).
_TO_VALUE = bytes((b - NIBBLE_BASE) & 0xFF for b in range(256))
_START_BYTES = bytes((START,))
_END_BYTES = bytes((END,))
_RESERVED = bytes((NIBBLE_BASE,))
FLAGS_MAX = 0xFF - NIBBLE_BASE  # largest flags value a payload byte can carry


@dataclass(frozen=True, slots=True)
class Command:
    """A decoded host -> Falcon packet.

    Attributes
    ----------
    torques : tuple of int
        Motor commands of motors 1-3 [firmware counts, int16].
    homing : bool
        Homing mode requested.
    leds : int
        LED bits (`LED_GREEN`, `LED_BLUE`, `LED_RED`).
    """

    torques: tuple[int, int, int]
    homing: bool
    leds: int


@dataclass(frozen=True, slots=True)
class Status:
    """A decoded Falcon -> host packet.

    Attributes
    ----------
    encoders : tuple of int
        Encoder counts of motors 1-3 (int16).
    buttons : int
        Grip buttons, bits 0-3.
    homed : tuple of bool
        Homed flag of encoders 1-3.
    """

    encoders: tuple[int, int, int]
    buttons: int
    homed: tuple[bool, bool, bool]


def _int16_bytes(value: int, what: str) -> bytes:
    if not INT16_MIN <= value <= INT16_MAX:
        raise PacketError(f"Falcon packet: {what} {value} does not fit in an int16")
    u = value & 0xFFFF
    return _BYTE_TO_NIBBLES[u & 0xFF] + _BYTE_TO_NIBBLES[u >> 8]


def _pack(values: Sequence[int], flags: int, what: str) -> bytes:
    if len(values) != 3:
        raise PacketError(f"Falcon packet: expected 3 {what}s, got {len(values)}")
    v0, v1, v2 = values
    return b"".join(
        (
            _START_BYTES,
            _int16_bytes(v0, what),
            _int16_bytes(v1, what),
            _int16_bytes(v2, what),
            bytes((NIBBLE_BASE + flags,)),
            _RESERVED,
            _END_BYTES,
        )
    )


def _signed(u: int) -> int:
    return u - 0x10000 if u & 0x8000 else u


def _payload_ok(packet: bytes | bytearray | memoryview, i: int = 0) -> bool:
    """Whether the 14 payload bytes of the packet starting at `i` are in range."""
    return (
        not bytes(packet[i + 1 : i + 13]).translate(None, _NIBBLE_CHARS)
        and packet[i + 13] >= NIBBLE_BASE
        and NIBBLE_BASE <= packet[i + 14] < NIBBLE_BASE + 16
    )


def check_packet(packet: bytes | bytearray | memoryview) -> None:
    """Raise `PacketError` unless `packet` is a well-framed 16-byte packet with valid payload."""
    if len(packet) != PACKET_SIZE:
        raise PacketError(f"Falcon packet: expected {PACKET_SIZE} bytes, got {len(packet)}")
    if packet[0] != START or packet[PACKET_SIZE - 1] != END:
        raise PacketError(
            f"Falcon packet: bad framing {bytes(packet[:1]).hex()}..{bytes(packet[-1:]).hex()} "
            f"(expected 3c..3e): {bytes(packet).hex()}"
        )
    if not _payload_ok(packet):
        bad = next(
            (i, b)
            for i, b in enumerate(packet[1:15])
            if not (b >= NIBBLE_BASE if i == 12 else NIBBLE_BASE <= b < NIBBLE_BASE + 16)
        )
        allowed = "0x41-0xff" if bad[0] == 12 else "0x41-0x50"
        raise PacketError(
            f"Falcon packet: payload byte {bad[0]} is 0x{bad[1]:02x}, outside {allowed}: "
            f"{bytes(packet).hex()}"
        )


def _unpack(packet: bytes | bytearray | memoryview) -> tuple[int, int, int, int]:
    """Three signed int16 and the flags byte of a checked packet."""
    check_packet(packet)
    n = bytes(packet[1:14]).translate(_TO_VALUE)
    return (
        _signed(n[0] | n[1] << 4 | n[2] << 8 | n[3] << 12),
        _signed(n[4] | n[5] << 4 | n[6] << 8 | n[7] << 12),
        _signed(n[8] | n[9] << 4 | n[10] << 8 | n[11] << 12),
        n[12],
    )


def encode_command(torques: Sequence[int], *, homing: bool = False, leds: int = 0) -> bytes:
    """Encode a host -> Falcon packet.

    Parameters
    ----------
    torques : sequence of 3 int
        Motor commands [firmware counts], each in the int16 range.
    homing : bool
        Ask the firmware to home the encoders.
    leds : int
        LED bits, a combination of `LED_GREEN`, `LED_BLUE`, `LED_RED`.

    Returns
    -------
    bytes
        The 16-byte packet.
    """
    if leds & ~LED_MASK:
        raise PacketError(f"Falcon packet: LED bits 0x{leds:02x} outside 0x{LED_MASK:02x}")
    return _pack(torques, leds | (FLAG_HOMING if homing else 0), "motor torque")


def decode_command(packet: bytes | bytearray | memoryview) -> Command:
    """Decode a host -> Falcon packet (`PacketError` if malformed)."""
    t0, t1, t2, flags = _unpack(packet)
    if flags & ~(FLAG_HOMING | LED_MASK):
        raise PacketError(f"Falcon command: unknown flag bits 0x{flags:02x}: {bytes(packet).hex()}")
    return Command((t0, t1, t2), bool(flags & FLAG_HOMING), flags & LED_MASK)


def encode_status(
    encoders: Sequence[int],
    *,
    buttons: int = 0,
    homed: Sequence[bool] = (False, False, False),
) -> bytes:
    """Encode a Falcon -> host packet (what the emulator sends).

    Parameters
    ----------
    encoders : sequence of 3 int
        Encoder counts, each in the int16 range.
    buttons : int
        Grip buttons, bits 0-3.
    homed : sequence of 3 bool
        Homed flag of each encoder.
    """
    if buttons & ~BUTTON_MASK:
        raise PacketError(f"Falcon packet: button bits 0x{buttons:02x} outside 0x0f")
    if len(homed) != 3:
        raise PacketError(f"Falcon packet: expected 3 homed flags, got {len(homed)}")
    flags = buttons | (bool(homed[0]) << 4) | (bool(homed[1]) << 5) | (bool(homed[2]) << 6)
    return _pack(encoders, flags, "encoder count")


def decode_status(packet: bytes | bytearray | memoryview) -> Status:
    """Decode a Falcon -> host packet (`PacketError` if malformed)."""
    e0, e1, e2, flags = _unpack(packet)
    return Status(
        (e0, e1, e2),
        flags & BUTTON_MASK,
        (bool(flags & 0x10), bool(flags & 0x20), bool(flags & 0x40)),
    )


def _is_packet_at(buffer: bytes | bytearray, i: int) -> bool:
    return buffer[i] == START and buffer[i + PACKET_SIZE - 1] == END and _payload_ok(buffer, i)


def resync(buffer: bytes | bytearray) -> tuple[bytes | None, bytes]:
    """Find the newest complete, well-framed packet in a byte stream.

    Parameters
    ----------
    buffer : bytes or bytearray
        Bytes received so far: any mix of garbage, older packets, and a trailing partial packet.

    Returns
    -------
    packet : bytes or None
        The last complete valid 16-byte packet in `buffer`, or None if there is none.
    rest : bytes
        What to keep for the next read: the partial packet (from its ``'<'``) after the packet
        returned, or at the end of `buffer` when none was found; empty if there is none.
        Everything else (older packets, garbage) is dropped.
    """
    n = len(buffer)
    packet: bytes | None = None
    end = 0
    # '<' never occurs inside a valid payload, so scanning the starts from the end finds the
    # newest packet first.
    i = buffer.rfind(_START_BYTES, 0, n - PACKET_SIZE + 1) if n >= PACKET_SIZE else -1
    while i >= 0:
        if _is_packet_at(buffer, i):
            packet = bytes(buffer[i : i + PACKET_SIZE])
            end = i + PACKET_SIZE
            break
        i = buffer.rfind(_START_BYTES, 0, i)
    tail_start = buffer.rfind(_START_BYTES, end)
    rest = b""
    if tail_start >= 0 and n - tail_start < PACKET_SIZE:
        tail = bytes(buffer[tail_start:])
        # keep it only while it can still become a packet
        if END not in tail and not tail[1:13].translate(None, _NIBBLE_CHARS):
            rest = tail
    return packet, rest
