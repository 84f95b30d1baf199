"""`FalconDevice`: the 1 kHz host loop of a Falcon over any `Transport`.

Each `FalconDevice.cycle` writes one command packet and reads one status packet: the firmware
only answers what it is sent, so the host must call it every cycle (about 1 ms), with or
without a force. The status is decoded, turned into a grip position by forward kinematics
(warm-started from the previous cycle) and returned as a `FalconState`.

Homing
------
Encoder counts mean nothing until the firmware has homed them, so the driver runs::

    UNHOMED (red LED) --> HOMING (blue LED, homing bit set) --> HOMED (green LED)

With ``auto_home=True`` (default) the first cycle starts homing; otherwise `start_homing`
does. The homing bit is kept set until all three homed flags are reported (on a real Falcon
the user moves the grip through its range meanwhile). If the flags drop later (the Falcon was
reset), the driver falls back to UNHOMED. No force is applied before HOMED: a requested force
is replaced by zero torque, and the state says so (``force_zeroed``).

Latency
-------
The force of cycle k is converted with the Jacobian at the position of cycle k-1, the newest
one known when the command is written.
"""

from __future__ import annotations

import enum
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any

from . import firmware as fw
from .errors import DeviceLost, FalconTimeout, KinematicsError
from .kinematics import (
    DEFAULT_COUNT_LIMIT,
    FK_MAX_ITER,
    FK_TOL,
    ORIGIN,
    RAD_PER_COUNT,
    THETA_OFFSET,
    ForwardSolution,
    counts_for_force,
    solve_forward,
)
from .protocol import (
    INT16_MAX,
    LED_BLUE,
    LED_GREEN,
    LED_RED,
    PACKET_SIZE,
    Status,
    decode_status,
    encode_command,
    resync,
)
from .transport import PyFtdiTransport, Transport

READ_TIMEOUT_S = 0.01  # [s] wait for a status packet; the Falcon answers within ~1 ms
_READ_SIZE = 512  # [bytes] per read: drain whatever is queued, the newest packet wins
_MAX_READS = 256  # reads per cycle before giving up on a stream without a valid packet
_NAN3 = (math.nan, math.nan, math.nan)
_ZERO3 = (0, 0, 0)


class HomingState(enum.Enum):
    """Homing state of the driver (see the module docstring)."""

    UNHOMED = "unhomed"
    HOMING = "homing"
    HOMED = "homed"


HOMING_LEDS = {
    HomingState.UNHOMED: LED_RED,
    HomingState.HOMING: LED_BLUE,
    HomingState.HOMED: LED_GREEN,
}


@dataclass(frozen=True, slots=True)
class FalconState:
    """What one cycle sent and received.

    Attributes
    ----------
    position : tuple of float
        Grip position [m], Falcon frame; NaN if forward kinematics failed before homing.
    encoders : tuple of int
        Encoder counts of motors 1-3.
    angles : tuple of float
        Motor (thigh) angles [rad] of those counts.
    buttons : int
        Grip buttons, bits 0-3.
    homed : tuple of bool
        Homed flags reported by the firmware.
    homing : HomingState
        Driver homing state after this cycle.
    counts : tuple of int
        Motor commands sent this cycle [firmware counts].
    force : tuple of float or None
        Force requested for this cycle [N], Falcon frame.
    force_zeroed : bool
        A force was requested but zero torque was sent, because the Falcon is not homed.
    force_limited : bool
        The counts were scaled down to the limit.
    leds : int
        LED bits sent.
    cycle : int
        Index of this cycle, from 0.
    cycle_time : float
        Duration of this `cycle` call [s].
    fk_iterations : int
        Newton steps of the forward kinematics.
    """

    position: tuple[float, float, float]
    encoders: tuple[int, int, int]
    angles: tuple[float, float, float]
    buttons: int
    homed: tuple[bool, bool, bool]
    homing: HomingState
    counts: tuple[int, int, int]
    force: tuple[float, float, float] | None
    force_zeroed: bool
    force_limited: bool
    leds: int
    cycle: int
    cycle_time: float
    fk_iterations: int

    @property
    def is_homed(self) -> bool:
        """True once all three encoders are homed and forces are applied."""
        return self.homing is HomingState.HOMED

    @property
    def position_valid(self) -> bool:
        """True if `position` is a forward-kinematics solution (not NaN)."""
        return not math.isnan(self.position[0])


class FalconDevice:
    """High-level driver of one Falcon.

    Parameters
    ----------
    transport : Transport
        The link: a `PyFtdiTransport` for a real Falcon, an `EmulatedFalcon` in tests.
    count_limit : int
        Largest |motor command| sent [firmware counts], at most 32767.
    read_timeout_s : float
        Wait for each status packet [s] before `FalconTimeout`.
    auto_home : bool
        Start homing on the first cycle.
    fk_tol, fk_max_iter
        Forward kinematics tolerance [rad] and iteration limit.

    Examples
    --------
    >>> from microrobot_control.teleop.falcon import EmulatedFalcon, FalconDevice
    >>> with FalconDevice(EmulatedFalcon(firmware_loaded=True, homing_cycles=3)) as falcon:
    ...     for _ in range(5):
    ...         state = falcon.cycle((0.0, 0.0, 1.0))
    >>> state.is_homed
    True
    """

    def __init__(
        self,
        transport: Transport,
        *,
        count_limit: int = DEFAULT_COUNT_LIMIT,
        read_timeout_s: float = READ_TIMEOUT_S,
        auto_home: bool = True,
        fk_tol: float = FK_TOL,
        fk_max_iter: int = FK_MAX_ITER,
    ) -> None:
        if not 0 <= count_limit <= INT16_MAX:
            raise KinematicsError(f"Falcon: count limit {count_limit} outside [0, {INT16_MAX}]")
        self.transport = transport
        self.count_limit = int(count_limit)
        self.read_timeout_s = read_timeout_s
        self.auto_home = auto_home
        self.fk_tol = fk_tol
        self.fk_max_iter = fk_max_iter
        self._homing = HomingState.UNHOMED
        self._solution: ForwardSolution | None = None
        self._rx = b""
        self._purge_next = False
        self._cycles = 0
        self.state: FalconState | None = None

    @classmethod
    def usb(
        cls,
        *,
        index: int = 0,
        serial: str | None = None,
        **options: Any,
    ) -> FalconDevice:
        """A driver over pyftdi for the real Falcon `index` (or `serial`); not opened yet.

        `options` are those of `FalconDevice`.
        """
        return cls(PyFtdiTransport(index=index, serial=serial), **options)

    # -- life cycle ----------------------------------------------------------------------------

    def open(self) -> None:
        """Open the transport."""
        self.transport.open()

    def close(self) -> None:
        """Send zero torque (best effort) and close the transport."""
        try:
            self.transport.write(encode_command(_ZERO3))
        except Exception:  # the device may already be gone; closing must still happen
            pass
        self.transport.close()

    def __enter__(self) -> FalconDevice:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def load_firmware(
        self, path: str | os.PathLike[str], *, attempts: int = fw.LOAD_ATTEMPTS, **options: Any
    ) -> fw.FirmwareReport:
        """Upload a firmware file; the driver restarts unhomed.

        `attempts` and `options` are those of `firmware.load_firmware`.
        """
        report = fw.load_firmware(self.transport, path, attempts=attempts, **options)
        self._homing = HomingState.UNHOMED
        self._solution = None
        self._rx = b""
        return report

    def firmware_running(self, *, tries: int = 3) -> bool:
        """Whether the firmware answers command packets (zero torque, homing bit clear)."""
        for _ in range(tries):
            self.transport.purge()
            self.transport.write(encode_command(_ZERO3))
            try:
                self._rx = b""
                self._receive()
                return True
            except FalconTimeout:
                continue
        return False

    # -- homing --------------------------------------------------------------------------------

    @property
    def homing(self) -> HomingState:
        """Current homing state."""
        return self._homing

    def start_homing(self) -> None:
        """Set the homing bit from the next cycle on, until all encoders are homed."""
        if self._homing is HomingState.UNHOMED:
            self._homing = HomingState.HOMING

    # -- the loop ------------------------------------------------------------------------------

    def cycle(
        self, force: Sequence[float] | None = None, *, leds: int | None = None
    ) -> FalconState:
        """One write and one read.

        Parameters
        ----------
        force : sequence of 3 float, optional
            Force the grip should exert on the hand [N], Falcon frame; None for zero torque.
            Ignored (zero torque) until the Falcon is homed.
        leds : int, optional
            LED bits to send instead of the homing-state colour.

        Returns
        -------
        FalconState

        Raises
        ------
        FalconTimeout
            No status packet within `read_timeout_s`.
        DeviceLost
            The USB link failed.
        KinematicsError
            Forward kinematics failed on homed encoder counts, or the force is not 3 finite
            numbers.
        """
        start = time.perf_counter()
        if self._purge_next:
            # after a timeout a late reply may still arrive: drop it, or every later cycle
            # would read the packet of the cycle before
            self.transport.purge()
            self._rx = b""
            self._purge_next = False
        if self._homing is HomingState.UNHOMED and self.auto_home:
            self._homing = HomingState.HOMING

        requested: tuple[float, float, float] | None = None
        zeroed = limited = False
        counts = _ZERO3
        if force is not None:
            try:
                fx, fy, fz = force
                requested = (float(fx), float(fy), float(fz))
            except (TypeError, ValueError):
                raise KinematicsError(
                    f"Falcon: force must be 3 numbers [N], got {force!r}"
                ) from None
            if self._homing is HomingState.HOMED and self._solution is not None:
                counts, limited = counts_for_force(
                    self._solution.jacobian, requested, limit=self.count_limit
                )
            else:
                zeroed = True
        led_bits = HOMING_LEDS[self._homing] if leds is None else leds
        packet = encode_command(counts, homing=self._homing is HomingState.HOMING, leds=led_bits)
        written = self.transport.write(packet)
        if written != PACKET_SIZE:
            raise DeviceLost(f"Falcon: wrote {written} of {PACKET_SIZE} bytes of a command")
        status = decode_status(self._receive())

        self._update_homing(status)
        e0, e1, e2 = status.encoders
        angles = (
            e0 * RAD_PER_COUNT + THETA_OFFSET,
            e1 * RAD_PER_COUNT + THETA_OFFSET,
            e2 * RAD_PER_COUNT + THETA_OFFSET,
        )
        position, iterations = self._forward(angles)
        state = FalconState(
            position,
            status.encoders,
            angles,
            status.buttons,
            status.homed,
            self._homing,
            counts,
            requested,
            zeroed,
            limited,
            led_bits,
            self._cycles,
            time.perf_counter() - start,
            iterations,
        )
        self._cycles += 1
        self.state = state
        return state

    def _receive(self) -> bytes:
        # The deadline only bounds waiting (a read returning nothing has waited the rest of
        # it); reads that bring bytes keep going, so a pause of this process between two reads
        # is not taken for a silent Falcon. The read cap stops endless line noise.
        deadline = time.monotonic() + self.read_timeout_s
        buf = self._rx
        for _ in range(_MAX_READS):
            chunk = self.transport.read(_READ_SIZE, max(0.0, deadline - time.monotonic()))
            if not chunk:
                break
            packet, buf = resync(buf + chunk)
            if packet is not None:
                self._rx = buf
                return packet
        self._rx = b""
        self._purge_next = True
        raise FalconTimeout(
            f"Falcon: no status packet within {self.read_timeout_s * 1e3:.0f} ms "
            f"(cycle {self._cycles}; is the firmware loaded?)"
        )

    def _update_homing(self, status: Status) -> None:
        all_homed = all(status.homed)
        if all_homed:
            if self._homing is not HomingState.HOMED:
                self._homing = HomingState.HOMED
                self._solution = None  # counts jumped to absolute: do not warm-start across
        elif self._homing is HomingState.HOMED:
            self._homing = HomingState.HOMING if self.auto_home else HomingState.UNHOMED
            self._solution = None

    def _forward(
        self, angles: tuple[float, float, float]
    ) -> tuple[tuple[float, float, float], int]:
        tol, max_iter = self.fk_tol, self.fk_max_iter
        try:
            sol = None
            if self._solution is not None:
                try:
                    sol = solve_forward(angles, warm=self._solution, tol=tol, max_iter=max_iter)
                except KinematicsError:
                    pass  # a jump too large for the warm start: solve again from the origin
            if sol is None:
                sol = solve_forward(angles, guess=ORIGIN, tol=tol, max_iter=max_iter)
        except KinematicsError:
            self._solution = None
            if self._homing is HomingState.HOMED:
                raise
            return _NAN3, 0
        self._solution = sol
        return sol.position, sol.iterations
