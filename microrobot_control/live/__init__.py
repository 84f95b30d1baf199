"""The live loop's logic, free of rclpy so that it is unit-tested on its own.

- ``stamps``: lock-step bookkeeping by stamp (joining a step's inputs, answering it once).
- ``supervisor``: plausibility gates and latched faults.
- ``loop_clock``: a periodic host loop's grid of absolute deadlines.
- ``telemetry``: what a node's callbacks cost and how its frames arrived.
- ``fault_log``: faults logged without flooding the log at the loop's rate.
- ``reference_buffer``: the controller's reference by stamp, interpolated.
- ``retry``: when an unanswered lock-step frame goes out again (backing off).
- ``recorder_lag``: the recorder's own lag, apart from the loop's latency.
"""
