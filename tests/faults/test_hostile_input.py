"""Hostile and malformed input on every UDP port (issue 5, part 3; docs/security.md).

Two halves. Without a network: datagrams go through ``UdpEndpoint.feed`` (the socket's own
receive path) and messages through the FC's ground handlers, fuzzed with hypothesis —
random bytes, torn and corrupted frames, NaN/inf/huge fields, other targets, reordered and
duplicated setpoints, a flood on a fake clock. Each must be refused, counted by reason,
and leave arming, mode, setpoint and parameters as they were. With real processes (the
``sitl`` helper, 127.0.0.1 only): a burst of garbage and a 10 000 msg/s flood on the FC's
ground port, garbage on the plant's and the ground script's sockets; the FC keeps stepping
and flies afterwards, and its NAMED_VALUE_INT counters match what was sent.
"""

from __future__ import annotations

import math
import os
import re
import socket
import subprocess
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from ams_common.vehicle import VehicleParams
from ams_fc.firmware import Firmware
from ams_fc.gcs import PX4_SITL_HOME, GroundLink, GroundProtocol
from ams_fc.gcs.counters import LINK_COUNTERS, REASON_COUNTERS, counter_values
from ams_fc.mavlink_fc import PlantInput
from mavlink_bridge import messages as mm
from mavlink_bridge.transport import RateBudget, UdpEndpoint
from tests.faults.catalog import fault
from tests.helpers import HOST, Sitl, command, sitl

GROUND = (245, 190)  # the ground's system and component id
FORCE = 21196  # COMPONENT_ARM_DISARM param2: arm without the pre-arm checks
FUZZ = settings(max_examples=60, deadline=None)
SETPOINT_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw")
PVA_YAW = 0x0800  # position, velocity, acceleration and yaw used; yaw rate ignored


# ---------------------------------------------------------------------------------------------
# Without a network: the FC's ground side driven by feed()
# ---------------------------------------------------------------------------------------------


def frame(msg: mavlink.MAVLink_message, packer: mavlink.MAVLink) -> bytes:
    """``msg`` as the ground would put it on the wire (its own ids, next sequence number)."""
    data = bytes(msg.pack(packer))
    packer.seq = (packer.seq + 1) % 256
    return data


class Harness:
    """A GroundProtocol over a firmware, fed datagrams as if from the ground's address.

    Replies really go out, to ``sink`` (a bound socket of ours), so nothing is sent into
    the void; the tests read only the counters and the state.
    """

    def __init__(self) -> None:
        self.fw = Firmware(VehicleParams())
        self.fw.reset(0)
        self.sink = UdpEndpoint((HOST, 0), peer_policy="latest")
        self.endpoint = UdpEndpoint((HOST, 0), peer_policy="latest")
        self.link = GroundLink("fuzz", self.endpoint)
        self.protocol = GroundProtocol(self.fw, [self.link], PX4_SITL_HOME)
        self.protocol.install()
        self.packer = mavlink.MAVLink(None, *GROUND)

    def feed(self, data: bytes) -> None:
        for msg in self.endpoint.feed(data, self.sink.local_address):
            self.protocol.handle(self.link, msg)
        self.sink.recv()  # drop the replies

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.feed(frame(msg, self.packer))

    def state(self) -> tuple:
        """Everything hostile input must not change: arming, mode, setpoint, parameters."""
        fw = self.fw
        sp = fw.commander.latest_offboard_setpoint
        setpoint = None if sp is None else (sp.t_us, tuple(sp.position), sp.yaw)
        params = tuple(fw.params.get(n) for n in fw.params.names())
        return fw.commander.armed, fw.commander.mode, setpoint, params

    def counters(self) -> dict[str, int]:
        return counter_values(self.protocol.counter_sources())

    def close(self) -> None:
        self.endpoint.close()
        self.sink.close()


@pytest.fixture
def harness() -> Iterator[Harness]:
    h = Harness()
    yield h
    h.close()


def setpoint(t_ms: int = 0, target: tuple[int, int] = (1, 1), **fields: float):
    values = {name: 0.0 for name in SETPOINT_FIELDS} | {"z": -1.0} | fields
    return mavlink.MAVLink_set_position_target_local_ned_message(
        t_ms, *target, mavlink.MAV_FRAME_LOCAL_NED, PVA_YAW,
        *(values[n] for n in SETPOINT_FIELDS), 0.0,
    )  # fmt: skip


def arm_command(target: tuple[int, int]) -> mavlink.MAVLink_command_long_message:
    return mavlink.MAVLink_command_long_message(
        *target, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, FORCE, 0, 0, 0, 0, 0
    )


def land_mode(target_system: int) -> mavlink.MAVLink_set_mode_message:
    return mavlink.MAVLink_set_mode_message(
        target_system, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (4 << 16) | (6 << 24)
    )


def param_set(target: tuple[int, int], value: float) -> mavlink.MAVLink_param_set_message:
    return mavlink.MAVLink_param_set_message(
        *target, b"COM_LND_SPD", value, mavlink.MAV_PARAM_TYPE_REAL32
    )


@fault(
    "random datagrams (any bytes, 0-300 long) on a ground port",
    "rejected",
    "no exception; every datagram counted; nothing but valid messages delivered",
)
@FUZZ
@given(st.lists(st.binary(max_size=300), min_size=1, max_size=20))
def test_random_bytes_are_counted_never_raise(datagrams: list[bytes]) -> None:
    endpoint = UdpEndpoint((HOST, 0), peer_policy="latest")
    try:
        delivered = [m for d in datagrams for m in endpoint.feed(d, (HOST, 9))]
        s = endpoint.stats
        assert s.datagrams_received == len(datagrams)
        assert s.bytes_received == sum(map(len, datagrams))
        assert len(delivered) == s.messages_received
        assert all(isinstance(m, mavlink.MAVLink_message) for m in delivered)
    finally:
        endpoint.close()


@fault(
    "valid frames torn, bit-flipped, with an unknown id, behind garbage",
    "rejected",
    "each counted once in its own bucket (truncated, bad_crc, unknown, bad_prefix)",
)
@FUZZ
@given(cut=st.integers(1, 8), flip=st.integers(10, 17), junk=st.binary(min_size=1, max_size=20))
def test_corrupted_frames_are_counted_by_reason(cut: int, flip: int, junk: bytes) -> None:
    endpoint = UdpEndpoint((HOST, 0), peer_policy="latest")
    try:
        good = frame(arm_command((1, 1)), mavlink.MAVLink(None, *GROUND))
        flipped = bytearray(good)
        flipped[flip] ^= 0x55  # payload or CRC: the checksum no longer matches
        unknown = bytearray(good)
        unknown[7:10] = b"\x99\x99\x00"  # message id 39321: not in the common set
        junk = junk.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")  # no frame start
        for data in (good[:-cut], bytes(flipped), bytes(unknown), junk):
            assert endpoint.feed(data, (HOST, 9)) == []
        assert len(endpoint.feed(junk + good, (HOST, 9))) == 1  # garbage, then a frame
        s = endpoint.stats
        assert (s.truncated, s.bad_crc, s.unknown_message, s.bad_prefix) == (1, 1, 1, 2)
        assert s.messages_received == 1
    finally:
        endpoint.close()


@fault(
    "SET_POSITION_TARGET_LOCAL_NED with NaN, inf or a huge value in a used field",
    "rejected",
    "counted (RX_NAN / RX_RANGE); setpoint, arming, mode and parameters unchanged",
)
@FUZZ
@given(
    field=st.sampled_from(SETPOINT_FIELDS),
    value=st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -3.4e38, 2e4]),
)
def test_non_finite_or_huge_setpoint_changes_nothing(field: str, value: float) -> None:
    h = Harness()
    try:
        h.send(setpoint(t_ms=1))
        before, counts = h.state(), h.counters()
        h.send(setpoint(t_ms=2, **{field: value}))
        assert h.state() == before
        name = "RX_NAN" if not math.isfinite(value) else "RX_RANGE"
        assert h.counters()[name] == counts[name] + 1
    finally:
        h.close()


@fault(
    "COMMAND_LONG ARM, SET_MODE, SET_POSITION_TARGET_LOCAL_NED and PARAM_SET addressed to "
    "another system or component",
    "rejected",
    "ignored without an answer, counted RX_TARGET; the same message to us does act",
)
@FUZZ
@given(
    system=st.integers(0, 255),
    component=st.integers(0, 255),
    kind=st.sampled_from(["arm", "mode", "setpoint", "param"]),
)
def test_messages_for_another_vehicle_change_nothing(system: int, component: int, kind: str):
    h = Harness()
    try:
        build = {
            "arm": arm_command,
            "mode": lambda target: land_mode(target[0]),
            "setpoint": lambda target: setpoint(t_ms=5, target=target, x=3.0),
            "param": lambda target: param_set(target, 0.3),
        }[kind]
        target = (system, component)
        ours = system in (0, 1) and (kind == "mode" or component in (0, 1))
        before = h.state()
        h.send(build(target))
        if ours:  # broadcast or ours: accepted, as PX4 does (the control case)
            assert h.state() != before
        else:
            assert h.state() == before
            assert h.counters()["RX_TARGET"] == 1
            assert h.protocol.commands.total() == 0  # no COMMAND_ACK either
    finally:
        h.close()


@fault(
    "a reordered SET_POSITION_TARGET_LOCAL_NED (time_boot_ms older than the last accepted), "
    "and duplicated datagrams",
    "rejected",
    "the stale one is dropped and counted RX_STALE; duplicates and equal stamps are harmless",
)
@FUZZ
@given(newer=st.integers(1, 2**32 - 1), back=st.integers(1, 2**31 - 1))
def test_reordered_setpoint_is_dropped(newer: int, back: int) -> None:
    h = Harness()
    try:
        h.send(setpoint(t_ms=newer, x=1.0))
        accepted = h.state()
        h.send(setpoint(t_ms=(newer - back) % 2**32, x=5.0))  # older, modulo wrap-around
        assert h.state() == accepted
        assert h.counters()["RX_STALE"] == 1
        data = frame(setpoint(t_ms=newer, x=1.0), h.packer)
        h.feed(data)
        h.feed(data)  # the same datagram twice: the same target, nothing new
        assert h.state()[2][1] == accepted[2][1] and h.counters()["RX_STALE"] == 1
    finally:
        h.close()


@fault(
    "the ground script restarted: its setpoints' clock starts again near 0",
    "recovered",
    "after 1 s of FC time without an accepted setpoint its setpoints are accepted again",
    data_lost="setpoints of the restarted sender within that second",
)
def test_a_restarted_sender_is_heard_after_a_second(harness: Harness) -> None:
    """A ground script restarted with a fresh clock is not locked out: after 1 s of FC time
    without an accepted setpoint its history is forgotten (SenderClock)."""
    harness.send(setpoint(t_ms=90_000, x=1.0))
    harness.fw.advance_to(1_200_000)
    harness.send(setpoint(t_ms=10, x=2.0))
    assert harness.state()[2][1][0] == pytest.approx(2.0)
    assert harness.counters()["RX_STALE"] == 0


@fault(
    "unknown command ids and unknown message types",
    "rejected",
    "UNSUPPORTED acknowledged and counted CMD_UNSUP; other types counted RX_IGNORED",
)
@FUZZ
@given(command_id=st.integers(0, 65535))
def test_unknown_commands_are_unsupported_and_counted(command_id: int) -> None:
    h = Harness()
    try:
        known = set(h.protocol.command_service._handlers)
        before = h.state()
        h.send(mavlink.MAVLink_command_long_message(1, 1, command_id, 0, *([math.nan] * 7)))
        h.send(mavlink.MAVLink_vfr_hud_message(0, 0, 0, 0, 0, 0))
        assert h.counters()["CMD_UNSUP"] == int(command_id not in known)
        assert h.counters()["RX_IGNORED"] == 1
        if command_id not in known:
            assert h.state() == before
    finally:
        h.close()


@fault(
    "a flood of 10 000 valid messages within one second of a fake clock",
    "rejected",
    "at most burst + rate x 1 s parsed, the rest counted RX_SHED",
    data_lost="messages beyond the budget, whoever sent them",
)
def test_flood_beyond_the_budget_is_shed(harness: Harness) -> None:
    now = [0.0]
    endpoint = UdpEndpoint((HOST, 0), peer_policy="latest", max_rate=2000.0, clock=lambda: now[0])
    harness.link.endpoint = endpoint
    try:
        data = frame(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), harness.packer)
        for _ in range(10_000):
            now[0] += 1e-4
            endpoint.feed(data, harness.sink.local_address)
        s = endpoint.stats
        assert s.messages_received + s.shed == 10_000
        assert s.messages_received == pytest.approx(500 + 2000, abs=2)  # burst + 1 s of rate
    finally:
        endpoint.close()


@FUZZ
@given(
    rate=st.floats(1.0, 1e5),
    burst=st.floats(1.0, 1e3),
    gaps=st.lists(st.floats(0.0, 0.01), min_size=1, max_size=300),
)
def test_rate_budget_never_exceeds_burst_plus_rate(rate: float, burst: float, gaps) -> None:
    """The token bucket's bound holds for any arrival pattern: what it lets through in t
    seconds is at most its burst plus rate × t."""
    budget = RateBudget(rate, burst)
    t, taken = 0.0, 0
    for gap in gaps:
        t += gap
        taken += budget.take(t)
    assert taken <= burst + rate * t + 1e-6


def test_counter_names_fit_named_value_int(harness: Harness) -> None:
    """Every counter name fits NAMED_VALUE_INT's char[10] and is unique; all are sent."""
    names = list(harness.counters())
    assert all(len(n) <= 10 and n.isascii() for n in names)
    assert len(set(names)) == len(names)
    assert set(LINK_COUNTERS) | set(REASON_COUNTERS) <= set(names)
    harness.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))  # the sink: our peer
    harness.feed(b"\x01\x02\x03")
    harness.protocol.send_counters()
    replies = harness.sink.recv(timeout=1.0)
    sent = {m.name: m.value for m in replies if m.get_type() == "NAMED_VALUE_INT"}
    assert sent == harness.counters() and sent["RX_GARBAGE"] == 1


@fault(
    "plant-link messages with NaN, inf or out-of-range fields (HIL_GPS, ATT_POS_MOCAP, ARM_ENC)",
    "rejected",
    "counted by field and reason in plant.rejected; no measurement reaches the firmware",
)
@FUZZ
@given(value=st.sampled_from([math.nan, math.inf, -math.inf, 1e30]))
def test_bad_plant_messages_are_rejected(value: float) -> None:
    plant = PlantInput(PX4_SITL_HOME)
    mocap = mm.encode_att_pos_mocap(1000, (0.0, 0.0, 1.0), (1, 0, 0, 0))
    mocap.x = value
    encoders = mm.encode_arm_encoders(1000, (0.1, 0.2))
    encoders.data[0] = value
    for msg in (mocap, encoders):
        plant.take(mavlink.MAVLink(None).decode(bytearray(frame(msg, mavlink.MAVLink(None)))))
    assert plant.pending == [] and plant.rejections.total == 2


@fault(
    "datagrams from a second sender on the plant link (14560) once the plant is known",
    "rejected",
    "counted foreign_datagrams, never parsed, the peer stays the plant",
)
def test_a_second_simulator_cannot_inject() -> None:
    fc = UdpEndpoint((HOST, 0), peer_policy="first")
    try:
        hb = frame(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), mavlink.MAVLink(None))
        assert fc.feed(hb, (HOST, 1111))
        assert fc.feed(hb, (HOST, 2222)) == [] and fc.feed(b"junk", (HOST, 2222)) == []
        assert fc.stats.foreign_datagrams == 2 and fc.peer == (HOST, 1111)
    finally:
        fc.close()


# ---------------------------------------------------------------------------------------------
# Real processes over UDP on 127.0.0.1
# ---------------------------------------------------------------------------------------------

FLOOD_RATE = 10_000  # messages per second
FLOOD_S = 1.0


def kernel_drops(port: int) -> int:
    """Datagrams the kernel dropped for the UDP socket bound to ``port`` (receive buffer
    full): the ``drops`` column of /proc/net/udp, which the FC cannot count itself."""
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if int(fields[1].split(":")[1], 16) == port:
            return int(fields[-1])
    return 0


@dataclass
class GroundClient:
    """A pymavlink client where the FC sends (MAVSDK-like), with the FC's address known."""

    conn: mavutil.mavfile
    fc_address: tuple[str, int]

    @classmethod
    def connect(cls, stack: Sitl, link: int = 0, timeout: float = 30.0) -> GroundClient:
        conn = mavutil.mavlink_connection(
            f"udpin:{HOST}:{stack.ground_ports[link]}",
            source_system=GROUND[0],
            source_component=GROUND[1],
        )
        if conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout) is None:
            conn.close()
            raise AssertionError("no HEARTBEAT from the FC")
        return cls(conn, (HOST, stack.fc_ports[link]))

    def send_raw(self, data: bytes) -> None:
        self.conn.port.sendto(data, self.fc_address)  # from our own socket: same sender

    def counters(self, timeout: float = 10.0) -> dict[str, int]:
        """The FC's counters from its next complete round of NAMED_VALUE_INT."""
        got: dict[str, int] = {}
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.conn.recv_match(type="NAMED_VALUE_INT", blocking=True, timeout=0.5)
            if m is None:
                continue
            if m.name in got:  # the next round begins: the previous one is complete
                return got
            got[m.name] = m.value
        raise AssertionError(f"no complete NAMED_VALUE_INT round within {timeout} s: {got}")

    def wait_counters(self, ok: Callable[[dict[str, int]], bool], timeout: float = 20.0):
        """The first round of counters for which ``ok`` holds (older rounds may still be
        queued in our socket); the last one read if none does within ``timeout``."""
        deadline = time.monotonic() + timeout
        values = self.counters()
        while not ok(values) and time.monotonic() < deadline:
            values = self.counters()
        return values

    def close(self) -> None:
        self.conn.close()


def garbage_burst(packer: mavlink.MAVLink) -> dict[str, list[bytes]]:
    """One kind of bad input per counter, 40 datagrams each (sent slowly: none is shed)."""
    good = frame(arm_command((1, 1)), packer)
    torn, flipped, unknown = good[:-3], bytearray(good), bytearray(good)
    flipped[12] ^= 0xFF
    unknown[7:10] = b"\x99\x99\x00"
    n = 40
    return {
        "RX_GARBAGE": [bytes(range(1, 60))] * n,
        "RX_TRUNC": [torn] * n,
        "RX_BADCRC": [bytes(flipped)] * n,
        "RX_UNKNOWN": [bytes(unknown)] * n,
        "RX_TARGET": [frame(arm_command((7, 1)), packer) for _ in range(n)],
        "RX_NAN": [frame(setpoint(x=math.nan), packer) for _ in range(n)],
    }


@fault(
    "on the FC's ground port: 240 datagrams of garbage, torn, corrupted, unknown, "
    "wrong-target and NaN input, then 10 000 msg/s of NaN setpoints for 1 s",
    "recovered",
    "the FC keeps stepping, counts each kind exactly over NAMED_VALUE_INT and --stats, "
    "then arms, takes off in OFFBOARD and answers commands",
    data_lost="flood messages beyond the 2000/s budget (RX_SHED) and kernel drops",
)
def test_fc_survives_garbage_and_a_flood_then_flies(tmp_path: Path) -> None:
    with sitl(tmp_path, links=2) as stack:
        client = GroundClient.connect(stack)
        try:
            stack.wait_stats(lambda s: s["lockstep_steps"] > 500, timeout=60)
            burst = garbage_burst(mavlink.MAVLink(None, *GROUND))
            before = client.counters()
            for datagrams in burst.values():
                for data in datagrams:
                    client.send_raw(data)
                    time.sleep(0.001)
            expected = {k: before[k] + len(v) for k, v in burst.items()}
            after = client.wait_counters(lambda c: c["RX_NAN"] >= expected["RX_NAN"])
            assert {k: after[k] for k in expected} == expected

            # The flood: NaN setpoints at 10 000/s for 1 s, paced in 1 ms slices.
            flood = frame(setpoint(x=math.nan), mavlink.MAVLink(None, *GROUND))
            fc_port = client.fc_address[1]
            drops0 = kernel_drops(fc_port)
            quiet0, t_quiet = stack.read_stats()["lockstep_steps"], time.monotonic()
            time.sleep(2.5)  # the step rate without a flood, for comparison
            quiet_rate = (stack.read_stats()["lockstep_steps"] - quiet0) / (
                time.monotonic() - t_quiet
            )
            steps0, t0 = stack.read_stats()["lockstep_steps"], time.monotonic()
            sent = 0
            while (elapsed := time.monotonic() - t0) < FLOOD_S:
                for _ in range(int(elapsed * FLOOD_RATE) - sent):
                    client.send_raw(flood)
                    sent += 1
                time.sleep(0.001)
            flood_wall = time.monotonic() - t0

            def accounted(s: dict) -> int:  # parsed (and rejected) + shed + kernel drops
                c = s["counters"]
                parsed = c["RX_NAN"] - after["RX_NAN"]
                return parsed + c["RX_SHED"] - after["RX_SHED"] + kernel_drops(fc_port) - drops0

            stats = stack.wait_stats(lambda s: accounted(s) >= sent, timeout=15)
            window = time.monotonic() - t0  # the flood, the drain and the stats' age
            counted = stats["counters"]
            dropped = kernel_drops(fc_port) - drops0
            parsed = counted["RX_NAN"] - after["RX_NAN"]
            shed = counted["RX_SHED"] - after["RX_SHED"]
            assert accounted(stats) == sent  # every datagram sent is in exactly one bucket
            assert sent >= 0.9 * FLOOD_RATE * FLOOD_S and shed > 0.5 * sent
            assert parsed <= 500 + 2000 * window  # the budget held
            over_mavlink = client.wait_counters(lambda c: c["RX_SHED"] >= counted["RX_SHED"])
            assert over_mavlink["RX_SHED"] == counted["RX_SHED"]  # MAVLink agrees with --stats
            steps = stats["lockstep_steps"] - steps0
            assert steps > 0, "the lockstep loop starved during the flood"
            print(
                f"flood: sent {sent} in {flood_wall:.2f} s, parsed {parsed}, shed {shed}, "
                f"kernel drops {dropped}; FC steps/s {steps / window:.0f} over the "
                f"{window:.1f} s from the flood's start, {quiet_rate:.0f} before"
            )
        finally:
            client.close()
        # Afterwards it flies: the ground script on the other link, a short offboard climb.
        run = subprocess.run(
            command("ams-ground", "tools.ground")
            + ["--connect", f"udpin:{HOST}:{stack.ground_ports[1]}", "--duration", "1",
               "--no-land", "--timeout", "30"],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert run.returncode == 0, run.stdout + run.stderr
        assert "OFFBOARD accepted" in run.stdout
        assert stack.fc.poll() is None and stack.plant.poll() is None


@fault(
    "garbage from a stranger on the plant's socket and on the ground script's socket "
    "during an offboard flight",
    "rejected",
    "the plant counts it (receive errors) and keeps lockstep; the ground script finishes "
    "its flight and counts what it refused",
)
def test_plant_and_ground_sockets_survive_garbage(tmp_path: Path) -> None:
    with sitl(tmp_path) as stack:
        deadline = time.monotonic() + 30
        while not stack.stats.exists() and time.monotonic() < deadline:
            time.sleep(0.1)  # the FC writes its stats file once it is up
        stats = stack.wait_stats(lambda s: s["plant"]["peer"] is not None, timeout=60)
        plant_address = tuple(stats["plant"]["peer"])
        ground = subprocess.Popen(
            command("ams-ground", "tools.ground")
            + ["--connect", f"udpin:{HOST}:{stack.ground_ports[0]}", "--duration", "1",
               "--no-land", "--timeout", "30"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            assert ground.stdout is not None
            head = [ground.stdout.readline()]  # the script is up once it heard the vehicle
            while head[-1] and "vehicle 1/1" not in head[-1]:
                head.append(ground.stdout.readline())
            for _ in range(200):
                junk = os.urandom(64)
                stranger.sendto(junk, plant_address)
                stranger.sendto(junk, (HOST, stack.ground_ports[0]))
                time.sleep(0.002)
            rest, _ = ground.communicate(timeout=120)
            out = "".join(head) + rest
        finally:
            stranger.close()
            if ground.poll() is None:
                ground.kill()
                ground.wait()
        assert ground.returncode == 0, out
        assert int(re.search(r"rejected_input=(\d+)", out).group(1)) > 0
        steps = stack.read_stats()["lockstep_steps"]
    plant_out = (tmp_path / "plant_out.txt").read_text()
    errors = int(re.search(r"receive errors (\d+)", plant_out).group(1))
    assert errors >= 200 and steps > 0, plant_out
