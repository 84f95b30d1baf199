"""``chain``: the observer, the controller and the coil driver composed in one process.

An option for machines where separate processes compete for too few cores (``run_graph
--compose``): the three nodes keep their names, parameters, topics and behaviour, and share
one executor. What they send each other (``state_estimate``, ``gradient_command``,
``applied_gradient``) is handed over in the process (:mod:`.intra`) and still published for
everyone else; ``measured_position`` and ``reference`` come in through one subscription each.
The plant then sees one subscriber for the three (``run_graph --compose`` sets its
``min_subscribers`` to match). ``MICROROBOT_INTRA_PROCESS=0`` sends everything through the
middleware instead, for comparison. Separate processes stay the default; the benchmarks say
which is faster on a given machine.
"""

from __future__ import annotations

import os
import sys

from .. import interface, ros
from ..ros.intra import IntraProcessBus
from .coil_driver import CoilDriver
from .controller import ControllerNode
from .observer import ObserverNode

#: What the three composed nodes send each other.
LOCAL_TOPICS = (interface.STATE_ESTIMATE, interface.GRADIENT_COMMAND, interface.APPLIED_GRADIENT)
#: Published for the recorder and other observers once the step's gradient is out.
DEFERRED_TOPICS = (interface.STATE_ESTIMATE, interface.GRADIENT_COMMAND)


def _build() -> list:
    if os.environ.get("MICROROBOT_INTRA_PROCESS", "1") == "0":
        return [ObserverNode(), ControllerNode(), CoilDriver()]
    bus = IntraProcessBus(LOCAL_TOPICS, deferred_topics=DEFERRED_TOPICS)
    return ros.compose(bus, ObserverNode, ControllerNode, CoilDriver)


def main(args: list[str] | None = None) -> int:
    return ros.run(_build, "chain", args)


if __name__ == "__main__":
    sys.exit(main())
