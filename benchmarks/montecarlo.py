#!/usr/bin/env python3
"""Benchmark of Monte Carlo throughput: runs of the 60 s 3D scenario per minute.

Measures, on the bundled robot, scenario, gains and phantom:

- the cost of one run in this process (median and best of ``--single`` runs, after the
  kernels are loaded);
- a campaign of ``--runs`` runs on ``--workers`` processes, as ``microrobot montecarlo`` runs it
  (wall time, runs per minute, start-up of the workers included);
- the machine's own parallel scaling: a pure-Python busy loop alone and on ``--workers``
  processes at once, so that a throughput below ``workers x single`` can be told apart from a
  machine whose cores are not independent.

Prints a table and, with --json FILE, writes the numbers. Not a test: nothing is asserted.

    .venv/bin/python benchmarks/montecarlo.py [--runs 200] [--duration 60] [--workers 2]
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import time

from _common import machine, write_json

from microrobot_control.config import config_path, load_robot, load_scenario
from microrobot_control.control.gains import read_gains
from microrobot_control.experiments.montecarlo import (
    START_OFFSET_M,
    _init_worker,
    _run_one,
    run_montecarlo,
)
from microrobot_control.world.vessel import load_phantom


def _busy(n: int) -> float:
    start = time.perf_counter()
    x = 0
    for i in range(n):
        x += i
    return time.perf_counter() - start


def _scaling(workers: int, n: int = 5_000_000) -> tuple[float, float]:
    """Busy-loop time alone and the median per process with ``workers`` at once [s]."""
    alone = _busy(n)
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(workers) as pool:
        together = pool.map(_busy, [n] * workers)
    return alone, statistics.median(together)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--single", type=int, default=20, help="runs timed in this process")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    robot = load_robot(config_path("robot.yaml"))
    scenario = load_scenario(config_path("scenario_paper.yaml"))
    gains = read_gains(config_path("gains.yaml"))
    phantom = load_phantom(config_path("vessel_phantom.yaml"))

    start = time.perf_counter()
    _init_worker(robot, scenario, gains, phantom, args.duration, 0.2, 0, START_OFFSET_M)
    init_s = time.perf_counter() - start
    single = []
    for i in range(args.single):
        start = time.perf_counter()
        _run_one(i)
        single.append(time.perf_counter() - start)

    result = run_montecarlo(
        runs=args.runs,
        robot=robot,
        scenario=scenario,
        gains=gains,
        duration=args.duration,
        workers=args.workers,
        phantom=phantom,
    )
    alone, together = _scaling(args.workers)
    s = result.summary
    numbers = {
        "machine": machine(),
        "duration_s": args.duration,
        "worker_start_s": init_s,
        "run_median_s": statistics.median(single),
        "run_best_s": min(single),
        "single_process_runs_per_minute": 60.0 / statistics.median(single),
        "runs": args.runs,
        "workers": args.workers,
        "campaign_wall_s": s["wall_s"],
        "runs_per_minute": s["runs_per_minute"],
        "busy_loop_alone_s": alone,
        "busy_loop_parallel_s": together,
        "parallel_speedup_of_the_machine": args.workers * alone / together,
    }
    print(f"machine: {numbers['machine']}")
    print(
        f"one {args.duration:g} s run in this process: median "
        f"{numbers['run_median_s'] * 1e3:.0f} ms, best {numbers['run_best_s'] * 1e3:.0f} ms "
        f"({numbers['single_process_runs_per_minute']:.0f} runs/min on one process); worker "
        f"start-up {init_s:.1f} s"
    )
    print(
        f"campaign: {args.runs} runs on {args.workers} workers in {s['wall_s']:.1f} s: "
        f"{s['runs_per_minute']:.0f} runs/min"
    )
    print(
        f"machine scaling: a busy loop on {args.workers} processes at once runs "
        f"{numbers['parallel_speedup_of_the_machine']:.2f}x as fast as on one"
    )
    write_json(numbers, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
