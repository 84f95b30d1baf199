#!/usr/bin/env python3
"""The whole graph in real time (benchmark: prints numbers).

    .venv/bin/python benchmarks/graph_realtime.py [--duration S] [--executor single|events]
                                                  [--json FILE]

Runs scripts/run_graph --realtime (the plant on a 1 kHz wall-clock timer) on a synthetic bag
and reports the achieved loop rate, the fraction of steps whose applied gradient arrived before
the next step, and the latency from measurement to applied gradient (recorder receive times).
"""

from __future__ import annotations

import argparse

# run_session starts the graph with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a domain of its
# own (the user's ROS_DOMAIN_ID wins).
from _graph import chain_timing, emit, machine, run_session


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="seconds")
    parser.add_argument("--executor", default="single", choices=("single", "events"))
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    out, metrics = run_session(args.duration, "--realtime", "--executor", args.executor)
    timing = chain_timing(out)
    emit(
        {
            "machine": machine(),
            "executor": args.executor,
            "target_rate_hz": 1000.0,
            "rate_hz": timing["rate_hz"],
            "steps": timing["steps"],
            "on_time_fraction": timing["on_time_fraction"],
            "missed_steps": timing["missed_steps"],
            "latency_p50_s": metrics["latency_p50_s"],
            "latency_p99_s": metrics["latency_p99_s"],
            "latency_max_s": metrics["latency_max_s"],
            "rms_error_m": metrics["rms_error_m"],
        },
        args.json,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
