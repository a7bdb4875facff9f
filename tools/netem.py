"""`python -m tools.netem`: Linux netem in user space for one UDP link — loss, delay,
jitter, reordering and duplication, no root (docs/network_faults.md).

    python -m tools.netem --listen HOST:PORT --to HOST:PORT [--loss P] [--delay-ms D]
        [--jitter-ms J] [--reorder] [--duplicate P] [--direction both|forward|back]
        [--seed N] [--queue N] [--stats FILE] [--realtime]

A relay with one socket bound to ``--listen``: a datagram from anyone but the target goes
**forward** to ``--to`` (its sender becomes "the client"); a datagram from the target goes
**back** to the latest client. Put it where a peer would send: the plant sends to the relay
instead of the FC's plant port, or the FC sends its ground link to the relay instead of the
ground's port; both ends answer whoever wrote to them, so the replies come back through it.

Each direction has its own :class:`LinkFault` and its own seeded random stream (the same
seed and the same arrival order give the same decisions). A datagram is lost with
probability ``loss``; else it is released after ``delay_ms + U(0, jitter_ms)``; with
probability ``duplicate`` a second copy follows with a delay of its own. Without
``reorder`` the link is a FIFO with variable delay — a datagram never overtakes an earlier
one: release = max(previous release, now + delay) — as a serial link or one router queue
behaves; with ``reorder`` every datagram is delayed independently (netem's default), so a
later one may arrive first. At most ``--queue`` datagrams wait; beyond that they are
dropped and counted (``overflow``). SIGINT/SIGTERM end it (exit 0) with the counters printed
and, with ``--stats``, written as JSON. ``--realtime`` asks for SCHED_FIFO one step above the
real-time plant and FC (:mod:`ams_common.realtime`): a network does not wait for the hosts'
CPUs, and a relay starved by the processes it serves would add delay nobody asked for.

The decisions and counters (:class:`Shaper`) are pure logic on a clock the caller passes;
:class:`Relay` is the socket loop around two of them, usable in a thread
(:meth:`Relay.running`) or as this process.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import heapq
import json
import math
import random
import select
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

from ams_common.cli import CliParser, write_ready_file
from ams_common.realtime import DEFAULT_PRIORITY, request_fifo_priority

__all__ = [
    "DirectionStats",
    "LinkFault",
    "Relay",
    "Shaper",
    "add_fault_options",
    "fault_args",
    "fault_from_args",
    "main",
]

Address = tuple[str, int]
DEFAULT_QUEUE = 10_000  # datagrams in flight per direction (≈ 3 MB of MAVLink at most)
_POLL_S = 0.05  # longest wait: bounds the reaction to a stop request
_DRAIN_LIMIT = 1_000  # datagrams read per wake-up, so that releases are not starved
_RCVBUF_BYTES = 1 << 20
_MAX_DATAGRAM = 65_535


@dataclass(frozen=True)
class LinkFault:
    """What one direction of the link does to each datagram."""

    loss: float = 0.0  # probability a datagram is dropped
    delay_ms: float = 0.0  # fixed delay
    jitter_ms: float = 0.0  # plus a uniform delay in [0, jitter_ms]
    reorder: bool = False  # False: FIFO (order kept); True: each datagram delayed alone
    duplicate: float = 0.0  # probability a second copy is sent

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate"):
            p = getattr(self, name)
            if not (isinstance(p, int | float) and 0.0 <= p <= 1.0):
                raise ValueError(f"{name}: a probability in [0, 1], got {p!r}")
        for name in ("delay_ms", "jitter_ms"):
            ms = getattr(self, name)
            if not (isinstance(ms, int | float) and 0.0 <= ms <= 60_000.0):
                raise ValueError(f"{name}: milliseconds in [0, 60000], got {ms!r}")

    @property
    def clean(self) -> bool:
        """Passes everything at once, unchanged."""
        return self.loss == self.duplicate == self.delay_ms == self.jitter_ms == 0.0

    def describe(self) -> str:
        order = "reordering" if self.reorder else "in order"
        return (
            f"loss {self.loss:.0%}, delay {self.delay_ms:g}+U(0,{self.jitter_ms:g}) ms, "
            f"{order}, duplicate {self.duplicate:.0%}"
        )


@dataclass
class DirectionStats:
    """Counters of one direction: received + duplicated = forwarded + dropped + overflow +
    no_client + queued, at every instant."""

    received: int = 0
    forwarded: int = 0  # released to the socket (send errors included: they are counted)
    dropped: int = 0  # lost on purpose (``loss``)
    duplicated: int = 0  # extra copies made
    overflow: int = 0  # dropped because the queue was full
    max_queued: int = 0
    send_errors: int = 0  # OSError on sendto (e.g. the peer's port is closed)
    no_client: int = 0  # back-direction datagrams before any client wrote (dropped)


class Shaper:
    """One direction's decisions: which datagrams survive, when each is released.

    :meth:`offer` a datagram at time ``now`` (seconds, any monotonic clock); :meth:`due`
    returns what is released by ``now`` in release order (ties: arrival order).
    """

    def __init__(self, fault: LinkFault, rng: random.Random, capacity: int = DEFAULT_QUEUE):
        if capacity < 1:
            raise ValueError(f"capacity: at least 1 datagram, got {capacity}")
        self.fault = fault  # may be replaced while running (a test cutting the link)
        self.rng = rng
        self.capacity = capacity
        self.stats = DirectionStats()
        self._queue: list[tuple[float, int, bytes, Address]] = []
        self._seq = 0  # tie-break: equal release times leave in arrival order
        self._last_release = -math.inf  # FIFO: nothing leaves before its predecessor

    def offer(self, now: float, data: bytes, dest: Address) -> None:
        f, s = self.fault, self.stats
        s.received += 1
        if f.loss and self.rng.random() < f.loss:
            s.dropped += 1
            return
        copies = 2 if f.duplicate and self.rng.random() < f.duplicate else 1
        s.duplicated += copies - 1
        for _ in range(copies):
            if len(self._queue) >= self.capacity:
                s.overflow += 1
                continue
            release = now + 1e-3 * (f.delay_ms + f.jitter_ms * self.rng.random())
            if not f.reorder:
                release = max(release, self._last_release)
            self._last_release = max(self._last_release, release)
            heapq.heappush(self._queue, (release, self._seq, data, dest))
            self._seq += 1
        s.max_queued = max(s.max_queued, len(self._queue))

    def due(self, now: float) -> list[tuple[bytes, Address]]:
        out = []
        while self._queue and self._queue[0][0] <= now:
            _, _, data, dest = heapq.heappop(self._queue)
            out.append((data, dest))
        self.stats.forwarded += len(out)
        return out

    def next_release(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    @property
    def queued(self) -> int:
        return len(self._queue)


def _rng(seed: int, direction: str) -> random.Random:
    return random.Random(f"{seed}/{direction}")  # a str seed is hashed: stable across runs


class Relay:
    """The socket loop: bound to ``listen``, forwarding to ``target`` and back.

    ``Relay(...).serve(stop)`` runs until ``stop()`` is true (checked every 50 ms);
    ``with relay.running():`` does that in a thread. Not for use from two loops at once.
    """

    def __init__(
        self,
        listen: Address,
        target: Address,
        forward: LinkFault,
        back: LinkFault,
        seed: int = 0,
        capacity: int = DEFAULT_QUEUE,
    ) -> None:
        self.target = _resolve(target)
        self.shapers = {
            "forward": Shaper(forward, _rng(seed, "forward"), capacity),
            "back": Shaper(back, _rng(seed, "back"), capacity),
        }
        self.client: Address | None = None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
            self.sock.bind(listen)
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.address: Address = self.sock.getsockname()[:2]

    def set_faults(self, forward: LinkFault, back: LinkFault) -> None:
        """Change both directions from now on (what is queued keeps its release time)."""
        self.shapers["forward"].fault = forward
        self.shapers["back"].fault = back

    def serve(self, stop: Callable[[], bool]) -> None:
        try:
            while not stop():
                self._release(time.monotonic())
                releases = [t for s in self.shapers.values() if (t := s.next_release()) is not None]
                wait = _POLL_S
                if releases:
                    wait = min(wait, max(0.0, min(releases) - time.monotonic()))
                ready, _, _ = select.select([self.sock], [], [], wait)
                if ready:
                    self._receive()
        finally:
            self.sock.close()

    @contextlib.contextmanager
    def running(self) -> Iterator[Relay]:
        """Serve in a daemon thread for the block; stopped (and the socket closed) after."""
        done = threading.Event()
        thread = threading.Thread(target=self.serve, args=(done.is_set,), daemon=True)
        thread.start()
        try:
            yield self
        finally:
            done.set()
            thread.join(timeout=5.0)

    def _receive(self) -> None:
        for _ in range(_DRAIN_LIMIT):
            try:
                data, sender = self.sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable from an earlier send: not an input
                continue
            now = time.monotonic()
            if sender[:2] == self.target:
                back = self.shapers["back"]
                if self.client is None:
                    back.stats.received += 1
                    back.stats.no_client += 1
                else:
                    back.offer(now, data, self.client)
            else:
                self.client = sender[:2]
                self.shapers["forward"].offer(now, data, self.target)

    def _release(self, now: float) -> None:
        for shaper in self.shapers.values():
            for data, dest in shaper.due(now):
                try:
                    self.sock.sendto(data, dest)
                except OSError:
                    shaper.stats.send_errors += 1

    def stats(self) -> dict:
        host, port = self.address
        return {
            "listen": f"{host}:{port}",
            "to": f"{self.target[0]}:{self.target[1]}",
            **{
                name: {
                    "fault": dataclasses.asdict(s.fault),
                    **dataclasses.asdict(s.stats),
                    "queued": s.queued,
                }
                for name, s in self.shapers.items()
            },
        }

    def summary(self) -> str:
        parts = []
        for name, s in self.shapers.items():
            c = s.stats
            parts.append(
                f"{name} received {c.received}, forwarded {c.forwarded}, dropped {c.dropped}, "
                f"duplicated {c.duplicated}, overflow {c.overflow}"
            )
        return "ams-netem: " + "; ".join(parts)


def _resolve(address: Address) -> Address:
    """(numeric IPv4, port): what recvfrom reports, so the target is recognized."""
    info = socket.getaddrinfo(*address, socket.AF_INET, socket.SOCK_DGRAM)
    return info[0][4][0], info[0][4][1]


# ---------------------------------------------------------------------------------------------
# Options, shared with the runner (ams-sitl --plant-link-loss …)
# ---------------------------------------------------------------------------------------------


def _probability(text: str) -> float:
    try:
        p = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a probability, got {text!r}") from None
    if not 0.0 <= p <= 1.0:
        raise argparse.ArgumentTypeError(f"a probability in [0, 1], got {text}")
    return p


def _milliseconds(text: str) -> float:
    try:
        ms = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected milliseconds, got {text!r}") from None
    if not 0.0 <= ms <= 60_000.0:
        raise argparse.ArgumentTypeError(f"milliseconds in [0, 60000], got {text}")
    return ms


def add_fault_options(parser: argparse.ArgumentParser, prefix: str = "", what: str = "") -> None:
    """``--{prefix}loss``, ``--{prefix}delay-ms``, ``--{prefix}jitter-ms``,
    ``--{prefix}reorder``, ``--{prefix}duplicate``: one :class:`LinkFault`."""
    on = f" on {what}" if what else ""
    a = parser.add_argument
    a(
        f"--{prefix}loss",
        type=_probability,
        default=0.0,
        metavar="P",
        help=f"probability a datagram is lost{on} (default 0)",
    )
    a(
        f"--{prefix}delay-ms",
        type=_milliseconds,
        default=0.0,
        metavar="D",
        help=f"fixed delay{on}, ms (default 0)",
    )
    a(
        f"--{prefix}jitter-ms",
        type=_milliseconds,
        default=0.0,
        metavar="J",
        help=f"plus a uniform delay in [0, J] ms{on} (default 0)",
    )
    a(
        f"--{prefix}reorder",
        action="store_true",
        help=f"delay each datagram independently{on} (default: in order, a FIFO)",
    )
    a(
        f"--{prefix}duplicate",
        type=_probability,
        default=0.0,
        metavar="P",
        help=f"probability a datagram is sent twice{on} (default 0)",
    )


def fault_from_args(args: argparse.Namespace, prefix: str = "") -> LinkFault:
    key = prefix.replace("-", "_")
    return LinkFault(
        loss=getattr(args, f"{key}loss"),
        delay_ms=getattr(args, f"{key}delay_ms"),
        jitter_ms=getattr(args, f"{key}jitter_ms"),
        reorder=getattr(args, f"{key}reorder"),
        duplicate=getattr(args, f"{key}duplicate"),
    )


def fault_args(fault: LinkFault) -> list[str]:
    """The command line of this module for ``fault`` (both directions)."""
    args = ["--loss", repr(fault.loss), "--delay-ms", repr(fault.delay_ms)]
    args += ["--jitter-ms", repr(fault.jitter_ms), "--duplicate", repr(fault.duplicate)]
    return args + (["--reorder"] if fault.reorder else [])


def _address(text: str) -> Address:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def _parser() -> CliParser:
    p = CliParser(prog="ams-netem", description=__doc__.splitlines()[0].split(": ", 1)[1])
    p.add_argument(
        "--listen",
        type=_address,
        required=True,
        metavar="HOST:PORT",
        help="where the relay binds (the address a peer sends to)",
    )
    p.add_argument(
        "--to",
        type=_address,
        required=True,
        metavar="HOST:PORT",
        help="where datagrams go forward; its replies go back to the sender",
    )
    add_fault_options(p)
    p.add_argument(
        "--direction",
        choices=["both", "forward", "back"],
        default="both",
        help="which directions get the fault; the other passes (default both)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--queue",
        type=int,
        default=DEFAULT_QUEUE,
        metavar="N",
        help=f"datagrams waiting per direction (default {DEFAULT_QUEUE})",
    )
    p.add_argument("--stats", type=Path, metavar="FILE", help="counters as JSON at exit")
    p.add_argument(
        "--ready-file", type=Path, metavar="FILE",
        help="written (JSON: program, pid, addresses) once relaying",
    )  # fmt: skip
    p.add_argument(
        "--realtime",
        action="store_true",
        help="SCHED_FIFO above the real-time plant and FC, so that they cannot starve the link",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    fault = fault_from_args(args)
    forward = fault if args.direction != "back" else LinkFault()
    back = fault if args.direction != "forward" else LinkFault()
    if args.queue < 1:
        parser.error(f"--queue: at least 1, got {args.queue}")
    if args.stats is not None and not args.stats.parent.is_dir():
        parser.error(f"--stats: no such directory: {args.stats.parent}")
    try:
        relay = Relay(args.listen, args.to, forward, back, args.seed, args.queue)
    except OSError as err:  # a port in use, an unknown host
        parser.error(f"cannot relay {args.listen[0]}:{args.listen[1]}: {err.strerror or err}")
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    if args.realtime:
        print(f"ams-netem: {request_fifo_priority(DEFAULT_PRIORITY + 1)}", flush=True)
    host, port = relay.address
    print(
        f"ams-netem: relaying udp {host}:{port} -> {args.to[0]}:{args.to[1]} "
        f"(forward: {forward.describe()}; back: {back.describe()}; seed {args.seed})",
        flush=True,
    )
    write_ready_file(args.ready_file, "ams-netem", {"listen": f"{host}:{port}"})
    relay.serve(stop.is_set)
    print(relay.summary(), flush=True)
    if args.stats is not None:
        try:
            args.stats.write_text(json.dumps(relay.stats(), indent=1), encoding="utf-8")
        except OSError as err:
            print(f"ams-netem: --stats {args.stats}: {err.strerror or err}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
