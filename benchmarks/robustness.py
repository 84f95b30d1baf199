#!/usr/bin/env python3
"""Benchmark of the robustness campaign: ``microrobot compare --montecarlo N`` throughput.

Measures, on the bundled robot and scenario, a campaign of ``--runs`` cases as the command runs
it: every controller of the campaign on each case and on its nominal run, on ``--workers``
processes (forkserver; start-up, synthesis and the kernels' loading included). Prints the wall
time, the runs per second and per controller, and the time a campaign of 1000 runs per
controller takes at that rate (the issue's target: under 10 minutes on this 2-core machine),
then the statistics table. With --json FILE, writes the numbers. Not a test: nothing is
asserted.

    .venv/bin/python benchmarks/robustness.py [--runs 1000] [--workers 2]
"""

from __future__ import annotations

import argparse
import time

from _common import machine, write_json

from microrobot_control.experiments.robustness import format_table, run_robustness


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000, help="cases (default 1000)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    start = time.perf_counter()
    result = run_robustness(runs=args.runs, seed=args.seed, workers=args.workers)
    total_s = time.perf_counter() - start
    controllers = len(result.summary)
    runs = 2 * args.runs * controllers  # perturbed and nominal, every controller
    per_1000 = total_s * 1000.0 / args.runs
    print(f"machine: {machine()}")
    print(
        f"campaign: {args.runs} cases x {controllers} controllers, perturbed and nominal "
        f"({runs} runs of {result.duration_s:g} s), {args.workers} workers"
    )
    print(f"  wall, everything included  {total_s:8.1f} s")
    print(f"  of which the pool          {result.wall_s:8.1f} s")
    print(f"  runs per second            {runs / result.wall_s:8.1f}")
    print(
        f"  1000 cases per controller  {per_1000 / 60.0:8.2f} min at this rate "
        "(target: under 10 min)"
    )
    print(format_table(result))
    if args.json:
        write_json(
            {
                "machine": machine(),
                "cases": args.runs,
                "controllers": controllers,
                "workers": args.workers,
                "wall_s": total_s,
                "pool_s": result.wall_s,
                "runs_per_s": runs / result.wall_s,
                "minutes_per_1000_cases": per_1000 / 60.0,
                "summary": result.summary,
            },
            args.json,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
