"""``chain``: the observer, the controller and the coil driver composed in one process.

An option for machines where separate processes compete for too few cores (``run_graph
--compose``): the three nodes keep their names, parameters, topics and behaviour, and share
one executor. Their messages still go through the middleware. Separate processes stay the
default; the benchmarks say which is faster on a given machine.
"""

from __future__ import annotations

import sys

from . import common
from .coil_driver import CoilDriver
from .controller import ControllerNode
from .observer import ObserverNode


def _build() -> list:
    return [ObserverNode(), ControllerNode(), CoilDriver()]


def main(args: list[str] | None = None) -> int:
    return common.run(_build, "chain", args)


if __name__ == "__main__":
    sys.exit(main())
