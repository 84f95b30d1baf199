"""The graph across hosts: three network namespaces and a link (scripts/run_hosts).

The link model and the script's refusals are tested anywhere. The graph across namespaces needs
root and a kernel that lets it make network namespaces (and TAP devices, for the userspace
switch): where the machine refuses, those tests are skipped, each saying why in the summary
(scripts/test runs pytest with -ra), never passed.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from test_graph import RUN_GRAPH, assert_same_steps, graph_env, run_graph, write_session_3s

from microrobot_control.bags import read_session
from microrobot_control.hosts import (
    DelayLine,
    LinkError,
    LinkModel,
    LinkProperties,
    LinkStatistics,
)

RUN_HOSTS = RUN_GRAPH.parent / "run_hosts"


def _refusal() -> str | None:
    """Why this machine cannot make the hosts, or None when it can: namespaces, a veth pair,
    a bridge and a TAP device, each tried in a namespace of the probe's own."""
    if os.geteuid() != 0:
        return "not root: network namespaces need root"
    if shutil.which("ip") is None:
        return "no iproute2 (ip) to make network namespaces"
    probe = f"mrprobe{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"ip netns add refused: {made.stderr.strip()}"
    try:
        for what, cmd in (
            ("a veth pair", ["link", "add", "p0", "type", "veth", "peer", "name", "p1"]),
            ("a bridge", ["link", "add", "b0", "type", "bridge"]),
            ("a TAP device", ["tuntap", "add", "mode", "tap", "name", "t0"]),
        ):
            tried = subprocess.run(["ip", "-n", probe, *cmd], capture_output=True, text=True)
            if tried.returncode != 0:
                return f"cannot make {what}: {tried.stderr.strip()}"
    finally:
        subprocess.run(["ip", "netns", "del", probe], check=False)
    return None


def _netem_missing() -> str | None:
    probe = f"mrnetem{os.getpid()}"
    subprocess.run(["ip", "netns", "add", probe], check=True)
    try:
        subprocess.run(
            ["ip", "-n", probe, "link", "add", "p0", "type", "veth", "peer", "name", "p1"],
            check=True,
        )
        added = subprocess.run(
            ["tc", "-n", probe, "qdisc", "add", "dev", "p0", "root", "netem", "delay", "1ms"],
            capture_output=True,
            text=True,
        )
        if added.returncode == 0:
            return None
        return f"this kernel has no tc netem ({added.stderr.strip()})"
    finally:
        subprocess.run(["ip", "netns", "del", probe], check=False)


@pytest.fixture(scope="session")
def hosts_permitted() -> None:
    """Skip, saying why, where the machine cannot make the hosts (asked once, when needed)."""
    reason = _refusal()
    if reason is not None:
        pytest.skip(f"the graph across hosts not tested here: {reason}")


# -- the link model ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, what",
    [
        ({"delay_s": -1e-3}, "delay"),
        ({"delay_s": float("inf")}, "delay"),
        ({"jitter_s": float("nan")}, "jitter"),
        ({"loss": 1.0}, "loss"),
        ({"loss": -0.1}, "loss"),
    ],
)
def test_link_properties_out_of_range_are_named(kwargs, what) -> None:
    with pytest.raises(LinkError, match=f"link {what}"):
        LinkProperties(**kwargs)


def test_link_model_delays_within_the_jitter_and_loses_its_share() -> None:
    props = LinkProperties(delay_s=2e-3, jitter_s=5e-4, loss=0.05)
    model = LinkModel(props, seed=3)
    n = 20000
    fates = [model.departure(10.0) for _ in range(n)]
    lost = sum(f is None for f in fates)
    # binomial: 5 standard deviations either side of n * loss
    assert abs(lost - n * props.loss) < 5 * np.sqrt(n * props.loss * (1 - props.loss))
    delays = np.array([f - 10.0 for f in fates if f is not None])
    assert delays.min() >= 1.5e-3 - 1e-12 and delays.max() <= 2.5e-3 + 1e-12
    np.testing.assert_allclose(delays.mean(), 2e-3, atol=2e-5)
    stats = model.statistics.as_dict()
    assert stats["frames"] == n and stats["lost"] == lost
    # the same seed, the same fates; another seed, others
    again = LinkModel(props, seed=3)
    assert [again.departure(10.0) for _ in range(n)] == fates
    other = LinkModel(props, seed=4)
    assert [other.departure(10.0) for _ in range(n)] != fates


def test_link_jitter_never_makes_a_negative_delay() -> None:
    model = LinkModel(LinkProperties(delay_s=1e-4, jitter_s=1e-3), seed=0)
    assert min(model.departure(0.0) for _ in range(5000)) >= 0.0


def test_delay_line_releases_in_departure_order_and_fifo_among_equals() -> None:
    line = DelayLine(limit=3)
    assert line.push(0.003, 0, b"c", 0.0)
    assert line.push(0.001, 1, b"a", 0.0)
    assert line.push(0.001, 2, b"b", 0.0)
    assert not line.push(0.002, 0, b"d", 0.0)  # full: dropped, as netem past its limit
    assert line.next_departure() == 0.001
    assert line.pop_due(0.0005) == []
    assert line.pop_due(0.002) == [(1, b"a", 0.0), (2, b"b", 0.0)]
    assert line.pop_due(1.0) == [(0, b"c", 0.0)]
    assert len(line) == 0 and line.next_departure() is None


def test_link_statistics_are_the_delays_measured_in_bounded_memory() -> None:
    stats = LinkStatistics()
    for delay in (0.001, 0.0011, 0.0012, 0.002, 5.0):
        stats.record_delay(delay)
    assert stats.histogram.sum() == 5 and stats.histogram.size == 100_001
    np.testing.assert_allclose(stats.delay_quantile(0.5), 0.0012, atol=1e-5)
    assert stats.delay_quantile(0.99) == pytest.approx(1.0, abs=1e-5)  # beyond 1 s: the top bin
    assert LinkStatistics().delay_quantile(0.5) == 0.0


# -- refusals, anywhere -----------------------------------------------------------------------


def _one_line_refusal(proc: subprocess.CompletedProcess, text: str) -> None:
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("run_hosts: error:") and text in lines[0]
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    "args, text",
    [
        (["--link-loss", "1.5"], "--link-loss must be below 1"),
        (["--link-delay", "fast"], "--link-delay must be a non-negative number"),
        (["--discovery", "mdns"], "--discovery must be static or subnet"),
        (["--compose"], "run_hosts runs each part on its own host"),
        ([], "--out DIR is required"),
        (["--out", "{tmp}"], "already exists: choose an empty --out"),
        (["--out", "{tmp}", "--link-delay"], "--link-delay needs a value"),
    ],
)
def test_bad_options_are_one_line_errors(args, text, tmp_path) -> None:
    (tmp_path / "bag").mkdir()  # an earlier run's results: never written over
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    proc = subprocess.run(
        [str(RUN_HOSTS), "--bag", str(tmp_path), *args],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    _one_line_refusal(proc, text)


def test_without_root_it_says_so_in_one_line(tmp_path) -> None:
    if os.geteuid() != 0:
        script, where = RUN_HOSTS, tmp_path
    else:
        # As root, the same script as the nobody user (it cannot make namespaces either). The
        # checkout may sit where nobody cannot enter (a clone in a mktemp directory, 0700), so
        # the script runs from a copy of what it reads before its root check, in a directory
        # everyone may enter.
        where = Path(tempfile.mkdtemp(prefix="run_hosts_nobody_"))
        where.chmod(0o755)
        for part in ("scripts/run_hosts", "scripts/common.sh", "config/fastdds_link.xml"):
            (where / part).parent.mkdir(exist_ok=True, mode=0o755)
            shutil.copyfile(RUN_HOSTS.parents[1] / part, where / part)
            (where / part).chmod(0o755 if part == "scripts/run_hosts" else 0o644)
        script = where / "scripts" / "run_hosts"
    cmd = [str(script), "--bag", str(where), "--out", str(where / "out")]
    if os.geteuid() == 0:
        cmd = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *cmd]
    try:
        proc = subprocess.run(cmd, env=graph_env(), capture_output=True, text=True, timeout=60)
    finally:
        if where != tmp_path:
            shutil.rmtree(where)
    _one_line_refusal(proc, "needs root")


# -- the graph across hosts -------------------------------------------------------------------


@pytest.fixture(scope="module")
def bag_3s(tmp_path_factory) -> Path:
    return write_session_3s(tmp_path_factory.mktemp("bags") / "hosts_3s")


@pytest.fixture(scope="module")
def one_host(bag_3s, tmp_path_factory) -> Path:
    """The lock-step reference: the same session and seed on one host."""
    out = tmp_path_factory.mktemp("hosts") / "one_host"
    proc = run_graph("--bag", bag_3s, "--out", out, "--seed", "7")
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return out


def run_hosts(*args: str | Path) -> subprocess.CompletedProcess:
    return run_graph(*args, timeout=900, script=RUN_HOSTS)


def tag_of(proc: subprocess.CompletedProcess) -> str:
    match = re.search(r"\((mr\d+)-\*\)", proc.stdout)
    assert match, proc.stdout[-2000:]
    return match.group(1)


def assert_torn_down(tag: str) -> None:
    """No namespace of the run is left (their names begin with its tag)."""
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True)
    left = [line.split()[0] for line in listed.stdout.splitlines() if line.startswith(f"{tag}-")]
    assert not left, f"namespaces left behind: {left}"


@pytest.mark.graph
@pytest.mark.usefixtures("hosts_permitted")
def test_lockstep_across_hosts_is_bit_for_bit_through_a_lossy_link(bag_3s, one_host, tmp_path):
    # 2 % of frames lost on every link, 1 +- 0.5 ms each way, static peers: reliable topics
    # repair what the link loses, and the plant publishes an unanswered step again
    out = tmp_path / "lossy"
    proc = run_hosts(
        "--link", "switch", "--link-delay", "0.001", "--link-jitter", "0.0005",
        "--link-loss", "0.02", "--bag", bag_3s, "--out", out, "--seed", "7",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "discovery static; link switch" in proc.stdout
    assert_same_steps(one_host, out, "across hosts, lossy link")
    link = json.loads((out / "link.json").read_text())
    assert set(link["ports"]) == {"vision", "control", "actuation"}
    for port in link["ports"].values():
        # every host sent, and its link lost and delayed what it sent (the delays the switch
        # measured between a frame's arrival and its departure, not the model's draws)
        assert port["frames"] > 1000 and port["lost"] > 0
        assert port["delay_p50_s"] >= 0.0009
    assert_torn_down(tag_of(proc))


@pytest.mark.graph
@pytest.mark.usefixtures("hosts_permitted")
def test_lockstep_across_hosts_with_subnet_discovery(bag_3s, one_host, tmp_path):
    out = tmp_path / "subnet"
    proc = run_hosts("--discovery", "subnet", "--bag", bag_3s, "--out", out, "--seed", "7")
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "discovery subnet; link bridge" in proc.stdout
    assert_same_steps(one_host, out, "across hosts, subnet discovery")
    assert_torn_down(tag_of(proc))


@pytest.mark.graph
@pytest.mark.usefixtures("hosts_permitted")
def test_netem_link_or_a_clear_refusal(bag_3s, one_host, tmp_path):
    out = tmp_path / "netem"
    missing = _netem_missing()
    proc = run_hosts(
        "--link",
        "netem",
        "--link-delay",
        "0.001",
        "--link-jitter",
        "0.0005",
        "--bag",
        bag_3s,
        "--out",
        out,
        "--seed",
        "7",
    )
    if missing:
        # this kernel (CI's among them) has no sch_netem: run_hosts says so and stops
        _one_line_refusal(proc, "tc netem on vision failed")
        pytest.skip(f"tc netem across hosts not tested here: {missing}")
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert_same_steps(one_host, out, "across hosts, netem link")
    assert_torn_down(tag_of(proc))


@pytest.mark.graph
@pytest.mark.usefixtures("hosts_permitted")
def test_realtime_across_hosts_the_link_shows_in_the_latency(bag_3s, tmp_path):
    out = tmp_path / "rt"
    delay = 0.002
    proc = run_hosts(
        "--link", "switch", "--link-delay", str(delay), "--bag", bag_3s, "--out", out,
        "--realtime",
    )  # fmt: skip
    # a loaded machine may lose the robot live (exit 3, said so); what follows holds either way
    assert proc.returncode in (0, 3), proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "every node exited cleanly" in proc.stdout
    # a frame's answer crosses three links (vision -> control -> actuation -> vision): no
    # latency can be shorter, so no message took a path around the links
    # (how many frames get an answer live depends on the machine's load: 98 of about 370 in
    # one loaded run here, 6 in another; every answer must have crossed the links)
    record = json.loads((out / "plant_latency.json").read_text())
    assert record["latencies_s"]
    assert min(record["latencies_s"]) >= 3 * delay
    # the controller and the observer were told a command acts two links after it is sent
    params = (out / "hosts_params.yaml").read_text()
    assert params.count(f"actuation_latency: {2 * delay:g}") == 2
    session = read_session(out / "bag")
    answered = np.isin(session.measured_position.stamp_ns, session.applied_gradient.stamp_ns)
    assert answered.any()
    assert_torn_down(tag_of(proc))


@pytest.mark.graph
@pytest.mark.usefixtures("hosts_permitted")
def test_an_interrupted_run_leaves_no_namespace_and_no_process(bag_3s, tmp_path):
    out = tmp_path / "interrupted"
    proc = subprocess.Popen(
        [str(RUN_HOSTS), "--link-delay", "0.001", "--bag", str(bag_3s), "--out", str(out),
         "--seed", "7"],
        env=graph_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    try:
        # interrupt it mid-session: once the plant runs on the vision host
        log = out / "logs" / "plant_simulator.log"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and "starting at" not in (
            log.read_text() if log.exists() else ""
        ):
            time.sleep(0.2)
        assert "starting at" in log.read_text()
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode != 0
    match = re.search(r"\((mr\d+)-\*\)", stdout)
    assert match, stdout + stderr
    assert_torn_down(match.group(1))
    # no process of the run is left: none holds a file in its output folder open
    holders = []
    for fd_dir in Path("/proc").glob("[0-9]*/fd"):
        try:
            if any(str(out) in os.readlink(fd) for fd in fd_dir.iterdir()):
                holders.append(fd_dir.parent.name)
        except OSError:
            continue
    assert not holders, f"processes still hold {out} open: {holders}"
