#!/usr/bin/env python3
"""The whole graph in real time (benchmark: prints numbers).

    .venv/bin/python benchmarks/graph_realtime.py [--rate HZ] [--duration S] [--compose]
                                                  [--falcon] [--rt-priority N]
                                                  [--executor lean|single|events]
                                                  [--floor-json F] [--json FILE]
                                                  [--hosts [--discovery static|subnet]
                                                   [--link-delay S] [--link-jitter S]
                                                   [--link-loss F]]

Runs scripts/run_graph --realtime (the plant on 1 kHz wall-clock deadlines, the camera at
``--rate`` frames per second; default: the rate config/gains_realtime.yaml is for) on a
synthetic bag, or with ``--falcon`` the emulated Falcon in the vessel phantom, and reports
what the loop measured itself (DIR/plant_latency.json, not the recorder's receive times):
the camera rate, the fraction of frames answered before the next frame (``on_time_fraction``)
and answered at all, the latency from publishing a frame to receiving its applied gradient;
its ratio to the DDS floor for the same number of middleware hops (four; two composed), from
dds_floor.py (measured first unless --floor-json is given); each process's CPU share; the
recorder's own lag (apart); and the tracking: ``rms_error_m`` of the live run against
``lockstep_rms_error_m``, the same reference through the in-process loop at the same camera
rate with the timing model fitted to the latency just measured (latency = its p50, jitter =
p99 - p50; coasting on the last command, as the nodes do), ``wall_contacts`` and ``runaway``.

``--hosts`` runs the same session twice in this one invocation, on one host (scripts/run_graph)
and across three network namespaces (scripts/run_hosts, with the ``--link-*`` and
``--discovery`` options), and reports the second with ``same_host_*`` numbers of the first and
what the link cost (``link_cost_latency_p50_s``, ``link_cost_rms_ratio``), and the link's own
record (frames lost, its delay). Needs root.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

# run_session starts the graph with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a random domain
# of its own.
from _common import machine
from _graph import REPO, cpu_per_node, emit, plant_timing, run_session

from microrobot_control.experiments.metrics import RUNAWAY_M

PHANTOM = REPO / "config" / "vessel_phantom.yaml"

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


def lockstep_rms(out, timing: dict, *, phantom: bool) -> dict:
    """The recorded reference through the in-process loop (the lock-step graph's model) at the
    session's camera rate, latency p50 and jitter p99 - p50 of the live run, coasting on the
    last command."""
    from microrobot_control.bags import read_session
    from microrobot_control.config import config_path, load_robot, load_scenario
    from microrobot_control.control.gains import read_gains
    from microrobot_control.experiments.simulation import simulate
    from microrobot_control.world.timing import TimingModel
    from microrobot_control.world.vessel import load_phantom

    session = read_session(out / "bag", require=("reference", "ground_truth"))
    scenario = load_scenario(config_path("scenario_paper.yaml"))
    gains_file = sorted(out.glob("gains_*hz.yaml")) or [config_path("gains_realtime.yaml")]
    gains = read_gains(gains_file[0])
    ref, t0 = session.reference, session.ground_truth.stamp_ns[0]
    duration = (session.ground_truth.stamp_ns[-1] - t0) * 1e-9
    t = t0 + np.arange(int(round(duration / scenario.dt))) * round(scenario.dt * 1e9)
    samples = tuple(
        np.column_stack([np.interp(t, ref.stamp_ns, ref[name][:, i]) for i in range(3)])
        for name in ("p", "v", "a")
    )
    p50 = float(timing["latency_p50_s"])
    model = TimingModel(
        camera_rate_hz=timing["camera_rate_hz"],
        latency_s=p50,
        jitter_s=max(float(timing["latency_p99_s"]) - p50, 0.0),
    )
    result = simulate(
        load_robot(config_path("robot.yaml")),
        scenario,
        gains,
        duration=duration,
        reference_samples=samples,
        phantom=load_phantom(PHANTOM) if phantom else None,
        timing=model,
        coast="hold",
        logs=False,
    )
    m = result.metrics
    return {
        "rms_error_m": m.rms_error_m,
        "wall_contacts": result.wall.wall_contacts if result.wall is not None else 0,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="seconds")
    parser.add_argument(
        "--rate", type=float, default=None, help="camera frames per second (default: the gains')"
    )
    parser.add_argument(
        "--falcon", action="store_true", help="the emulated Falcon in the phantom, not a bag"
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=None,
        help="run_graph --rt-priority (SCHED_FIFO; default: normal scheduling)",
    )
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
    parser.add_argument(
        "--hosts", action="store_true", help="also across three network namespaces (root)"
    )
    parser.add_argument("--discovery", default="static", choices=("static", "subnet"))
    parser.add_argument("--link-delay", type=float, default=0.0, help="one-way [s]")
    parser.add_argument("--link-jitter", type=float, default=0.0, help="uniform +- [s]")
    parser.add_argument("--link-loss", type=float, default=0.0, help="share of frames lost")
    args = parser.parse_args()
    if args.hosts and args.compose:
        parser.error("--hosts runs each part on its own host: no --compose")
    floor = _floor(args.floor_json, args.executor)
    extra = ["--realtime", "--executor", args.executor]
    extra += ["--compose"] if args.compose else []
    extra += ["--camera-rate", f"{args.rate:g}"] if args.rate else []
    extra += ["--phantom", str(PHANTOM)] if args.falcon else []
    extra += ["--rt-priority", str(args.rt_priority)] if args.rt_priority is not None else []
    same_host: dict = {}
    link: dict = {}
    if args.hosts:
        out, metrics = run_session(args.duration, *extra, falcon=args.falcon)
        timing = plant_timing(out)
        same_host = {
            "same_host_on_time_fraction": timing["on_time_fraction"],
            "same_host_latency_p50_s": timing["latency_p50_s"],
            "same_host_latency_p99_s": timing["latency_p99_s"],
            "same_host_rms_error_m": metrics["rms_error_m"],
            "same_host_runaway": bool(metrics["max_error_m"] > RUNAWAY_M),
        }
        hosts = (
            "--discovery",
            args.discovery,
            "--link-delay",
            f"{args.link_delay:g}",
            "--link-jitter",
            f"{args.link_jitter:g}",
            "--link-loss",
            f"{args.link_loss:g}",
        )
        out, metrics = run_session(args.duration, *extra, falcon=args.falcon, hosts=hosts)
        timing = plant_timing(out)
        link = {
            "discovery": args.discovery,
            "link_delay_s": args.link_delay,
            "link_jitter_s": args.link_jitter,
            "link_loss": args.link_loss,
            **same_host,
            "link_cost_latency_p50_s": timing["latency_p50_s"]
            - same_host["same_host_latency_p50_s"],
            "link_cost_rms_ratio": metrics["rms_error_m"] / same_host["same_host_rms_error_m"],
        }
        record = out / "link.json"
        if record.exists():
            ports = json.loads(record.read_text())["ports"]
            link["link_frames"] = sum(p["frames"] for p in ports.values())
            link["link_lost"] = sum(p["lost"] for p in ports.values())
    else:
        out, metrics = run_session(args.duration, *extra, falcon=args.falcon)
        timing = plant_timing(out)
    lockstep = lockstep_rms(out, timing, phantom=args.falcon)
    hops = COMPOSED_HOPS if args.compose else CHAIN_HOPS
    emit(
        {
            **link,
            "machine": machine(),
            "executor": args.executor,
            "composed": args.compose,
            "falcon": args.falcon,
            "rt_priority": args.rt_priority or 0,
            "rate_hz": timing["camera_rate_hz"],
            "physics_rate_hz": timing["target_rate_hz"],
            "frame_rate_hz": timing["rate_hz"],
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
            "recorder_lag_p99_s": metrics.get("recorder_lag_p99_s"),
            "recorder_lag_max_s": metrics.get("recorder_lag_max_s"),
            "rms_error_m": metrics["rms_error_m"],
            "lockstep_rms_error_m": lockstep["rms_error_m"],
            "rms_ratio": metrics["rms_error_m"] / lockstep["rms_error_m"],
            # (the report measures the clearance against the bundled phantom even when the
            # plant had none: only a run in the phantom has walls to touch)
            "wall_contacts": (metrics.get("wall") or {}).get("wall_contacts", 0)
            if args.falcon
            else 0,
            "lockstep_wall_contacts": lockstep["wall_contacts"],
            "runaway": bool(metrics["max_error_m"] > RUNAWAY_M),
        },
        args.json,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
