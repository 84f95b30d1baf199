# The paper's printed gains (Larbi et al. 2023, Sec. 4.2) and Table 3 settings, for
# `microrobot verify config/paper_gains.yaml`. Xc and X_o (here Po) are printed once and apply
# to every axis. Cz = I is the paper's criterion 37. X0 is Table 2's initial position against a
# reference at the origin; u_bar_max = b u_max, the whole force limit as an acceleration.
# a, b and u_max are derived from config/robot.yaml (Table 1, density corrected).
# Expected: the observer certificate (LMI 25) holds, the controller certificate (LMI 38) fails.
controller:
  ros__parameters:
    K_x: [30.1626, 0.3218, 4.0671]
    lambda_x: 0.9651
    Xc_x: [0.0232, 1.6026, 0.0205, 1.6026, 150.1215, 0.0177, 0.0205, 0.0177, 0.1877]
    Cz_x: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    X0_x: [0.001, 0.0, 0.0]
    u_bar_max_x: 20.3719925845947
    alpha_x: 0.0
    K_y: [30.1626, 0.3218, 4.0671]
    lambda_y: 0.9651
    Xc_y: [0.0232, 1.6026, 0.0205, 1.6026, 150.1215, 0.0177, 0.0205, 0.0177, 0.1877]
    Cz_y: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    X0_y: [0.001, 0.0, 0.0]
    u_bar_max_y: 20.3719925845947
    alpha_y: 0.0
    K_z: [37.1224, 2.2214, 9.0273]
    lambda_z: 1.325
    Xc_z: [0.0232, 1.6026, 0.0205, 1.6026, 150.1215, 0.0177, 0.0205, 0.0177, 0.1877]
    Cz_z: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    X0_z: [0.0025, 0.0, 0.0]
    u_bar_max_z: 20.3719925845947
    alpha_z: 0.0
    a: 153.60120538259628
    b: 260.0020403611656
    u_max: 0.07835320275293309
    feed_gravity: false
    formulation: paper
    sample_period: 0.001
    certified_delay: 0.1
observer:
  ros__parameters:
    L_x: [10.0088, 82.7766]
    mu_x: 1.1051
    Po_x: [1.0015, 0.0059, 0.0059, 0.0061]
    L_y: [10.0088, 82.7766]
    mu_y: 1.1051
    Po_y: [1.0015, 0.0059, 0.0059, 0.0061]
    L_z: [10.0088, 82.7766]
    mu_z: 1.5
    Po_z: [1.0015, 0.0059, 0.0059, 0.0061]
    a: 153.60120538259628
    b: 260.0020403611656
    sample_period: 0.001
