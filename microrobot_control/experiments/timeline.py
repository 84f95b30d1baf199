"""Which process fell behind, and why: a recorded session as a timeline (``microrobot timeline``).

Two sources, both in the bag:

* **the hops**, from the log times of this project's recorder, which are the publishers' send
  times (DDS source timestamps): for each frame, ``measured_position`` (the plant) ->
  ``state_estimate`` (the observer) -> ``gradient_command`` (the controller) ->
  ``applied_gradient`` (the coil driver), each hop the time from the previous node's publish to
  this node's: the middleware, the wait for the CPU and the node's own work;
* **the nodes' loop telemetry** in ``diagnostics`` (:mod:`microrobot_control.live.telemetry`), once
  a second: callback times, the share of the second spent in callbacks, frames skipped, and
  the process's CPU time.

Per second of the session: the loop's latency (measurement to applied gradient) p50 and p99,
each hop's p99, and when the loop's p99 passed the frame period the node whose hop was worst,
with the reason the telemetry gives: *its own work* when its callbacks' p99 is at least half of
its hop's, *waiting* (for the CPU or the middleware) otherwise, with the process's CPU share
that second.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..bags import BagError, Session

__all__ = ["HOPS", "SecondRow", "Timeline", "format_timeline", "session_timeline"]

#: (hop name, its node, the topic published before, the topic it publishes)
HOPS = (
    ("observer", "/observer", "measured_position", "state_estimate"),
    ("controller", "/controller", "state_estimate", "gradient_command"),
    ("coil_driver", "/coil_driver", "gradient_command", "applied_gradient"),
)


@dataclass(frozen=True)
class SecondRow:
    """One second of the session (``t_s`` from the first frame)."""

    t_s: int
    frames: int
    answered: int
    latency_p50_ms: float | None
    latency_p99_ms: float | None
    hop_p99_ms: dict[str, float]
    nodes: dict[str, dict[str, float]]
    behind: str | None
    why: str | None


@dataclass(frozen=True)
class Timeline:
    """The rows, the frame period found in the stamps, and the log time's kind."""

    frame_period_s: float
    log_time_is: str
    rows: tuple[SecondRow, ...]

    def as_dict(self) -> dict:
        return asdict(self)


def _first_log(series) -> dict[int, int]:
    """Stamp -> log time of its first message (a lock-step retry repeats a stamp)."""
    out: dict[int, int] = {}
    for stamp, log in zip(series.stamp_ns.tolist(), series.log_ns.tolist(), strict=True):
        out.setdefault(stamp, log)
    return out


def _node_seconds(session: Session, t0_log: int) -> dict[str, dict[int, dict[str, float]]]:
    """Node -> second -> its telemetry values that second (the last status in it), with the
    process's CPU share over the second from ``cpu_s``."""
    per: dict[str, dict[int, dict[str, float]]] = {}
    last_cpu: dict[str, tuple[int, float]] = {}
    for record in session.diagnostics:
        for status in record.status:
            values: dict[str, float] = {}
            for key in ("cb_p99_ms", "cb_busy", "skipped_frames", "age_p99_ms", "cpu_s"):
                if key in status.values:
                    try:
                        values[key] = float(status.values[key])
                    except ValueError:
                        continue
            if "cb_p99_ms" not in values and "cpu_s" not in values:
                continue
            second = int((record.log_ns - t0_log) // 1_000_000_000)
            if "cpu_s" in values:
                previous = last_cpu.get(status.name)
                if previous is not None and record.log_ns > previous[0]:
                    values["cpu_share"] = (values["cpu_s"] - previous[1]) / (
                        (record.log_ns - previous[0]) * 1e-9
                    )
                last_cpu[status.name] = (record.log_ns, values["cpu_s"])
            per.setdefault(status.name, {})[second] = values
    return per


def session_timeline(session: Session) -> Timeline:
    """The timeline of a recorded session (see the module docstring).

    Raises
    ------
    BagError
        The session has fewer than two frames, or no applied gradient answers one.
    """
    meas = _first_log(session.measured_position)
    if len(meas) < 2:
        raise BagError(f"{session.path}: fewer than two measured_position frames")
    stamps = np.array(sorted(meas))
    gaps = np.diff(stamps)
    frame_ns = int(gaps[gaps > 0].min())
    logs = {
        name: _first_log(getattr(session, name))
        for name in ("state_estimate", "gradient_command", "applied_gradient")
    }
    logs["measured_position"] = meas
    applied = logs["applied_gradient"]
    if not any(s in applied for s in stamps.tolist()):
        raise BagError(f"{session.path}: no applied_gradient answers a measured_position frame")
    t0_log = meas[int(stamps[0])]
    seconds = (np.array([meas[s] for s in stamps.tolist()]) - t0_log) // 1_000_000_000
    nodes = _node_seconds(session, t0_log)
    rows = []
    for second in range(int(seconds.max()) + 1):
        in_second = stamps[seconds == second].tolist()
        latency = [(applied[s] - meas[s]) * 1e-6 for s in in_second if s in applied]
        hop_p99: dict[str, float] = {}
        for hop, _, before, after in HOPS:
            d = [
                (logs[after][s] - logs[before][s]) * 1e-6
                for s in in_second
                if s in logs[after] and s in logs[before]
            ]
            if d:
                hop_p99[hop] = round(float(np.percentile(d, 99)), 4)
        node_values = {
            node: nodes[node][second]
            for _, node, _, _ in HOPS
            if node in nodes and second in nodes[node]
        }
        p50 = round(float(np.percentile(latency, 50)), 4) if latency else None
        p99 = round(float(np.percentile(latency, 99)), 4) if latency else None
        behind = why = None
        if hop_p99 and (p99 is None or p99 > frame_ns * 1e-6):
            behind = max(hop_p99, key=hop_p99.__getitem__)
            node = dict((h, n) for h, n, _, _ in HOPS)[behind]
            values = node_values.get(node, {})
            own = values.get("cb_p99_ms")
            cpu = values.get("cpu_share")
            cpu_text = f", process CPU {cpu * 100:.0f} %" if cpu is not None else ""
            if own is not None and own >= 0.5 * hop_p99[behind]:
                why = f"its own work: callbacks p99 {own:.3g} ms of a {hop_p99[behind]:.3g} ms hop"
            elif own is not None:
                why = (
                    f"waiting (CPU or middleware): callbacks p99 {own:.3g} ms of a "
                    f"{hop_p99[behind]:.3g} ms hop"
                )
            else:
                why = f"hop p99 {hop_p99[behind]:.3g} ms (no telemetry from {node})"
            why += cpu_text
        rows.append(
            SecondRow(
                t_s=second,
                frames=len(in_second),
                answered=len(latency),
                latency_p50_ms=p50,
                latency_p99_ms=p99,
                hop_p99_ms=hop_p99,
                nodes=node_values,
                behind=behind,
                why=why,
            )
        )
    return Timeline(
        frame_period_s=frame_ns * 1e-9,
        log_time_is=session.custom_data.get("log_time_is", "receive"),
        rows=tuple(rows),
    )


def format_timeline(timeline: Timeline) -> str:
    """The table ``microrobot timeline`` prints, and a summary line."""
    period_ms = timeline.frame_period_s * 1e3
    lines = [
        f"frame period {period_ms:.4g} ms; hops from the "
        + (
            "publishers' send times"
            if timeline.log_time_is == "source"
            else "recorder's receive times (they include its lag)"
        ),
        "   t  frames answered  latency p50/p99 ms   observer controller coil_driver (hop p99 ms)"
        "  behind",
    ]

    def ms(x: float | None) -> str:
        return "-" if x is None else f"{x:.3g}"

    counts: dict[str, int] = {}
    for row in timeline.rows:
        hops = "  ".join(f"{ms(row.hop_p99_ms.get(h)):>9}" for h, _, _, _ in HOPS)
        verdict = "" if row.behind is None else f"{row.behind}: {row.why}"
        lines.append(
            f"{row.t_s:>4}  {row.frames:>6} {row.answered:>8}  "
            f"{ms(row.latency_p50_ms):>8} / {ms(row.latency_p99_ms):<8}  {hops}  {verdict}"
        )
        if row.behind is not None:
            counts[row.behind] = counts.get(row.behind, 0) + 1
    late = sum(counts.values())
    if late:
        worst = ", ".join(f"{n} {c} s" for n, c in sorted(counts.items(), key=lambda x: -x[1]))
        lines.append(
            f"{late} of {len(timeline.rows)} s with the loop's p99 over a frame period; "
            f"behind: {worst}"
        )
    else:
        lines.append(f"every second's loop p99 within the frame period ({period_ms:.4g} ms)")
    return "\n".join(lines)
