"""The plant link's latency (ams_fc/link_latency.py, docs/network_faults.md): the monitor
against hand-made arrival times, and `ams-fc --realtime` with a real-time `ams-plant`
behind a :mod:`tools.netem` relay — a delay far above the margin is announced (STATUSTEXT,
then HEARTBEAT CRITICAL); without one, the level follows what the host's load adds."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from ams_fc.link_latency import LatencyLevel, LatencyMonitor
from mavlink_bridge.transport import free_udp_ports
from tests.helpers import HOST, sitl
from tests.test_fc_process import Ground
from tools.netem import LinkFault, Relay

STEP_US = 1000
_START_S = 120.0  # bound of the processes' start (a cold numba cache compiles for a minute)


@settings(max_examples=50, deadline=None)
@given(
    st.floats(0.0, 50_000.0),  # µs: the link's round trip
    st.lists(st.floats(0.0, 20_000.0), min_size=50, max_size=300),  # µs: per-message extra
)
def test_synchronised_latency_is_the_round_trip_plus_lateness(rtt, extra) -> None:
    """A plant that starts its clock on our answer at w0 and sends step 1 at once: step k
    (t = t0 + k dt) arrives at w0 + rtt + (k − 1) dt + extra_k."""
    m = LatencyMonitor(3000.0, window=len(extra))
    w0, t0 = 5_000_000, 200_000
    m.sync(w0, t0)
    assert m.sample(w0 + 500, t0) is None  # a repeat of the answered step: not a sample
    got = [
        m.sample(round(w0 + rtt + (k - 1) * STEP_US + e), t0 + k * STEP_US)
        for k, e in enumerate(extra, start=1)
    ]
    assert got == pytest.approx([rtt + e for e in extra], abs=1.0)
    report = m.report()
    assert report is not None and report.samples == len(extra) and m.synchronised
    assert report.p50_us == pytest.approx(sorted(got)[len(got) // 2], abs=20_000)


def test_without_sync_latency_is_beyond_the_fastest_message() -> None:
    m = LatencyMonitor(3000.0)
    delays = [7000, 5000, 9000, 5000, 30000]  # µs: a constant 5 ms is invisible one way
    got = [m.sample(1_000_000 + k * STEP_US + d, k * STEP_US) for k, d in enumerate(delays)]
    assert got[-1] == 25_000 and min(got[1:]) == 0 and not m.synchronised


def test_alarm_warns_then_turns_critical_and_clears() -> None:
    m = LatencyMonitor(3000.0, window=100, critical_after_s=2.0)
    assert m.evaluate(0) == (LatencyLevel.OK, LatencyLevel.OK)  # nothing measured yet
    m.sync(0, 0)
    for k in range(1, 101):
        m.sample(k * STEP_US + 10_000, k * STEP_US)  # 11 ms late
    assert m.evaluate(1_000_000) == (LatencyLevel.OK, LatencyLevel.WARNING)
    report = m.report()
    assert report is not None
    text, severity = m.announcement(report)
    assert (text, severity) == ("Plant link latency 11.0 ms > margin 3 ms", 4) and len(text) <= 50
    assert m.evaluate(2_000_000)[1] is LatencyLevel.WARNING
    assert m.evaluate(3_000_000) == (LatencyLevel.WARNING, LatencyLevel.CRITICAL)
    assert m.announcement(report) == ("Plant link latency 11.0 ms: loops at risk", 2)
    for k in range(101, 201):
        m.sample(k * STEP_US + 1_500, k * STEP_US)  # the window now 2.5 ms: within
    assert m.evaluate(4_000_000) == (LatencyLevel.CRITICAL, LatencyLevel.OK)
    assert m.announcement(report) == ("Plant link latency back within 3 ms", 6)


def test_a_few_stalls_do_not_raise_the_alarm() -> None:
    """The median decides: 5 % of messages 40 ms late (a loaded host) is not a slow link."""
    m = LatencyMonitor(3000.0, window=1000)
    m.sync(0, 0)
    for k in range(1, 1001):
        m.sample(k * STEP_US + (40_000 if k % 20 == 0 else 500), k * STEP_US)
    report = m.report()
    assert report is not None and report.p99_us > 30_000
    assert m.evaluate(1_000_000)[1] is LatencyLevel.OK


def _run(tmp_path: Path, fault: LinkFault | None, watch_s: float) -> tuple[dict, str, list]:
    """`ams-fc` and `ams-plant`, both real time, the plant link direct or through a relay
    with ``fault`` both ways; the FC's stats, its STATUSTEXTs (joined) and HEARTBEAT
    statuses once the latency has been measured for ``watch_s`` wall seconds."""
    (relay_port,) = free_udp_ports(1)
    via_relay = [] if fault is None else ["--fc", f"{HOST}:{relay_port}"]
    with (
        sitl(tmp_path, realtime=True, plant_extra=via_relay) as sim,
        contextlib.ExitStack() as stack,
    ):
        if fault is not None:
            relay = Relay((HOST, relay_port), (HOST, sim.plant_port), fault, fault)
            stack.enter_context(relay.running())
        ground = Ground(sim.ground_ports[0])
        stack.callback(ground.conn.close)
        ground.next("HEARTBEAT", timeout=_START_S)
        # Read the ground link all along: a socket left unread for half a second overflows
        # with telemetry and drops what came (a STATUSTEXT among it).
        deadline = time.monotonic() + _START_S
        while sim.read_stats()["plant"]["latency"]["samples"] == 0:
            assert time.monotonic() < deadline, "no latency measured"
            ground.next("HEARTBEAT", timeout=5.0)
        statuses: list[int] = []
        deadline = time.monotonic() + watch_s
        while time.monotonic() < deadline:
            statuses.append(ground.next("HEARTBEAT", timeout=5.0).system_status)
        stats = sim.read_stats()
    return stats, "".join(ground.texts), statuses


@pytest.mark.realtime
def test_a_delay_far_above_the_margin_is_announced(tmp_path: Path) -> None:
    stats, texts, statuses = _run(tmp_path, LinkFault(delay_ms=25.0), watch_s=6.0)
    latency = stats["plant"]["latency"]
    assert latency["synchronised"] and latency["margin_us"] == 5000.0
    assert latency["p50_us"] > 40_000  # 2 × 25 ms, what the loop sees (a loose bound)
    assert "Plant link latency" in texts and "> margin 5 ms" in texts, texts
    assert "loops at risk" in texts, texts
    assert latency["level"] == "CRITICAL" and mavlink.MAV_STATE_CRITICAL in statuses


@pytest.mark.realtime
def test_without_a_relay_the_latency_is_the_hosts_and_the_level_follows_it(
    tmp_path: Path,
) -> None:
    """No relay: what is measured is the host's own scheduling — ≈ 0.2 ms on a quiet VM, a
    few ms when the plant's process waits for a core, which is then rightly announced (a
    suite run once measured a median above the then 3 ms margin on a host loaded 2.5×). So not
    "no announcement", which depends on the load, but: the origin is right (a latency far
    below the 25 ms relay's ≥ 50 ms) and the level is the one the measured median gives."""
    stats, texts, _ = _run(tmp_path, None, watch_s=4.0)
    latency = stats["plant"]["latency"]
    assert latency["synchronised"] and latency["samples"] > 500
    assert latency["p50_us"] < 40_000, latency  # the relay's case: > 40 ms
    within = latency["p50_us"] <= latency["margin_us"]
    assert (latency["level"] == "OK") == within, latency
    if not within:
        assert "> margin 5 ms" in texts, texts
