"""Shared by the graph benchmarks: make a bag, run scripts/run_graph, read the session back."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml
from _common import write_json

from microrobot_control.bags import read_session, synthetic_reference, write_reference_bag

REPO = Path(__file__).resolve().parent.parent


def run_session(
    duration: float,
    *extra: str,
    rate_hz: float = 1000.0,
    falcon: bool = False,
    hosts: tuple[str, ...] | None = None,
) -> tuple[Path, dict]:
    """Run the graph on a fresh synthetic bag (or the emulated Falcon for ``duration`` whole
    seconds); return the output folder and its metrics. ``hosts``: through scripts/run_hosts
    with these options (the graph on three network namespaces), not scripts/run_graph."""
    work = Path(tempfile.mkdtemp(prefix="microrobot-bench-"))
    if falcon:
        source = ["--falcon", "--duration", str(max(5, round(duration)))]
    else:
        t_ns, p, v, a = synthetic_reference(duration_s=duration, rate_hz=rate_hz, seed=3)
        write_reference_bag(work / "ref", t_ns, p, v, a)
        source = ["--bag", str(work / "ref")]
    env = dict(os.environ)
    env.pop("ROS_LOCALHOST_ONLY", None)
    # Always on this host and in a domain of its own: a graph the user has running in their
    # domain would otherwise cross-talk with the measured one.
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(random.randint(1, 101))
    cmd = [
        str(REPO / "scripts" / ("run_graph" if hosts is None else "run_hosts")),
        *(hosts or ()),
        *source,
        "--out",
        str(work / "out"),
        *extra,
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    # 3: the session completed and was measured, and the robot ran away. That is a result
    # (the benchmarks report "runaway"), not a failure to measure.
    if proc.returncode not in (0, 3) or not (work / "out" / "metrics.json").exists():
        sys.stderr.write(proc.stdout[-3000:] + proc.stderr[-3000:])
        raise SystemExit(f"{Path(cmd[0]).name} failed with status {proc.returncode}")
    return work / "out", json.loads((work / "out" / "metrics.json").read_text())


def plant_timing(out: Path) -> dict[str, float]:
    """What the plant measured itself (run_graph's DIR/plant_latency.json): the latency from
    publishing each measurement to receiving its applied gradient, the loop rate, and in real
    time the fraction of steps whose gradient arrived before the next step. Independent of the
    recorder, which runs at a lower priority and may receive late."""
    record = json.loads((out / "plant_latency.json").read_text())
    lat = np.asarray(record["latencies_s"], dtype=float)
    wall = float(record["wall_s"])
    # The loop's rate: measurements published per second (real time: at most one a step, the
    # physics advancing through any the loop was too late for; lock-step: one a step).
    measurements = int(record.get("measurements", record["steps"]))
    numbers = {
        "steps": int(record["steps"]),
        "measurements": measurements,
        "wall_s": wall,
        # intervals between the first and the last measurement, over their span
        "rate_hz": (measurements - 1) / wall if wall > 0 else float("nan"),
        "answered": int(lat.size),
        "latency_p50_s": float(np.percentile(lat, 50)) if lat.size else float("nan"),
        "latency_p99_s": float(np.percentile(lat, 99)) if lat.size else float("nan"),
        "latency_max_s": float(lat.max()) if lat.size else float("nan"),
    }
    numbers["target_rate_hz"] = float(record.get("target_rate_hz", float("nan")))
    numbers["camera_rate_hz"] = float(record.get("camera_rate_hz", numbers["target_rate_hz"]))
    if "on_time" in record:
        ticks = record["on_time"] + record["late"]
        numbers["on_time_fraction"] = record["on_time"] / ticks if ticks else float("nan")
        numbers["missed_steps"] = int(record["late"])
        numbers["skipped_measurements"] = int(record.get("skipped_measurements", 0))
        numbers["answered_fraction"] = lat.size / measurements if measurements else float("nan")
    return numbers


def cpu_per_node(out: Path) -> dict[str, float]:
    """CPU share of each process over the session (one core = 1.0), from the ``cpu_s`` its
    nodes' diagnostics report: the difference between the first and last report over the wall
    time between them."""
    s = read_session(out / "bag")
    seen: dict[str, list[tuple[int, float]]] = {}
    process_of: dict[str, str] = {}
    for record in s.diagnostics:
        for status in record.status:
            if "cpu_s" in status.values:
                name = status.name.lstrip("/")
                seen.setdefault(name, []).append((record.log_ns, float(status.values["cpu_s"])))
                process_of[name] = status.values.get("pid", name)
    # ``cpu_s`` is the process's: nodes composed in one process are keyed once, by their names
    # joined with "+" (e.g. observer+controller+coil_driver).
    members: dict[str, list[str]] = {}
    for name in sorted(seen):
        members.setdefault(process_of[name], []).append(name)
    shares: dict[str, float] = {}
    for names in members.values():
        points = sorted(p for name in names for p in seen[name])
        if len(points) >= 2:
            (t0, c0), (t1, c1) = points[0], points[-1]
            shares["+".join(names)] = (c1 - c0) / max((t1 - t0) * 1e-9, 1e-9)
    # The recorder's own figure, from the bag's metadata: over its whole life, start-up
    # (imports, about a CPU second) included, so a little high for a short run.
    meta = yaml.safe_load((out / "bag" / "metadata.yaml").read_text())
    custom = meta["rosbag2_bagfile_information"].get("custom_data") or {}
    if "recorder_cpu_s" in custom:
        wall = float(custom["recorder_wall_s"])
        shares["bag_recorder"] = float(custom["recorder_cpu_s"]) / max(wall, 1e-9)
    return shares


def emit(numbers: dict, json_path: str | None) -> None:
    write_json(numbers, json_path)
    width = max(len(k) for k in numbers)
    for key, value in numbers.items():
        shown = f"{value:.4g}" if isinstance(value, float) and np.isfinite(value) else value
        print(f"{key:<{width}}  {shown}")
