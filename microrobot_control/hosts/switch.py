"""A userspace Ethernet switch between TAP devices, each port behind a link model.

For kernels without ``sch_netem`` (this project's CI machine is one: ``tc qdisc add ... netem``
says "Specified qdisc kind is unknown"), the hosts' interfaces are TAP devices owned by this
process, which forwards every frame between them as a learning switch and holds it on the
sending port's :class:`~microrobot_control.hosts.link.LinkModel` first. The TAP devices
belong to the process: when it ends, however it ends, they are gone.

    python -m microrobot_control.hosts.switch --port vision=NETNS ... \\
        [--delay S] [--jitter S] [--loss F] [--seed N] [--ready FILE] [--stats FILE]

Each ``--port NAME=NETNS`` creates the TAP ``NAME`` and moves it into network namespace
``NETNS`` (the caller names and configures it there). ``--ready`` is written once every port
exists; ``--stats`` receives, on exit, what each link did (JSON).
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import select
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

from .link import DelayLine, LinkError, LinkModel, LinkProperties

TUNSETIFF = 0x400454CA
IFF_TAP = 0x0002
IFF_NO_PI = 0x1000
#: Frames taken from one port per wake-up before the others get a turn.
READ_BURST = 64
#: Longest sleep without looking at the stop flag [s].
MAX_WAIT_S = 0.1


class SwitchError(LinkError):
    """A TAP device cannot be created or moved."""


class TapSwitch:
    """A learning switch over TAP ports, each port's ingress behind a link model.

    Parameters
    ----------
    ports : sequence of (name, netns)
        One TAP per port, moved into ``netns``.
    properties : LinkProperties
        The link of every port.
    seed : int
        Port ``i``'s generator is seeded with ``(seed, i)``.
    """

    def __init__(
        self, ports: Sequence[tuple[str, str]], *, properties: LinkProperties, seed: int
    ) -> None:
        self.names = [name for name, _ in ports]
        self.models = [
            LinkModel(properties, seed=int.from_bytes(struct.pack(">II", seed, i), "big"))
            for i in range(len(ports))
        ]
        self.fds: list[int] = []
        self.forwarded = 0
        self.line = DelayLine()
        self.mac_port: dict[bytes, int] = {}
        try:
            for name, netns in ports:
                self.fds.append(self._tap(name))
                moved = subprocess.run(
                    ["ip", "link", "set", "dev", name, "netns", netns],
                    capture_output=True,
                    text=True,
                )
                if moved.returncode != 0:
                    raise SwitchError(
                        f"cannot move TAP {name} into {netns}: {moved.stderr.strip()}"
                    )
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _tap(name: str) -> int:
        try:
            fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
        except OSError as exc:
            raise SwitchError(f"cannot open /dev/net/tun: {exc.strerror}") from None
        try:
            fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TAP | IFF_NO_PI))
        except OSError as exc:
            os.close(fd)
            raise SwitchError(f"cannot create TAP {name}: {exc.strerror}") from None
        return fd

    def __enter__(self) -> TapSwitch:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        for fd in self.fds:
            os.close(fd)
        self.fds = []

    def _targets(self, ingress: int, frame: bytes) -> list[int]:
        self.mac_port[frame[6:12]] = ingress
        dst = frame[0:6]
        if not dst[0] & 1:  # unicast
            port = self.mac_port.get(dst)
            if port is not None:
                return [] if port == ingress else [port]
        return [p for p in range(len(self.fds)) if p != ingress]

    def _send(self, ingress: int, frame: bytes) -> None:
        for port in self._targets(ingress, frame):
            try:
                os.write(self.fds[port], frame)
                self.forwarded += 1
            except OSError:
                pass  # the port's interface is down (its host is going): the frame is dropped

    def run(self, stop: list[bool]) -> None:
        """Forward frames until ``stop[0]`` is set."""
        poller = select.epoll()
        for fd in self.fds:
            poller.register(fd, select.EPOLLIN)
        port_of = {fd: i for i, fd in enumerate(self.fds)}
        try:
            while not stop[0]:
                due = self.line.next_departure()
                wait = MAX_WAIT_S if due is None else min(MAX_WAIT_S, due - time.monotonic())
                events = poller.poll(max(0.0, wait))
                now = time.monotonic()
                for fd, _ in events:
                    port = port_of[fd]
                    for _ in range(READ_BURST):
                        try:
                            frame = os.read(fd, 65536)
                        except (BlockingIOError, OSError):
                            break
                        departure = self.models[port].departure(now)
                        if departure is None:
                            continue
                        if departure <= now and not len(self.line):
                            self._send(port, frame)
                        else:
                            self.line.push(departure, port, frame)
                for port, frame in self.line.pop_due(time.monotonic()):
                    self._send(port, frame)
        finally:
            poller.close()

    def statistics(self) -> dict[str, object]:
        return {
            "forwarded": self.forwarded,
            "ports": {
                n: m.statistics.as_dict() for n, m in zip(self.names, self.models, strict=True)
            },
        }


def _port(text: str) -> tuple[str, str]:
    name, sep, netns = text.partition("=")
    if not sep or not name or not netns or len(name) > 15:
        raise argparse.ArgumentTypeError(f"--port takes NAME=NETNS (NAME up to 15 chars): {text!r}")
    return name, netns


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="microrobot-link-switch", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--port", type=_port, action="append", required=True)
    parser.add_argument("--delay", type=float, default=0.0, help="one-way delay per link [s]")
    parser.add_argument("--jitter", type=float, default=0.0, help="uniform jitter +- [s]")
    parser.add_argument("--loss", type=float, default=0.0, help="share of frames lost")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ready", type=Path)
    parser.add_argument("--stats", type=Path)
    args = parser.parse_args(argv)
    stop = [False]

    def request_stop(signum: int, frame: object) -> None:
        stop[0] = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, request_stop)
    try:
        if args.seed < 0:
            raise LinkError(f"--seed must be >= 0, got {args.seed}")
        properties = LinkProperties(delay_s=args.delay, jitter_s=args.jitter, loss=args.loss)
        with TapSwitch(args.port, properties=properties, seed=args.seed) as switch:
            if args.ready:
                args.ready.write_text("ready\n", encoding="utf-8")
            switch.run(stop)
            statistics = switch.statistics()
            if args.stats:
                args.stats.write_text(json.dumps(statistics, indent=1), encoding="utf-8")
            for name, model in zip(switch.names, switch.models, strict=True):
                print(f"link from {name}: {model.statistics.summary()}")
    except LinkError as exc:
        print(f"link-switch: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
