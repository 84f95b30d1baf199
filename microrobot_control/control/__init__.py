"""The control design and the per-axis control law (paper Sec. 3; no rclpy).

- ``synthesis``: the LMIs of Theorems 1 and 2, solved offline (cvxpy + Clarabel, only here).
- ``design``: what the synthesis is asked to achieve (decay rate, attenuation, input bound).
- ``certificates``: the numpy re-check of every certificate in a gains file.
- ``gains``: the gains file, its schema and its sections for the observer and the controller.
- ``observer``: the Luenberger observer of the three axes, for any interval between frames.
- ``controller``: state feedback with integral action and feed-forward.

The per-step arithmetic they share with the plant and the compiled loop is
``microrobot_control.kernels``; the per-axis models are ``microrobot_control.model``.
"""
