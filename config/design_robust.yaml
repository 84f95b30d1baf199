# Robust design (microrobot compare --montecarlo): the default design (config/design.yaml) with
# the controller's decay rate halved (alpha 40 instead of 80 1/s), everything else the same.
# Chosen by the rule stated in docs/robustness.md: among the decay rates 20, 30, 40, 50, 60 and
# 80 1/s, the lowest p95 RMS error over a 300-case campaign (seed 1) whose nominal RMS is at most
# 25 % above the default's. Measured on 1000 other cases (seed 0): p95 246 um against 346 um,
# runaways 4.1 % against 8.5 %, for a nominal RMS of 4.50 um against 3.70 um (1D), and
# 7.95 um against 6.40 um in the paper's 3D scenario.
formulation: weighted
observer:
  # The observer sees neither the sinusoids nor D, so its estimate is biased by about w / L[1]:
  # a fast observer (poles near -1250 1/s) keeps that bias to about 10 um; faster passes noise.
  mu: 2500.0            # [1/s] decay rate of V_o = e^T Po e: every pole left of -1250 1/s
  pole_limit: 10000.0   # [1/s] no observer pole faster (bounds the gain and the noise it passes)
controller:
  # z = Cz X~ with Cz = diag(position, velocity, integral): position error in units of 1/3 um
  # (3e3 per m) and its integral weighted so that slow disturbances (the sinusoids of w) are
  # rejected. Chosen by the rule every baseline of `microrobot compare` is tuned by: the lowest
  # RMS error on the 1D case (seed 0) without saturation, over alpha in {40, 80, 120, 160},
  # pole_limit in {200, 400, 800}, position in {1e3, 3e3}, integral in {1e5, 3e5, 1e6}
  # (3.67 um; the former 1e3 / 3e5 gave 3.79 um). It also lowers the 3D error from 6.56 to 6.39 um.
  performance_weights:
    position: 3.0e3     # [1/m]
    velocity: 0.0       # [s/m]
    integral: 1.0e6     # [1/(m s)]
  lambda_: [1.0, 1.0, 2.0]   # attenuation imposed, z per (m/s^2); --minimize-lambda finds the least
  alpha: 40.0           # [1/s] decay rate: every closed-loop pole left of -40 1/s (default 80)
  pole_limit: 400.0     # [1/s] no closed-loop pole faster (vision noise)
  initial_error: 5.0e-5 # [m] |e(0)| for LMI 51: the input bound holds from X~(0) = [5e-5, 0, 0]
  feedforward_headroom: 1.0   # [m/s^2] kept for a p_d' + p_d'' out of the force limit
  feed_gravity: true    # the known gravity is fed forward, so u_bar need not carry it
