# Parameters of the nodes of the graph (ROS 2 parameter file). scripts/run_graph passes this
# file and the gains file to every node; use_sim_time and the mode are set on the command line.
# Empty file names mean the bundled config/ files.
plant_simulator:
  ros__parameters:
    robot_file: ""          # the simulated (true) robot
    scenario_file: ""       # disturbances, noise, initial state, sample rate, seed, wall model
    phantom_file: ""        # vessel phantom the robot moves in ("": free space, no wall)
    mode: lockstep          # lockstep | realtime
    seed: -1                # -1: the scenario's seed
    duration: 0.0           # [s] 0: until stopped (run_graph stops it when the bag ends)
    min_subscribers: 3      # run_graph sets it to the subscribers it starts on measured_position
    start_delay: 0.5        # [s] wall, after the subscribers matched, for the rest of discovery
    retry_period: 0.25      # [s] wall, lock-step: republish an unanswered step
    clock_period: 0.01      # [s] sim, lock-step: /clock every 10 steps (0: every step)
    gradient_timeout: 0.02  # [s] real time: an older applied gradient counts as zero
    hold_until_answered: true  # real time: the robot held until the coils first push
    # Timing model (run_graph --camera-rate, --latency, ... set these); all but the camera
    # rate are lock-step only (real time has the graph's own timing):
    camera_rate: 0.0        # [Hz] frames per second, dividing the sample rate (0: every step)
    latency: 0.0            # [s] exposure to actuation
    jitter: 0.0             # [s] extra latency, uniform in [0, jitter]
    drop_rate: 0.0          # share of frames lost
    drop_burst: 1           # frames lost in a row
    stalls: ""              # "T:S,T:S": no frame for S seconds from T
    coast_time: 0.1         # [s] a gradient acts at most this long after its frame (then zero)
    timing_seed: -1         # -1: the run's seed
observer:
  ros__parameters:
    scenario_file: ""       # gravity (the known part of w) and the initial estimate (Table 2)
    initialize_from_measurement: false
    applied_gradient_timeout: 0.02   # [s] wall time
    max_gap: 0.1            # [s] longer without a measurement: restart at it instead of correcting
    camera_rate: 0.0        # [Hz] the gains must be for this frame period (0: the scenario's rate)
    actuation_latency: 0.0  # [s] lock-step: applied gradients act from their stamp plus this
    coast_time: 0.1         # [s] lock-step: ... and at most this long after it
    future_tolerance: 0.05  # [s] wall time: drop a measurement stamped further ahead
controller:
  ros__parameters:
    scenario_file: ""       # gravity, fed forward when the gains say feed_gravity
    integrate_measurement: true
    input_timeout: 0.02     # [s] wall time
    reference_timeout: 0.1  # [s] wall time
    max_latency: 0.0        # [s] wall time: refuse older estimates (0: the gains' certified delay)
    camera_rate: 0.0        # [Hz] the gains must be for this frame period (0: the scenario's rate)
    actuation_latency: 0.0  # [s] the estimate is predicted to the stamp (wall: publish) plus this
    coast_time: 0.1         # [s] lock-step: a command acts at most this long after its stamp
    # supervisor (docs/design.md, Safety): a fault latches until controller/reset
    runaway_error: 0.005    # [m] tracking error bound ...
    runaway_time: 0.2       # [s] ... beyond it this long: fault
    gate_time: 0.03         # [s] implausible measurements (or outside the lumen) this long: fault
    n_sigma: 8.0            # noise allowance of the plausibility gate [standard deviations]
    estimate_bound: 0.001   # [m] estimate to measurement, for runaway_time: fault
    max_flow_speed: 0.0     # [m/s] the fastest flow expected, added to the robot's own speed
    late_time: 0.1          # [s] latency beyond the certified delay in every frame this long: fault
    future_tolerance: 0.05  # [s] wall time: drop a measurement stamped further ahead
    coil_driver_timeout: 0.1   # [s] wall time: a command unanswered this long (two checks): fault
    frozen_frames: 5        # identical positions in a row: a frozen camera (0: off)
    phantom_file: ""        # the lumen the robot must stay in ("": no lumen check)
coil_driver:
  ros__parameters:
    robot_file: ""          # u_max = F_max / (V M) of this robot when u_max is 0
    u_max: 0.0              # [T/m] at most the robot's F_max / (V M)
    saturation: clip        # clip (per axis, as in the paper) | scale (keeps the direction)
    actuation: coils        # coils: currents from the coil model (config/ema_coils.yaml) | gradient
    coils_file: ""          # "": config/ema_coils.yaml
    phantom_file: ""        # workspace of the field cache ("": config/vessel_phantom.yaml)
    bias_field: 0.015       # [T] B0 along +z, magnetises and orients the robot
    command_timeout: 0.02   # [s] (p99 measurement-to-actuation latency here: about 8 ms)
    future_tolerance: 0.05  # [s]
    max_latency: 0.0        # [s] wall time: refuse older commands (run_graph: the certified delay)
    ramp_time: 0.06         # [s] soft start and ramp down (5 L/R of the slowest coil)
    silence_fault_time: 0.25  # [s] wall time: no command this long while armed: fault
    refusal_fault_time: 0.25  # [s] commands refused in a row this long: fault
    gradient_slew_rate: 0.0   # [T/m/s] gradient-only stage (0: none; coils: their own slew)
bag_player:
  ros__parameters:
    lookahead: 0.05         # [s] sim time published ahead of /clock
    rate: 1.0               # wall mode speed factor
    start_time: 0.0         # [s] the bag's first sample is re-stamped to this time
    linger: 0.5             # [s] wall, after the last sample, before exiting
    min_subscribers: 2      # hold the first samples until the controller and recorder matched
