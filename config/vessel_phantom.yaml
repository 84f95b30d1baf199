# Vessel phantom: our documented approximation of the paper's Fig. 7 (Sec. 4.2).
#
# What it models: the 3D blood-vessel phantom the robot navigates, "several Y-shaped bifurcations
# with inclinations, internal diameters about 0.5 to 1.8 mm" (robot diameter 0.5 mm). The paper
# gives no coordinates, so this layout is the project's own choice, not a measurement.
#
# Units and frame: every point and radius in metres [m], in the frame `vessel` (the frame of the
# scenario's positions). Loaded and checked by microrobot_control.world.vessel.load_phantom.
#
# Geometry: each segment is a centerline polyline with a lumen radius per point; between two
# points the lumen is the union of balls whose radius is interpolated linearly (a tapered
# capsule). A child starts exactly on its parent's last point.
#
# Layout (in mm for reading): the root `trunk` starts at the robot's injection point
# (1, 1, 2.5) mm (config/scenario_paper.yaml, Table 2), so the robot starts on the lumen's axis,
# and runs 3 mm along +x rising slightly in z. Four Y bifurcations follow, each in a differently
# inclined plane (none in one common plane):
#   B1 at (4, 1, 2.8):    trunk     -> left (rises, +y)      / right (falls, -y)
#   B2 at (6.8, 3, 3.4):  left      -> left_up (+z)          / left_down (-z)
#   B3 at (6.6, -0.9, 2.1): right   -> right_a (+z)          / right_b (-z, -y)
#   B4 at (8.6, 4, 5.1):  left_up   -> left_up_a (+z)        / left_up_b (+y)
# Diameters taper along each branch and drop at each bifurcation, close to Murray's law
# (r_parent^3 ~ r_1^3 + r_2^3) at B1-B3: 1.8 -> 1.7 (trunk), 1.4/1.3 -> 1.3/1.2, then
# 1.1-0.84 mm, down to 0.68-0.50 mm at the finest pair (the robot's own diameter, 0.5 mm, at the
# very tip of left_up_b). The tree spans about 10 x 9 x 6 mm.
frame: vessel
junction_tolerance: 1.0e-6   # [m] a child must start this close to its parent's last point
segments:
  - name: trunk
    parent: null
    points: [[1.0e-3, 1.0e-3, 2.5e-3], [2.5e-3, 1.0e-3, 2.6e-3], [4.0e-3, 1.0e-3, 2.8e-3]]
    radii: [0.90e-3, 0.88e-3, 0.85e-3]
  - name: left
    parent: trunk
    points: [[4.0e-3, 1.0e-3, 2.8e-3], [5.5e-3, 2.2e-3, 3.1e-3], [6.8e-3, 3.0e-3, 3.4e-3]]
    radii: [0.70e-3, 0.68e-3, 0.65e-3]
  - name: right
    parent: trunk
    points: [[4.0e-3, 1.0e-3, 2.8e-3], [5.4e-3, -0.1e-3, 2.5e-3], [6.6e-3, -0.9e-3, 2.1e-3]]
    radii: [0.65e-3, 0.62e-3, 0.60e-3]
  - name: left_up
    parent: left
    points: [[6.8e-3, 3.0e-3, 3.4e-3], [7.8e-3, 3.6e-3, 4.3e-3], [8.6e-3, 4.0e-3, 5.1e-3]]
    radii: [0.55e-3, 0.52e-3, 0.50e-3]
  - name: left_down
    parent: left
    points: [[6.8e-3, 3.0e-3, 3.4e-3], [7.9e-3, 3.7e-3, 2.9e-3], [8.8e-3, 4.2e-3, 2.6e-3]]
    radii: [0.50e-3, 0.47e-3, 0.45e-3]
  - name: right_a
    parent: right
    points: [[6.6e-3, -0.9e-3, 2.1e-3], [7.6e-3, -1.2e-3, 2.9e-3], [8.5e-3, -1.4e-3, 3.5e-3]]
    radii: [0.48e-3, 0.45e-3, 0.42e-3]
  - name: right_b
    parent: right
    points: [[6.6e-3, -0.9e-3, 2.1e-3], [7.5e-3, -1.9e-3, 1.6e-3], [8.3e-3, -2.6e-3, 1.3e-3]]
    radii: [0.45e-3, 0.42e-3, 0.40e-3]
  - name: left_up_a
    parent: left_up
    points: [[8.6e-3, 4.0e-3, 5.1e-3], [9.3e-3, 4.2e-3, 5.9e-3], [10.0e-3, 4.3e-3, 6.6e-3]]
    radii: [0.34e-3, 0.32e-3, 0.30e-3]
  - name: left_up_b
    parent: left_up
    points: [[8.6e-3, 4.0e-3, 5.1e-3], [9.4e-3, 4.8e-3, 5.3e-3], [10.1e-3, 5.5e-3, 5.4e-3]]
    radii: [0.30e-3, 0.28e-3, 0.25e-3]
