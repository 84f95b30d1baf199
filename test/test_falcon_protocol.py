"""Falcon wire format: exact bytes, round trips over int16, malformed packets, re-synchronising."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from microrobot_control.errors import MicrorobotError
from microrobot_control.teleop.falcon.errors import FalconError, PacketError
from microrobot_control.teleop.falcon.protocol import (
    LED_BLUE,
    LED_GREEN,
    LED_RED,
    PACKET_SIZE,
    check_packet,
    decode_command,
    decode_status,
    encode_command,
    encode_status,
    resync,
)

EDGES = (
    -32768,
    -32767,
    -4097,
    -256,
    -255,
    -16,
    -15,
    -1,
    0,
    1,
    15,
    16,
    255,
    256,
    4096,
    32766,
    32767,
)
LED_SETS = [
    sum(bits)
    for r in range(4)
    for bits in itertools.combinations((LED_GREEN, LED_BLUE, LED_RED), r)
]


def _status(i: int) -> bytes:
    return encode_status((i, -i, 3 * i), buttons=i % 16, homed=(i % 2 == 0, i % 3 == 0, True))


# -- exact bytes -------------------------------------------------------------------------------


def test_zero_command_bytes() -> None:
    assert encode_command((0, 0, 0)) == b"<AAAAAAAAAAAAAA>"


def test_command_bytes_nibble_order_and_flags() -> None:
    # 0x1234 -> nibbles 4, 3, 2, 1 (least significant first); -1 -> 0xffff; flags in one byte
    packet = encode_command((0x1234, -1, 0x00F0), homing=True, leds=LED_GREEN | LED_RED)
    expected = b"<" + b"EDCB" + b"PPPP" + b"APAA" + bytes((0x41 + 0x0B,)) + b"A" + b">"
    assert packet == expected
    assert len(packet) == PACKET_SIZE


def test_status_flag_byte_carries_buttons_and_homed_bits() -> None:
    packet = encode_status((0, 0, 0), buttons=0x0F, homed=(True, True, True))
    assert packet[13] == 0x41 + 0x7F  # beyond the nibble range: a whole byte
    packet = encode_status((0, 0, 0), buttons=0x05, homed=(False, True, False))
    assert packet[13] == 0x41 + 0x25
    assert decode_status(packet).homed == (False, True, False)
    assert decode_status(packet).buttons == 0x05


# -- round trips -------------------------------------------------------------------------------


@pytest.mark.parametrize("homing", [False, True])
def test_command_round_trip_int16_edges(homing: bool) -> None:
    for values, leds in itertools.product(itertools.product(EDGES, repeat=3), LED_SETS):
        command = decode_command(encode_command(values, homing=homing, leds=leds))
        assert command.torques == values
        assert command.homing is homing
        assert command.leds == leds


def test_status_round_trip_int16_edges_buttons_and_homed() -> None:
    flags = list(itertools.product(range(16), itertools.product((False, True), repeat=3)))
    for k, values in enumerate(itertools.product(EDGES, repeat=3)):
        buttons, homed = flags[k % len(flags)]
        status = decode_status(encode_status(values, buttons=buttons, homed=homed))
        assert status.encoders == values
        assert status.buttons == buttons
        assert status.homed == homed
    for buttons, homed in flags:  # every flag combination at least once
        status = decode_status(encode_status((1, 2, 3), buttons=buttons, homed=homed))
        assert (status.buttons, status.homed) == (buttons, homed)


def test_round_trip_random_values() -> None:
    rng = np.random.default_rng(20240611)
    values = rng.integers(-32768, 32768, size=(5000, 3))
    for row in values:
        triple = tuple(int(v) for v in row)
        assert decode_command(encode_command(triple)).torques == triple
        assert decode_status(encode_status(triple)).encoders == triple


# -- malformed packets -------------------------------------------------------------------------


def test_packet_error_is_a_one_line_falcon_error() -> None:
    with pytest.raises(PacketError) as info:
        decode_status(b"<AAAAAAAAAAAAAA)")
    assert isinstance(info.value, FalconError)
    assert isinstance(info.value, MicrorobotError)
    assert "\n" not in str(info.value)
    assert "framing" in str(info.value)


@pytest.mark.parametrize("size", [0, 1, 15, 17, 32])
def test_wrong_length_rejected(size: int) -> None:
    packet = (encode_status((1, 2, 3)) * 3)[:size]
    with pytest.raises(PacketError, match="expected 16 bytes"):
        decode_status(packet)


def test_bad_framing_rejected() -> None:
    good = bytearray(encode_status((5, 6, 7)))
    for index, value in [(0, ord(">")), (0, ord("A")), (15, ord("<")), (15, ord("A"))]:
        bad = bytearray(good)
        bad[index] = value
        with pytest.raises(PacketError, match="framing"):
            decode_status(bytes(bad))
        with pytest.raises(PacketError, match="framing"):
            decode_command(bytes(bad))


def test_bad_nibbles_rejected_at_every_payload_position() -> None:
    good = encode_status((100, -200, 300))
    for index in range(1, 15):
        for value in (0x00, 0x3C, 0x3E, 0x40):
            bad = bytearray(good)
            bad[index] = value
            with pytest.raises(PacketError, match=f"payload byte {index - 1} "):
                check_packet(bytes(bad))
        if index != 13:  # the flags byte may go beyond 'P'; the nibble bytes may not
            bad = bytearray(good)
            bad[index] = 0x51
            with pytest.raises(PacketError, match="outside 0x41-0x50"):
                decode_status(bytes(bad))


def test_values_that_do_not_fit_are_rejected() -> None:
    with pytest.raises(PacketError, match="int16"):
        encode_command((32768, 0, 0))
    with pytest.raises(PacketError, match="int16"):
        encode_status((0, -32769, 0))
    with pytest.raises(PacketError, match="3 motor torques"):
        encode_command((1, 2))
    with pytest.raises(PacketError, match="LED bits"):
        encode_command((0, 0, 0), leds=0x01)
    with pytest.raises(PacketError, match="button bits"):
        encode_status((0, 0, 0), buttons=0x10)


def test_command_with_unknown_flag_bits_rejected() -> None:
    packet = bytearray(encode_command((0, 0, 0)))
    packet[13] = 0x41 + 0x10
    with pytest.raises(PacketError, match="unknown flag bits"):
        decode_command(bytes(packet))


# -- re-synchronising --------------------------------------------------------------------------


def test_resync_exact_and_partial() -> None:
    p = _status(1)
    assert resync(p) == (p, b"")
    assert resync(p[:9]) == (None, p[:9])
    assert resync(b"") == (None, b"")
    assert resync(b"\x00\x13junk") == (None, b"")


def test_resync_takes_newest_and_keeps_partial() -> None:
    p1, p2, p3 = _status(1), _status(2), _status(3)
    packet, rest = resync(b"xx" + p1 + p2 + p3[:7])
    assert packet == p2
    assert rest == p3[:7]
    packet, rest = resync(p3[7:] + p1)  # the tail of a lost packet, then a whole one
    assert packet == p1
    assert rest == b""


def test_resync_skips_corrupt_packets() -> None:
    p1, p2 = _status(1), _status(2)
    corrupt = bytearray(p2)
    corrupt[5] = 0x30
    packet, rest = resync(p1 + bytes(corrupt))
    assert packet == p1
    assert rest == b""
    packet, _ = resync(bytes(corrupt) + p1)
    assert packet == p1
    # a partial packet that can no longer become one is dropped
    assert resync(p1 + b"<AB>")[1] == b""


def test_resync_recovers_every_packet_of_a_split_stream() -> None:
    rng = np.random.default_rng(7)
    packets = [_status(i) for i in range(300)]
    junk_bytes = bytes(b for b in range(256) if b != ord("<"))
    stream = bytearray()
    for p in packets:
        if rng.random() < 0.3:  # line noise between packets
            stream += bytes(rng.choice(list(junk_bytes), size=int(rng.integers(1, 6))).tolist())
        stream += p
    got, rest, pos = [], b"", 0
    while pos < len(stream):
        size = int(rng.integers(1, PACKET_SIZE + 1))  # a read never completes two packets
        packet, rest = resync(rest + bytes(stream[pos : pos + size]))
        pos += size
        if packet is not None:
            got.append(packet)
    assert got == packets
