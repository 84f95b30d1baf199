"""The project's own documents agree with the code, and the repository refers to nothing outside
itself."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from microrobot_control import interface

ROOT = Path(__file__).resolve().parent.parent
DESIGN = ROOT / "docs" / "design.md"
ROW = re.compile(r"^\| `([^`]+)` \| ([a-z_]+)/([A-Za-z0-9]+) \|")


def documented_topics() -> dict[str, str]:
    """Topic to type, as rosbag2 spells it, from the topics table of docs/design.md."""
    topics = {}
    for line in DESIGN.read_text(encoding="utf-8").splitlines():
        match = ROW.match(line)
        if match:
            name, package, message = match.groups()
            topics[name.lstrip("/")] = f"{package}/msg/{message}"
    return topics


def test_the_design_documents_every_topic_with_the_type_the_code_uses():
    documented = documented_topics()
    # vessel/markers is published, not recorded: the phantom file is its record
    code = dict(
        interface.TOPIC_TYPES, **{interface.VESSEL_MARKERS: "visualization_msgs/msg/MarkerArray"}
    )
    assert documented == {name.lstrip("/"): kind for name, kind in code.items()}


def project_files() -> list[str]:
    """The files git tracks; outside a git work tree (an unpacked sdist), every file but the
    virtual environment, build output and caches."""
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, text=True)
    if listed.returncode == 0 and listed.stdout:
        return [p for p in listed.stdout.split("\0") if p]
    skip = {".git", ".venv", "out", "build", "__pycache__", ".pytest_cache", ".ruff_cache"}
    return [
        str(p.relative_to(ROOT))
        for p in ROOT.rglob("*")
        if p.is_file()
        and not skip.intersection(p.relative_to(ROOT).parts)
        and not any(part.endswith(".egg-info") for part in p.parts)
    ]


def test_the_repository_refers_to_no_document_outside_it():
    outside = re.compile(r"\.\./shared|DESIGN\.md|REFERENCE\.md")
    offenders = [
        path
        for path in project_files()
        if path != "test/test_docs.py"
        and (ROOT / path).is_file()
        and outside.search((ROOT / path).read_text(encoding="utf-8", errors="replace"))
    ]
    assert offenders == []
