"""The electromagnetic actuation stage, from gradient to coil currents (no rclpy).

- ``coils``: coil geometry, field and gradient per ampere, and a field cache (magpylib).
- ``allocation``: from a commanded gradient to coil currents within the limits.
- ``thermal``: coil heating and the current derating it implies.
- ``ramp``: soft start, ramp down and slew limits.
- ``saturation``: the force limit, per axis (clip) or direction kept (scale).
"""
