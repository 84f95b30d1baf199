"""Pure-Python driver of the Novint Falcon haptic joystick, and a byte-level emulated Falcon.

``protocol`` (16-byte packets), ``transport`` (the byte link; pyftdi), ``firmware`` (bootloader
upload), ``kinematics`` (Stamper's delta model), ``device`` (the 1 kHz loop and homing),
``emulator`` (a Falcon without hardware). No ROS in here.
"""

from __future__ import annotations

from .device import FalconDevice, FalconState, HomingState
from .emulator import EmulatedFalcon
from .errors import (
    DeviceLost,
    FalconError,
    FalconNotFound,
    FalconTimeout,
    FirmwareError,
    KinematicsError,
    PacketError,
)
from .firmware import FirmwareReport, load_firmware
from .kinematics import (
    ORIGIN,
    WORKSPACE,
    force_to_counts,
    forward_kinematics,
    inverse_kinematics,
    jacobian,
)
from .protocol import Status, decode_status, encode_command
from .transport import PyFtdiTransport, Transport

__all__ = [
    "ORIGIN",
    "WORKSPACE",
    "DeviceLost",
    "EmulatedFalcon",
    "FalconDevice",
    "FalconError",
    "FalconNotFound",
    "FalconState",
    "FalconTimeout",
    "FirmwareError",
    "FirmwareReport",
    "HomingState",
    "KinematicsError",
    "PacketError",
    "PyFtdiTransport",
    "Status",
    "Transport",
    "decode_status",
    "encode_command",
    "force_to_counts",
    "forward_kinematics",
    "inverse_kinematics",
    "jacobian",
    "load_firmware",
]
