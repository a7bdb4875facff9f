"""The ULog flight log (docs/ulog.md), read back with pyulog — PX4's own reader.

Encoder and writer against pyulog on synthetic formats (random values, cut files, a failed
write), the firmware's log of an in-process flight against its in-memory topics, and the
`ams-fc` process's log: its content, pyulog's console scripts on it, and what a SIGKILL
costs.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink
from pyulog import ULog

from ams_common import rotations
from ams_common.vehicle import VehicleParams
from ams_fc import ulog
from ams_fc import ulog_topics as ut
from ams_fc.commander import FlightMode
from ams_fc.firmware import Firmware
from ams_fc.topics import TrajectorySetpoint, VehicleState
from ams_fc.ulog_writer import FirmwareUlog, UlogWriter
from mavlink_bridge import frames
from tests.helpers import free_udp_ports
from tests.test_fc_process import HOST, TIMEOUT, FakePlant, Ground, fc_command

_START_TIMEOUT_S = 120.0  # the FC's start: a cold numba cache compiles for a minute on a busy VM
FMT = ulog.UlogFormat(
    "test_topic",
    (("uint64_t", "timestamp", 0), ("float", "v", 3), ("int32_t", "n", 0), ("bool", "b", 0)),
)


def _writer(path: Path, **options) -> UlogWriter:
    return UlogWriter(
        path, [FMT], info={"sys_name": "test"}, parameters={"A_INT": 3, "B_FLT": 0.5}, **options
    )


def test_format_definition_and_packing_follow_the_spec() -> None:
    assert FMT.definition == "test_topic:uint64_t timestamp;float[3] v;int32_t n;bool b;"
    assert len(FMT.pack([1, 1.0, 2.0, 3.0, -4, True])) == 8 + 12 + 4 + 1
    with pytest.raises(ValueError, match="timestamp"):
        ulog.UlogFormat("bad", (("float", "x", 0),))
    with pytest.raises(ValueError, match="values expected"):
        FMT.pack([1, 2.0])
    head = ulog.file_header(7)
    assert head[:7] == b"ULog\x01\x12\x35" and head[7] == 1 and len(head) == 16


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.lists(st.floats(-1e6, 1e6, width=32), min_size=3, max_size=3),
            st.integers(-(2**31), 2**31 - 1),
            st.booleans(),
        ),
        min_size=1,
        max_size=30,
    )
)
def test_records_read_back_exactly(tmp_path_factory, rows) -> None:
    path = tmp_path_factory.mktemp("u") / "x.ulg"
    w = _writer(path)
    for i, (v, n, b) in enumerate(rows):
        w.record(FMT, [1000 * i, *v, n, b])
    w.log(mavlink.MAV_SEVERITY_WARNING, 5, "a warning ≤ 1")
    w.parameter("B_FLT", 0.25)
    w.close()
    u = ULog(str(path))
    d = u.get_dataset("test_topic").data
    assert d["timestamp"].tolist() == [1000 * i for i in range(len(rows))]
    for k in range(3):
        assert d[f"v[{k}]"].tolist() == [np.float32(v[k]) for v, _, _ in rows]
    assert d["n"].tolist() == [n for _, n, _ in rows]
    assert d["b"].tolist() == [int(b) for _, _, b in rows]
    assert u.initial_parameters == {"A_INT": 3, "B_FLT": 0.5}
    assert [p[1:] for p in u.changed_parameters] == [("B_FLT", 0.25)]
    (msg,) = u.logged_messages
    assert (msg.log_level_str(), msg.message) == ("WARNING", "a warning ≤ 1")
    assert u.msg_info_dict["sys_name"] == "test" and not u.file_corruption


def test_a_file_cut_anywhere_still_loads(tmp_path: Path) -> None:
    path = tmp_path / "x.ulg"
    w = _writer(path, max_buffered_us=10_000)
    for i in range(100):
        w.record(FMT, [1000 * i, 1.0, 2.0, float(i), i, False])
        w.maybe_flush()
    w.close()
    full = path.read_bytes()
    definitions = full.index(b"test_topic:")  # cut before the end of the definitions too
    for cut in [definitions + 5, *range(len(full) // 2, len(full), 37)]:
        part = tmp_path / f"cut{cut}.ulg"
        part.write_bytes(full[:cut])
        u = ULog(str(part))
        ts = u.get_dataset("test_topic").data["timestamp"] if u.data_list else np.array([])
        assert ts.tolist() == [1000 * i for i in range(len(ts))]  # a prefix, nothing invented


def test_a_failed_write_is_a_recorded_dropout_and_logging_goes_on(tmp_path: Path) -> None:
    path = tmp_path / "x.ulg"
    w = _writer(path)
    real_write = w._write
    failures = iter([True])

    def flaky(data) -> None:  # the disk refuses once (full), then recovers
        if next(failures, False):
            raise OSError(28, "No space left on device")
        real_write(data)

    w._write = flaky  # type: ignore[method-assign]
    for i in range(10):
        w.record(FMT, [1000 * i, 0.0, 0.0, 0.0, i, False])
    w.flush()  # fails: 9 ms of records lost
    for i in range(10, 20):
        w.record(FMT, [1000 * i, 0.0, 0.0, 0.0, i, False])
    w.close()
    u = ULog(str(path))
    assert w.dropouts == 1 and [d.duration for d in u.dropouts] == [9]
    assert u.get_dataset("test_topic").data["n"].tolist() == list(range(10, 20))


def _state(t_us: int) -> VehicleState:
    return VehicleState(
        t_us=t_us, position=np.array([0.1, -0.2, 2.0]), velocity=np.array([0.0, 0.3, -0.1]),
        euler=np.array([0.05, -0.1, 0.7]), euler_rates=np.zeros(3),
        omega_body=np.array([0.01, 0.02, -0.03]), joint_angles=np.array([0.2, -0.3]),
        joint_rates=np.zeros(2),
    )  # fmt: skip


def test_an_in_process_flight_logs_every_topic_with_its_in_memory_values(tmp_path: Path) -> None:
    """External state (the driver publishes vehicle_state): a 2 s hover at 500 Hz steps."""
    fw = Firmware(VehicleParams(), external_state=True)
    fw.reset(0)
    log = FirmwareUlog(tmp_path / "f.ulg", fw)
    z3, z2 = np.zeros(3), np.zeros(2)
    for k in range(1000):
        t = 2000 * k
        fw.push(_state(t))
        if k % 10 == 0:
            sp = TrajectorySetpoint(t, np.array([0.0, 0.0, 2.0]), z3, z3, 0.5, z2, z2, z2)
            fw.push(sp)
        elif k % 10 == 5:  # a stamped offboard setpoint: its time 30 ms before the clock's
            v = np.array([0.1, 0.0, 0.0])
            stamped = TrajectorySetpoint(
                t - 30_000, np.array([0.0, 0.0, 2.0]), v, z3, 0.5, z2, z2, z2
            )
            fw.push(stamped)
        if k == 50:
            assert fw.commander.arm(t).accepted
            assert fw.commander.set_mode(FlightMode.OFFBOARD, t).accepted
        fw.advance_to(t)
        log.sample()
        log.plant_latency(t, 10.0, 20.0, k)
    log.statustext("Failsafe test", mavlink.MAV_SEVERITY_CRITICAL)
    log.close()

    u = ULog(str(tmp_path / "f.ulg"))
    names = {d.name for d in u.data_list}
    assert names == {f.name for f in ut.FORMATS}
    for d in u.data_list:  # every topic's time stamps never go back
        assert np.all(np.diff(d.data["timestamp"].astype(np.int64)) >= 0), d.name
    # the stamped setpoint is logged where the FC flew it: at the clock, carried 30 ms on
    sp_log = u.get_dataset("trajectory_setpoint").data
    assert sp_log["timestamp"][-1] <= fw.scheduler.now_us
    assert np.any(sp_log["position[0]"] == np.float32(0.1 * 0.03))  # x + v · 30 ms
    assert len(u.get_dataset("ams_wrench_setpoint").data["timestamp"]) == 1000  # 500 Hz
    assert len(u.get_dataset("ams_attitude_setpoint").data["timestamp"]) == 950 // 5  # 100 Hz

    def last(name: str, field: str) -> float:
        return float(u.get_dataset(name).data[field][-1])

    f32 = np.float32
    wrench = fw.topics.wrench_setpoint.latest
    assert last("ams_wrench_setpoint", "thrust") == f32(wrench.thrust)
    assert last("ams_wrench_setpoint", "timestamp") == wrench.t_us
    att = fw.topics.attitude_setpoint.latest
    assert last("ams_attitude_setpoint", "euler[1]") == f32(att.euler[1])
    mrac = fw.position_controller.mrac
    assert last("ams_mrac_estimates", "D_hat[2]") == f32(mrac.D_hat[2])
    law = fw.attitude_controller.law
    assert last("ams_inner_estimates", "theta_hat[6]") == f32(law.theta_hat[6])
    # PX4's frames: NWU y, z and ψ change sign in NED.
    assert last("vehicle_local_position", "y") == f32(0.2)
    assert last("vehicle_local_position", "z") == f32(-2.0)
    assert last("vehicle_local_position", "heading") == f32(-0.7)
    q = [last("vehicle_attitude", f"q[{i}]") for i in range(4)]
    ref = frames.quaternion_nwu_to_ned(
        rotations.quaternion_from_rotation(rotations.rotation_from_euler(_state(0).euler))
    )
    assert q == pytest.approx(ref.tolist(), abs=1e-6)
    assert u.get_dataset("ams_commander").data["armed"].tolist() == [0, 1]
    assert [m.message for m in u.logged_messages] == ["Failsafe test"]


# ---------------------------------------------------------------------------------------------
# The ams-fc process
# ---------------------------------------------------------------------------------------------


class _FcWithUlog:
    def __init__(self, tmp: Path) -> None:
        plant_port, api, api_local = free_udp_ports(3)
        self.ulog = tmp / "fc.ulg"
        args = f"--bind {HOST} --plant-port {plant_port} --ulog {self.ulog}".split()
        args += ["--gcs", f"{HOST}:{api}@{api_local}", "--tlog", str(tmp / "fc.tlog")]
        self.stderr_path = tmp / "stderr.txt"
        with self.stderr_path.open("w") as err:
            self.proc = subprocess.Popen(fc_command() + args, stderr=err)
        self.ground = Ground(api)
        self.plant = FakePlant(plant_port)
        self.plant.start()

    def close(self) -> None:
        self.plant.stop.set()
        self.plant.join(timeout=5)
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        self.ground.conn.close()


def _script(name: str) -> list[str]:
    exe = shutil.which(name)
    module = {"ulog_info": "pyulog.info", "ulog2csv": "pyulog.ulog2csv"}[name]
    return [exe] if exe else [sys.executable, "-m", module]


def test_the_fc_process_log_survives_sigkill_and_pyulog_tools_read_it(tmp_path: Path) -> None:
    fc = _FcWithUlog(tmp_path)
    try:
        g = fc.ground
        # the booted FC: a booting one heartbeats UNINIT and serves no parameters yet
        booted = lambda m: m.system_status != mavlink.MAV_STATE_UNINIT  # noqa: E731
        g.next("HEARTBEAT", timeout=_START_TIMEOUT_S, where=booted)
        g.param_set("COM_LND_SPD", 0.7, mavlink.MAV_PARAM_TYPE_REAL32)
        g.next("PARAM_VALUE", where=lambda m: m.param_id == "COM_LND_SPD")
        g.param_set("NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
        g.next("STATUSTEXT", where=lambda m: "NO_SUCH_PARAM" in m.text)
        deadline = time.monotonic() + TIMEOUT
        while fc.plant.last_time_us < 3_000_000 and time.monotonic() < deadline:
            time.sleep(0.05)
        fc.proc.send_signal(signal.SIGKILL)
        fc.proc.wait(timeout=10)
        killed_at_us = fc.plant.last_time_us  # the last step the FC answered
    finally:
        fc.close()
    assert killed_at_us >= 3_000_000
    u = ULog(str(fc.ulog))
    ts = u.get_dataset("vehicle_local_position").data["timestamp"]
    assert np.all(np.diff(ts.astype(np.int64)) > 0)
    assert int(ts[-1]) >= killed_at_us - 1_000_000  # at most a second lost to SIGKILL
    assert ("COM_LND_SPD", pytest.approx(0.7)) in [(n, v) for _, n, v in u.changed_parameters]
    assert any("NO_SUCH_PARAM" in m.message for m in u.logged_messages)

    info = subprocess.run(
        [*_script("ulog_info"), str(fc.ulog)], capture_output=True, text=True, timeout=60
    )
    assert info.returncode == 0 and "vehicle_local_position" in info.stdout, info.stderr
    csv = subprocess.run(
        [*_script("ulog2csv"), "-o", str(tmp_path), str(fc.ulog)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert csv.returncode == 0, csv.stderr
    lines = (tmp_path / "fc_vehicle_attitude_0.csv").read_text().splitlines()
    assert lines[0].startswith("timestamp,q[0]") and len(lines) > 100


def test_an_ams_sitl_flight_logs_every_topic_and_the_setpoints_it_scored(tmp_path: Path) -> None:
    """`ams-sitl --mode mavlink` (lockstep, scenario I, in flight from t = 0): the FC's
    ULog has every firmware topic, and its attitude setpoints are the ones the FC's own
    setpoint log (float64, what scoring reads) holds, to float32."""
    from ams_fc.flight_log import attitude_setpoints
    from tools.run_spec import RunSpec
    from tools.sitl_mavlink import run_mavlink

    run_mavlink(RunSpec("I", duration=5.5), tmp_path)  # scored from 5 s on
    u = ULog(str(tmp_path / "ams_fc.ulg"))
    names = {d.name for d in u.data_list}
    assert names == {f.name for f in ut.FORMATS} - {"ams_plant_link"}  # latency: --realtime
    for d in u.data_list:
        assert np.all(np.diff(d.data["timestamp"].astype(np.int64)) >= 0), d.name
    logged = attitude_setpoints(np.load(tmp_path / "setpoints.npy"))
    att = u.get_dataset("ams_attitude_setpoint").data
    assert att["timestamp"].tolist() == [sp.t_us for sp in logged]
    assert att["thrust"].tolist() == [np.float32(sp.thrust) for sp in logged]
    assert att["euler[0]"].tolist() == [np.float32(sp.euler[0]) for sp in logged]


def test_an_unwritable_ulog_path_is_a_one_line_error(tmp_path: Path) -> None:
    from ams_fc.mavlink_fc import FcProcess, Options, build_firmware

    (port,) = free_udp_ports(1)
    options = Options(
        plant_port=port, bind=HOST, ground=(), tlog=tmp_path / "fc.tlog",
        ulog=tmp_path / "no_such_dir" / "fc.ulg",
    )  # fmt: skip
    with pytest.raises(ValueError, match=r"^--ulog .*fc\.ulg: No such file or directory$"):
        FcProcess(options, build_firmware(options))
