# The paper's formulation and settings (Sec. 3, Table 3): z = X~ (Cz = I), the attenuation and
# decay rates of Table 3, the input bound from Table 2's initial position with the reference at
# the origin, and u_bar bounded by the whole force limit (1e-5 N). No decay rate or pole limit
# on the controller, no weighting.
formulation: paper
observer:
  mu: [1.1051, 1.1051, 1.5]
controller:
  lambda_: [0.9651, 0.9651, 1.325]
  alpha: 0.0
  initial_error: table2
  feedforward_headroom: 0.0
  feed_gravity: false
