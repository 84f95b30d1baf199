# Default design (formulation "weighted"): the paper's Theorems 1-2 and LMIs 51-52 with a
# performance output that means something in SI, and targets picked by closed-loop simulation
# of config/scenario_paper.yaml (vision noise 5 um, force limit 1e-5 N).
# Why not the paper's settings: with z = X~ in SI, lambda near 1 allows metres of error per
# m/s^2 of disturbance, and mu = 1.1 1/s is 140 times slower than the drag pole. See README.
formulation: weighted
observer:
  # The observer sees neither the sinusoids nor D, so its estimate is biased by about w / L[1]:
  # a fast observer (poles near -1250 1/s) keeps that bias to about 10 um; faster passes noise.
  mu: 2500.0            # [1/s] decay rate of V_o = e^T Po e: every pole left of -1250 1/s
  pole_limit: 10000.0   # [1/s] no observer pole faster (bounds the gain and the noise it passes)
controller:
  # z = Cz X~ with Cz = diag(position, velocity, integral): position error in mm (1e3 per m) and
  # its integral weighted so that slow disturbances (the sinusoids of w) are rejected.
  performance_weights:
    position: 1.0e3     # [1/m]
    velocity: 0.0       # [s/m]
    integral: 3.0e5     # [1/(m s)]
  lambda_: [1.0, 1.0, 2.0]   # attenuation imposed, z per (m/s^2); --minimize-lambda finds the least
  alpha: 80.0           # [1/s] decay rate: every closed-loop pole left of -80 1/s
  pole_limit: 400.0     # [1/s] no closed-loop pole faster (vision noise)
  initial_error: 5.0e-5 # [m] |e(0)| for LMI 51: the input bound holds from X~(0) = [5e-5, 0, 0]
  feedforward_headroom: 1.0   # [m/s^2] kept for a p_d' + p_d'' out of the force limit
  feed_gravity: true    # the known gravity is fed forward, so u_bar need not carry it
