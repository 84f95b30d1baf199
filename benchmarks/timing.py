"""The loop under real timing, in-process: camera rate x latency x lost frames, and stalls.

For each camera rate both designs (``config/design.yaml``, the default, and
``config/design_realtime.yaml``) are synthesized for its period (the nodes refuse gains for
another), each with its certified delay (``microrobot verify``: the predicting loop, drag and
gain within +/-20 %); a design whose sampled loop is not stable at a rate is reported as such,
not run. Every run is 60 s of the paper's scenario (seed from the scenario), metrics after its
1 s settle time, the controller coasting on its prediction through lost frames. Prints
Markdown tables; ``--json F`` writes every number.

    .venv/bin/python benchmarks/timing.py [--duration S] [--json F]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, write_json  # noqa: E402

from microrobot_control.config import config_path, load_robot, load_scenario  # noqa: E402
from microrobot_control.control.certificates import certified_delay
from microrobot_control.control.design import load_design, synthesize
from microrobot_control.control.gains import read_gains
from microrobot_control.experiments.simulation import simulate
from microrobot_control.world.timing import Stall, TimingModel

RATES = (100.0, 250.0, 500.0, 1000.0)
LATENCIES = (0.0, 0.002, 0.005)
DROPS = (0.0, 0.1, 0.5)
STALLS = (0.05, 0.2, 0.5)
RECOVERED_M = 50e-6


DESIGNS = ("design.yaml", "design_realtime.yaml")


def gains_for(robot, scenario, rate: float, design: str):
    """Gains of ``design`` for a camera at ``rate``, with its certified delay, and whether its
    sampled loop holds at that rate."""
    from microrobot_control.control.certificates import summarize, verify_gains

    sc = dataclasses.replace(scenario, sample_rate=rate)
    gains, _ = synthesize(robot, sc, load_design(config_path(design), sc))
    gains = dataclasses.replace(gains, certified_delay=certified_delay(gains))
    return gains, all(summarize(verify_gains(gains)).values())


def recovery(log, start: float, duration: float) -> tuple[float, float]:
    """Largest error from the stall's start to 1 s after its end [m], and the time after its
    end until the error stays under RECOVERED_M [s]."""
    e = np.linalg.norm(log.position - log.p_d, axis=1)
    end = start + duration
    window = (log.t >= start) & (log.t < end + 1.0)
    late = np.flatnonzero((log.t >= end) & (e > RECOVERED_M))
    back = float(log.t[late[-1]] - end + log.t[1]) if len(late) else 0.0
    return float(e[window].max()), back


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    robot = load_robot(config_path("robot.yaml"))
    scenario = load_scenario(config_path("scenario_paper.yaml"))
    seed = scenario.seed
    started = time.perf_counter()
    numbers: dict = {"machine": machine(), "duration_s": args.duration, "grid": [], "stalls": []}

    print(f"# camera rate x latency x lost frames, {args.duration:g} s each ({machine()})")
    print("| camera | latency | lost | default design: RMS / max | real-time design: RMS / max |")
    print("| --- | --- | --- | --- | --- |")
    for rate in RATES:
        designs = {d: gains_for(robot, scenario, rate, d) for d in DESIGNS}
        shown = "; ".join(
            f"{d}: certified delay {g.certified_delay * 1e3:g} ms" if ok else f"{d}: unstable"
            for d, (g, ok) in designs.items()
        )
        print(f"| **{rate:g} Hz** | | | {shown} | |")
        for latency in LATENCIES:
            for drop in DROPS:
                timing = TimingModel(
                    camera_rate_hz=rate, latency_s=latency, drop_rate=drop, seed=seed
                )
                cells = []
                for design, (gains, ok) in designs.items():
                    row = dict(
                        camera_rate_hz=rate,
                        design=design,
                        verified=ok,
                        certified_delay_s=gains.certified_delay,
                        latency_s=latency,
                        drop_rate=drop,
                    )
                    if not ok:
                        cells.append("sampled loop unstable")
                        numbers["grid"].append(row)
                        continue
                    m = simulate(
                        robot, scenario, gains, duration=args.duration, timing=timing, logs=False
                    ).metrics
                    row.update(
                        rms_error_m=m.rms_error_m, max_error_m=m.max_error_m, runaway=m.runaway
                    )
                    numbers["grid"].append(row)
                    cells.append(
                        f"{m.rms_error_m * 1e6:.1f} / {m.max_error_m * 1e6:.0f} um"
                        + (" (runaway)" if m.runaway else "")
                    )
                print(
                    f"| {rate:g} Hz | {latency * 1e3:g} ms | {drop * 100:g} % | "
                    + " | ".join(cells)
                    + " |"
                )

    gains = read_gains(config_path("gains.yaml"))
    nominal = simulate(robot, scenario, gains, duration=args.duration, logs=False).metrics
    print(f"\n# targets, config/gains.yaml (nominal {nominal.rms_error_m * 1e6:.2f} um RMS)")
    targets = {
        "every 4th frame (3 of 4 lost, periodic)": (gains, TimingModel(camera_rate_hz=250.0)),
        "3 of 4 lost at random, in runs of 3": (
            gains,
            TimingModel(drop_rate=0.75, drop_burst=3, seed=seed),
        ),
        "250 Hz camera, 4 ms latency, default design for 250 Hz": (
            gains_for(robot, scenario, 250.0, "design.yaml")[0],
            TimingModel(camera_rate_hz=250.0, latency_s=0.004, seed=seed),
        ),
    }
    numbers["targets"] = {"nominal_rms_error_m": nominal.rms_error_m}
    for name, (g, timing) in targets.items():
        for coast in ("predict", "hold"):
            m = simulate(
                robot, scenario, g, duration=args.duration, timing=timing, coast=coast, logs=False
            ).metrics
            numbers["targets"][f"{name}, coast {coast}"] = m.as_dict()
            print(
                f"- {name}, coast {coast}: RMS {m.rms_error_m * 1e6:.1f} um "
                f"({m.rms_error_m / nominal.rms_error_m:.1f}x nominal), max "
                f"{m.max_error_m * 1e6:.1f} um, runaway {m.runaway}"
            )

    print("\n# stalls at t = 20 s, config/gains.yaml")
    print("| stall | coast time | coast | max error (stall to 1 s after) | under 50 um after |")
    print("| --- | --- | --- | --- | --- |")
    for stall in STALLS:
        for coast_time, coast in ((0.1, "predict"), (0.1, "hold"), (stall + 0.1, "predict")):
            timing = TimingModel(stalls=(Stall(20.0, stall),), seed=seed)
            log = simulate(
                robot,
                scenario,
                gains,
                duration=min(args.duration, 30.0),
                timing=timing,
                coast_time=coast_time,
                coast=coast,
            ).log
            worst, back = recovery(log, 20.0, stall)
            numbers["stalls"].append(
                dict(
                    stall_s=stall,
                    coast_time_s=coast_time,
                    coast=coast,
                    max_error_m=worst,
                    recovered_after_s=back,
                )
            )
            print(
                f"| {stall * 1e3:g} ms | {coast_time * 1e3:g} ms | {coast} | "
                f"{worst * 1e6:.0f} um | {back * 1e3:.0f} ms |"
            )
    numbers["wall_s"] = time.perf_counter() - started
    print(f"\n({numbers['wall_s']:.0f} s)")
    write_json(numbers, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
