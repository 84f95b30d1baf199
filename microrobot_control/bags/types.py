"""The message types of a bag and the typestore that reads them (no rclpy)."""

from __future__ import annotations

from rosbags.typesys import Stores, get_typestore

from .. import interface as _graph

# The types by what they carry, from the graph's one table (microrobot_control.interface).
REFERENCE_TYPE = _graph.TOPIC_TYPES[_graph.REFERENCE]
ODOMETRY_TYPE = _graph.TOPIC_TYPES[_graph.GROUND_TRUTH]
POINT_TYPE = _graph.TOPIC_TYPES[_graph.MEASURED_POSITION]
VECTOR_TYPE = _graph.TOPIC_TYPES[_graph.APPLIED_GRADIENT]
CLOCK_TYPE = _graph.TOPIC_TYPES[_graph.CLOCK]
DIAGNOSTICS_TYPE = _graph.TOPIC_TYPES[_graph.DIAGNOSTICS]
JOINT_STATE_TYPE = _graph.TOPIC_TYPES[_graph.COIL_CURRENTS]

#: The topic a reference bag holds its samples on.
REFERENCE_TOPIC = "/" + _graph.REFERENCE


def typestore():
    """The ROS 2 Jazzy message types, as rosbags knows them."""
    return get_typestore(Stores.ROS2_JAZZY)
