"""rosbag2 bags of this project, read and written with ``rosbags`` (no rclpy here).

- ``types``: the message types a bag of this project holds, and the typestore that reads them.
- ``cdr``: the few messages parsed and re-stamped on hot paths, straight from their CDR bytes.
- ``writing``: the recorder's raw-bytes writer and reference bags (MCAP or SQLite3).
- ``reading``: the reference, raw topics, whole recorded sessions, coil currents.
- ``synthetic``: a synthetic smooth 3D reference, the joystick's stand-in.
- ``repair``: recovering a bag whose recorder died before closing it.
"""

from __future__ import annotations

from .cdr import pack_stamp, parse_reference, restamped
from .errors import BagError
from .reading import (
    SESSION_TOPICS,
    CoilCurrents,
    DiagnosticsRecord,
    DiagnosticStatusRecord,
    RawTopic,
    ReferenceTrack,
    Series,
    Session,
    find_topic,
    open_bag,
    read_coil_currents,
    read_custom_data,
    read_raw,
    read_reference,
    read_session,
)
from .synthetic import synthetic_reference
from .types import (
    CLOCK_TYPE,
    DIAGNOSTICS_TYPE,
    JOINT_STATE_TYPE,
    ODOMETRY_TYPE,
    POINT_TYPE,
    REFERENCE_TOPIC,
    REFERENCE_TYPE,
    VECTOR_TYPE,
    typestore,
)
from .writing import STORAGES, RawBagWriter, offered_qos, write_reference_bag

__all__ = [
    "BagError",
    "REFERENCE_TYPE",
    "ODOMETRY_TYPE",
    "POINT_TYPE",
    "VECTOR_TYPE",
    "CLOCK_TYPE",
    "DIAGNOSTICS_TYPE",
    "JOINT_STATE_TYPE",
    "REFERENCE_TOPIC",
    "typestore",
    "pack_stamp",
    "parse_reference",
    "restamped",
    "STORAGES",
    "offered_qos",
    "RawBagWriter",
    "write_reference_bag",
    "open_bag",
    "read_custom_data",
    "find_topic",
    "ReferenceTrack",
    "read_reference",
    "RawTopic",
    "read_raw",
    "Series",
    "DiagnosticStatusRecord",
    "DiagnosticsRecord",
    "SESSION_TOPICS",
    "Session",
    "read_session",
    "CoilCurrents",
    "read_coil_currents",
    "synthetic_reference",
]
