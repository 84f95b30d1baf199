#!/usr/bin/env python3
"""Benchmark of the EMA coil model: cache build, per-step allocation and thermal cost at 1 kHz.

Builds the field cache of config/ema_coils.yaml over the vessel phantom's bounding box (timed),
checks its interpolation error against direct magpylib, then runs N steps of what the
coil_driver node does every millisecond at random positions in the workspace:

    limits = thermal.current_limits(); a = allocator.allocate(x, u, limits=limits);
    thermal.step(a.currents)

timing each step, for both saturation policies and both last resorts, on three request sets:
``feasible`` (u uniform in +-u_max per axis), ``mixed`` (random directions, |u| log-uniform in
0.01 .. 1 T/m, partly infeasible) and ``derated`` (mixed, with every coil derated to 50-100 % of its
rating, one random hot state held throughout). Prints a table and, with --json FILE, writes
the numbers. Not a test: nothing here asserts; run it on a quiet machine and read the numbers.

    .venv/bin/python benchmarks/coil_allocation.py [--steps N] [--spacing M] [--json FILE]
"""

from __future__ import annotations

import argparse
import gc
import os
import time
from typing import Any

import numpy as np
from _common import latency_stats, machine, write_json

from microrobot_control.actuation.allocation import Allocator
from microrobot_control.actuation.coils import DEFAULT_SPACING, FieldCache, load_coils
from microrobot_control.actuation.thermal import ThermalModel
from microrobot_control.config import config_path, load_robot
from microrobot_control.world.vessel import load_phantom

DT = 1e-3  # [s] the control period


def _requests(kind: str, rng: np.random.Generator, n: int, u_max: float) -> np.ndarray:
    if kind == "feasible":
        return rng.uniform(-u_max, u_max, (n, 3))
    directions = rng.normal(size=(n, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    magnitudes = 10.0 ** rng.uniform(-2.0, 0.0, n)  # 0.01 .. 1 T/m
    return directions * magnitudes[:, None]


def _run(
    allocator: Allocator,
    thermal: ThermalModel,
    positions: np.ndarray,
    requests: np.ndarray,
    hot: np.ndarray | None,
) -> dict[str, Any]:
    clock = time.perf_counter
    total, alloc, heat = [], [], []
    saturated = fallback = 0
    if hot is not None:
        thermal.reset(hot)
    gc.disable()  # a collection inside a timed step is the interpreter's, not the model's
    try:
        for x, u in zip(positions, requests, strict=True):
            start = clock()
            limits = thermal.current_limits()
            mid = clock()
            result = allocator.allocate(x, u, limits=limits)
            after = clock()
            thermal.step(result.currents)
            end = clock()
            if hot is not None:
                thermal.reset(hot)  # hold the derated state (reset is outside the timing)
            total.append(end - start)
            alloc.append(after - mid)
            heat.append(end - after + mid - start)
            saturated += result.saturated
            fallback += result.fallback
    finally:
        gc.enable()
    n = len(requests)
    return {
        "step": latency_stats(total),
        "allocate": latency_stats(alloc),
        "thermal": latency_stats(heat),
        "feasible_fraction": 1.0 - saturated / n,
        "fallback_fraction": fallback / n,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="steps per case")
    parser.add_argument("--spacing", type=float, default=DEFAULT_SPACING, help="cache grid [m]")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    coils = load_coils(config_path("ema_coils.yaml"))
    phantom = load_phantom(config_path("vessel_phantom.yaml"))
    u_max = load_robot(config_path("robot.yaml")).u_max
    lower, upper = phantom.bounds()

    start = time.perf_counter()
    cache = FieldCache.for_phantom(coils, phantom, spacing=args.spacing)
    build_wall = time.perf_counter() - start

    rng = np.random.default_rng(args.seed)
    probe = lower + rng.random((300, 3)) * (upper - lower)
    b, g = cache.interpolate(probe)
    b_direct, g_direct = coils.field_per_ampere(probe), coils.jacobian_per_ampere(probe)
    numbers: dict[str, Any] = {
        "machine": f"{machine()}, load average {os.getloadavg()[0]:.2f}",
        "coils": len(coils),
        "cache_shape": list(cache.shape),
        "cache_spacing_m": cache.spacing.tolist(),
        "cache_build_s": build_wall,
        "cache_field_error_T_per_A": float(np.abs(b - b_direct).max()),
        "cache_field_error_relative": float(np.abs(b - b_direct).max() / np.abs(b_direct).max()),
        "cache_gradient_error_T_per_m_A": float(np.abs(g - g_direct).max()),
        "cache_gradient_error_relative": float(np.abs(g - g_direct).max() / np.abs(g_direct).max()),
        "u_max_T_per_m": u_max,
        "cases": {},
    }

    positions = lower + rng.random((args.steps, 3)) * (upper - lower)
    for kind in ("feasible", "mixed", "derated"):
        requests = _requests(kind, rng, args.steps, u_max)
        hot = None
        if kind == "derated":
            # Every coil derating, to 50-100 % of its rating.
            model = ThermalModel(coils, dt=DT)
            hot = rng.uniform(
                model.derate_start, 0.5 * (model.derate_start + model.max_temperature)
            )
        for policy in ("clip", "scale"):
            for fallback in ("clip", "lsq"):
                allocator = Allocator(coils, cache, policy=policy, fallback=fallback)
                thermal = ThermalModel(coils, dt=DT)
                for warm in (requests[0], [1e3, 1e3, 1e3]):  # both paths, untimed
                    allocator.allocate(positions[0], warm)
                result = _run(allocator, thermal, positions, requests, hot)
                numbers["cases"][f"{kind}/{policy}/{fallback}"] = result
    if hot is not None:
        numbers["derated_temperatures_C"] = hot.tolist()

    print(f"machine: {numbers['machine']}")
    print(
        f"cache: {len(coils)} coils, grid {'x'.join(map(str, cache.shape))} "
        f"(spacing {1e3 * cache.spacing.max():.2f} mm), built in {build_wall:.2f} s; "
        f"interpolation error: field {numbers['cache_field_error_T_per_A']:.2g} T/A "
        f"({numbers['cache_field_error_relative']:.1e}), gradient "
        f"{numbers['cache_gradient_error_T_per_m_A']:.2g} T/m/A "
        f"({numbers['cache_gradient_error_relative']:.1e})"
    )
    header = f"{'requests/policy/fallback':<26}{'mean':>8}{'p50':>8}{'p99':>8}{'alloc':>8}"
    print(f"{header}{'heat':>8}{'feasible':>10}{'fallback':>10}   [us per step]")
    for name, r in numbers["cases"].items():
        s = r["step"]
        print(
            f"{name:<26}{s['mean_us']:>8.1f}{s['p50_us']:>8.1f}{s['p99_us']:>8.1f}"
            f"{r['allocate']['p50_us']:>8.1f}{r['thermal']['p50_us']:>8.1f}"
            f"{r['feasible_fraction']:>10.3f}{r['fallback_fraction']:>10.4f}"
        )
    print("(step = current_limits + allocate + thermal step; alloc and heat: p50 of each part)")
    write_json(numbers, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
