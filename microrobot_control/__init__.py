"""Observer-based LMI control of a magnetic microrobot navigating a 3D blood vessel.

The control math lives in plain modules (no rclpy); ``microrobot_control.nodes`` holds the thin
ROS 2 nodes. Every quantity is SI unless a docstring says otherwise.
"""

__version__ = "0.1.0"
