"""``sim_chain``: the plant simulator and the control chain composed in one process (lock-step).

For simulation only (``run_graph --compose-all``): the plant, the observer, the controller and
the coil driver hand ``measured_position``, ``state_estimate``, ``gradient_command`` and
``applied_gradient`` to each other in the process (:mod:`.intra`), so a lock-step step crosses
no process boundary at all; every topic is still published for the recorder, RViz and a lab's
tools, and ``reference`` comes in from the player. The results are bit for bit those of
separate processes (tested). Lock-step only: in real time the plant's loop runs on its own
thread, and the hand-offs would run the chain on it, concurrently with the executor. The
plant always runs on wall time (``use_sim_time`` false), the other three on the plant's
``/clock``.
"""

from __future__ import annotations

import sys
from typing import Any

from rclpy.parameter import Parameter

from .. import interface, ros
from ..ros.intra import IntraProcessBus
from .chain import DEFERRED_TOPICS, LOCAL_TOPICS
from .coil_driver import CoilDriver
from .controller import ControllerNode
from .observer import ObserverNode
from .plant_simulator import PlantSimulator

#: The chain's own hand-offs and the plant's measurement.
SIM_LOCAL_TOPICS = (*LOCAL_TOPICS, interface.MEASURED_POSITION)


def _build() -> list:
    # The measurement is handed over on the executor's next turn: the loop closed in the
    # process gives the executor a turn every step (references, timers, SIGINT).
    bus = IntraProcessBus(
        SIM_LOCAL_TOPICS,
        deferred_topics=DEFERRED_TOPICS,
        next_turn_topics=(interface.MEASURED_POSITION,),
    )
    return ros.compose(bus, _plant, ObserverNode, ControllerNode, CoilDriver)


def _plant(**kwargs: Any) -> PlantSimulator:
    # The plant is the clock: whatever use_sim_time the process is given is for the others.
    plant = PlantSimulator(
        parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, False)], **kwargs
    )
    if plant.mode != "lockstep":
        plant.destroy_node()
        raise ros.NodeConfigError("sim_chain runs in lock-step only (mode: lockstep)")
    return plant


def main(args: list[str] | None = None) -> int:
    return ros.run(_build, "sim_chain", args)


if __name__ == "__main__":
    sys.exit(main())
