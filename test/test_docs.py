"""The project's own documents agree with the code, and the repository refers to nothing outside
itself."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from microrobot_control.nodes import common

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
    code = dict(common.TOPIC_TYPES, **{common.VESSEL_MARKERS: "visualization_msgs/msg/MarkerArray"})
    assert documented == {name.lstrip("/"): kind for name, kind in code.items()}


def test_the_repository_refers_to_no_document_outside_it():
    tracked = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    outside = re.compile(r"\.\./shared|DESIGN\.md|REFERENCE\.md")
    offenders = [
        path
        for path in tracked
        if (ROOT / path).is_file()
        and outside.search((ROOT / path).read_text(encoding="utf-8", errors="replace"))
        and path != "test/test_docs.py"
    ]
    assert offenders == []
