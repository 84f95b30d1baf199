"""The shipped SROS2 policy against the code, and the one line when security cannot be had."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from conftest import fresh_domain

from microrobot_control import interface, ros
from microrobot_control.nodes.bag_player import REPLAYED
from microrobot_control.ros.security import SECURITY_MARKER, security_check

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / "config" / "sros2_policy.xml"
NODES = REPO / "microrobot_control" / "nodes"
#: Every rclpy node's own interfaces, in every profile.
NODE_INTERFACES = {"diagnostics", "rosout", "parameter_events", "~/transition_event"}


def policy() -> dict[str, dict[str, set[str]]]:
    """node -> {"publish": topics, "subscribe": topics, "reply": services, "request": ...}."""
    root = ET.parse(POLICY).getroot()
    out: dict[str, dict[str, set[str]]] = {}
    for profile in root.iter("profile"):
        entry = out.setdefault(profile.get("node"), {})
        for group in profile:
            for kind in ("publish", "subscribe", "reply", "request"):
                if group.get(kind) == "ALLOW":
                    entry.setdefault(kind, set()).update(t.text for t in group)
    return out


def published_in_code(node: str) -> set[str]:
    """The topics a node module creates publishers for (interface.<TOPIC> constants)."""
    if node == "bag_player":
        return set(REPLAYED)
    source = (NODES / f"{node}.py").read_text()
    names = re.findall(r"self\.publisher\(\s*[\w.]+,\s*interface\.([A-Z_]+)", source)
    return {getattr(interface, n).lstrip("/") for n in names}


@pytest.mark.parametrize(
    "node",
    ["plant_simulator", "observer", "controller", "coil_driver", "falcon_joystick", "bag_player"],
)
def test_the_policy_lets_each_node_publish_exactly_what_its_code_publishes(node):
    allowed = policy()[node]["publish"] - NODE_INTERFACES
    assert allowed == published_in_code(node) - NODE_INTERFACES


def test_only_the_controller_may_command_and_only_the_coil_driver_may_actuate():
    rules = policy()
    for topic, owner in (
        ("gradient_command", "controller"),
        ("applied_gradient", "coil_driver"),
        ("coil_currents", "coil_driver"),
    ):
        assert [n for n, r in rules.items() if topic in r.get("publish", ())] == [owner]
    assert "reference" not in rules["bag_recorder"].get("publish", ())
    # the operator's resets and arming are the arming tool's, served by the two nodes
    assert {"coil_driver/reset", "controller/reset", "coil_driver/change_state"} <= rules["arming"][
        "request"
    ]
    assert "~/reset" in rules["controller"]["reply"] and "~/reset" in rules["coil_driver"]["reply"]


def test_security_check_says_one_line_when_the_middleware_cannot_honour_it(tmp_path, monkeypatch):
    plain = tmp_path / "libfastrtps.so.2.14"
    plain.write_bytes(b"\x7fELF no plugins here")
    secure = tmp_path / "libfastdds.so.3"
    secure.write_bytes(b"\x7fELF ..." + SECURITY_MARKER + b"...")
    import microrobot_control.ros.security as security

    assert security_check({}) == ("", True)
    monkeypatch.setattr(security, "fastdds_libraries", lambda: [plain])
    line, go_on = security_check(
        {"ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": "Enforce"}
    )
    assert not go_on and "without the DDS security libraries" in line and "\n" not in line
    line, go_on = security_check({"ROS_SECURITY_ENABLE": "true"})
    assert go_on and "UNSECURED" in line
    monkeypatch.setattr(security, "fastdds_libraries", lambda: [secure])
    assert security_check({"ROS_SECURITY_ENABLE": "true"}) == ("", True)


def test_a_node_asked_to_enforce_security_here_exits_with_one_line():
    env = dict(os.environ)
    env.pop("ROS_LOCALHOST_ONLY", None)
    env.update(
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        ROS_DOMAIN_ID=str(fresh_domain()),
        ROS_SECURITY_ENABLE="true",
        ROS_SECURITY_STRATEGY="Enforce",
    )
    result = subprocess.run(
        [sys.executable, "-m", "microrobot_control.nodes.observer"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = result.stderr.strip().splitlines()
    assert result.returncode == ros.EXIT_CONFIG, result.stderr
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert lines[0].startswith("observer: error: ROS_SECURITY_ENABLE=true")
