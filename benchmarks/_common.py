"""Shared by every benchmark script: the machine's description and the --json output."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path


def machine() -> str:
    """Architecture, core count and Python version, for the printed and saved numbers."""
    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def write_json(numbers: dict, path: str | None) -> None:
    """Write ``numbers`` as indented JSON to ``path`` (nothing when path is None or empty)."""
    if path:
        Path(path).write_text(json.dumps(numbers, indent=2) + "\n", encoding="utf-8")
