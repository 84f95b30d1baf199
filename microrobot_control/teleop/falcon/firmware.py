"""Firmware upload to a Falcon: bootloader handshake, echoed chunks, retries.

A Falcon powers up in its bootloader and must be given Novint's firmware before it answers
command packets. The file is Novint's and is not redistributable: the user supplies its path
(none is shipped here). Sequence, over any `Transport`:

1. Firmware mode: latency timer 16 ms, 9600 baud; RTS low, DTR low, DTR high (which resets the
   bootloader); send ``0A 43 0D`` until ``0A 44 2C 0D`` comes back (some hosts see a ``00``
   before it), up to 100 tries.
2. DTR low, 142857 baud (libftdi's "140000" is really 3 MHz / 21); send ``0x41``, expect it
   back.
3. The file in 62-byte chunks, each echoed byte for byte; a short or different echo fails the
   attempt, and the whole sequence is tried again, up to 10 times.
4. Normal mode: latency timer 1 ms, 1.5 Mbaud, buffers purged.

A bootloader that never answers the handshake is not retried: 100 unanswered queries mean no
bootloader is listening (wrong device, no power), which another attempt will not change.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from .errors import FirmwareError
from .protocol import (
    FIRMWARE_CHUNK,
    FIRMWARE_LATENCY_MS,
    HANDSHAKE_BAUD,
    HANDSHAKE_QUERY,
    HANDSHAKE_REPLY,
    NORMAL_BAUD,
    NORMAL_LATENCY_MS,
    UPLOAD_BAUD,
    UPLOAD_SYNC,
)
from .transport import Transport

HANDSHAKE_TRIES = 100
LOAD_ATTEMPTS = 10
REPLY_TIMEOUT_S = 0.05  # [s] per handshake query: 4 bytes at 9600 baud + a 16 ms latency
ECHO_TIMEOUT_S = 0.2  # [s] per 62-byte chunk at 142857 baud + latency


@dataclass(frozen=True)
class FirmwareReport:
    """What `load_firmware` did.

    Attributes
    ----------
    path : str
        The firmware file.
    attempts : int
        Load attempts used (1 when the first one succeeded).
    bytes_sent : int
        Size of the firmware image, sent and echoed in full by the successful attempt [bytes].
    chunks : int
        Chunks of the successful attempt.
    handshake_tries : int
        Handshake queries the successful attempt needed.
    failures : tuple of str
        Why each failed attempt failed, in order.
    """

    path: str
    attempts: int
    bytes_sent: int
    chunks: int
    handshake_tries: int
    failures: tuple[str, ...] = ()


class _AttemptFailed(Exception):
    """One load attempt failed in a way that a new attempt may fix (sync, echo)."""


def read_firmware(path: str | os.PathLike[str]) -> bytes:
    """The bytes of a firmware file; `FirmwareError` naming the path if missing, unreadable
    or empty."""
    p = Path(path)
    try:
        image = p.read_bytes()
    except FileNotFoundError:
        raise FirmwareError(f"{p}: firmware file not found") from None
    except IsADirectoryError:
        raise FirmwareError(f"{p}: firmware path is a directory, not a file") from None
    except OSError as exc:
        raise FirmwareError(f"{p}: cannot read the firmware file: {exc.strerror or exc}") from None
    if not image:
        raise FirmwareError(f"{p}: firmware file is empty")
    return image


def _read_exactly(transport: Transport, n: int, timeout_s: float) -> bytes:
    """Up to `n` bytes, gathered until `n` arrived or `timeout_s` [s] passed."""
    deadline = time.monotonic() + timeout_s
    buf = b""
    while len(buf) < n:
        chunk = transport.read(n - len(buf), max(0.0, deadline - time.monotonic()))
        if not chunk:
            break
        buf += chunk
    return buf


def enter_firmware_mode(
    transport: Transport, *, tries: int = HANDSHAKE_TRIES, timeout_s: float = REPLY_TIMEOUT_S
) -> int:
    """Reset the Falcon into its bootloader and complete the handshake (steps 1-2).

    Returns
    -------
    int
        Handshake queries sent until the bootloader answered.

    Raises
    ------
    FirmwareError
        If the bootloader did not answer `tries` queries.
    _AttemptFailed
        If the sync byte was not echoed at the upload baud rate.
    """
    transport.purge()
    transport.set_latency_timer(FIRMWARE_LATENCY_MS)
    transport.set_baudrate(HANDSHAKE_BAUD)
    transport.set_rts(False)
    transport.set_dtr(False)
    transport.set_dtr(True)
    sent = 0
    while sent < tries:
        sent += 1
        transport.purge()
        transport.write(HANDSHAKE_QUERY)
        reply = _read_exactly(transport, len(HANDSHAKE_REPLY), timeout_s)
        if reply[:1] == b"\x00":
            # some hosts see a NUL before the reply (the reset glitch on the line)
            reply = reply[1:] + _read_exactly(transport, 1, timeout_s)
        if reply == HANDSHAKE_REPLY:
            break
    else:
        raise FirmwareError(
            f"Falcon bootloader did not answer the handshake {HANDSHAKE_QUERY.hex(' ')} after "
            f"{tries} tries (is the Falcon's power supply plugged in?)"
        )
    transport.set_dtr(False)
    transport.set_baudrate(UPLOAD_BAUD)
    transport.purge()
    transport.write(UPLOAD_SYNC)
    echo = _read_exactly(transport, 1, timeout_s)
    if echo != UPLOAD_SYNC:
        # one stray byte before the echo is tolerated (libnifalcon notes a 0x13 there)
        echo = _read_exactly(transport, 1, timeout_s) if echo else echo
        if echo != UPLOAD_SYNC:
            raise _AttemptFailed(
                f"sync byte {UPLOAD_SYNC.hex()} not echoed at {UPLOAD_BAUD} baud "
                f"(got {echo.hex() or 'nothing'})"
            )
    return sent


def upload_image(
    transport: Transport,
    image: bytes,
    *,
    chunk_size: int = FIRMWARE_CHUNK,
    timeout_s: float = ECHO_TIMEOUT_S,
) -> int:
    """Send a firmware image in echoed chunks (step 3); return the number of chunks.

    Raises
    ------
    _AttemptFailed
        At the first chunk whose echo is short or differs.
    """
    chunks = 0
    for start in range(0, len(image), chunk_size):
        chunk = image[start : start + chunk_size]
        written = transport.write(chunk)
        if written != len(chunk):
            raise _AttemptFailed(f"chunk {chunks}: wrote {written} of {len(chunk)} bytes")
        echo = _read_exactly(transport, len(chunk), timeout_s)
        if len(echo) != len(chunk):
            raise _AttemptFailed(
                f"chunk {chunks} (bytes {start}-{start + len(chunk) - 1}): echo has "
                f"{len(echo)} of {len(chunk)} bytes"
            )
        if echo != chunk:
            at = next(i for i, (a, b) in enumerate(zip(echo, chunk, strict=True)) if a != b)
            raise _AttemptFailed(
                f"chunk {chunks} (bytes {start}-{start + len(chunk) - 1}): echo differs at byte "
                f"{start + at} (sent {chunk[at]:02x}, got {echo[at]:02x})"
            )
        chunks += 1
    return chunks


def enter_normal_mode(transport: Transport) -> None:
    """Switch the link to the running firmware's settings (step 4)."""
    transport.set_latency_timer(NORMAL_LATENCY_MS)
    transport.set_baudrate(NORMAL_BAUD)
    transport.purge()


def load_firmware(
    transport: Transport,
    path: str | os.PathLike[str],
    *,
    attempts: int = LOAD_ATTEMPTS,
    handshake_tries: int = HANDSHAKE_TRIES,
    chunk_size: int = FIRMWARE_CHUNK,
    reply_timeout_s: float = REPLY_TIMEOUT_S,
    echo_timeout_s: float = ECHO_TIMEOUT_S,
) -> FirmwareReport:
    """Upload a firmware file to a Falcon and leave the link in normal mode.

    The file is read (and checked) before the device is touched.

    Parameters
    ----------
    transport : Transport
        An open link to the Falcon.
    path : str or path-like
        The firmware file (Novint's, supplied by the user).
    attempts : int
        Full load attempts (handshake, sync, upload) before giving up.
    handshake_tries : int
        Handshake queries per attempt.
    chunk_size : int
        Bytes per echoed chunk [bytes].
    reply_timeout_s, echo_timeout_s : float
        Wait for a handshake reply, and for a chunk's echo [s].

    Returns
    -------
    FirmwareReport

    Raises
    ------
    FirmwareError
        File missing, unreadable or empty; bootloader silent; every attempt failed.
    """
    image = read_firmware(path)
    if attempts < 1:
        raise FirmwareError(f"{path}: attempts must be at least 1, got {attempts}")
    if not 1 <= chunk_size <= 4096:
        raise FirmwareError(f"{path}: chunk size {chunk_size} outside [1, 4096] bytes")
    failures: list[str] = []
    for attempt in range(1, attempts + 1):
        try:
            tries = enter_firmware_mode(transport, tries=handshake_tries, timeout_s=reply_timeout_s)
            chunks = upload_image(transport, image, chunk_size=chunk_size, timeout_s=echo_timeout_s)
        except _AttemptFailed as exc:
            failures.append(str(exc))
            continue
        enter_normal_mode(transport)
        return FirmwareReport(str(path), attempt, len(image), chunks, tries, tuple(failures))
    raise FirmwareError(
        f"{path}: firmware upload failed in all {attempts} attempts; last: {failures[-1]}"
    )
