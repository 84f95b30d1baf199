"""The force limit of the actuation stage: a gradient held to u_max (no rclpy).

The coil driver applies it to every command; the in-process simulation applies the same
rule, either policy, in ``kernels.issue_command`` (tested bit for bit against this one).
"""

from __future__ import annotations

import numpy as np

#: The saturation policies: per axis (the paper's), or the whole vector scaled (direction kept).
POLICIES = ("clip", "scale")


def saturate(u: np.ndarray, u_max: float, policy: str) -> np.ndarray:
    """Limit a gradient [T/m]: per axis (``clip``) or keeping its direction (``scale``)."""
    if policy == "scale":
        peak = float(np.max(np.abs(u)))
        return u * (u_max / peak) if peak > u_max else u.copy()
    return np.clip(u, -u_max, u_max)
