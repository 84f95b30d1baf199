#!/usr/bin/env python3
"""Benchmark of the Falcon driver: per-cycle cost of the host loop against the emulator.

Runs N cycles of `FalconDevice` on an `EmulatedFalcon` whose grip follows a path through the
whole workspace while a spring force pulls it to the origin, then times each stage on the same
data: packet encoding, re-synchronising and decoding, forward kinematics (warm-started), force
to motor counts. "driver" is a whole cycle minus the time spent inside the emulator. Prints a
short table and, with --json FILE, writes the numbers. Not a test: nothing here asserts.

    .venv/bin/python benchmarks/falcon_driver.py [--cycles N] [--json FILE]
"""

from __future__ import annotations

import argparse
import gc
import math
import statistics
import time
from collections.abc import Callable
from typing import Any

from _common import latency_stats, machine, write_json

from microrobot_control.teleop.falcon import kinematics as kin
from microrobot_control.teleop.falcon.device import FalconDevice
from microrobot_control.teleop.falcon.emulator import EmulatedFalcon
from microrobot_control.teleop.falcon.protocol import (
    decode_status,
    encode_command,
    encode_status,
    resync,
)

TARGET_US = 200.0  # [us] budget of the driver per 1 ms cycle
STIFFNESS = 200.0  # [N/m] spring to the origin, the force asked each cycle


class TimedTransport:
    """Forwards to a transport and adds up the time spent inside it [s]."""

    def __init__(self, inner: EmulatedFalcon) -> None:
        self.inner = inner
        self.spent = 0.0

    # the two calls of every cycle, spelled out so that the proxy itself costs little
    def write(self, data: bytes) -> int:
        start = time.perf_counter()
        n = self.inner.write(data)
        self.spent += time.perf_counter() - start
        return n

    def read(self, n: int, timeout_s: float) -> bytes:
        start = time.perf_counter()
        out = self.inner.read(n, timeout_s)
        self.spent += time.perf_counter() - start
        return out

    def __getattr__(self, name: str) -> Callable[..., Any]:
        method = getattr(self.inner, name)

        def call(*args: Any) -> Any:
            start = time.perf_counter()
            try:
                return method(*args)
            finally:
                self.spent += time.perf_counter() - start

        return call


def _hand(t: float) -> tuple[float, float, float]:
    lo, hi = kin.WORKSPACE.lower, kin.WORKSPACE.upper
    phase = (
        math.sin(2 * math.pi * 0.9 * t),
        math.sin(2 * math.pi * 0.6 * t + 1.0),
        math.cos(2 * math.pi * 0.4 * t),
    )
    return tuple(  # type: ignore[return-value]
        (lo[k] + hi[k]) / 2 + 0.95 * (hi[k] - lo[k]) / 2 * phase[k] for k in range(3)
    )


def _time_each(fn: Callable[[int], object], n: int) -> list[float]:
    out = []
    clock = time.perf_counter
    for i in range(n):
        start = clock()
        fn(i)
        out.append(clock() - start)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=20000)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    n = args.cycles

    falcon = EmulatedFalcon(firmware_loaded=True, homing_cycles=5, hand=_hand)
    link = TimedTransport(falcon)
    device = FalconDevice(link)  # type: ignore[arg-type]
    device.open()
    while not device.cycle().is_homed:
        pass
    for _ in range(200):  # warm up
        device.cycle()

    states, forces, cycle_s, driver_s = [], [], [], []
    force = (0.0, 0.0, 0.0)
    gc_was_enabled = gc.isenabled()
    gc.disable()  # a real-time loop would not collect mid-cycle either
    try:
        for _ in range(n):
            link.spent = 0.0
            start = time.perf_counter()
            state = device.cycle(force)
            wall = time.perf_counter() - start
            cycle_s.append(wall)
            driver_s.append(wall - link.spent)
            states.append(state)
            forces.append(force)
            p = state.position
            force = tuple(-STIFFNESS * (p[k] - kin.ORIGIN[k]) for k in range(3))

        # the stages alone, on the data of the run
        counts = [s.counts for s in states]
        statuses = [encode_status(s.encoders, buttons=s.buttons, homed=s.homed) for s in states]
        encode_s = _time_each(lambda i: encode_command(counts[i], leds=states[i].leds), n)
        resync_s = _time_each(lambda i: resync(statuses[i]), n)
        decode_s = _time_each(lambda i: decode_status(statuses[i]), n)
        angles = [s.angles for s in states]
        solutions = [kin.solve_forward(angles[0])]
        fk_s = []
        for i in range(1, n):
            start = time.perf_counter()
            sol = kin.solve_forward(angles[i], warm=solutions[-1])
            fk_s.append(time.perf_counter() - start)
            solutions.append(sol)
        force_s = _time_each(
            lambda i: kin.counts_for_force(solutions[i].jacobian, forces[i]), len(solutions)
        )
    finally:
        if gc_was_enabled:
            gc.enable()
    device.close()

    iterations = [s.fk_iterations for s in states]
    numbers: dict[str, Any] = {
        "machine": machine(),
        "cycles": n,
        "target_driver_us": TARGET_US,
        "encode": latency_stats(encode_s),
        "resync": latency_stats(resync_s),
        "decode": latency_stats(decode_s),
        "forward_kinematics": latency_stats(fk_s),
        "force_conversion": latency_stats(force_s),
        "driver": latency_stats(driver_s),
        "cycle_with_emulator": latency_stats(cycle_s),
        "fk_iterations_mean": statistics.fmean(iterations),
        "fk_iterations_max": max(iterations),
    }
    numbers["driver_under_target"] = numbers["driver"]["p99_us"] < TARGET_US

    print(f"machine: {numbers['machine']}; {n} cycles, grip moving through the workspace")
    print(f"{'stage':<22}{'mean':>9}{'p50':>9}{'p99':>9}   [us]")
    for key in (
        "encode",
        "resync",
        "decode",
        "forward_kinematics",
        "force_conversion",
        "driver",
        "cycle_with_emulator",
    ):
        s = numbers[key]
        print(f"{key:<22}{s['mean_us']:>9.1f}{s['p50_us']:>9.1f}{s['p99_us']:>9.1f}")
    print(
        f"Newton steps per cycle: mean {numbers['fk_iterations_mean']:.2f}, "
        f"max {numbers['fk_iterations_max']}; driver p99 "
        f"{'under' if numbers['driver_under_target'] else 'OVER'} {TARGET_US:.0f} us"
    )
    write_json(numbers, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
