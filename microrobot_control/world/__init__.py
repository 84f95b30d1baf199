"""The simulated world: the robot and its camera, the vessel, references (no rclpy).

- ``plant``: exact per-axis dynamics plus disturbances, and the vision system.
- ``wall``: rigid contact and near-wall surface forces against the vessel wall.
- ``vessel``: the 3D phantom, a tree of centerline polylines with radii.
- ``reference``: smooth 3D reference trajectories (desired position and two derivatives).
- ``timing``: the loop's timing as a seeded model (camera rate, latency, losses, stalls).
"""
