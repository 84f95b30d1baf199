"""Error classes of microrobot_control.

Every error meant for a user carries enough context (file, key, axis) to be printed as one line
by the command-line tool or a node, without a traceback.
"""

from __future__ import annotations


class MicrorobotError(Exception):
    """Base class of every expected, user-facing error of this package."""


class ConfigError(MicrorobotError):
    """A configuration or gains file is missing, malformed, incomplete or out of range.

    Parameters
    ----------
    message : str
        What is wrong.
    path : str, optional
        The file concerned.
    key : str, optional
        The dotted key inside the file.
    """

    def __init__(self, message: str, *, path: str | None = None, key: str | None = None) -> None:
        self.path = path
        self.key = key
        where = ""
        if path is not None:
            where = f"{path}"
            if key is not None:
                where += f": {key}"
            where += ": "
        elif key is not None:
            where = f"{key}: "
        super().__init__(f"{where}{message}")


class SynthesisError(MicrorobotError):
    """An LMI problem is infeasible, or the solver did not return an accurate optimum."""


class VerificationError(MicrorobotError):
    """A design does not pass the numpy re-check of its certificates."""
