#!/usr/bin/env python3
"""Benchmark of the offline core: LMI synthesis time and in-process simulator speed.

Prints a short table and, with --json FILE, writes the numbers. Not a test: nothing here
asserts; run it on a quiet machine and read the numbers.

    .venv/bin/python benchmarks/core.py [--repeat N] [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics
import time

from _common import machine, write_json

from microrobot_control.config import config_path, load_robot, load_scenario
from microrobot_control.control.design import load_design, synthesize
from microrobot_control.experiments.simulation import simulate
from microrobot_control.kernels import HAVE_JIT


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=10)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    robot = load_robot(config_path("robot.yaml"))
    scenario = load_scenario(config_path("scenario_paper.yaml"))
    settings = load_design(config_path("design.yaml"), scenario)

    solver, wall = [], []
    for _ in range(args.repeat):
        start = time.perf_counter()
        gains, report = synthesize(robot, scenario, settings, minimize_lambda=True)
        wall.append(time.perf_counter() - start)
        solver.append(report.solve_time)

    simulate(robot, scenario, gains, duration=2.0)  # load or compile the kernels first
    sim = []
    for _ in range(max(3, args.repeat // 3)):
        start = time.perf_counter()
        result = simulate(robot, scenario, gains, duration=60.0)
        sim.append(time.perf_counter() - start)

    numbers = {
        "machine": machine(),
        "synthesis_minimize_lambda_solver_s": statistics.median(solver),
        "synthesis_minimize_lambda_wall_s": statistics.median(wall),
        "simulation_60s_wall_s": statistics.median(sim),
        "simulation_speed_vs_real_time": 60.0 / statistics.median(sim),
        "simulation_compiled": HAVE_JIT,
        "simulation_rms_error_m": result.metrics.rms_error_m,
    }
    print(f"machine: {numbers['machine']}")
    solver_ms = numbers["synthesis_minimize_lambda_solver_s"] * 1e3
    wall_ms = numbers["synthesis_minimize_lambda_wall_s"] * 1e3
    print(
        f"synthesis, 3 axes, --minimize-lambda: solver {solver_ms:.1f} ms, "
        f"wall {wall_ms:.0f} ms (median of {args.repeat})"
    )
    print(
        f"simulation, 60 s at {scenario.sample_rate:g} Hz: "
        f"{numbers['simulation_60s_wall_s']:.3f} s wall, "
        f"{numbers['simulation_speed_vs_real_time']:.0f}x real time "
        f"({'compiled' if HAVE_JIT else 'plain Python'})"
    )
    write_json(numbers, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
