"""The graph's interface: topic names, message types and frames (no rclpy).

The one table the nodes, the bag code, the recorder and the documents take them from; what
each topic carries, in which units and with which QoS is in ``docs/design.md``.
"""

from __future__ import annotations

# Topic names, relative so that a namespace or a remap places several robots side by side.
REFERENCE = "reference"
MEASURED_POSITION = "measured_position"
GROUND_TRUTH = "ground_truth"
STATE_ESTIMATE = "state_estimate"
GRADIENT_COMMAND = "gradient_command"
APPLIED_GRADIENT = "applied_gradient"
COIL_CURRENTS = "coil_currents"
CLOCK = "/clock"
DIAGNOSTICS = "diagnostics"
FALCON_POSE = "falcon/pose"
FALCON_BUTTONS = "falcon/buttons"
FALCON_FORCE_COMMAND = "falcon/force_command"
#: The Falcon's operating state, CRTK-style (diagnostic_msgs/DiagnosticStatus, latched).
FALCON_STATE = "falcon/state"
#: The vessel phantom for RViz (plant_simulator with a phantom); not recorded: the phantom file
#: is the record.
VESSEL_MARKERS = "vessel/markers"

#: Every topic of docs/design.md's table with its message type, as rosbag2 spells it.
TOPIC_TYPES: dict[str, str] = {
    REFERENCE: "trajectory_msgs/msg/MultiDOFJointTrajectory",
    FALCON_POSE: "geometry_msgs/msg/PoseStamped",
    FALCON_BUTTONS: "sensor_msgs/msg/Joy",
    FALCON_FORCE_COMMAND: "geometry_msgs/msg/WrenchStamped",
    MEASURED_POSITION: "geometry_msgs/msg/PointStamped",
    GROUND_TRUTH: "nav_msgs/msg/Odometry",
    STATE_ESTIMATE: "nav_msgs/msg/Odometry",
    GRADIENT_COMMAND: "geometry_msgs/msg/Vector3Stamped",
    APPLIED_GRADIENT: "geometry_msgs/msg/Vector3Stamped",
    COIL_CURRENTS: "sensor_msgs/msg/JointState",
    CLOCK: "rosgraph_msgs/msg/Clock",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    FALCON_STATE: "diagnostic_msgs/msg/DiagnosticStatus",
}

VESSEL_FRAME = "vessel"
FALCON_FRAME = "falcon"
