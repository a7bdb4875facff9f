"""MAVLink 2 signing on the ground links (issue 5, part 5; docs/security.md).

Without a network: the verifier's verdicts (signed, unsigned, forged, replayed, a stale new
stream), PX4's unsigned exceptions, the key file's format and permissions, and that an
unauthenticated sender cannot take over a "latest" link. With real processes: an FC
started with ``--signing-key`` refuses and counts unsigned, forged and replayed commands,
obeys signed ones, and ``ams-ground`` with the key flies where it cannot without.
"""

from __future__ import annotations

import os
import re
import secrets
import subprocess
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from ams_fc.mavlink_fc import main as fc_main
from mavlink_bridge.signing import (
    SignatureVerifier,
    SigningPolicy,
    load_key,
    mavlink_timestamp,
    signing_state,
)
from mavlink_bridge.transport import UdpEndpoint
from tests.faults.catalog import fault
from tests.helpers import HOST, command, sitl

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
GROUND = (245, 190)


def packer(key: bytes | None, link_id: int = 0, wall_s: float | None = None) -> mavlink.MAVLink:
    """A sender's MAVLink object, signing with ``key`` (unsigned if None)."""
    mav = mavlink.MAVLink(None, *GROUND)
    if key is not None:
        mav.signing = signing_state(
            SigningPolicy(key), link_id, time.time() if wall_s is None else wall_s
        )
    return mav


def pack(msg: mavlink.MAVLink_message, mav: mavlink.MAVLink) -> bytes:
    data = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return data


def arm(value: float = 1.0, force: bool = False) -> mavlink.MAVLink_command_long_message:
    return mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, value, 21196 if force else 0, 0, 0, 0, 0, 0
    )


def write_key(path: Path, key: bytes) -> Path:
    path.write_text(key.hex() + "\n")
    path.chmod(0o600)
    return path


def verdict(verifier: SignatureVerifier, data: bytes) -> str:
    msg = mavlink.MAVLink(None).decode(bytearray(data))
    return verifier.check(msg)


# ---------------------------------------------------------------------------------------------
# Without a network
# ---------------------------------------------------------------------------------------------


@fault(
    "signed, unsigned, wrongly signed and replayed COMMAND_LONG ARM frames",
    "rejected",
    "only the first genuine frame passes; the others are told apart: unsigned, "
    "bad_signature, replayed",
)
def test_verifier_tells_refusals_apart() -> None:
    verifier = SignatureVerifier(SigningPolicy(KEY))
    signed = pack(arm(), packer(KEY))
    assert verdict(verifier, signed) == "authentic"
    assert verdict(verifier, signed) == "replayed"  # the same timestamp again
    assert verdict(verifier, pack(arm(), packer(None))) == "unsigned"
    assert verdict(verifier, pack(arm(), packer(OTHER_KEY))) == "bad_signature"
    old = pack(arm(), packer(KEY, link_id=3, wall_s=time.time() - 120))
    assert verdict(verifier, old) == "replayed"  # a new stream from two minutes ago


def test_px4_unsigned_exceptions_and_the_migration_mode() -> None:
    """RADIO_STATUS, ADSB_VEHICLE and COLLISION pass unsigned (PX4's list), HEARTBEAT does
    not; ``require=False`` accepts unsigned input but still refuses a forged signature."""
    strict = SignatureVerifier(SigningPolicy(KEY))
    radio = mavlink.MAVLink_radio_status_message(1, 1, 1, 1, 1, 1, 1)
    assert verdict(strict, pack(radio, packer(None))) == "unsigned_accepted"
    heartbeat = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    assert verdict(strict, pack(heartbeat, packer(None))) == "unsigned"
    lenient = SignatureVerifier(SigningPolicy(KEY, require=False))
    assert verdict(lenient, pack(arm(), packer(None))) == "unsigned_accepted"
    assert verdict(lenient, pack(arm(), packer(OTHER_KEY))) == "bad_signature"


@fault(
    "one forged frame with a signature timestamp an hour ahead",
    "rejected",
    "counted bad_signature; the genuine stream that follows is still accepted (pymavlink's "
    "own check would lock it out as replayed)",
)
def test_a_forged_future_timestamp_does_not_lock_the_stream_out() -> None:
    verifier = SignatureVerifier(SigningPolicy(KEY))
    assert verdict(verifier, pack(arm(), packer(KEY))) == "authentic"
    forged = pack(arm(), packer(OTHER_KEY, wall_s=time.time() + 3600))
    assert verdict(verifier, forged) == "bad_signature"
    assert verdict(verifier, pack(arm(), packer(KEY))) == "authentic"


@fault(
    "one byte of a signed COMMAND_LONG ARM frame altered (any byte, any bits)",
    "rejected",
    "never delivered; counted as a receive error (bad CRC, bad signature, malformed, …)",
)
@settings(max_examples=100, deadline=None)
@given(index=st.integers(0, 200), mask=st.integers(1, 255))
def test_no_altered_signed_frame_is_accepted(index: int, mask: int) -> None:
    """Any byte of a signed frame changed: refused (as bad CRC, bad signature, malformed…)
    by the endpoint, never delivered."""
    endpoint = UdpEndpoint((HOST, 0), peer_policy="latest", signing=SigningPolicy(KEY))
    try:
        data = bytearray(pack(arm(), packer(KEY)))
        data[index % len(data)] ^= mask
        assert endpoint.feed(bytes(data), (HOST, 9)) == []
        assert endpoint.stats.receive_errors >= 1 and endpoint.stats.messages_received == 0
    finally:
        endpoint.close()


@fault(
    "valid but unsigned MAVLink from a stranger on a signed 'latest' ground link",
    "rejected",
    "counted unsigned; the link keeps answering the keyed ground station",
)
def test_an_unkeyed_sender_cannot_capture_the_link() -> None:
    endpoint = UdpEndpoint((HOST, 0), peer_policy="latest", signing=SigningPolicy(KEY))
    try:
        heartbeat = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
        assert endpoint.feed(pack(heartbeat, packer(KEY)), (HOST, 1111))
        assert endpoint.feed(pack(heartbeat, packer(None)), (HOST, 6666)) == []
        radio = mavlink.MAVLink_radio_status_message(1, 1, 1, 1, 1, 1, 1)
        assert endpoint.feed(pack(radio, packer(None)), (HOST, 6666))  # delivered, but …
        assert endpoint.peer == (HOST, 1111)  # … only a signed message moves the peer
        assert (endpoint.stats.unsigned, endpoint.stats.unsigned_accepted) == (1, 1)
    finally:
        endpoint.close()


def test_outgoing_frames_are_signed_with_the_wall_clock() -> None:
    """The endpoint signs what it sends, stamped from the wall clock (not pymavlink's count
    from start-up), so a receiver's one-minute rule for new streams holds hours later."""
    sender = UdpEndpoint((HOST, 0), peer_policy="latest", signing=SigningPolicy(KEY))
    receiver = UdpEndpoint((HOST, 0), peer_policy="latest", signing=SigningPolicy(KEY))
    try:
        sender._packer.signing.timestamp = 0  # as if it had started long ago
        receiver.feed(pack(arm(), packer(KEY)), sender.local_address)  # sender = peer
        sender.feed(pack(arm(), packer(KEY)), receiver.local_address)
        assert sender.send(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3))
        (got,) = receiver.recv(timeout=2.0)
        stamp = int.from_bytes(bytes(got.get_msgbuf())[-12:-6], "little")
        assert abs(stamp - mavlink_timestamp(time.time())) < 5 * 100_000
        assert receiver.stats.messages_received == 2
    finally:
        sender.close()
        receiver.close()


@pytest.mark.parametrize(
    ("content", "mode", "message"),
    [
        ("00" * 31, 0o600, "64 hexadecimal digits"),
        ("zz" * 32, 0o600, "64 hexadecimal digits"),
        ("ab" * 32, 0o644, "readable by others"),
    ],
)
@fault(
    "a key file that is too short, not hexadecimal, or readable by others",
    "rejected",
    "refused with a reason naming the file; a 64-digit mode-600 file is read",
)
def test_bad_key_files_are_refused(tmp_path: Path, content: str, mode: int, message: str):
    path = tmp_path / "key"
    path.write_text(content)
    path.chmod(mode)
    with pytest.raises(ValueError, match=message):
        load_key(path)
    assert load_key(write_key(tmp_path / "good", KEY)) == KEY


def test_fc_refuses_a_bad_key_with_one_line(tmp_path: Path, capsys) -> None:
    """``ams-fc`` with a missing key file, or --allow-unsigned without a key: exit status
    2 and one line, before any socket is bound."""
    missing = tmp_path / "missing.key"
    tlog = str(tmp_path / "x.tlog")
    assert fc_main(["--tlog", tlog, "--bind", HOST, "--signing-key", str(missing)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ams-fc: error: signing key") and err.count("\n") == 1
    with pytest.raises(SystemExit) as exit_:
        fc_main(["--allow-unsigned"])
    assert exit_.value.code == 2


# ---------------------------------------------------------------------------------------------
# Real processes over UDP on 127.0.0.1
# ---------------------------------------------------------------------------------------------


class Client:
    """A pymavlink client on the FC's ground port that can sign or not, and capture frames."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:{HOST}:{port}", source_system=GROUND[0], source_component=GROUND[1]
        )
        if self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=30) is None:
            raise AssertionError("no HEARTBEAT from the FC")

    def sign_with(self, key: bytes) -> None:
        self.conn.setup_signing(key, sign_outgoing=True, link_id=0)
        self.conn.mav.signing.allow_unsigned_callback = lambda mav, msg_id: True

    def send(self, msg: mavlink.MAVLink_message) -> bytes:
        """Send ``msg`` (signed if set up) and return the frame's bytes, for replaying."""
        data = bytes(msg.pack(self.conn.mav))
        self.conn.mav.seq = (self.conn.mav.seq + 1) % 256
        self.conn.write(data)
        return data

    def ack(self, command_id: int, timeout: float) -> int | None:
        m = self.conn.recv_match(
            type="COMMAND_ACK", blocking=True, timeout=timeout,
            condition=f"COMMAND_ACK.command=={command_id}",
        )  # fmt: skip
        return None if m is None else m.result

    def counter(self, name: str, at_least: int, timeout: float = 15.0) -> int:
        """The FC's NAMED_VALUE_INT ``name`` once it reaches ``at_least`` (or the last)."""
        deadline, value = time.monotonic() + timeout, -1
        while value < at_least and time.monotonic() < deadline:
            m = self.conn.recv_match(type="NAMED_VALUE_INT", blocking=True, timeout=0.5)
            if m is not None and m.name == name:
                value = m.value
        return value

    def armed(self, timeout: float = 5.0) -> bool:
        """The armed flag of the next HEARTBEAT."""
        m = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout)
        assert m is not None, "no HEARTBEAT"
        return bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def close(self) -> None:
        self.conn.close()


def wait_ready(client: Client, timeout: float = 60.0) -> None:
    bit = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    m = client.conn.recv_match(
        type="SYS_STATUS", blocking=True, timeout=timeout,
        condition=f"SYS_STATUS.onboard_control_sensors_health & {bit}",
    )  # fmt: skip
    assert m is not None, "never ready to arm"


@fault(
    "with --signing-key: an unsigned ARM, a signed ARM, a forged ARM (other key) and a "
    "replayed ARM frame",
    "rejected",
    "unsigned, forged and replayed are refused without an answer and counted (RX_UNSIGN, "
    "RX_BADSIG, RX_REPLAY); the signed ARM is accepted and the FC's own frames are signed",
)
def test_unsigned_forged_and_replayed_commands_are_refused(tmp_path: Path) -> None:
    key_file = write_key(tmp_path / "fc.key", KEY)
    with sitl(tmp_path, fc_args=["--signing-key", str(key_file)]) as stack:
        client = Client(stack.ground_ports[0])
        try:
            wait_ready(client)
            code = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
            client.send(arm())  # unsigned
            assert client.ack(code, timeout=2.0) is None
            assert client.counter("RX_UNSIGN", 1) == 1 and not client.armed()

            client.sign_with(KEY)
            replay = client.send(arm())
            assert client.ack(code, timeout=10.0) == mavlink.MAV_RESULT_ACCEPTED
            hb = client.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
            assert hb._signed, "the FC signs what it sends"
            client.send(arm(0.0, force=True))
            assert client.ack(code, timeout=10.0) == mavlink.MAV_RESULT_ACCEPTED

            client.conn.write(replay)  # the ARM frame again: same timestamp
            forged = pack(arm(), packer(OTHER_KEY))
            client.conn.write(forged)
            assert client.ack(code, timeout=2.0) is None
            assert client.counter("RX_REPLAY", 1) == 1
            assert client.counter("RX_BADSIG", 1) == 1
            assert not client.armed()
        finally:
            client.close()
    stats = stack.read_stats()  # written at the FC's exit: the final counts
    link = next(iter(stats["ground"]["links"].values()))
    assert (link["unsigned"], link["bad_signature"], link["replayed"]) == (1, 1, 1)
    assert stats["ground"]["commands"] == {"MAV_CMD_COMPONENT_ARM_DISARM:ACCEPTED": 2}


@fault(
    "ams-ground without the key against an FC that requires signing, then with it",
    "failed_safe",
    "without the key arming is never answered and the script exits 1; with the key it "
    "arms, enters OFFBOARD and flies",
    data_lost="every unsigned command and setpoint of the unkeyed script",
)
def test_ground_script_flies_only_with_the_key(tmp_path: Path) -> None:
    key_file = write_key(tmp_path / "fc.key", KEY)
    with sitl(tmp_path, fc_args=["--signing-key", str(key_file)]) as stack:
        base = command("ams-ground", "tools.ground") + [
            "--connect", f"udpin:{HOST}:{stack.ground_ports[0]}", "--duration", "1",
            "--no-land",
        ]  # fmt: skip
        # Booted and ready to arm first, so that the unkeyed script's --timeout (wall
        # seconds per wait, the lockstep pair flying flat out meanwhile) need not cover the
        # boot: its waits before the ARM — a heartbeat (1 Hz of vehicle time), the 0.5 s
        # pre-stream — are paced by the flight, and 8 s holds them down to a real-time
        # factor of 1/8; the ARM's COMMAND_ACK, which never comes, then takes the 8 s.
        ready = Client(stack.ground_ports[0])
        try:
            wait_ready(ready)
        finally:
            ready.close()
        unkeyed = subprocess.run(
            [*base, "--timeout", "8"], capture_output=True, text=True, timeout=120
        )
        assert unkeyed.returncode == 1
        assert "timed out" in unkeyed.stderr and "COMMAND_ACK" in unkeyed.stderr
        keyed = subprocess.run(
            [*base, "--timeout", "30", "--signing-key", str(key_file)],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert keyed.returncode == 0, keyed.stdout + keyed.stderr
        assert "OFFBOARD accepted" in keyed.stdout
        assert int(re.search(r"rejected_input=(\d+)", keyed.stdout).group(1)) == 0
    counters = stack.read_stats()["counters"]  # written at the FC's exit
    assert counters["RX_UNSIGN"] > 0 and counters["RX_BADSIG"] == 0


def test_key_generation_recipe_makes_a_valid_key(tmp_path: Path) -> None:
    """docs/security.md's recipe: 32 random bytes as hex, mode 600."""
    path = tmp_path / "fc.key"
    path.write_text(secrets.token_hex(32) + "\n")
    os.chmod(path, 0o600)
    assert len(load_key(path)) == 32
