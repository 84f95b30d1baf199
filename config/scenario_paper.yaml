# The paper's 3D simulation (Sec. 4.2, Tables 2-3) with the choices the paper leaves open.
# Disturbance per axis, as an acceleration [m/s^2]:
#   w_i(t) = gravity_i + amplitude_i * sin(omega_i t + phase_i) + D_i(t)
# The paper writes w_z = 4 cos(0.7 t) + 9.81 + D_z: cos is a sine with phase pi/2, and gravity
# enters with the paper's sign (+9.81 along z). Gravity is the only part of w taken as known.
sample_rate: 1000.0     # [Hz] control, vision and simulation rate (our choice; not in the paper)
duration: 60.0          # [s]
seed: 20230713          # seed of the uncertainty D and of the vision noise
settle_time: 1.0        # [s] metrics "after convergence" start here
gravity: [0.0, 0.0, 9.81]
disturbance:
  amplitude: [9.0, 8.0, 4.0]          # [m/s^2]
  omega: [0.5, 0.6, 0.7]              # [rad/s]
  phase: [0.0, 0.0, 1.5707963267948966]
  # D: the paper says only "random variables". Our documented choice: uniform in
  # [-bound, bound], drawn afresh every sample (uncertainty_hold 0) or held for that many seconds.
  uncertainty_bound: 1.0              # [m/s^2], one value for all axes or a list of three
  uncertainty_hold: 0.0               # [s]
vision:
  # Not in the paper. Our documented choice: white Gaussian noise of 5 um standard deviation on
  # each coordinate of every measurement, at the sample rate.
  noise_std: 5.0e-6                   # [m]
initial_state:                         # Table 2, robot
  position: [1.0e-3, 1.0e-3, 2.5e-3]  # [m]
  velocity: [0.0, 0.0, 0.0]           # [m/s]
observer_initial_state:                # Table 2, observer
  position: [1.0e-3, 1.0e-3, 2.0e-3]
  velocity: [0.0, 0.0, 0.0]
wall:
  # Robot-wall interaction, used where a vessel phantom is simulated (plant_simulator
  # phantom_file, run_graph --phantom, montecarlo). Not in the paper: our documented models, see
  # microrobot_control/world/wall.py. The defaults are order-of-magnitude literature values.
  contact: true                 # rigid, inelastic wall: the robot (radius r) never overlaps it
  friction: 0.0                 # Coulomb coefficient at an impact (0: frictionless)
  near_wall_forces: false       # the paper lumps contact, van der Waals and electrostatics into w
  hamaker_constant: 1.0e-20     # [J] robot / plasma / wall
  min_gap: 1.0e-9               # [m] roughness-limited contact separation seen by those forces
  debye_length: 0.78e-9         # [m] plasma, about 150 mM
  zeta_robot: -0.02             # [V]
  zeta_wall: -0.01              # [V]
  relative_permittivity: 74.0   # water at 37 C
