"""tools/netem.py: the relay's decisions (pure, property-tested on a made-up clock), the
socket loop in a thread, and the command line."""

from __future__ import annotations

import json
import math
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tools.netem import LinkFault, Relay, Shaper

HOST = "127.0.0.1"
DEST = (HOST, 9)

faults = st.builds(
    LinkFault,
    loss=st.floats(0.0, 0.9),
    delay_ms=st.floats(0.0, 100.0),
    jitter_ms=st.floats(0.0, 100.0),
    reorder=st.booleans(),
    duplicate=st.floats(0.0, 0.9),
)
# Arrival gaps (s) and, after each arrival, whether the caller polls the queue then.
arrivals = st.lists(st.tuples(st.floats(0.0, 0.05), st.booleans()), min_size=1, max_size=300)


def _drive(shaper: Shaper, schedule: list[tuple[float, bool]]) -> list[bytes]:
    """Offer datagram i at the i-th arrival time, polling ``due`` where asked, then flush."""
    out, now = [], 0.0
    for i, (gap, poll) in enumerate(schedule):
        now += gap
        shaper.offer(now, i.to_bytes(4, "big"), DEST)
        if poll:
            out += [data for data, _ in shaper.due(now)]
    out += [data for data, _ in shaper.due(math.inf)]
    return out


@given(faults, arrivals, st.integers(0, 2**32))
def test_in_order_link_never_reorders(fault: LinkFault, schedule: list, seed: int) -> None:
    fifo = LinkFault(fault.loss, fault.delay_ms, fault.jitter_ms, False, fault.duplicate)
    out = [int.from_bytes(d, "big") for d in _drive(Shaper(fifo, random.Random(seed)), schedule)]
    assert out == sorted(out)  # duplicates sit next to their original


@given(faults, arrivals, st.integers(0, 2**32), st.integers(1, 50))
def test_counters_add_up(fault: LinkFault, schedule: list, seed: int, capacity: int) -> None:
    shaper = Shaper(fault, random.Random(seed), capacity)
    now = 0.0
    for i, (gap, poll) in enumerate(schedule):
        now += gap
        shaper.offer(now, bytes([i % 256]), DEST)
        if poll:
            shaper.due(now)
        s = shaper.stats
        assert s.received == i + 1
        assert s.received + s.duplicated == (
            s.forwarded + s.dropped + s.overflow + s.no_client + shaper.queued
        )
        assert shaper.queued <= capacity and s.max_queued <= capacity


@given(faults, arrivals, st.integers(0, 2**32))
def test_each_datagram_waits_its_delay(fault: LinkFault, schedule: list, seed: int) -> None:
    """Released no earlier than delay after arrival; with reorder, no later than delay +
    jitter either (in order, a slow predecessor may hold it longer)."""
    shaper = Shaper(fault, random.Random(seed))
    now, arrived = 0.0, {}
    for i, (gap, _) in enumerate(schedule):
        now += gap
        arrived[i] = now
        shaper.offer(now, i.to_bytes(4, "big"), DEST)
    while (t := shaper.next_release()) is not None:
        for data, _ in shaper.due(t):
            i = int.from_bytes(data, "big")
            assert t >= arrived[i] + fault.delay_ms * 1e-3 - 1e-9
            if fault.reorder:
                assert t <= arrived[i] + (fault.delay_ms + fault.jitter_ms) * 1e-3 + 1e-9


@settings(max_examples=30)
@given(st.floats(0.01, 0.5), st.integers(0, 2**32))
def test_loss_fraction_is_binomial(p: float, seed: int) -> None:
    n = 4000
    shaper = Shaper(LinkFault(loss=p), random.Random(seed))
    for i in range(n):
        shaper.offer(i * 1e-3, b"x", DEST)
    sigma = math.sqrt(n * p * (1 - p))
    assert abs(shaper.stats.dropped - n * p) < 5 * sigma  # 5σ: fails once in ~3.5 million


def test_same_seed_same_decisions() -> None:
    fault = LinkFault(loss=0.2, jitter_ms=30.0, reorder=True, duplicate=0.1)
    schedule = [(0.001, i % 7 == 0) for i in range(500)]
    a = _drive(Shaper(fault, random.Random(5)), schedule)
    b = _drive(Shaper(fault, random.Random(5)), schedule)
    c = _drive(Shaper(fault, random.Random(6)), schedule)
    assert a == b and a != c


def test_reorder_lets_a_later_datagram_overtake() -> None:
    shaper = Shaper(LinkFault(jitter_ms=50.0, reorder=True), random.Random(1))
    out = _drive(shaper, [(0.001, False)] * 200)
    order = [int.from_bytes(d, "big") for d in out]
    assert sorted(order) == list(range(200)) and order != sorted(order)


def test_a_clean_link_passes_at_once() -> None:
    shaper = Shaper(LinkFault(), random.Random(0))
    assert LinkFault().clean and not LinkFault(jitter_ms=1.0).clean
    shaper.offer(3.0, b"a", DEST)
    assert shaper.due(3.0) == [(b"a", DEST)]


@pytest.mark.parametrize(
    ("field", "value"), [("loss", 1.5), ("duplicate", -0.1), ("jitter_ms", -1.0)]
)
def test_bad_fault_is_refused(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        LinkFault(**{field: value})


def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((HOST, 0))
    s.settimeout(2.0)
    return s


def test_relay_forwards_and_answers_the_last_sender() -> None:
    """Client → relay → server, server's reply → relay → client, over real sockets."""
    server, client = _socket(), _socket()
    relay = Relay((HOST, 0), server.getsockname(), LinkFault(delay_ms=20.0), LinkFault())
    with relay.running():
        t0 = time.monotonic()
        client.sendto(b"ping", relay.address)
        data, via = server.recvfrom(100)
        assert data == b"ping" and via == relay.address
        assert time.monotonic() - t0 >= 0.02  # the forward delay
        server.sendto(b"pong", via)
        assert client.recvfrom(100) == (b"pong", relay.address)
    stats = relay.stats()
    assert stats["forward"]["forwarded"] == stats["back"]["forwarded"] == 1
    server.close()
    client.close()


def test_relay_process_exits_cleanly_with_its_counters(tmp_path: Path) -> None:
    stats = tmp_path / "netem.json"
    server = _socket()
    host, port = server.getsockname()
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.netem", "--listen", f"{HOST}:0", "--to", f"{host}:{port}",
         "--loss", "1", "--direction", "forward", "--stats", str(stats)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stdout is not None
    ready = proc.stdout.readline()
    assert ready.startswith("ams-netem: relaying udp")
    listen_port = int(ready.split()[3].rsplit(":", 1)[1])
    client = _socket()
    for _ in range(10):
        client.sendto(b"lost", (HOST, listen_port))
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "forward received 10" in out
    counters = json.loads(stats.read_text())
    assert counters["forward"]["dropped"] == 10 and counters["back"]["fault"]["loss"] == 0.0
    server.close()
    client.close()


@pytest.mark.parametrize(
    "args",
    [
        ["--listen", "nowhere", "--to", "127.0.0.1:9"],
        ["--listen", "127.0.0.1:0", "--to", "127.0.0.1:9", "--jitter-ms", "nan"],
        ["--listen", "127.0.0.1:0", "--to", "127.0.0.1:9", "--queue", "0"],
    ],
)
def test_bad_command_line_is_one_line_and_status_2(args: list[str]) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "tools.netem", *args], capture_output=True, text=True, timeout=30
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert r.stderr.startswith("ams-netem: ")
