"""Error classes of the bag code."""

from __future__ import annotations

from ..errors import MicrorobotError


class BagError(MicrorobotError):
    """A bag is missing, is not a rosbag2 bag, or does not hold what is asked of it."""
