#!/usr/bin/env python3
"""The whole graph in real time (benchmark: prints numbers).

    .venv/bin/python benchmarks/graph_realtime.py [--duration S] [--executor lean|single|events]
                                                  [--compose] [--floor-json F] [--json FILE]

Runs scripts/run_graph --realtime (the plant on 1 kHz wall-clock deadlines) on a synthetic bag
and reports what the plant measured itself (DIR/plant_latency.json): the achieved loop rate,
the fraction of steps whose applied gradient arrived before the next step, the latency from
publishing the measurement to receiving its applied gradient; its ratio to the DDS floor for
the same number of middleware hops (four; two composed), from dds_floor.py (measured first
unless --floor-json is given; floor_ratio_p99 divides by hops times the p99 of one hop, an upper
bound of the floor's p99); and each process's CPU share (from its nodes' diagnostics).
"""

from __future__ import annotations

import argparse

# run_session starts the graph with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a random domain
# of its own.
from _common import machine
from _graph import cpu_per_node, emit, plant_timing, run_session

#: One-way middleware hops from the measurement to the applied gradient back at the plant:
#: measured_position -> observer -> controller -> coil_driver -> plant; composed (the chain
#: node hands over inside its process), measured_position -> chain -> plant.
CHAIN_HOPS = 4
COMPOSED_HOPS = 2


def _floor(path: str | None, executor: str) -> dict:
    """The DDS floor: from a dds_floor.py JSON file, or measured now with the same executor."""
    import json
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    if path:
        return json.loads(Path(path).read_text())
    out = Path(tempfile.mkdtemp(prefix="microrobot-floor-")) / "floor.json"
    here = Path(__file__).resolve().parent
    subprocess.run(
        [
            sys.executable,
            str(here / "dds_floor.py"),
            "--count",
            "2000",
            "--executor",
            executor,
            "--json",
            str(out),
        ],
        check=True,
        capture_output=True,
    )
    return json.loads(out.read_text())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="seconds")
    parser.add_argument("--executor", default="lean", choices=("lean", "single", "events"))
    parser.add_argument("--json", default=None)
    parser.add_argument(
        "--compose",
        action="store_true",
        help="observer, controller and coil driver in one process (run_graph --compose): "
        "two middleware hops instead of four",
    )
    parser.add_argument(
        "--floor-json",
        default=None,
        help="dds_floor.py --json output to compare with (default: measured now, 2000 pings)",
    )
    args = parser.parse_args()
    floor = _floor(args.floor_json, args.executor)
    out, metrics = run_session(
        args.duration,
        "--realtime",
        "--executor",
        args.executor,
        *(["--compose"] if args.compose else []),
    )
    timing = plant_timing(out)
    hops = COMPOSED_HOPS if args.compose else CHAIN_HOPS
    emit(
        {
            "machine": machine(),
            "executor": args.executor,
            "composed": args.compose,
            "target_rate_hz": timing["target_rate_hz"],
            "rate_hz": timing["rate_hz"],
            "steps": timing["steps"],
            "measurements": timing["measurements"],
            "on_time_fraction": timing["on_time_fraction"],
            "missed_steps": timing["missed_steps"],
            "skipped_measurements": timing["skipped_measurements"],
            "answered_fraction": timing["answered_fraction"],
            "latency_p50_s": timing["latency_p50_s"],
            "latency_p99_s": timing["latency_p99_s"],
            "latency_max_s": timing["latency_max_s"],
            "floor_hop_p50_s": floor["hop_p50_s"],
            "floor_hop_p99_s": floor["hop_p99_s"],
            "hops": hops,
            "floor_ratio": timing["latency_p50_s"] / (hops * floor["hop_p50_s"]),
            "floor_ratio_p99": timing["latency_p99_s"] / (hops * floor["hop_p99_s"]),
            **{f"cpu_{name}": share for name, share in cpu_per_node(out).items()},
            "rms_error_m": metrics["rms_error_m"],
        },
        args.json,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
