"""A byte-level emulated Falcon: a `Transport` that behaves like the USB device.

`EmulatedFalcon` answers what a real Falcon answers, from the same bytes, so the driver is
tested without hardware:

* Bootloader. A rising edge of DTR while RTS is low at 9600 baud resets it (and stops any
  running firmware, dropping the homed flags). It then answers ``0A 43 0D`` with
  ``0A 44 2C 0D`` (optionally preceded by ``00``), after ignoring the first
  `silent_handshakes` queries of each reset. With DTR low at 142857 baud it echoes the sync
  byte ``0x41``, and from then on echoes every write (one write = one chunk) until the host
  switches to 1.5 Mbaud, which starts the firmware if an image was received (and equals
  `expected_firmware`, when given). ``corrupt_echo`` holds ``(attempt, chunk)`` pairs, both
  counted from 0, whose echo gets one byte flipped; an attempt is one sync of the bootloader.
* Firmware. At 1.5 Mbaud, every well-framed 16-byte command packet gets one 16-byte status
  packet. Malformed packets are counted (`bad_packets`) and skipped.
* Grip. Its position is the scripted hand (a callable ``t -> (x, y, z)`` [m], Falcon frame, or
  a fixed point), plus ``compliance * F`` where F [N] is the force the last command's motor
  counts exert at the previous grip position (``F = J^T tau``, the driver's force-to-counts
  map inverted): a static spring model of the hand. Encoder counts come from the inverse
  kinematics, rounded to whole counts.
* Homing. Encoder i reports ``count - unhomed_offsets[i]`` until it is homed (a real Falcon's
  counts are relative to where it powered up). Encoder i becomes homed once the host has
  kept the homing bit set in ``homing_cycles[i]`` consecutive command packets (clearing the bit
  restarts the count); it then stays homed until the next bootloader reset.
* Faults. `unplug` makes every call raise `DeviceLost`; `drop_replies` leaves the next command
  packets unanswered, so the host's reads time out (`read` returns ``b""`` at once: the
  emulator never sleeps); `inject` queues raw bytes (noise, late packets) for the host.
* Time. The clock is injectable; by default it is simulated and advances by `cycle_s` per
  command packet, so tests are deterministic.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from types import TracebackType

from . import kinematics as kin
from .errors import DeviceLost, FalconError, KinematicsError, PacketError
from .protocol import (
    END,
    HANDSHAKE_BAUD,
    HANDSHAKE_QUERY,
    HANDSHAKE_REPLY,
    INT16_MAX,
    INT16_MIN,
    NORMAL_BAUD,
    PACKET_SIZE,
    START,
    UPLOAD_BAUD,
    UPLOAD_SYNC,
    Command,
    decode_command,
    encode_status,
)

Hand = Callable[[float], Sequence[float]] | Sequence[float]
Buttons = Callable[[float], int] | int

# Bootloader and firmware states (`EmulatedFalcon.mode`).
IDLE = "idle"  # powered, bootloader not reset yet
HANDSHAKE = "handshake"  # reset, waiting for the handshake query
SYNC = "sync"  # handshake answered, waiting for the sync byte
UPLOAD = "upload"  # echoing firmware chunks
RUNNING = "running"  # firmware running, answering command packets


class EmulatedFalcon:
    """An emulated Falcon behind the `Transport` protocol (see the module docstring).

    Parameters
    ----------
    hand : callable or sequence of 3 float
        Hand position driving the grip, ``t [s] -> (x, y, z) [m]`` or a fixed point.
    buttons : callable or int
        Grip buttons, ``t [s] -> bits 0-3`` or fixed bits.
    clock : callable, optional
        Time source [s] for `hand` and `buttons`; default the simulated time.
    firmware_loaded : bool
        Start with the firmware running (skips the upload in tests of the loop).
    leading_zero : bool
        Precede the handshake reply with ``00``.
    silent_handshakes : int
        Handshake queries ignored after each bootloader reset.
    corrupt_echo : iterable of (int, int)
        ``(attempt, chunk)`` pairs whose echo is corrupted.
    expected_firmware : bytes, optional
        If given, the firmware only starts if exactly these bytes were uploaded.
    homing_cycles : int or sequence of 3 int
        Consecutive homing-bit packets after which each encoder is homed.
    unhomed_offsets : sequence of 3 int
        Encoder offsets [counts] reported until each encoder is homed.
    compliance : float
        Hand compliance [m/N]: the grip moves by ``compliance * F``.
    read_chunk : int, optional
        At most this many bytes per `read`, to split packets like real USB reads can.
    cycle_s : float
        Simulated time per command packet [s].
    """

    def __init__(
        self,
        *,
        hand: Hand = kin.ORIGIN,
        buttons: Buttons = 0,
        clock: Callable[[], float] | None = None,
        firmware_loaded: bool = False,
        leading_zero: bool = False,
        silent_handshakes: int = 0,
        corrupt_echo: Iterable[tuple[int, int]] = (),
        expected_firmware: bytes | None = None,
        homing_cycles: int | Sequence[int] = 50,
        unhomed_offsets: Sequence[int] = (0, 0, 0),
        compliance: float = 0.0,
        read_chunk: int | None = None,
        cycle_s: float = 0.001,
    ) -> None:
        self.hand = hand
        self.buttons = buttons
        self._clock = clock
        self.leading_zero = leading_zero
        self.silent_handshakes = silent_handshakes
        self.corrupt_echo = set(corrupt_echo)
        self.expected_firmware = expected_firmware
        cycles = (homing_cycles,) * 3 if isinstance(homing_cycles, int) else tuple(homing_cycles)
        if len(cycles) != 3 or len(unhomed_offsets) != 3:
            raise FalconError("emulated Falcon: homing_cycles and unhomed_offsets need 3 values")
        self.homing_cycles: tuple[int, int, int] = (cycles[0], cycles[1], cycles[2])
        self.unhomed_offsets = tuple(int(v) for v in unhomed_offsets)
        self.compliance = compliance
        self.read_chunk = read_chunk
        self.cycle_s = cycle_s

        # link
        self.is_open = False
        self.unplugged = False
        self.dtr = False
        self.rts = False
        self.baudrate = NORMAL_BAUD
        self.latency_ms = 16
        self._rx = bytearray()

        # bootloader
        self.mode = RUNNING if firmware_loaded else IDLE
        self.resets = 0
        self.upload_attempts = 0  # bootloader syncs so far; attempt index = this - 1
        self.chunks_echoed = 0  # in the current attempt
        self.image = bytearray()  # received in the current attempt
        self._ignored_queries = 0

        # firmware
        self.sim_time = 0.0  # [s]
        self.commands_received = 0
        self.bad_packets = 0
        self.last_command: Command | None = None
        self.position: tuple[float, float, float] = self._hand_at(0.0)
        self.homed = [False, False, False]
        self._homing_run = 0
        self._cmd = bytearray()
        self._drop = 0

    def __repr__(self) -> str:
        return f"EmulatedFalcon(mode={self.mode}, baud={self.baudrate}, t={self.sim_time:.3f} s)"

    # -- Transport -----------------------------------------------------------------------------

    def __enter__(self) -> EmulatedFalcon:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _check(self, what: str) -> None:
        if self.unplugged:
            raise DeviceLost(f"emulated Falcon unplugged: {what} failed")
        if not self.is_open:
            raise FalconError(f"emulated Falcon: {what} on a closed link")

    def open(self) -> None:
        if self.unplugged:
            raise DeviceLost("emulated Falcon unplugged: open failed")
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def set_baudrate(self, baudrate: int) -> int:
        self._check("set_baudrate")
        self.baudrate = int(baudrate)
        if self.baudrate == NORMAL_BAUD and self.mode == UPLOAD:
            image_ok = self.expected_firmware is None or bytes(self.image) == self.expected_firmware
            self.mode = RUNNING if self.image and image_ok else IDLE
        return self.baudrate

    def set_latency_timer(self, latency_ms: int) -> None:
        self._check("set_latency_timer")
        self.latency_ms = int(latency_ms)

    def set_dtr(self, state: bool) -> None:
        self._check("set_dtr")
        rising = state and not self.dtr
        self.dtr = bool(state)
        if rising and not self.rts and self.baudrate == HANDSHAKE_BAUD:
            self._reset_bootloader()

    def set_rts(self, state: bool) -> None:
        self._check("set_rts")
        self.rts = bool(state)

    def purge(self) -> None:
        self._check("purge")
        self._rx.clear()
        self._cmd.clear()

    def write(self, data: bytes) -> int:
        self._check("write")
        data = bytes(data)
        if self.mode == HANDSHAKE:
            if self.baudrate == HANDSHAKE_BAUD and data == HANDSHAKE_QUERY:
                if self._ignored_queries < self.silent_handshakes:
                    self._ignored_queries += 1
                else:
                    self._rx += (b"\x00" if self.leading_zero else b"") + HANDSHAKE_REPLY
                    self.mode = SYNC
        elif self.mode == SYNC:
            if self.baudrate == UPLOAD_BAUD and not self.dtr and data == UPLOAD_SYNC:
                self._rx += UPLOAD_SYNC
                self.mode = UPLOAD
                self.upload_attempts += 1
                self.chunks_echoed = 0
                self.image.clear()
        elif self.mode == UPLOAD:
            if self.baudrate == UPLOAD_BAUD:
                self._echo(data)
        elif self.mode == RUNNING and self.baudrate == NORMAL_BAUD:
            self._cmd += data
            self._handle_commands()
        return len(data)

    def read(self, n: int, timeout_s: float) -> bytes:
        self._check("read")
        k = min(n, len(self._rx))
        if self.read_chunk is not None:
            k = min(k, self.read_chunk)
        out = bytes(self._rx[:k])
        del self._rx[:k]
        return out

    # -- faults and inspection -----------------------------------------------------------------

    def unplug(self) -> None:
        """Simulate pulling the USB cable: every later call raises `DeviceLost`."""
        self.unplugged = True

    def drop_replies(self, count: int = 1) -> None:
        """Leave the next `count` command packets unanswered."""
        self._drop += count

    def inject(self, data: bytes) -> None:
        """Queue raw bytes for the host to read next (line noise, a late packet)."""
        self._rx += data

    @property
    def time(self) -> float:
        """Current time of the emulated device [s] (the clock given, or the simulated time)."""
        return self._clock() if self._clock is not None else self.sim_time

    def true_counts(self) -> tuple[int, int, int]:
        """Encoder counts of the current grip position, as if homed."""
        return self._counts(self.position)

    # -- internals -----------------------------------------------------------------------------

    def _reset_bootloader(self) -> None:
        self.mode = HANDSHAKE
        self.resets += 1
        self._ignored_queries = 0
        self.homed = [False, False, False]
        self._homing_run = 0
        self._rx.clear()
        self._cmd.clear()

    def _echo(self, data: bytes) -> None:
        self.image += data
        echo = bytearray(data)
        if (self.upload_attempts - 1, self.chunks_echoed) in self.corrupt_echo and echo:
            echo[len(echo) // 2] ^= 0xFF
        self.chunks_echoed += 1
        self._rx += echo

    def _hand_at(self, t: float) -> tuple[float, float, float]:
        hand = self.hand(t) if callable(self.hand) else self.hand
        x, y, z = (float(v) for v in hand)
        return (x, y, z)

    def _counts(self, position: Sequence[float]) -> tuple[int, int, int]:
        found = kin.ik_and_jacobian(*position)
        if found is None:
            raise KinematicsError(
                f"emulated Falcon: grip position ({position[0]:.4f}, {position[1]:.4f}, "
                f"{position[2]:.4f}) m is out of reach"
            )
        out = []
        for theta in found[0]:
            c = round((theta - kin.THETA_OFFSET) / kin.RAD_PER_COUNT)
            out.append(max(INT16_MIN, min(INT16_MAX, c)))
        return (out[0], out[1], out[2])

    def _handle_commands(self) -> None:
        buf = self._cmd
        while len(buf) >= PACKET_SIZE:
            start = buf.find(bytes((START,)))
            if start < 0:
                buf.clear()
                return
            if start:
                del buf[:start]
                continue
            try:
                if buf[PACKET_SIZE - 1] != END:
                    raise PacketError("bad framing")
                command = decode_command(bytes(buf[:PACKET_SIZE]))
            except PacketError:
                self.bad_packets += 1
                del buf[:1]
                continue
            del buf[:PACKET_SIZE]
            self._step(command)

    def _force_of(self, torques: Sequence[int], position: Sequence[float]) -> tuple[float, ...]:
        """Force [N] the grip exerts for motor counts at a position: F = J^T tau."""
        found = kin.ik_and_jacobian(*position)
        if found is None:
            return (0.0, 0.0, 0.0)
        jac = found[1]
        g = kin.MOTOR_SIGN * kin.COUNTS_PER_NM
        tau = [c / g for c in torques]
        return tuple(sum(jac[leg][k] * tau[leg] for leg in range(3)) for k in range(3))

    def _step(self, command: Command) -> None:
        self.sim_time += self.cycle_s
        self.commands_received += 1
        self.last_command = command
        t = self.time

        self._homing_run = self._homing_run + 1 if command.homing else 0
        for i in range(3):
            if self._homing_run >= self.homing_cycles[i]:
                self.homed[i] = True

        hand = self._hand_at(t)
        if self.compliance:
            # the force acts where the grip was: the host converts it at that position too
            force = self._force_of(command.torques, self.position)
            hand = (
                hand[0] + self.compliance * force[0],
                hand[1] + self.compliance * force[1],
                hand[2] + self.compliance * force[2],
            )
        self.position = hand
        counts = self._counts(hand)
        reported = tuple(
            c if self.homed[i] else max(INT16_MIN, min(INT16_MAX, c - self.unhomed_offsets[i]))
            for i, c in enumerate(counts)
        )
        buttons = self.buttons(t) if callable(self.buttons) else self.buttons
        if self._drop:
            self._drop -= 1
            return
        self._rx += encode_status(reported, buttons=int(buttons), homed=tuple(self.homed))
