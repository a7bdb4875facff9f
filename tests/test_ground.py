"""`ams-ground` end to end: the real `ams-fc` process, a fake plant thread, the ground
script as a subprocess, all over UDP on 127.0.0.1 on free ports (docs/fc_process.md).

The fake plant runs the lockstep as fast as the FC answers (not paced to real time), so
the ground script must follow the vehicle's clock to keep its stream rate in simulated time.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from ams_common.vehicle import VehicleParams
from mavlink_bridge import messages as mm
from mavlink_bridge.transport import UdpEndpoint
from tests.helpers import default_sigint, free_udp_ports, ignored_sigint
from tools.ground import (
    COMMAND_RETRY_S,
    GroundError,
    OffboardClient,
    VehicleFailsafeError,
    _fly_scenario,
)
from tools.scenario import load_scenario

HOST = "127.0.0.1"
STEP_US = 1000  # 1 ms lockstep step
HOVER_Z = 1.0  # m, NWU (scenario I starts here)
JOINTS = (0.349, 0.524)  # rad, about scenario I's 20°, 30°


def command(name: str, module: str) -> list[str]:
    """The installed script, else ``python -m module``."""
    exe = shutil.which(name)
    return [exe] if exe else [sys.executable, "-m", module]


class FakePlant(threading.Thread):
    """A vehicle hovering still: HIL_SENSOR every 1 ms step (IMU level, +g), magnetometer
    at 200 Hz, barometer at 100 Hz, ATT_POS_MOCAP at 100 Hz, ARM_ENC at 500 Hz."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.link = UdpEndpoint.client(HOST, port, system_id=1, component_id=51)
        self.stop = threading.Event()
        self.replies = 0

    def run(self) -> None:
        k = 0
        while not self.stop.is_set():
            k += 1
            t = k * STEP_US
            if k % 2 == 0:
                self.link.send(mm.encode_arm_encoders(t, JOINTS))
            if k % 10 == 0:
                self.link.send(mm.encode_att_pos_mocap(t, (0.0, 0.0, HOVER_Z), (1, 0, 0, 0)))
            extra: dict = {}
            if k % 5 == 0:
                extra["mag"] = (0.21, 0.0, -0.42)
            if k % 10 == 0:
                extra.update(
                    pressure_pa=95_500.0, pressure_alt_m=488.0 + HOVER_Z, temperature_c=15.0
                )
            self.link.send(
                mm.encode_hil_sensor(t, accel=(0.0, 0.0, 9.81), gyro=(0.0, 0.0, 0.0), **extra)
            )
            if self.link.wait_for("HIL_ACTUATOR_CONTROLS", timeout=1.0) is None:
                k -= 1  # the FC is not up yet: resend this step
                continue
            self.replies += 1
        self.link.close()


@pytest.fixture
def fc(tmp_path: Path):
    """An `ams-fc` with its fake plant; yields (ground port, stats path)."""
    plant_port, api, api_local, gcs, gcs_local = free_udp_ports(5)
    stats = tmp_path / "stats.json"
    args = f"--bind {HOST} --plant-port {plant_port}".split()
    args += ["--gcs", f"{HOST}:{api}@{api_local}", "--gcs", f"{HOST}:{gcs}@{gcs_local}"]
    args += ["--tlog", str(tmp_path / "fc.tlog"), "--stats", str(stats)]
    with (tmp_path / "fc_stderr.txt").open("w") as err:
        proc = subprocess.Popen(command("ams-fc", "ams_fc.mavlink_fc") + args, stderr=err)
    plant = FakePlant(plant_port)
    plant.start()
    try:
        yield api, stats
    finally:
        plant.stop.set()
        plant.join(timeout=5)
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def ground(*args: str, timeout: float = 50.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        command("ams-ground", "tools.ground") + list(args),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_no_vehicle_exits_1_with_a_clear_message() -> None:
    (port,) = free_udp_ports(1)
    t0 = time.monotonic()
    r = ground("--connect", f"udpin:{HOST}:{port}", "--timeout", "1")
    assert r.returncode == 1, r.stderr
    assert "error: timed out after 1 s waiting for the vehicle's HEARTBEAT" in r.stderr
    assert "Traceback" not in r.stderr
    assert time.monotonic() - t0 < 15


def test_bad_option_is_a_usage_error() -> None:
    r = ground("--rate-hz", "0")
    assert r.returncode == 2 and "--rate-hz must be positive" in r.stderr


def test_flies_scenario_offboard_on_the_vehicle_clock(fc: tuple[int, Path]) -> None:
    port, stats_path = fc
    rate_hz, duration = 50.0, 1.5
    r = ground(
        "--connect", f"udpin:{HOST}:{port}", "--scenario", "I", "--duration", str(duration),
        "--rate-hz", str(rate_hz), "--timeout", "20", "--no-land",
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert "armed" in r.stdout and "OFFBOARD accepted" in r.stdout
    summary = next(line for line in r.stdout.splitlines() if "summary:" in line)
    fields = dict(item.split("=") for item in summary.split("summary:")[1].split())
    setpoints = int(fields["setpoints"])
    assert float(fields["flown_s"]) >= duration
    start_ms, end_ms = (int(x) for x in fields["vehicle_ms"].split(".."))
    # One setpoint per 20 ms of *vehicle* time (pre-stream ≥ 0.5 s, then the flight).
    expected = (end_ms - start_ms) * 1e-3 * rate_hz
    assert 0.8 * expected <= setpoints <= expected + 2, (setpoints, expected)
    assert setpoints >= (0.5 + duration) * rate_hz * 0.8

    time.sleep(1.5)  # the stats file is rewritten every wall second
    stats = json.loads(stats_path.read_text())
    text = json.dumps(stats)
    assert "ARM_DISARM:ACCEPTED" in text and "DO_SET_MODE:ACCEPTED" in text
    assert stats["ground"]["rejected"] == {}, stats["ground"]["rejected"]


def test_lands_and_disarms(fc: tuple[int, Path]) -> None:
    """With landing: NAV_LAND accepted, ON_GROUND awaited (the fake plant is still, so the
    commander's land detector fires), disarmed, exit 0."""
    port, stats_path = fc
    r = ground(
        "--connect", f"udpin:{HOST}:{port}", "--duration", "0.3", "--timeout", "20",
        "--land-timeout", "30",
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    assert out.index("landing") < out.index("on the ground") < out.index("disarmed")
    time.sleep(1.5)
    stats = json.loads(stats_path.read_text())
    assert stats["ground"]["commands"].get("MAV_CMD_NAV_LAND:ACCEPTED") == 1
    assert stats["armed"] is False


@pytest.mark.parametrize("inherited", [default_sigint, ignored_sigint])
def test_sigint_exits_cleanly(inherited) -> None:
    """Ctrl-C stops it with status 130, also when started with SIGINT ignored (as a
    shell's background job is): the program installs its own handler."""
    (port,) = free_udp_ports(1)
    proc = subprocess.Popen(
        command("ams-ground", "tools.ground") + ["--connect", f"udpin:{HOST}:{port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=inherited,
    )
    try:
        assert proc.stdout is not None
        assert "waiting for the vehicle" in proc.stdout.readline()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err


@contextlib.contextmanager
def _client_of_a_fake_vehicle(
    serve: Callable[[mavutil.mavfile], None],
) -> Iterator[OffboardClient]:
    """An OffboardClient (scenario I) on a free port and a pymavlink "vehicle" sending to
    it; ``serve(vehicle)`` is called in a loop on a thread until the block ends."""
    (port,) = free_udp_ports(1)
    client = OffboardClient(
        f"udpin:{HOST}:{port}", load_scenario("I"), VehicleParams(), 50.0, 5.0, lambda _: None
    )
    vehicle = mavutil.mavlink_connection(
        f"udpout:{HOST}:{port}", source_system=1, source_component=1
    )
    done = threading.Event()

    def loop() -> None:
        while not done.is_set():
            serve(vehicle)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    try:
        yield client
    finally:
        done.set()
        thread.join(timeout=5.0)
        client.close()
        vehicle.close()


def test_an_unanswered_command_is_sent_again() -> None:
    """A COMMAND_LONG or its ACK lost on the way: the client sends it again after
    COMMAND_RETRY_S with ``confirmation`` counting up (as MAVSDK does), and takes the ACK."""
    confirmations: list[int] = []

    def serve(vehicle: mavutil.mavfile) -> None:  # answers only the second attempt
        vehicle.mav.heartbeat_send(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 0)
        msg = vehicle.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.1)
        if msg is not None:  # the first "was lost"
            confirmations.append(msg.confirmation)
            if msg.confirmation >= 1:
                vehicle.mav.command_ack_send(msg.command, mavlink2.MAV_RESULT_ACCEPTED)

    with _client_of_a_fake_vehicle(serve) as client:
        client.wait("a heartbeat", lambda: client.heartbeat, 5.0)
        t0 = time.monotonic()
        result = client.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        assert result == mavlink2.MAV_RESULT_ACCEPTED
        assert confirmations[:2] == [0, 1]
        assert time.monotonic() - t0 >= COMMAND_RETRY_S


@pytest.mark.parametrize(
    ("status", "raised"),
    [(mavlink2.MAV_STATE_CRITICAL, VehicleFailsafeError), (mavlink2.MAV_STATE_ACTIVE, GroundError)],
)
def test_leaving_offboard_while_critical_is_the_vehicles_failsafe_without_its_text(
    status: int, raised: type
) -> None:
    """The vehicle switches to LAND mid-flight and its failsafe's one STATUSTEXT was lost
    (a lossy link): the heartbeat's CRITICAL, which PX4 repeats while a failsafe acts,
    still names it the vehicle's failsafe (exit status 3, the flight's outcome); without
    it, leaving OFFBOARD is the script's error (exit status 1)."""
    land = (4 << 16) | (6 << 24)  # PX4 custom mode AUTO.LAND
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    clock = {"ms": 1000}

    def serve(vehicle: mavutil.mavfile) -> None:  # its clock, and LAND in every heartbeat
        clock["ms"] += 20
        vehicle.mav.attitude_send(clock["ms"], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        vehicle.mav.heartbeat_send(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, base, land, status
        )
        time.sleep(0.02)

    with _client_of_a_fake_vehicle(serve) as client:
        client.t_start_ms = 1000  # OFFBOARD was accepted at 1 s
        client.wait("the vehicle's clock", lambda: client.time_ms, 5.0)
        with pytest.raises(raised, match="left OFFBOARD") as info:
            _fly_scenario(client, 30.0)
        assert type(info.value) is raised  # (a VehicleFailsafeError is a GroundError too)
