# Real-time design (scripts/run_graph --realtime): the default design (config/design.yaml) with
# a lower controller bandwidth (decay 15 instead of 80 1/s, pole limit 100 instead of 400 1/s),
# so that the sampled loop stays stable with up to 8 ms between measurement and actuation
# (the default design: 3 ms; these two margins are without the prediction over the latency; with
# it, as the loop runs, 38 ms at 1 kHz and 16 ms: `microrobot verify` prints it). The live graph on
# this project's 2-core machine measured 1.7 ms p50 and 6 ms p99 composed (docs/performance.md).
formulation: weighted
observer:
  # The observer sees neither the sinusoids nor D, so its estimate is biased by about w / L[1]:
  # a fast observer (poles near -1250 1/s) keeps that bias to about 10 um; faster passes noise.
  mu: 2500.0            # [1/s] as the default design
  pole_limit: 10000.0   # [1/s] no observer pole faster (bounds the gain and the noise it passes)
controller:
  # z = Cz X~ with Cz = diag(position, velocity, integral): position error in mm (1e3 per m) and
  # its integral weighted so that slow disturbances (the sinusoids of w) are rejected.
  performance_weights:
    position: 1.0e3     # [1/m]
    velocity: 0.0       # [s/m]
    integral: 3.0e5     # [1/(m s)]
  lambda_: [2.0, 2.0, 3.0]   # attenuation imposed, z per (m/s^2)
  alpha: 15.0           # [1/s] slower than the default (80): tolerates the latency of a live graph
  pole_limit: 100.0     # [1/s]
  initial_error: 5.0e-5 # [m] |e(0)| for LMI 51: the input bound holds from X~(0) = [5e-5, 0, 0]
  feedforward_headroom: 1.0   # [m/s^2] kept for a p_d' + p_d'' out of the force limit
  feed_gravity: true    # the known gravity is fed forward, so u_bar need not carry it
