"""`ams-fc` is visible from its first second (ams_fc/boot.py, docs/fc_process.md).

The boot responder against PX4's identity and MAVLink's command rules; then a real
`ams-fc` on a cold numba cache (an empty ``NUMBA_CACHE_DIR``, as the first start after an
install): pymavlink hears HEARTBEAT (UNINIT) within 2 s of the process's start, an arming
command is answered TEMPORARILY_REJECTED with the reason, and a plant flooding the FC's
port meanwhile is drained, not queued.
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from ams_fc.boot import BootResponder
from ams_fc.commander import FlightMode
from mavlink_bridge.transport import UdpEndpoint, free_udp_ports
from tests.helpers import HOST, command, stop_process

HEARTBEAT_WITHIN_S = 2.0  # the bound, from the process's start
TIMEOUT_S = 10.0
BOOT_TIMEOUT_S = 900.0  # warm: seconds; a cold numba cache on a loaded machine: minutes


def _command(cmd: int, target: tuple[int, int] = (1, 1)) -> mavlink.MAVLink_message:
    msg = mavlink.MAVLink_command_long_message(*target, cmd, 0, 1.0, 0, 0, 0, 0, 0, 0)
    msg._header = mavlink.MAVLink_header(msg.id, srcSystem=255, srcComponent=190)
    return msg


def test_boot_heartbeat_is_px4s_identity_uninit_in_the_commanders_first_mode() -> None:
    hb = BootResponder().heartbeat()
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
    assert hb.system_status == mavlink.MAV_STATE_UNINIT  # PX4's until the commander is ready
    assert hb.custom_mode == FlightMode.POSCTL.px4_custom_mode
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert mavutil.mode_string_v10(hb) == "POSCTL"


def test_boot_refuses_commands_for_now_and_says_why_for_vehicle_actions() -> None:
    r = BootResponder()
    r.phase = "warming up"
    ack, text = r.answer(_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM))
    assert ack.get_type() == "COMMAND_ACK"
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert (ack.command, ack.target_system, ack.target_component) == (400, 255, 190)
    assert text.text == "Arming denied: booting (warming up)"
    (ack,) = r.answer(_command(mavlink.MAV_CMD_REQUEST_MESSAGE))  # acked, no words
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert r.answer(_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (2, 1))) == []  # another FC's
    assert r.answer(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)) == []
    assert r.refused == {"MAV_CMD_COMPONENT_ARM_DISARM": 1, "MAV_CMD_REQUEST_MESSAGE": 1}


def test_cold_start_heartbeats_within_2_s_refuses_arming_and_drains_the_plant(
    tmp_path: Path,
) -> None:
    plant_port, api, api_local = free_udp_ports(3)
    ground = mavutil.mavlink_connection(f"udpin:{HOST}:{api}", source_system=255)
    plant = UdpEndpoint.client(HOST, plant_port, system_id=1, component_id=51)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba_cache"))  # empty: cold
    args = ["--bind", HOST, "--plant-port", str(plant_port), "--gcs", f"{HOST}:{api}@{api_local}"]
    args += ["--tlog", str(tmp_path / "fc.tlog")]
    stderr = tmp_path / "fc_stderr.txt"
    try:
        with stderr.open("w") as err:
            started = time.monotonic()
            fc = subprocess.Popen(command("ams-fc", "ams_fc.boot") + args, stderr=err, env=env)
        try:
            hb = ground.recv_match(type="HEARTBEAT", blocking=True, timeout=TIMEOUT_S)
            heard_s = time.monotonic() - started
            assert hb is not None, "no HEARTBEAT"
            assert hb.system_status == mavlink.MAV_STATE_UNINIT
            # A free-running plant's burst (≈ 1 s of its traffic): drained, not queued.
            hil = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
            for _ in range(5000):
                plant.send(hil)
            arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
            ground.mav.command_long_send(1, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = ground.recv_match(type="COMMAND_ACK", blocking=True, timeout=TIMEOUT_S)
            text = ground.recv_match(type="STATUSTEXT", blocking=True, timeout=TIMEOUT_S)
            booting = "booted" not in stderr.read_text()
        finally:
            stop_process(fc)
    finally:
        ground.close()
        plant.close()
    print(f"ams-fc cold start: HEARTBEAT after {heard_s:.2f} s")
    assert heard_s < HEARTBEAT_WITHIN_S
    assert ack is not None and ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert text is not None and text.text.startswith("Arming denied: booting")
    assert booting, "the FC finished booting on a cold cache: the refusal tested nothing"


def test_boot_summary_counts_what_was_drained_and_refused(tmp_path: Path) -> None:
    """A warm start: the FC boots, then says what the boot beacon did (stderr) and serves
    on the same ports — the ground link's local port is the one the beacon had."""
    plant_port, api = free_udp_ports(2)
    ground = mavutil.mavlink_connection(f"udpin:{HOST}:{api}", source_system=255)
    plant = UdpEndpoint.client(HOST, plant_port, system_id=1, component_id=51)
    args = ["--bind", HOST, "--plant-port", str(plant_port), "--gcs", f"{HOST}:{api}"]
    args += ["--tlog", str(tmp_path / "fc.tlog")]
    stderr = tmp_path / "fc_stderr.txt"
    try:
        with stderr.open("w") as err:
            fc = subprocess.Popen(command("ams-fc", "ams_fc.boot") + args, stderr=err)
        try:
            hb = ground.recv_match(type="HEARTBEAT", blocking=True, timeout=TIMEOUT_S)
            assert hb is not None
            first_from = ground.last_address
            for _ in range(100):
                plant.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
            deadline = time.monotonic() + BOOT_TIMEOUT_S
            while "booted" not in stderr.read_text() and time.monotonic() < deadline:
                time.sleep(0.2)
            ready = ground.recv_match(
                type="HEARTBEAT",
                blocking=True,
                timeout=TIMEOUT_S,
                condition=f"HEARTBEAT.system_status=={mavlink.MAV_STATE_STANDBY}",
            )
            later_from = ground.last_address
        finally:
            stop_process(fc)
    finally:
        ground.close()
        plant.close()
    lines = [ln for ln in stderr.read_text().splitlines() if "booted in" in ln]
    assert lines, f"not booted within {BOOT_TIMEOUT_S} s"
    line = lines[0]
    assert "100 plant datagrams" in line, line
    assert ready is not None, "no STANDBY heartbeat after the boot"
    assert later_from == first_from  # the same local port before and after the hand-over
