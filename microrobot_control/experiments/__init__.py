"""The paper's experiments and the analysis of recorded sessions (no rclpy).

- ``simulation``: the in-process closed loop (plant, vision, observer, controller, actuation).
- ``compare``: the one-axis comparison against GPC, PID and LQG (Sec. 4.1).
- ``montecarlo``: robustness runs with model mismatch, seeds and start offsets.
- ``metrics``: tracking metrics of a run, in-process or recorded.
- ``report``: metrics and figures of a recorded graph session.
- ``timeline``: which process fell behind, and why, in a recorded session.
"""
