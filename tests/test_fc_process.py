"""The `ams-fc` process end to end, over real UDP on 127.0.0.1 (docs/fc_process.md).

One FC process serves the module: a fake plant thread feeds it a vehicle hovering still
(lockstep, paced to real time so that the ground's wall-clock streams keep their rates in
simulated time) and a pymavlink ground client talks to it as MAVProxy or a script would.
Every port is a free one, passed on the command line, so the tests run beside a real SITL.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from ams_common.vehicle import VehicleParams
from ams_fc.commander import FlightMode
from ams_fc.firmware import Firmware
from ams_fc.gcs import (
    PX4_SITL_HOME,
    GroundLink,
    GroundProtocol,
    boot_ms_to_us,
    int32_from_param_float,
    offboard_setpoint,
    param_float_from_int32,
    stamped_time,
)
from ams_fc.topics import TrajectorySetpoint, VehicleState
from mavlink_bridge import messages as mm
from mavlink_bridge.errors import FieldError
from mavlink_bridge.transport import UdpEndpoint
from tests.helpers import default_sigint, free_udp_ports

HOST = "127.0.0.1"
STEP_US = 2000  # the fake plant's lockstep step: IMU at 500 Hz
HOVER_Z = 1.0  # m, NWU
JOINTS = (0.1, -0.2)  # rad
TIMEOUT = 10.0  # s, upper bound of every wait (they normally take well under a second)
BOOT_TIMEOUT = 900.0  # s: the FC heartbeats UNINIT while it loads (minutes on a cold cache)


def fc_command() -> list[str]:
    exe = shutil.which("ams-fc")
    return [exe] if exe else [sys.executable, "-m", "ams_fc.mavlink_fc"]


# ---------------------------------------------------------------------------------------------
# The fake plant and the ground client
# ---------------------------------------------------------------------------------------------


class FakePlant(threading.Thread):
    """A vehicle hovering still: level, specific force (0, 0, +g) FLU, constant mocap pose,
    constant encoders, the Earth field on the magnetometer, a barometer at 1 m."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.link = UdpEndpoint.client(HOST, port, system_id=1, component_id=51)
        self.stop = threading.Event()
        self.inject_nan_sensor = threading.Event()
        self.replies = 0
        self.last_time_us = 0  # time_usec of the last answer received
        self.mismatched_times = 0
        self.armed_replies = 0
        self.max_control = 0.0

    def run(self) -> None:
        k = 0
        start = time.monotonic()
        while not self.stop.is_set():
            k += 1
            t = k * STEP_US
            self.link.send(mm.encode_arm_encoders(t, JOINTS))
            if k % 5 == 0:  # motion capture 100 Hz
                self.link.send(mm.encode_att_pos_mocap(t, (0.0, 0.0, HOVER_Z), (1, 0, 0, 0)))
            self.link.send(self._sensor(k, t))
            reply = self.link.wait_for("HIL_ACTUATOR_CONTROLS", timeout=1.0)
            if reply is None:
                start = time.monotonic() - t * 1e-6  # the FC is not up yet: restart pacing
                continue
            self.replies += 1
            self.last_time_us = int(reply.time_usec)
            self.mismatched_times += int(reply.time_usec != t)
            if reply.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                self.armed_replies += 1
                self.max_control = max(self.max_control, max(reply.controls[:4]))
            ahead = start + t * 1e-6 - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
        self.link.close()

    def _sensor(self, k: int, t: int) -> mavlink.MAVLink_message:
        if self.inject_nan_sensor.is_set():
            self.inject_nan_sensor.clear()
            msg = mm.encode_hil_sensor(t, accel=(0.0, 0.0, 9.81), gyro=(0.0, 0.0, 0.0))
            msg.xacc = math.nan  # garbage the encoder would refuse to produce
            return msg
        extra: dict = {}
        if k % 5 == 0:
            extra["mag"] = (0.21, 0.0, -0.42)  # the estimator's default field, level, yaw 0
        if k % 10 == 0:
            extra.update(pressure_pa=95_500.0, pressure_alt_m=488.0 + HOVER_Z, temperature_c=15.0)
        return mm.encode_hil_sensor(t, accel=(0.0, 0.0, 9.81), gyro=(0.0, 0.0, 0.0), **extra)


class Ground:
    """A pymavlink client listening where the FC sends (like MAVSDK on udpin://:14540)."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:{HOST}:{port}", source_system=245, source_component=190
        )
        self.texts: list[str] = []

    def next(
        self,
        types: str | list[str],
        timeout: float = TIMEOUT,
        where: Callable[[object], bool] = lambda m: True,
    ) -> object:
        """The next message of ``types`` satisfying ``where``; STATUSTEXTs are collected."""
        wanted = {types} if isinstance(types, str) else set(types)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            if m.get_type() in wanted and where(m):
                return m
        raise AssertionError(f"no {sorted(wanted)} within {timeout} s")

    def command(self, command: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        ack = self.next("COMMAND_ACK", where=lambda m: m.command == command)
        return ack.result

    def setpoint(
        self,
        type_mask: int,
        x: float = 0.0,
        y: float = 0.0,
        z: float = -HOVER_Z,
        vx: float = 0.0,
        frame: int = mavlink.MAV_FRAME_LOCAL_NED,
    ) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, frame, type_mask, x, y, z, vx, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        )

    def param_set(self, name: str, value: float, ptype: int) -> None:
        self.conn.mav.param_set_send(1, 1, name.encode(), value, ptype)


POSITION_ONLY = 0x0DF8  # use x, y, z; ignore velocity, acceleration, yaw, yaw rate


class FcUnderTest:
    """An `ams-fc` process on free ports, with the fake plant and two ground clients."""

    def __init__(self, tmp: Path, *, plant: bool = True) -> None:
        plant_port, api, api_local, gcs, gcs_local = free_udp_ports(5)
        self.tlog = tmp / "fc.tlog"
        self.stats = tmp / "stats.json"
        self.ready = tmp / "ready.json"
        self.ports = {"plant": plant_port, "api": api_local, "gcs": gcs_local}
        self.stderr_path = tmp / "stderr.txt"
        args = f"--bind {HOST} --plant-port {plant_port} --mass-error -0.2".split()
        args += ["--gcs", f"{HOST}:{api}@{api_local}", "--gcs", f"{HOST}:{gcs}@{gcs_local}"]
        args += [
            "--tlog",
            str(self.tlog),
            "--stats",
            str(self.stats),
            "--ready-file",
            str(self.ready),
        ]
        with self.stderr_path.open("w") as err:  # a file, not a pipe: it cannot fill up
            self.proc = subprocess.Popen(fc_command() + args, stderr=err, preexec_fn=default_sigint)
        self.ground = Ground(api)
        self.gcs = Ground(gcs)
        self.plant = FakePlant(plant_port)
        if plant:
            self.plant.start()

    @property
    def stderr(self) -> str:
        return self.stderr_path.read_text()

    def wait_booted(self) -> None:
        """The boot is over: a HEARTBEAT past UNINIT (the boot itself: tests/test_boot.py)."""
        booted = lambda m: m.system_status != mavlink.MAV_STATE_UNINIT  # noqa: E731
        self.ground.next("HEARTBEAT", timeout=BOOT_TIMEOUT, where=booted)

    def wait_ready_to_arm(self) -> None:
        """SYS_STATUS says the pre-arm check passes (the estimate is healthy), as QGC shows."""
        bit = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        self.ground.next("SYS_STATUS", where=lambda m: m.onboard_control_sensors_health & bit)

    def close(self) -> None:
        self.plant.stop.set()
        if self.plant.is_alive():
            self.plant.join(timeout=5)
        else:
            self.plant.link.close()
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        self.ground.conn.close()
        self.gcs.conn.close()


@pytest.fixture(scope="module")
def fc(tmp_path_factory: pytest.TempPathFactory):
    under_test = FcUnderTest(tmp_path_factory.mktemp("fc"))
    try:
        under_test.wait_booted()
        yield under_test
    finally:
        under_test.close()


# ---------------------------------------------------------------------------------------------
# Tests
# ---------------------------------------------------------------------------------------------


def test_cli_help_and_one_line_errors(tmp_path: Path) -> None:
    ok = subprocess.run(fc_command() + ["--help"], capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and "--plant-port" in ok.stdout
    bad_params = tmp_path / "p.toml"
    bad_params.write_text("NO_SUCH_PARAM = 1.0\n")
    for args, needle in (
        (["--gcs", "nohostport"], "--gcs"),
        (["--home", "91,0,0"], "--home"),
        (["--param-file", str(bad_params)], "NO_SUCH_PARAM: unknown parameter"),
        (["--param-file", str(tmp_path / "missing.toml")], "--param-file"),
    ):
        r = subprocess.run(fc_command() + args, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        assert r.stderr.count("\n") == 1 and needle in r.stderr, (args, r.stderr)


def test_the_ready_file_names_the_process_and_its_ports(fc: FcUnderTest) -> None:
    """A launcher waits for this file, not for a line in the log (ams_common/cli.py)."""
    from ams_common.cli import READY_KEYS, read_ready_file

    ready = read_ready_file(fc.ready)
    assert ready is not None and set(ready) == set(READY_KEYS)
    assert ready["program"] == "ams-fc" and ready["pid"] == fc.proc.pid
    ports = sorted(int(a.rsplit(":", 1)[1]) for a in ready["addresses"].values())
    assert ports == sorted(fc.ports.values()), ready
    assert ready["addresses"]["plant"] == f"{HOST}:{fc.ports['plant']}"


def test_heartbeat_identity_like_px4(fc: FcUnderTest) -> None:
    for client in (fc.ground, fc.gcs):
        # Past the boot (UNINIT while the firmware loads, tests/test_boot.py): the vehicle.
        hb = client.next("HEARTBEAT", where=lambda m: m.system_status != mavlink.MAV_STATE_UNINIT)
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        assert hb.type == mavlink.MAV_TYPE_QUADROTOR
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        main, sub = (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF
        assert (main, sub) == (3, 0)  # POSCTL
        assert hb.system_status == mavlink.MAV_STATE_STANDBY
        # pymavlink's own PX4 mode table reads it as PX4's position mode.
        assert mavutil.mode_string_v10(hb) == "POSCTL"


def test_lockstep_answers_every_step_with_its_time(fc: FcUnderTest) -> None:
    for _ in range(20):  # telemetry flows (50 Hz): the plant is being served
        fc.ground.next("ATTITUDE")
    assert fc.plant.replies > 10
    assert fc.plant.mismatched_times == 0
    att = fc.ground.next("ATTITUDE")
    assert abs(att.roll) < 0.05 and abs(att.pitch) < 0.05
    pos = fc.ground.next("LOCAL_POSITION_NED")
    assert pos.z == pytest.approx(-HOVER_Z, abs=0.1)


def test_unknown_command_is_unsupported(fc: FcUnderTest) -> None:
    assert fc.ground.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1.0) == (
        mavlink.MAV_RESULT_UNSUPPORTED
    )
    assert fc.ground.command(31010) == mavlink.MAV_RESULT_UNSUPPORTED  # MAV_CMD_USER_1


def test_autopilot_version_on_request(fc: FcUnderTest) -> None:
    result = fc.ground.command(
        mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
    )
    assert result == mavlink.MAV_RESULT_ACCEPTED
    version = fc.ground.next("AUTOPILOT_VERSION")
    caps = version.capabilities
    assert caps & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert caps & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not caps & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST


def test_parameter_list_set_and_read_back(fc: FcUnderTest) -> None:
    g = fc.ground
    g.conn.mav.param_request_list_send(1, 1)
    values: dict[int, object] = {}
    count = None
    while count is None or len(values) < count:
        pv = g.next("PARAM_VALUE")
        count = pv.param_count
        values[pv.param_index] = pv
    assert sorted(values) == list(range(count)) and count > 100
    by_name = {v.param_id: v for v in values.values()}
    assert by_name["COM_LND_SPD"].param_type == mavlink.MAV_PARAM_TYPE_REAL32
    assert by_name["COM_LND_SPD"].param_value == pytest.approx(0.5)
    bits = by_name["EKF_ARM_ENC_BIT"]
    assert bits.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert int32_from_param_float(bits.param_value) == 12  # bytewise, as PX4

    # A float: set, echo, read back by name.
    g.param_set("COM_LND_SPD", 0.7, mavlink.MAV_PARAM_TYPE_REAL32)
    echo = g.next("PARAM_VALUE", where=lambda m: m.param_id == "COM_LND_SPD")
    assert echo.param_value == pytest.approx(0.7)
    g.conn.mav.param_request_read_send(1, 1, b"COM_LND_SPD", -1)
    assert g.next("PARAM_VALUE", where=lambda m: m.param_id == "COM_LND_SPD").param_value == (
        pytest.approx(0.7)
    )
    # An enum as INT32, bytewise; read back by index.
    g.param_set("MRAC_ATT", param_float_from_int32(1), mavlink.MAV_PARAM_TYPE_INT32)
    echo = g.next("PARAM_VALUE", where=lambda m: m.param_id == "MRAC_ATT")
    assert int32_from_param_float(echo.param_value) == 1
    g.conn.mav.param_request_read_send(1, 1, b"", echo.param_index)
    again = g.next("PARAM_VALUE", where=lambda m: m.param_id == "MRAC_ATT")
    assert int32_from_param_float(again.param_value) == 1
    # A refused value: the unchanged value comes back, the reason as STATUSTEXT.
    g.param_set("COM_LND_SPD", -1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    echo = g.next("PARAM_VALUE", where=lambda m: m.param_id == "COM_LND_SPD")
    assert echo.param_value == pytest.approx(0.7)
    g.next("STATUSTEXT", where=lambda m: "COM_LND_SPD" in m.text)
    for name, value, ptype in (
        ("COM_LND_SPD", 0.5, mavlink.MAV_PARAM_TYPE_REAL32),
        ("MRAC_ATT", param_float_from_int32(0), mavlink.MAV_PARAM_TYPE_INT32),
    ):
        g.param_set(name, value, ptype)
        g.next("PARAM_VALUE", where=lambda m, n=name: m.param_id == n)


def test_arm_offboard_and_setpoint_rules(fc: FcUnderTest) -> None:
    g = fc.ground
    fc.wait_ready_to_arm()
    # Offboard needs the stream first (PX4's rule).
    set_mode = mavlink.MAV_CMD_DO_SET_MODE
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert g.command(set_mode, custom, 6, 0) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mavlink.MAV_RESULT_ACCEPTED
    g.next("HEARTBEAT", where=lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    stop = threading.Event()

    def stream() -> None:  # 10 Hz position setpoints (NaN in ignored fields is legal)
        while not stop.is_set():
            g.conn.mav.set_position_target_local_ned_send(
                0,
                1,
                1,
                mavlink.MAV_FRAME_LOCAL_NED,
                POSITION_ONLY,
                0.0,
                0.0,
                -HOVER_Z - 1.0,  # 1 m up: asks for the take-off (commander's take-off handling)
                math.nan,
                math.nan,
                math.nan,
                math.nan,
                math.nan,
                math.nan,
                0.0,
                math.nan,
            )
            time.sleep(0.1)

    streamer = threading.Thread(target=stream, daemon=True)
    streamer.start()
    try:
        time.sleep(0.6)
        assert g.command(set_mode, custom, 6, 0) == mavlink.MAV_RESULT_ACCEPTED
        hb = g.next("HEARTBEAT", where=lambda m: (m.custom_mode >> 16) & 0xFF == 6)
        assert hb.system_status == mavlink.MAV_STATE_ACTIVE
        assert mavutil.mode_string_v10(hb) == "OFFBOARD"
        # A NaN in a used field: rejected, counted, said.
        g.setpoint(POSITION_ONLY, x=math.nan)
        g.next("STATUSTEXT", where=lambda m: "rejected" in m.text)
        # The arm's joint reference joins the stream (ARM_SP), the FC reports it (ARM_STATE).
        g.conn.mav.send(mm.encode_arm_setpoint(0, (0.3, 0.4), (0.0, 0.0), (0.0, 0.0)))
        state = g.next(
            "DEBUG_FLOAT_ARRAY",
            where=lambda m: m.name == "ARM_STATE" and abs(m.data[4] - 0.3) < 1e-6,
        )
        assert mm.decode_arm_state(state).angles_setpoint[1] == pytest.approx(0.4)
        # Velocity only (PX4's mask 0x0DC7) in the body frame is fine.
        g.setpoint(0x0DC7, vx=0.2, frame=mavlink.MAV_FRAME_BODY_NED)
        deadline = time.monotonic() + TIMEOUT  # the rotors spool up (1 s), then lift
        while fc.plant.max_control <= 0.3 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        stop.set()
        streamer.join()
    assert fc.plant.armed_replies > 0 and fc.plant.max_control > 0.3  # motors at hover
    assert g.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    hb = g.next("HEARTBEAT", where=lambda m: m.custom_mode == (4 << 16) | (6 << 24))
    assert mavutil.mode_string_v10(hb) == "LAND"
    disarm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    assert g.command(disarm, 0.0, 21196) == mavlink.MAV_RESULT_ACCEPTED  # forced
    g.next("HEARTBEAT", where=lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert any("Armed" in t for t in g.texts)


def test_shutdown_keeps_logs_and_counts(fc: FcUnderTest) -> None:
    assert fc.ground.command(31011) == mavlink.MAV_RESULT_UNSUPPORTED  # MAV_CMD_USER_2
    fc.ground.setpoint(POSITION_ONLY, z=math.inf)  # a rejected setpoint
    fc.plant.inject_nan_sensor.set()  # and a rejected HIL_SENSOR
    deadline = time.monotonic() + TIMEOUT
    while fc.plant.inject_nan_sensor.is_set() and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.3)  # a few more lockstep steps
    replies = fc.plant.replies
    fc.proc.send_signal(signal.SIGTERM)
    assert fc.proc.wait(timeout=10) == 0
    assert "Traceback" not in fc.stderr, fc.stderr
    assert fc.plant.replies >= replies  # the plant was answered to the end

    stats = json.loads(fc.stats.read_text())
    ground = stats["ground"]
    assert ground["rejected"]["SET_POSITION_TARGET_LOCAL_NED.z:not_finite"] == 1
    assert stats["plant"]["rejected"]["HIL_SENSOR.xacc:not_finite"] == 1
    assert ground["commands"]["MAV_CMD_USER_2:UNSUPPORTED"] == 1
    assert stats["lockstep_steps"] > 100 and stats["firmware_exceptions"] == 0

    tool = shutil.which("mavlogdump.py")
    cmd = [tool] if tool else [sys.executable, "-m", "pymavlink.tools.mavlogdump"]
    dump = subprocess.run(
        cmd + ["--types", "HEARTBEAT,COMMAND_LONG,COMMAND_ACK", str(fc.tlog)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert dump.returncode == 0, dump.stderr
    lines = dump.stdout.splitlines()
    assert any("HEARTBEAT" in ln and "autopilot : 12" in ln for ln in lines)  # FC → ground
    assert any("COMMAND_LONG" in ln for ln in lines)  # ground → FC, logged
    assert any("COMMAND_ACK" in ln for ln in lines)  # FC → ground, logged


def test_without_plant_the_ground_is_served_on_the_wall_clock(tmp_path: Path) -> None:
    fc = FcUnderTest(tmp_path, plant=False)
    try:
        fc.wait_booted()
        hb = fc.ground.next("HEARTBEAT")
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        fc.ground.next("SYS_STATUS")
        arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        assert fc.ground.command(arm, 1.0) == mavlink.MAV_RESULT_DENIED  # pre-arm: no estimate
        fc.ground.next("STATUSTEXT", where=lambda m: "Arming denied" in m.text)
        fc.proc.send_signal(signal.SIGINT)
        assert fc.proc.wait(timeout=10) == 0
        assert "Traceback" not in fc.stderr
    finally:
        fc.close()


# ---------------------------------------------------------------------------------------------
# The ground protocol in process (no subprocess: exact and fast)
# ---------------------------------------------------------------------------------------------

LOCAL = mavlink.MAV_FRAME_LOCAL_NED
VELOCITY_ONLY = 0x0DC7
POS_VEL = 0x0DC0


def _target(mask: int, frame: int = LOCAL, **fields: float) -> mavlink.MAVLink_message:
    names = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")
    values = dict.fromkeys(names, 0.0) | fields
    return mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, **values)


_JOINTS = (np.zeros(2), np.zeros(2), np.zeros(2))


def _hover_state(yaw: float = 0.0) -> VehicleState:
    return VehicleState(
        t_us=0,
        position=np.array([1.0, 2.0, 3.0]),
        velocity=np.zeros(3),
        euler=np.array([0.0, 0.0, yaw]),
        euler_rates=np.zeros(3),
        omega_body=np.zeros(3),
        joint_angles=np.zeros(2),
        joint_rates=np.zeros(2),
    )


@given(
    now_ms=st.integers(0, 2**33), age_ms=st.integers(-2000, 2000), max_age_ms=st.integers(0, 1000)
)
def test_a_stamp_in_the_vehicle_clock_is_the_setpoints_time_within_its_bound(
    now_ms: int, age_ms: int, max_age_ms: int
) -> None:
    """The stamp is the setpoint's time when 0 ≤ age ≤ COM_OF_STAM_MX (uint32 ms on the
    wire, so modulo 2³²) and after boot; else the arrival, as PX4 flies every setpoint."""
    now_us = now_ms * 1000 + 437  # between two ms
    stamp_us = boot_ms_to_us((now_ms - age_ms) % 2**32, now_us)
    t = stamped_time(stamp_us, now_us, max_age_ms * 1e-3)
    if 0 <= age_ms <= now_ms and age_ms * 1000 + 437 <= max_age_ms * 1000:
        assert t == (now_ms - age_ms) * 1000
    else:
        assert t == now_us


def test_a_stamped_setpoint_is_flown_along_its_trajectory_from_its_stamp(inproc) -> None:
    """A setpoint 40 ms old on arrival (the ground link's delay) is the setpoint of its
    stamp: carried to now along its velocity and acceleration it is where the reference
    is now; with the stamp bound at 0 (PX4's reading) it is flown 40 ms late."""
    fw = inproc.fw
    fw.advance_to(2_000_000)
    r0, v, a = 1.0, 0.5, 0.2  # north: the reference at the stamp, NED
    msg = _target(POS_VEL & ~0x01C0, x=r0, vx=v, afx=a)  # position, velocity, acceleration
    msg.time_boot_ms = 1960
    inproc.exchange(msg)
    sp = fw.commander.latest_offboard_setpoint
    assert sp.t_us == 1_960_000
    assert sp.at(2_000_000).position[0] == pytest.approx(r0 + v * 0.04 + 0.5 * a * 0.04**2)
    fw.params.set("COM_OF_STAM_MX", 0.0)
    msg.time_boot_ms = 1970  # newer, accepted; flown from its arrival
    inproc.exchange(msg)
    sp = fw.commander.latest_offboard_setpoint
    assert sp.t_us == 2_000_000 and sp.at(2_000_000).position[0] == pytest.approx(r0)


def test_a_stamped_stream_is_carried_along_its_estimated_jerk(inproc) -> None:
    """Setpoints of r̈ = r⃛ t, stamped 20 ms apart and 40 ms old on arrival: from the third
    the setpoint carries the stream's jerk (ams_fc/gcs/jerk.py; NED on the wire, NWU in
    the firmware); flown from their arrival (COM_OF_STAM_MX = 0, PX4's reading) none."""
    fw = inproc.fw
    jerk_ned = (0.3, -0.2, 0.1)
    for max_age, expect in ((0.1, (0.3, 0.2, -0.1)), (0.0, (0.0, 0.0, 0.0))):
        fw.params.set("COM_OF_STAM_MX", max_age)
        start = fw.scheduler.now_us // 1000 + 100
        for k in range(3):
            t_ms = start + 20 * k
            fw.advance_to((t_ms + 40) * 1000)
            acc = {f"af{ax}": j * t_ms * 1e-3 for ax, j in zip("xyz", jerk_ned, strict=True)}
            msg = _target(POS_VEL & ~0x01C0, x=1.0, **acc)
            msg.time_boot_ms = t_ms
            inproc.exchange(msg)
        sp = fw.commander.latest_offboard_setpoint
        assert sp.jerk == pytest.approx(expect, abs=1e-6), max_age


def test_arm_state_reports_the_joint_reference_flown_now(inproc) -> None:
    """ARM_STATE's ζ_d is the reference the inner loop flies at the sample's time: the
    latest setpoint carried along its joint rates, not the value it arrived with."""
    fw = inproc.fw
    fw.advance_to(1_000_000)
    rates = np.array([0.5, -0.25])
    sp = TrajectorySetpoint(
        1_000_000, np.zeros(3), np.zeros(3), np.zeros(3), 0.0, np.array([0.2, 0.4]), rates,
        np.zeros(2),
    )  # fmt: skip
    fw.topics.trajectory_setpoint.publish(sp)  # as the commander publishes what it flies
    stream = inproc.protocol.telemetry.streams[mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY]
    msg = inproc.protocol.telemetry.build(stream, 1_100_000)
    reported = mm.decode_arm_state(msg).angles_setpoint
    assert reported == pytest.approx([0.2 + 0.5 * 0.1, 0.4 - 0.25 * 0.1], abs=1e-6)


def test_setpoint_type_masks_as_px4_reads_them() -> None:
    state = _hover_state()
    # Position only: NED → NWU, velocity and acceleration zero.
    sp = offboard_setpoint(
        _target(POSITION_ONLY, x=1, y=2, z=-3, vx=math.nan), 0, state, None, _JOINTS
    )
    assert sp.position.tolist() == [1.0, -2.0, 3.0] and not sp.velocity.any()
    # Velocity only: the reference starts at the estimate and moves with the velocity.
    msg = _target(VELOCITY_ONLY, x=math.nan, vx=1.0, vy=0.5, vz=-0.2)
    first = offboard_setpoint(msg, 0, state, None, _JOINTS)
    assert first.position.tolist() == [1.0, 2.0, 3.0]
    assert first.velocity.tolist() == [1.0, -0.5, 0.2]
    later = offboard_setpoint(msg, 100_000, state, first, _JOINTS)
    assert later.position == pytest.approx([1.1, 1.95, 3.02])
    # Position + velocity + acceleration feed-forward; yaw used (ψ_NWU = −ψ_NED).
    sp = offboard_setpoint(_target(0x0800, z=-2, vz=-1, afz=-0.5, yaw=0.3), 0, state, None, _JOINTS)
    assert sp.position[2] == 2.0 and sp.velocity[2] == 1.0 and sp.acceleration[2] == 0.5
    assert sp.yaw == pytest.approx(-0.3)
    # Yaw ignored, yaw rate used: the previous heading turns at the rate.
    prev = dataclasses.replace(sp, yaw=0.0)
    turned = offboard_setpoint(
        _target(POSITION_ONLY & ~_YAW_RATE_BIT | _YAW_BIT, yaw_rate=0.5),
        200_000,
        state,
        prev,
        _JOINTS,
    )
    assert turned.yaw == pytest.approx(-0.1)
    # Yaw and yaw rate ignored: the heading is held.
    held = offboard_setpoint(_target(POSITION_ONLY | _YAW_BIT), 0, _hover_state(0.7), None, _JOINTS)
    assert held.yaw == pytest.approx(0.7)
    # Body frame: velocities turn with the heading (x forward at ψ = 90° NWU is west = +y).
    body = offboard_setpoint(
        _target(VELOCITY_ONLY, frame=mavlink.MAV_FRAME_BODY_NED, vx=1.0),
        0,
        _hover_state(math.pi / 2),
        None,
        _JOINTS,
    )
    assert body.velocity == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)


@pytest.mark.parametrize(
    ("message", "field", "reason"),
    [
        (_target(POSITION_ONLY, x=math.nan), "SET_POSITION_TARGET_LOCAL_NED.x", "not_finite"),
        (_target(POS_VEL, vy=math.inf), "SET_POSITION_TARGET_LOCAL_NED.vy", "not_finite"),
        (_target(POSITION_ONLY, z=-2e5), "SET_POSITION_TARGET_LOCAL_NED.z", "out_of_range"),
        (_target(0x0C3F), "SET_POSITION_TARGET_LOCAL_NED.type_mask", "unsupported"),  # accel only
        (_target(POSITION_ONLY | 512), "SET_POSITION_TARGET_LOCAL_NED.type_mask", "unsupported"),
        (
            _target(POSITION_ONLY, frame=mavlink.MAV_FRAME_GLOBAL_INT),
            "SET_POSITION_TARGET_LOCAL_NED.coordinate_frame",
            "unsupported",
        ),
        (
            _target(POSITION_ONLY, frame=mavlink.MAV_FRAME_BODY_NED),
            "SET_POSITION_TARGET_LOCAL_NED.x",
            "unsupported",
        ),
    ],
)
def test_bad_setpoints_are_refused_with_field_and_reason(message, field, reason) -> None:
    with pytest.raises(FieldError) as err:
        offboard_setpoint(message, 0, _hover_state(), None, _JOINTS)
    assert (err.value.field, err.value.reason) == (field, reason)


_YAW_BIT = 1024
_YAW_RATE_BIT = 2048


class _InProcess:
    """A GroundProtocol on one loopback link, driven by hand (no scheduler, no plant)."""

    def __init__(self) -> None:
        self.fw = Firmware(VehicleParams())
        self.fw.reset(0)
        self.fc_end = UdpEndpoint((HOST, 0), peer_policy="latest")
        self.ground = UdpEndpoint(
            (HOST, 0),
            self.fc_end.local_address,
            peer_policy="fixed",
            system_id=245,
            component_id=190,
        )
        self.link = GroundLink("test", self.fc_end)
        self.protocol = GroundProtocol(self.fw, [self.link], PX4_SITL_HOME)
        self.protocol.install()

    def exchange(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        self.ground.send(msg)
        for m in self.fc_end.recv(timeout=1.0):
            self.protocol.handle(self.link, m)
        self.protocol.service()
        return self.replies()

    def replies(self) -> list[mavlink.MAVLink_message]:
        out: list[mavlink.MAVLink_message] = []
        while batch := self.ground.recv(timeout=0.05):
            out += batch
        return out

    def close(self) -> None:
        self.fc_end.close()
        self.ground.close()


@pytest.fixture
def inproc():
    harness = _InProcess()
    yield harness
    harness.close()


def test_statustext_chunks_long_texts(inproc: _InProcess) -> None:
    inproc.ground.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))  # become the peer
    inproc.fc_end.recv(timeout=1.0)
    inproc.protocol.statustext("é≤" + "x" * 118, mavlink.MAV_SEVERITY_INFO)
    chunks = [m for m in inproc.replies() if m.get_type() == "STATUSTEXT"]
    assert [c.chunk_seq for c in chunks] == [0, 1, 2] and len({c.id for c in chunks}) == 1
    assert chunks[0].id != 0 and "".join(c.text for c in chunks) == "e<=" + "x" * 118
    inproc.protocol.statustext("y" * 100, mavlink.MAV_SEVERITY_INFO)  # exactly 2 × 50 bytes
    chunks = [m for m in inproc.replies() if m.get_type() == "STATUSTEXT"]
    assert [len(c.text) for c in chunks] == [50, 50, 0]  # an empty chunk ends it


def test_commands_acked_for_command_int_and_set_mode(inproc: _InProcess) -> None:
    cmd = mavlink.MAVLink_command_int_message(
        1, 1, 0, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0, 0.0
    )
    acks = [m for m in inproc.exchange(cmd) if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in acks] == [(mavlink.MAV_CMD_NAV_LAND, 0)]
    assert (acks[0].target_system, acks[0].target_component) == (245, 190)
    # SET_MODE (the message) gets the DO_SET_MODE ACK, as PX4 converts it.
    offboard = mavlink.MAVLink_set_mode_message(1, 1, 6 << 16)
    acks = [m for m in inproc.exchange(offboard) if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in acks] == [
        (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
    ]
    unknown_mode = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0
    )
    acks = [m for m in inproc.exchange(unknown_mode) if m.get_type() == "COMMAND_ACK"]
    assert acks[0].result == mavlink.MAV_RESULT_DENIED  # ALTCTL: not a mode of this FC
    other = mavlink.MAVLink_command_long_message(
        7, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0
    )
    assert not [m for m in inproc.exchange(other) if m.get_type() == "COMMAND_ACK"]


def test_message_interval_per_link(inproc: _InProcess) -> None:
    status = mavlink.MAVLINK_MSG_ID_SYS_STATUS
    set_interval = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, status, 100_000, 0, 0, 0, 0, 0
    )
    assert inproc.exchange(set_interval)[0].result == mavlink.MAV_RESULT_ACCEPTED
    inproc.fw.advance_to(1_000_000 - 1)
    got = [m for m in inproc.replies() if m.get_type() == "SYS_STATUS"]
    assert len(got) == 10  # 10 Hz instead of 1 Hz
    off = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, status, -1, 0, 0, 0, 0, 0
    )
    inproc.exchange(off)
    inproc.fw.advance_to(2_000_000)
    assert not [m for m in inproc.replies() if m.get_type() == "SYS_STATUS"]
    get = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0, status, 0, 0, 0, 0, 0, 0
    )
    interval = [m for m in inproc.exchange(get) if m.get_type() == "MESSAGE_INTERVAL"]
    assert interval[0].interval_us == -1
    bad = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 9999, 1000, 0, 0, 0, 0, 0
    )
    assert inproc.exchange(bad)[0].result == mavlink.MAV_RESULT_DENIED


def test_param_set_refusals_leave_the_value(inproc: _InProcess) -> None:
    store = inproc.fw.params
    cases = [
        ("COM_LND_SPD", param_float_from_int32(3), mavlink.MAV_PARAM_TYPE_INT32, "type mismatch"),
        ("EKF_ARM_ENC_BIT", 12.5, mavlink.MAV_PARAM_TYPE_REAL32, "integer"),
        ("SYS_OUTPUT", param_float_from_int32(1), mavlink.MAV_PARAM_TYPE_INT32, "wrench"),
        ("COM_LND_SPD", math.nan, mavlink.MAV_PARAM_TYPE_REAL32, "finite"),
        ("COM_LND_SPD", 5.0, mavlink.MAV_PARAM_TYPE_REAL32, "above the maximum"),  # range
    ]
    for name, value, ptype, why in cases:
        before = store.get(name)
        replies = inproc.exchange(
            mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, ptype)
        )
        echo = [m for m in replies if m.get_type() == "PARAM_VALUE"]
        text = " ".join(m.text for m in replies if m.get_type() == "STATUSTEXT")
        assert store.get(name) == before and len(echo) == 1 and why in text, (name, text)
    # An integer parameter sent as REAL32 with an integral value is read by value.
    replies = inproc.exchange(mavlink.MAVLink_param_set_message(1, 1, b"EKF_ARM_ENC_BIT", 14.0, 9))
    assert store.get("EKF_ARM_ENC_BIT") == 14
    echo = next(m for m in replies if m.get_type() == "PARAM_VALUE")
    assert echo.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert int32_from_param_float(echo.param_value) == 14


def _command(command: int, *params: float) -> mavlink.MAVLink_command_long_message:
    values = list(params) + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(1, 1, command, 0, *values)


def _ack(inproc: _InProcess, msg: mavlink.MAVLink_message) -> tuple[int, str]:
    """The COMMAND_ACK result and the STATUSTEXTs that came with it."""
    replies = inproc.exchange(msg)
    (ack,) = [m for m in replies if m.get_type() == "COMMAND_ACK"]
    return ack.result, " ".join(m.text for m in replies if m.get_type() == "STATUSTEXT")


def test_commander_refusals_map_to_denied_or_temporarily_rejected(inproc: _InProcess) -> None:
    arm = _command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    result, text = _ack(inproc, arm)  # a pre-arm check fails: DENIED, the reason in STATUSTEXT
    assert result == mavlink.MAV_RESULT_DENIED and "estimator not ready" in text
    inproc.fw.params.set("COM_ARM_ENAB", 0)
    inproc.fw.reset(0)  # the commander is rebuilt from the parameters
    force = _command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
    result, text = _ack(inproc, force)  # the configuration forbids it: no retry helps
    assert result == mavlink.MAV_RESULT_DENIED and "disabled" in text
    assert not inproc.fw.commander.armed


def test_takeoff_reads_its_amsl_altitude_or_takes_the_default(inproc: _InProcess) -> None:
    takeoff, c = mavlink.MAV_CMD_NAV_TAKEOFF, inproc.fw.commander
    state = _hover_state()  # at local z = 3 m
    c.update(0, state)
    assert _ack(inproc, _command(takeoff, *[math.nan] * 7))[0] == (
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # disarmed
    )
    assert _ack(inproc, _command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))[0] == 0
    home = PX4_SITL_HOME.alt_m
    result, text = _ack(inproc, _command(takeoff, *[math.nan] * 6, home + 2.0))
    assert result == mavlink.MAV_RESULT_DENIED and "not above" in text  # 2 m < 3 m
    assert _ack(inproc, _command(takeoff, *[math.nan] * 6, home + 5.0))[0] == 0
    assert c.mode is FlightMode.AUTO_TAKEOFF
    c.update(0, state)
    c.update(1_000_000, state)  # the spool-up (COM_SPOO_T) is over: the climb starts
    assert c.update(10_000_000, state).position[2] == pytest.approx(5.0)  # param7 − home
    c.set_mode(FlightMode.POSCTL, 10_000_000)
    assert _ack(inproc, _command(takeoff, *[math.nan] * 7))[0] == 0  # NaN: COM_TKO_ALT
    climbed = c.update(20_000_000, state).position[2]  # the protocol's clock stayed at 0
    assert climbed == pytest.approx(3.0 + inproc.fw.params.get("COM_TKO_ALT"))


def test_ping_requests_are_answered_to_the_sender(inproc: _InProcess) -> None:
    """MAVLink's ping service (MAVSDK pings every link): PX4 echoes a request (target 0/0)
    to its sender and leaves answers (a target set) alone."""
    request = mavlink.MAVLink_ping_message(123_456_789, 42, 0, 0)
    (pong,) = [m for m in inproc.exchange(request) if m.get_type() == "PING"]
    assert (pong.time_usec, pong.seq) == (123_456_789, 42)
    assert (pong.target_system, pong.target_component) == (245, 190)
    answer = mavlink.MAVLink_ping_message(123_456_789, 43, 1, 1)
    assert not [m for m in inproc.exchange(answer) if m.get_type() == "PING"]
    assert "PING" not in inproc.protocol.ignored
