"""The repository's Python is ruff-clean under the rules in pyproject.toml."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TARGETS = ("microrobot_control", "test", "setup.py")


def test_ruff_check() -> None:
    targets = [t for t in TARGETS if (REPO / t).exists()]
    result = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "--no-fix", *targets],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, f"ruff check failed:\n{result.stdout}{result.stderr}"
