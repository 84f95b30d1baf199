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
import ctypes
import errno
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

from .link import QUEUE_LIMIT, DelayLine, LinkError, LinkModel, LinkProperties

TUNSETIFF = 0x400454CA
IFF_TAP = 0x0002
IFF_NO_PI = 0x1000
PR_SET_PDEATHSIG = 1
#: Frames taken from one port per wake-up before the others get a turn.
READ_BURST = 64
#: Longest sleep without looking at the stop flag [s].
MAX_WAIT_S = 0.1
#: What a TAP's file descriptor answers once its device is gone (its namespace deleted): the
#: port is closed, so that select does not report it ready for ever.
GONE = {errno.EBADFD, errno.EBADF, errno.ENODEV, errno.ENXIO}


class SwitchError(LinkError):
    """A TAP device cannot be created or moved, or a port is named twice."""


class TapSwitch:
    """A learning switch over TAP ports, each port's ingress behind a link model.

    Parameters
    ----------
    ports : sequence of (name, netns)
        One TAP per port, moved into ``netns``.
    properties : LinkProperties
        The link of every port.
    seed : int
        Port ``i``'s generator is seeded with ``SeedSequence([seed, i])``.
    """

    def __init__(
        self, ports: Sequence[tuple[str, str]], *, properties: LinkProperties, seed: int
    ) -> None:
        self.names = [name for name, _ in ports]
        if len(set(self.names)) != len(self.names):
            raise SwitchError(f"a port is named twice: {self.names}")
        self.models = [LinkModel(properties, seed=(seed, i)) for i in range(len(ports))]
        self.fds: list[int] = []
        self.open_ports: set[int] = set()
        self.forwarded = 0
        self.write_failures = 0
        self.line = DelayLine(limit=QUEUE_LIMIT * len(ports))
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
        self.open_ports = set(range(len(self.fds)))

    @staticmethod
    def _tap(name: str) -> int:
        try:
            fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
        except OSError as exc:
            raise SwitchError(f"cannot open /dev/net/tun: {exc.strerror}") from None
        try:
            # struct ifreq: the name, the flags, and the rest of its 40 bytes
            ifreq = struct.pack("16sH22x", name.encode(), IFF_TAP | IFF_NO_PI)
            fcntl.ioctl(fd, TUNSETIFF, ifreq)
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
        self.open_ports = set()

    def _targets(self, ingress: int, frame: bytes) -> list[int]:
        self.mac_port[frame[6:12]] = ingress
        dst = frame[0:6]
        if not dst[0] & 1:  # unicast
            port = self.mac_port.get(dst)
            if port is not None:
                return [] if port == ingress else [port]
        return [p for p in self.open_ports if p != ingress]

    def _send(self, ingress: int, frame: bytes, arrival_s: float) -> None:
        self.models[ingress].statistics.record_delay(time.monotonic() - arrival_s)
        for port in self._targets(ingress, frame):
            if port not in self.open_ports:
                continue
            try:
                os.write(self.fds[port], frame)
                self.forwarded += 1
            except OSError as exc:
                if exc.errno in GONE:
                    self._close_port(port, exc)
                else:
                    # EIO: the host's interface is down (not yet up, at the start); EAGAIN:
                    # its queue is full. Dropped, as a cable or a NIC would.
                    self.write_failures += 1

    def _close_port(self, port: int, exc: OSError) -> None:
        """A port whose device is gone: no more frames to or from it."""
        if port in self.open_ports:
            self.open_ports.discard(port)
            print(
                f"link-switch: port {self.names[port]} closed: {exc.strerror or exc}",
                file=sys.stderr,
                flush=True,
            )

    def run(self, stop: list[bool]) -> None:
        """Forward frames until ``stop[0]`` is set or no port is left.

        select(), not epoll: epoll's timeout is in whole milliseconds (rounded up: a 1 ms link
        held frames 1-2 ms), select's in microseconds.
        """
        port_of = {fd: i for i, fd in enumerate(self.fds)}
        while not stop[0] and self.open_ports:
            due = self.line.next_departure()
            wait = MAX_WAIT_S if due is None else min(MAX_WAIT_S, due - time.monotonic())
            watched = [self.fds[p] for p in self.open_ports]
            ready, _, _ = select.select(watched, [], [], max(0.0, wait))
            for fd in ready:
                port = port_of[fd]
                for _ in range(READ_BURST):
                    if port not in self.open_ports:
                        break
                    try:
                        frame = os.read(fd, 65536)
                    except OSError as exc:
                        if exc.errno in GONE:
                            self._close_port(port, exc)
                        break  # EAGAIN: nothing more; EIO: the interface is down
                    now = time.monotonic()
                    departure = self.models[port].departure(now)
                    if departure is None:
                        continue
                    if departure <= now and not len(self.line):
                        self._send(port, frame, now)
                    elif not self.line.push(departure, port, frame, now):
                        self.models[port].statistics.overflow += 1
            for port, frame, arrival in self.line.pop_due(time.monotonic()):
                self._send(port, frame, arrival)

    def statistics(self) -> dict[str, object]:
        return {
            "forwarded": self.forwarded,
            "write_failures": self.write_failures,
            "ports": {
                n: m.statistics.as_dict() for n, m in zip(self.names, self.models, strict=True)
            },
        }


def _port(text: str) -> tuple[str, str]:
    name, sep, netns = text.partition("=")
    if not sep or not name or not netns or len(name) > 15:
        raise argparse.ArgumentTypeError(f"--port takes NAME=NETNS (NAME up to 15 chars): {text!r}")
    return name, netns


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"link-switch: error: {message}\n")


def _die_with_parent() -> None:
    """TERM when the process that started this one dies (a run_hosts killed with -9): the TAP
    devices, which belong to this process, then go too."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(prog="microrobot-link-switch", description=__doc__.split("\n")[0])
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
    _die_with_parent()
    try:
        if args.seed < 0:
            raise LinkError(f"--seed must be >= 0, got {args.seed}")
        properties = LinkProperties(delay_s=args.delay, jitter_s=args.jitter, loss=args.loss)
        with TapSwitch(args.port, properties=properties, seed=args.seed) as switch:
            if args.ready:
                args.ready.write_text("ready\n", encoding="utf-8")
            switch.run(stop)
            for name, model in zip(switch.names, switch.models, strict=True):
                print(f"link from {name}: {model.statistics.summary()}", flush=True)
            if args.stats:
                text = json.dumps(switch.statistics(), indent=1)
                args.stats.write_text(text, encoding="utf-8")
    except LinkError as exc:
        print(f"link-switch: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # --ready or --stats not writable
        print(f"link-switch: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
