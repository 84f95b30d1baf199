"""Error classes of the Novint Falcon driver.

All derive from `microrobot_control.errors.MicrorobotError`, so the command-line tool and the
nodes print them as one line. Each message names the device, file or step that failed.
"""

from __future__ import annotations

from ...errors import MicrorobotError


class FalconError(MicrorobotError):
    """Base class of every expected error of the Falcon driver."""


class FalconNotFound(FalconError):
    """No Falcon could be opened over USB (absent, no permission, no libusb backend)."""


class FirmwareError(FalconError):
    """The firmware file is unusable, or the bootloader handshake or the upload failed."""


class PacketError(FalconError):
    """A 16-byte packet is malformed (framing, nibble range), or a value does not fit in it."""


class KinematicsError(FalconError):
    """A position is out of the Falcon's reach, forward kinematics did not converge, or an
    argument of a kinematics function is invalid."""


class FalconTimeout(FalconError):
    """The Falcon did not answer a command packet in time."""


class DeviceLost(FalconError):
    """The USB link to the Falcon failed (unplugged, reset, I/O error)."""
