#!/usr/bin/env python3
"""Lock-step steps per second through the whole graph (benchmark: prints numbers).

    .venv/bin/python benchmarks/graph_lockstep.py [--duration S] [--executor lean|single|events]
                                                  [--compose | --compose-all] [--json FILE]

Runs scripts/run_graph on a synthetic bag and reports how many plant steps per second the
graph closed (start-up excluded) and the latency per step, both as the plant measured them
(DIR/plant_latency.json), and each node's CPU share.
"""

from __future__ import annotations

import argparse

# run_session starts the graph with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a random domain
# of its own.
from _common import machine
from _graph import cpu_per_node, emit, plant_timing, run_session


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
    parser.add_argument("--executor", default="lean", choices=("lean", "single", "events"))
    parser.add_argument("--json", default=None)
    composition = parser.add_mutually_exclusive_group()
    composition.add_argument(
        "--compose",
        action="store_true",
        help="observer, controller and coil driver in one process (run_graph --compose)",
    )
    composition.add_argument(
        "--compose-all",
        action="store_true",
        help="the plant too (run_graph --compose-all): no process boundary in a step",
    )
    args = parser.parse_args()
    extra = ["--compose"] if args.compose else ["--compose-all"] if args.compose_all else []
    out, metrics = run_session(args.duration, "--executor", args.executor, *extra)
    timing = plant_timing(out)
    emit(
        {
            "machine": machine(),
            "executor": args.executor,
            "composed": "all" if args.compose_all else args.compose,
            "steps": timing["steps"],
            "wall_s": timing["wall_s"],
            "steps_per_second": timing["rate_hz"],
            "latency_p50_s": timing["latency_p50_s"],
            "latency_p99_s": timing["latency_p99_s"],
            "rms_error_m": metrics["rms_error_m"],
            **{f"cpu_{name}": share for name, share in cpu_per_node(out).items()},
        },
        args.json,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
