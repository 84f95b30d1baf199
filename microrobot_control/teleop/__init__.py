"""Teleoperation: the operator's Novint Falcon as the source of the reference (no rclpy).

- ``falcon``: the device (transport, protocol, firmware loading, kinematics, an emulator).
- ``session``: the operator's session (enabled, lost, paused until re-engaged).
- ``joystick``: the position-position mapping of the grip onto the phantom, clutch, dead-band.
- ``reference_filter``: smooth p_d, p_d', p_d'' from noisy sampled grip positions.
- ``haptics``: the wall spring and the tracking-lag cue on the grip.
- ``synthetic_operator``: a scripted operator that drives the (emulated) grip.
"""
