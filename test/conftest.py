"""Shared fixtures: the bundled robot, scenario and designs, synthesised once per session."""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from microrobot_control.config import Robot, Scenario, load_robot, load_scenario, parse_yaml
from microrobot_control.control.design import (
    DesignSettings,
    SynthesisReport,
    load_design,
    synthesize,
)
from microrobot_control.control.gains import Gains, read_gains

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"

# The domain the suite was started in (scripts/test's own): the suite's environment keeps it.
SUITE_DOMAIN = os.environ.get("ROS_DOMAIN_ID")
# Domains whose DDS ports stay below Linux's ephemeral range (ROS 2's "choosing a domain ID"):
# 1-101 and 215-232. 0 is left to whatever else runs on the machine, and so is the suite's.
_SAFE_DOMAINS = [d for d in (*range(1, 102), *range(215, 233)) if str(d) != SUITE_DOMAIN]
# Where this run starts in the cycle: by PID, so two suites started side by side do not walk
# the same domains in step.
_next_domain = itertools.count(os.getpid() % len(_SAFE_DOMAINS))


def fresh_domain() -> int:
    """A ROS domain no graph of this run used recently.

    Domains are handed out in turn, so the same one comes back only after every other safe
    domain was used, minutes later. A random draw repeated the previous test's domain about once
    in a hundred tests, and that test then saw the previous one's nodes before discovery
    forgot them (a coil driver refused to arm: "1 node name(s) twice").
    """
    return _SAFE_DOMAINS[next(_next_domain) % len(_SAFE_DOMAINS)]


@pytest.fixture(autouse=True)
def _suite_domain_kept() -> Iterator[None]:
    """A test that moves the process into a graph's domain must give it back (monkeypatch):
    a domain left behind (once, os.environ.update in a test) is where every later context of
    the run, and every graph run_graph starts without a domain of its own, would land."""
    yield
    assert os.environ.get("ROS_DOMAIN_ID") == SUITE_DOMAIN, (
        f"this test left ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} in the suite's "
        f"environment (the suite's is {SUITE_DOMAIN}): set it with monkeypatch"
    )


@pytest.fixture(scope="session")
def robot() -> Robot:
    return load_robot(CONFIG / "robot.yaml")


@pytest.fixture(scope="session")
def scenario() -> Scenario:
    return load_scenario(CONFIG / "scenario_paper.yaml")


@pytest.fixture(scope="session")
def settings(scenario: Scenario) -> DesignSettings:
    return load_design(CONFIG / "design.yaml", scenario)


@pytest.fixture(scope="session")
def paper_settings(scenario: Scenario) -> DesignSettings:
    return load_design(CONFIG / "design_paper.yaml", scenario)


@pytest.fixture(scope="session")
def default_design(
    robot: Robot, scenario: Scenario, settings: DesignSettings
) -> tuple[Gains, SynthesisReport]:
    return synthesize(robot, scenario, settings)


@pytest.fixture(scope="session")
def default_gains(default_design: tuple[Gains, SynthesisReport]) -> Gains:
    return default_design[0]


@pytest.fixture(scope="session")
def minimized_design(
    robot: Robot, scenario: Scenario, settings: DesignSettings
) -> tuple[Gains, SynthesisReport]:
    return synthesize(robot, scenario, settings, minimize_lambda=True)


@pytest.fixture(scope="session")
def paper_design(
    robot: Robot, scenario: Scenario, paper_settings: DesignSettings
) -> tuple[Gains, SynthesisReport]:
    return synthesize(robot, scenario, paper_settings)


@pytest.fixture(scope="session")
def printed_gains() -> Gains:
    """The paper's printed gains (Sec. 4.2), as bundled in config/paper_gains.yaml."""
    return read_gains(CONFIG / "paper_gains.yaml")


def _set(data: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, last = dotted.split(".")
    for key in parents:
        data = data[key]
    data[last] = value


def _drop(data: dict[str, Any], dotted: str) -> None:
    *parents, last = dotted.split(".")
    for key in parents:
        data = data[key]
    del data[last]


@pytest.fixture
def config_variant(tmp_path: Path) -> Callable[..., Path]:
    """Write a copy of a YAML file with some dotted keys changed or removed; return its path.

    ``source`` is a bundled config file name or a path; ``changes`` maps dotted keys to new
    values; ``drop`` lists dotted keys to delete.
    """

    def make(
        source: str | Path,
        changes: dict[str, Any] | None = None,
        drop: Iterable[str] = (),
        name: str | None = None,
    ) -> Path:
        src = Path(source) if Path(source).is_absolute() else CONFIG / source
        data = parse_yaml(src.read_text(encoding="utf-8"))
        for key, value in (changes or {}).items():
            _set(data, key, value)
        for key in drop:
            _drop(data, key)
        out = tmp_path / (name or src.name)
        out.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
        return out

    return make


@pytest.fixture
def ros_context() -> Iterator[Any]:
    """An rclpy context of the test's own: localhost discovery, a fresh domain."""
    import rclpy
    from rclpy.context import Context

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=fresh_domain())
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture(scope="session")
def phantom() -> Any:
    """The bundled vessel phantom (config/vessel_phantom.yaml)."""
    from microrobot_control.world.vessel import load_phantom

    return load_phantom(CONFIG / "vessel_phantom.yaml")


@pytest.fixture(scope="session")
def mapping(phantom: Any) -> Any:
    """The Falcon-to-vessel mapping fitted to the bundled phantom."""
    from microrobot_control.teleop.joystick import WorkspaceMapping

    return WorkspaceMapping.fit_to_phantom(phantom)


def _decode_every_message(bag: Path) -> dict[str, int]:
    """Decode every message of a rosbag2 MCAP bag with rosbags (AnyReader.deserialize) and
    with the mcap ROS 2 decoder (mcap-ros2-support); return the count per topic, which both
    must agree on. Either decoder raising fails the caller's test."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    by_rosbags: dict[str, int] = {}
    with AnyReader([bag]) as reader:
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            by_rosbags[connection.topic] = by_rosbags.get(connection.topic, 0) + 1
    by_mcap: dict[str, int] = {}
    for path in sorted(bag.glob("*.mcap")):
        with path.open("rb") as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for _, channel, _, _ in reader.iter_decoded_messages():
                by_mcap[channel.topic] = by_mcap.get(channel.topic, 0) + 1
    assert by_rosbags == by_mcap, (by_rosbags, by_mcap)
    return by_rosbags


@pytest.fixture(scope="session")
def decode_every_message() -> Callable[[Path], dict[str, int]]:
    """:func:`_decode_every_message`: a recorded bag, read by the ecosystem's own tools."""
    return _decode_every_message


@pytest.fixture
def assert_declares_nodes_yaml() -> Callable[[Any, str], None]:
    """The check below, for a test to call on the node it built."""
    return _assert_declares_nodes_yaml


def _assert_declares_nodes_yaml(node: Any, name: str) -> None:
    """Every key of config/nodes.yaml's section ``name`` is a parameter ``node`` declares, of
    the file's type: rclpy ignores a parameter-file entry no node declares, so a misspelt key
    would pass silently."""
    from rclpy.parameter import Parameter

    shipped = yaml.safe_load((REPO / "config" / "nodes.yaml").read_text())[name]["ros__parameters"]
    undeclared = sorted(k for k in shipped if not node.has_parameter(k))
    assert not undeclared, f"config/nodes.yaml {name}: not declared by the node: {undeclared}"
    for key, value in shipped.items():
        given, declared = Parameter(key, value=value).type_, node.get_parameter(key).type_
        assert given == declared, f"config/nodes.yaml {name}.{key}: {given} for {declared}"


def one_line_error(err: str) -> str:
    """The single ``error: ...`` line a command printed on stderr, and no traceback."""
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    return lines[0]
