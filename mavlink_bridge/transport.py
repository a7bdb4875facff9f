"""MAVLink 2 over UDP: one socket, one parser, counted errors, PX4's peer rules.

A :class:`UdpEndpoint` owns a bound UDP socket and sends every message in a datagram of
its own (as PX4 does) — or, with :meth:`UdpEndpoint.send_many`, what falls due at one
instant in one datagram — packed as MAVLink 2 with the endpoint's system and component id
and its own sequence counter. Receiving is non-blocking with a timeout and never raises on
bad input: every datagram is parsed on its own and whole (``MAVLink.parse_buffer``; UDP
keeps datagram boundaries, so a torn frame cannot swallow the next datagram) and whatever
is not a valid message of the common dialect is counted in :class:`LinkStats` by reason
and dropped.

Who is answered (``peer_policy``):

* ``"first"`` — PX4's rule for a link that binds and waits: the first sender of a valid
  MAVLink message becomes the peer; datagrams from anyone else are counted
  (``foreign_datagrams``) and dropped, so a stray second simulator cannot inject sensor
  data into a lockstep run. The FC's simulator port (14560) uses this.
* ``"latest"`` — answer whoever last sent a valid message, accept everyone (PX4's
  offboard/GCS links that send to a default address, 14540/14550, and answer whoever
  writes to their own port; ``remote`` is the default until somebody writes).
* ``"fixed"`` — talk to ``remote`` only (the plant, which knows where the FC is).

Two optional defences (docs/security.md):

* ``max_rate`` — at most this many datagrams per wall-clock second are parsed (a token
  bucket, :class:`RateBudget`); the rest of a flood is read and dropped unparsed, counted
  ``shed``, so that a flood costs a ``recvfrom`` per datagram instead of a parse and a
  handler, and cannot starve the loop that owns the endpoint.
* ``signing`` — MAVLink 2 signing (:mod:`mavlink_bridge.signing`): every frame sent is
  signed, every frame received is verified; refusals are counted by reason (``unsigned``,
  ``bad_signature``, ``replayed``) and only an authenticated message can make its sender
  the peer, so an unkeyed sender cannot redirect the link either.

Not thread-safe: one endpoint belongs to one loop.
"""

from __future__ import annotations

import collections
import dataclasses
import select
import socket
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.signing import (
    SignatureVerifier,
    SigningPolicy,
    mavlink_timestamp,
    signing_state,
)

__all__ = [
    "LinkStats",
    "MessageSink",
    "PeerPolicy",
    "RateBudget",
    "UdpEndpoint",
    "fast_crc_active",
    "free_udp_ports",
]

PeerPolicy = Literal["first", "latest", "fixed"]
Address = tuple[str, int]

_MAX_DATAGRAM = 65_535
_RCVBUF_BYTES = 1 << 20  # room for bursts: a lockstep peer that fell behind catches up
_DRAIN_LIMIT = 1_000  # datagrams per recv() call at most, so one call cannot starve a loop


def fast_crc_active() -> bool:
    """Whether pymavlink computes the X.25 CRC with fastcrc's C code.

    pymavlink picks ``_x25crc_fast`` at import when ``import fastcrc`` succeeds and falls
    back, silently, to a byte-by-byte Python loop otherwise — a few times the cost of every
    frame packed and parsed. Each process reports this in its stats (and warns at start).
    """
    return getattr(mavlink, "mcrf4xx", None) is not None and mavlink.x25crc is getattr(
        mavlink, "_x25crc_fast", None
    )


def free_udp_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """n distinct free UDP ports on ``host`` (held open together so that they differ)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind((host, 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


class MessageSink(Protocol):
    """Anything that records messages (a :class:`~mavlink_bridge.tlog.TlogWriter`)."""

    def write(self, message: mavlink.MAVLink_message) -> None: ...


@dataclass
class LinkStats:
    """Counters of one endpoint. Every received byte ends up in exactly one bucket."""

    datagrams_received: int = 0
    bytes_received: int = 0
    messages_received: int = 0  # valid messages delivered to the caller
    bad_crc: int = 0  # a frame whose checksum (with CRC_EXTRA) is wrong
    bad_prefix: int = 0  # runs of bytes that do not start a frame (garbage)
    unknown_message: int = 0  # a well-formed frame of a message id not in the common set
    malformed: int = 0  # other undecodable frames (bad header, length, flags, signature)
    truncated: int = 0  # a datagram that ended inside a frame
    foreign_datagrams: int = 0  # from someone other than the peer ("first"/"fixed")
    shed: int = 0  # datagrams beyond the rate budget: read and dropped unparsed (floods)
    unsigned: int = 0  # signing required, the frame had no signature
    bad_signature: int = 0  # a signature that does not match the key (forged or corrupted)
    replayed: int = 0  # a signature timestamp not newer than its stream's (replay)
    unsigned_accepted: int = 0  # unsigned but let through (signing.ACCEPTED_UNSIGNED)
    lost_messages: int = 0  # gaps in the senders' sequence numbers
    messages_sent: int = 0
    bytes_sent: int = 0
    unsent_no_peer: int = 0  # send() before anyone is known to send to
    socket_errors: int = 0  # OSError on sendto/recvfrom (e.g. ICMP port unreachable)

    @property
    def receive_errors(self) -> int:
        """All rejected input: bad CRC, garbage, unknown, malformed, truncated, foreign, shed,
        and refused signatures."""
        return (
            self.bad_crc + self.bad_prefix + self.unknown_message + self.malformed
            + self.truncated + self.foreign_datagrams + self.shed
            + self.unsigned + self.bad_signature + self.replayed
        )  # fmt: skip

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


@dataclass
class RateBudget:
    """A token bucket: ``rate`` tokens per second, at most ``burst`` saved up.

    :meth:`take` spends one token if there is one. Pure logic on a clock the caller reads,
    so it is tested without waiting.
    """

    rate: float
    burst: float
    tokens: float = dataclasses.field(init=False)
    _last: float | None = dataclasses.field(init=False, default=None)

    def __post_init__(self) -> None:
        if not (self.rate > 0 and self.burst >= 1):
            raise ValueError(f"rate budget: need rate > 0 and burst >= 1, got {self!r}")
        self.tokens = self.burst

    def take(self, now: float) -> bool:
        if self._last is not None and now > self._last:
            self.tokens = min(self.burst, self.tokens + (now - self._last) * self.rate)
        self._last = now if self._last is None else max(self._last, now)
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


def _resolve(address: Address) -> Address:
    """(host, port) with the host as a numeric IPv4 address, so sender comparison works."""
    host, port = address
    info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    ip, p = info[0][4][:2]
    return ip, p


def _new_parser() -> mavlink.MAVLink:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True  # bad bytes become MAVLink_bad_data, never an exception
    return parser


class UdpEndpoint:
    """A bound UDP socket speaking MAVLink 2 (see the module docstring for the peer rules).

    ``local`` is the address to bind (port 0 picks a free one, see :attr:`local_address`).
    ``remote`` is where to send before (``"latest"``) or instead of (``"fixed"``) learning
    a peer from received datagrams; ``"first"`` may have one too, as the initial peer.
    ``tlog`` (optional) records every message sent and received. ``max_rate`` (datagrams
    per wall second, a burst of a quarter second allowed) and ``signing`` (with this
    endpoint's ``link_id``) are the defences of the module docstring; ``clock`` is the
    monotonic clock of the rate budget.
    """

    def __init__(
        self,
        local: Address = ("127.0.0.1", 0),
        remote: Address | None = None,
        *,
        peer_policy: PeerPolicy = "first",
        system_id: int = 1,
        component_id: int = 1,
        tlog: MessageSink | None = None,
        max_rate: float | None = None,
        signing: SigningPolicy | None = None,
        link_id: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if peer_policy not in ("first", "latest", "fixed"):
            raise ValueError(f"peer_policy: must be first, latest or fixed, got {peer_policy!r}")
        if peer_policy == "fixed" and remote is None:
            raise ValueError("remote: required with peer_policy='fixed'")
        ids = (("system_id", system_id), ("component_id", component_id), ("link_id", link_id))
        for name, value in ids:
            if isinstance(value, bool) or not (isinstance(value, int) and 0 <= value <= 255):
                raise ValueError(f"{name}: must be an integer in [0, 255], got {value!r}")
        self.peer_policy: PeerPolicy = peer_policy
        self.stats = LinkStats()
        self._remote = _resolve(remote) if remote is not None else None
        self._peer: Address | None = self._remote
        self._learned = False  # "first": has the first sender been seen?
        self._tlog = tlog
        self._packer = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._budget = None if max_rate is None else RateBudget(max_rate, max(1.0, max_rate / 4))
        self._clock = clock
        self._verifier: SignatureVerifier | None = None
        if signing is not None:
            self._packer.signing = signing_state(signing, link_id, time.time())
            self._verifier = SignatureVerifier(signing)
        self._parser = _new_parser()
        self._pending: collections.deque[mavlink.MAVLink_message] = collections.deque()
        self._last_seq: dict[tuple[int, int], int] = {}
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
            self._sock.bind(_resolve(local))
            self._sock.setblocking(False)
        except BaseException:
            self._sock.close()
            raise

    # -- life cycle ---------------------------------------------------------------------------
    @classmethod
    def server(
        cls,
        port: int,
        host: str = "0.0.0.0",
        *,
        system_id: int = 1,
        component_id: int = 1,
        tlog: MessageSink | None = None,
    ) -> UdpEndpoint:
        """Bind ``host:port`` and answer the first sender (PX4's simulator link, FC side)."""
        return cls(
            (host, port),
            peer_policy="first",
            system_id=system_id,
            component_id=component_id,
            tlog=tlog,
        )

    @classmethod
    def client(
        cls,
        host: str,
        port: int,
        *,
        system_id: int = 1,
        component_id: int = 1,
        tlog: MessageSink | None = None,
    ) -> UdpEndpoint:
        """Send to ``host:port`` from a free local port, accept only its answers."""
        remote = _resolve((host, port))
        # Bind where the answer will come from: loopback for a local peer, else anywhere.
        local_host = "127.0.0.1" if remote[0].startswith("127.") else "0.0.0.0"
        return cls(
            (local_host, 0),
            remote,
            peer_policy="fixed",
            system_id=system_id,
            component_id=component_id,
            tlog=tlog,
        )

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> UdpEndpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._sock.fileno() < 0

    @property
    def local_address(self) -> Address:
        """The bound (host, port): with port 0 asked for, the one the OS picked."""
        host, port = self._sock.getsockname()[:2]
        return host, port

    @property
    def peer(self) -> Address | None:
        """Where :meth:`send` goes now (``None`` until known)."""
        return self._peer

    def fileno(self) -> int:
        """The socket's descriptor, for callers that multiplex several endpoints."""
        return self._sock.fileno()

    # -- sending ------------------------------------------------------------------------------
    def send(self, message: mavlink.MAVLink_message) -> bool:
        """Pack ``message`` (MAVLink 2, our ids, next sequence number) and send it to the peer.

        Returns ``False`` (and counts ``unsent_no_peer`` or ``socket_errors``) instead of
        raising when there is nobody to send to yet or the OS refuses: a link that is down
        must not bring a process down.
        """
        return self.send_many((message,))

    def send_many(self, messages: Sequence[mavlink.MAVLink_message]) -> bool:
        """Pack ``messages`` (each with its own sequence number) into ONE datagram and send
        it: what falls due at one instant costs one system call on each side instead of
        one per message. The receiver parses a datagram whole (:meth:`_parse`), so it sees
        the same messages in the same order; a lost datagram loses all of them. Counted
        and refused like :meth:`send`.
        """
        signing = self._packer.signing
        if signing.sign_outgoing:
            # pymavlink only counts the timestamp up per frame; keep it on the wall clock so
            # that a receiver's "new stream at most a minute old" rule holds after hours.
            signing.timestamp = max(signing.timestamp, mavlink_timestamp(time.time()))
        frames: list[bytes] = []
        for message in messages:
            frames.append(message.pack(self._packer))
            self._packer.seq = (self._packer.seq + 1) % 256
        if self._peer is None:
            self.stats.unsent_no_peer += len(frames)
            return False
        data = b"".join(frames)
        try:
            self._sock.sendto(data, self._peer)
        except OSError:
            self.stats.socket_errors += 1
            return False
        self.stats.messages_sent += len(frames)
        self.stats.bytes_sent += len(data)
        if self._tlog is not None:
            for message in messages:
                self._tlog.write(message)
        return True

    # -- receiving ----------------------------------------------------------------------------
    def recv(self, timeout: float = 0.0) -> list[mavlink.MAVLink_message]:
        """Valid messages received within ``timeout`` seconds (0 = just poll).

        Waits until the first datagram arrives or the timeout passes, then takes every
        datagram already queued without waiting further. Messages a :meth:`wait_for`
        skipped come first. Never raises on bad input.
        """
        self._receive(0.0 if self._pending else timeout)
        out = list(self._pending)
        self._pending.clear()
        return out

    def wait_for(
        self, types: str | Iterable[str], timeout: float
    ) -> mavlink.MAVLink_message | None:
        """The first message of one of ``types`` within ``timeout`` s, or ``None``.

        Other messages received meanwhile stay queued, in order, for the next
        :meth:`recv`; this is how the lockstep plant waits for HIL_ACTUATOR_CONTROLS without
        losing the FC's other traffic.
        """
        wanted = {types} if isinstance(types, str) else set(types)
        deadline = time.monotonic() + timeout
        while True:
            for i, m in enumerate(self._pending):
                if m.get_type() in wanted:
                    del self._pending[i]
                    return m
            remaining = deadline - time.monotonic()
            if remaining <= 0.0 or self.closed:
                return None
            self._receive(remaining)

    def feed(self, data: bytes, sender: Address) -> list[mavlink.MAVLink_message]:
        """Process one datagram as if received from ``sender`` and return its valid messages.

        The same path as the socket's; public so that parsing and counting can be tested
        (and fuzzed) without a network.
        """
        queued = len(self._pending)  # messages a wait_for() skipped stay queued
        self._accept_datagram(data, sender)
        return [self._pending.pop() for _ in range(len(self._pending) - queued)][::-1]

    def _receive(self, timeout: float) -> None:
        """Wait up to ``timeout`` for readability, then drain queued datagrams."""
        try:
            ready, _, _ = select.select([self._sock], [], [], max(0.0, timeout))
        except (OSError, ValueError):  # closed socket
            self.stats.socket_errors += 1
            return
        if not ready:
            return
        for _ in range(_DRAIN_LIMIT):
            try:
                data, sender = self._sock.recvfrom(_MAX_DATAGRAM)
            except BlockingIOError:
                return
            except OSError:
                self.stats.socket_errors += 1
                return
            self._accept_datagram(data, sender[:2])

    def _accept_datagram(self, data: bytes, sender: Address) -> None:
        stats = self.stats
        stats.datagrams_received += 1
        stats.bytes_received += len(data)
        policy = self.peer_policy
        pinned = policy == "fixed" or (policy == "first" and self._learned)
        if pinned and sender != self._peer:
            stats.foreign_datagrams += 1
            return
        if self._budget is not None and not self._budget.take(self._clock()):
            stats.shed += 1
            return
        if pinned:
            self._parse(data)
            return
        # "latest", or "first" before anyone was heard: the sender becomes the peer, but
        # only if it sent MAVLink. A port scanner's junk must not capture the link.
        if self._parse(data):
            self._peer = sender
            self._learned = True

    def _parse(self, data: bytes) -> int:
        """Parse one datagram; return how many authenticated valid messages it held."""
        parser = self._parser
        valid = 0
        for m in parser.parse_buffer(data) or ():  # the whole datagram: one call
            valid += self._classify(m)
        if parser.buf_len() > 0:
            # The datagram ended inside a frame. UDP will not deliver the rest, so the
            # partial frame is dropped with a fresh parser rather than glued to the next one.
            self.stats.truncated += 1
            self._parser = _new_parser()
        return valid

    def _classify(self, m: mavlink.MAVLink_message) -> int:
        """Count ``m`` by kind; queue it if valid. 1 if it was a valid message that may make
        its sender the peer (with signing: a signed one), else 0."""
        stats = self.stats
        if isinstance(m, mavlink.MAVLink_bad_data):
            reason = str(m.reason)
            if "CRC" in reason:
                stats.bad_crc += 1
            elif "prefix" in reason:
                stats.bad_prefix += 1
            else:
                stats.malformed += 1
            return 0
        if isinstance(m, mavlink.MAVLink_unknown):
            stats.unknown_message += 1
            return 0
        # Without signing every valid message counts as authentic, as before signing existed.
        verdict = "authentic" if self._verifier is None else self._verifier.check(m)
        if verdict == "unsigned":
            stats.unsigned += 1
            return 0
        if verdict == "bad_signature":
            stats.bad_signature += 1
            return 0
        if verdict == "replayed":
            stats.replayed += 1
            return 0
        if verdict == "unsigned_accepted":
            stats.unsigned_accepted += 1
        key = (m.get_srcSystem(), m.get_srcComponent())
        seq = m.get_seq()
        last = self._last_seq.get(key)
        if last is not None and seq != last:  # equal: a duplicate datagram, nothing lost
            stats.lost_messages += (seq - last - 1) % 256
        self._last_seq[key] = seq
        stats.messages_received += 1
        if self._tlog is not None:
            self._tlog.write(m)
        self._pending.append(m)
        return int(verdict == "authentic")
