"""Shared by every benchmark script: the machine's description and the --json output."""

from __future__ import annotations

import json
import os
import platform
import statistics
from pathlib import Path


def machine() -> str:
    """Architecture, core count and Python version, for the printed and saved numbers."""
    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def latency_stats(samples_s: list[float]) -> dict[str, float]:
    """Mean, p50, p99 and max of durations [s], in microseconds. Preemption by the OS shows in
    the max (and the mean), not in p99."""
    us = sorted(s * 1e6 for s in samples_s)
    return {
        "mean_us": statistics.fmean(us),
        "p50_us": us[len(us) // 2],
        "p99_us": us[min(len(us) - 1, int(0.99 * len(us)))],
        "max_us": us[-1],
    }


def write_json(numbers: dict, path: str | None) -> None:
    """Write ``numbers`` as indented JSON to ``path`` (nothing when path is None or empty)."""
    if path:
        Path(path).write_text(json.dumps(numbers, indent=2) + "\n", encoding="utf-8")
