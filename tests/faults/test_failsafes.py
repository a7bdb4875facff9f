"""Failsafes and pre-arm checks with the real processes (ams-fc + ams-plant over UDP).

Each test injects one fault into a flight flown by a pymavlink pilot (tests/faults/pilot.py)
and checks what a PX4 user would watch: the STATUSTEXT, HEARTBEAT (mode, armed,
MAV_STATE_CRITICAL), and the plant's ground truth. Each carries its
:func:`~tests.faults.catalog.fault` record (injected, expected outcome, what is checked).
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from tests.faults.catalog import fault
from tests.faults.pilot import PX4_AUTO_LAND, PX4_AUTO_LOITER, Pilot
from tests.helpers import sitl

ON_ITS_FEET_M = 0.45  # truth body height on the ground: 0.40 m (the landing gear)


def _truth(tmp_path: Path) -> np.ndarray:
    """The plant's truth log, read after the stack has stopped: the plant writes the last
    rows at its SIGTERM (``sitl`` stops it so), nothing to wait for."""
    return np.load(tmp_path / "truth.npy")["q"]


def _landed_upright(q: np.ndarray) -> bool:
    return bool(q[-1, 2] < ON_ITS_FEET_M and np.all(np.abs(np.degrees(q[-1, 3:5])) < 10.0))


@fault(
    "the ground's offboard setpoint stream stops in flight",
    "failed_safe",
    "failsafe announced, AUTO.LOITER with MAV_STATE_CRITICAL, then AUTO.LAND, disarmed upright",
)
def test_offboard_setpoints_lost_hold_then_land(tmp_path: Path) -> None:
    """Fault: the ground's setpoint stream stops in flight. Expected (PX4's COM_OBL_RC_ACT
    hold-then-land): after COM_OF_LS_TO 1 s a failsafe holds (AUTO.LOITER, CRITICAL) for
    COM_HLD_B_LND, then lands and disarms."""
    with (
        sitl(tmp_path, params={"COM_HLD_B_LND": 1.0}) as sim,
        Pilot(sim.ground_ports[0], (sim.fc, sim.plant)) as p,
    ):
        p.take_off(2.0)
        p.streaming.clear()
        p.wait("the failsafe", lambda: p.text_seen("Failsafe: offboard setpoints lost"))
        p.wait("the hold", lambda: p.mode() == PX4_AUTO_LOITER)
        assert p.heartbeat().system_status == mavlink.MAV_STATE_CRITICAL
        p.wait("the landing", lambda: p.mode() == PX4_AUTO_LAND, timeout=120.0)
        p.wait("the disarm after landing", lambda: not p.heartbeat().armed, timeout=300.0)
    assert _landed_upright(_truth(tmp_path))


@fault(
    "motion capture stops for good in flight (plant --sensor-fault mocap@9)",
    "failed_safe",
    "no_aiding failsafe announced, AUTO.LAND on the IMU-propagated estimate, disarmed upright",
)
def test_mocap_loss_lands_on_the_estimate(tmp_path: Path) -> None:
    """Fault: motion capture (the only position aiding) stops for good at t = 9 s.
    Expected: `no_aiding` after EKF_HL_AID_TO, the sensor failsafe after FS_SENS_TO, an
    AUTO.LAND flown on the IMU-propagated estimate, touchdown upright, disarm."""
    with (
        sitl(tmp_path, plant_extra=["--sensor-fault", "mocap@9"]) as sim,
        Pilot(sim.ground_ports[0], (sim.fc, sim.plant)) as p,
    ):
        p.take_off(1.5)
        p.wait("the failsafe", lambda: p.text_seen("sensor data stale (no_aiding"))
        assert p.text_seen("landing")
        p.wait("the disarm after landing", lambda: not p.heartbeat().armed)
    assert _landed_upright(_truth(tmp_path))


@fault(
    "the IMU stops in flight (plant --sensor-fault imu@9)",
    "failed_safe",
    "no_imu failsafe announced, flight termination: disarmed, MAV_STATE_CRITICAL",
)
def test_imu_loss_stops_the_motors(tmp_path: Path) -> None:
    """Fault: the IMU stops at t = 9 s (HIL_SENSOR goes on as the clock, without
    accelerometer and gyro). Expected: no estimate can be flown without inertial data —
    flight termination (motors off, disarmed), announced, CRITICAL."""
    with (
        sitl(tmp_path, plant_extra=["--sensor-fault", "imu@9"]) as sim,
        Pilot(sim.ground_ports[0], (sim.fc, sim.plant)) as p,
    ):
        p.take_off(1.5)
        p.wait("the termination", lambda: p.text_seen("terminating (motors off)"))
        assert p.text_seen("no_imu")
        p.wait("the disarmed heartbeat", lambda: not p.heartbeat().armed, timeout=5.0)
        assert p.heartbeat().system_status == mavlink.MAV_STATE_CRITICAL


@fault(
    "the position-loop task raises at every run from t = 9 s (ams-fc --task-fault outer@9)",
    "failed_safe",
    "the error announced CRITICAL, its traceback on stderr once, counted in --stats; the "
    "failsafe descends level on the estimate and the attitude loop, disarmed upright",
)
def test_a_position_loop_that_keeps_raising_lands_on_what_still_works(tmp_path: Path) -> None:
    """Fault: the outer (position) task raises at every run from t = 9 s (the test hook
    ``--task-fault``). Expected: the first error announced (STATUSTEXT CRITICAL, the
    traceback on stderr), every one counted; after FS_TASK_TO the failsafe lands without
    the position loop (level, on the estimated vertical speed), touchdown upright, disarm."""
    with (
        sitl(tmp_path, fc_args=["--task-fault", "outer@9"]) as sim,
        Pilot(sim.ground_ports[0], (sim.fc, sim.plant)) as p,
    ):
        p.take_off(1.5)
        p.wait("the error", lambda: p.critical_seen("Firmware task outer error"), timeout=300.0)
        p.wait("the failsafe", lambda: p.critical_seen("Failsafe: outer task failing"))
        assert p.text_seen("landing")
        p.wait("the disarm after landing", lambda: not p.heartbeat().armed)
    stats = sim.read_stats()  # written at exit: the final counts
    assert _landed_upright(_truth(tmp_path))
    outer = stats["tasks"]["outer"]
    assert outer["errors"] > 0 and "InjectedTaskError" in outer["last_error"]
    assert all(t["errors"] == 0 for name, t in stats["tasks"].items() if name != "outer")
    assert stats["firmware_exceptions"] == outer["errors"]
    stderr = (tmp_path / "fc_stderr.txt").read_text(encoding="utf-8")
    assert stderr.count("Traceback") == 1 and "InjectedTaskError: outer" in stderr


@fault(
    "a setpoint beyond the geofence (FS_GEOF_RAD 1 m), then the kill command in flight",
    "failed_safe",
    "geofence failsafe holds at the fence (< 1.6 m), kill disarms at once",
)
def test_geofence_holds_and_kill_stops_the_motors(tmp_path: Path) -> None:
    """Faults: a setpoint outside the geofence (FS_GEOF_RAD 1 m), then the kill command
    (ARM_DISARM with PX4's force code 21196) in the air. Expected: AUTO.LOITER at the
    fence, CRITICAL, then disarmed at once although flying."""
    with (
        sitl(tmp_path, params={"FS_GEOF_RAD": 1.0}) as sim,
        Pilot(sim.ground_ports[0], (sim.fc, sim.plant)) as p,
    ):
        p.take_off(1.5)
        p.target_ned = (3.0, 0.0, -1.5)
        p.wait("the geofence failsafe", lambda: p.text_seen("geofence breached: holding"))
        p.wait("the hold", lambda: p.mode() == PX4_AUTO_LOITER)
        assert p.heartbeat().system_status == mavlink.MAV_STATE_CRITICAL
        time.sleep(3.0)
        assert p.position_ned is not None and p.position_ned[0] < 1.6  # braked at the fence
        kill = p.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0)
        assert kill == mavlink.MAV_RESULT_ACCEPTED
        p.wait("the disarmed heartbeat", lambda: not p.heartbeat().armed, timeout=5.0)
        assert p.text_seen("Disarmed (forced)")


@fault(
    "arming with no position aiding at all (plant --sensor-fault mocap@0)",
    "rejected",
    "COMMAND_ACK DENIED, STATUSTEXT names no_aiding, stays disarmed",
)
def test_arming_is_denied_with_the_reason_while_a_sensor_is_missing(tmp_path: Path) -> None:
    """Fault: no motion capture at all. Expected: the pre-arm check fails — COMMAND_ACK
    DENIED and a STATUSTEXT naming the stale aiding; the vehicle stays disarmed."""
    with (
        sitl(tmp_path, plant_extra=["--sensor-fault", "mocap@0"]) as sim,
        Pilot(sim.ground_ports[0], (sim.fc, sim.plant)) as p,
    ):
        p.heartbeat()
        time.sleep(1.5)  # the estimator has had time to converge, were mocap there
        result = p.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        assert result == mavlink.MAV_RESULT_DENIED
        p.wait("the reason", lambda: p.text_seen("Arming denied: estimator not ready"))
        assert p.text_seen("no_aiding")
        assert not p.heartbeat().armed


@fault(
    "the real-time plant process frozen (SIGSTOP) in flight",
    "failed_safe",
    "the FC runs on the wall clock, no_imu failsafe terminates, the FC keeps serving",
)
@pytest.mark.realtime
@pytest.mark.parametrize("stall_s", [0.5])
def test_a_silent_plant_in_real_time_is_a_stale_sensor_failure(
    tmp_path: Path, stall_s: float
) -> None:
    """Fault: in real-time mode the plant process freezes (SIGSTOP) for 0.5 s in flight.
    Expected: the FC runs on the wall clock, its estimator reports the IMU stale and the
    failsafe terminates (nothing to fly on), announced; the FC process survives.

    The flight starts in the air (plant ``--start hover``, FC ``--in-flight``: armed in
    OFFBOARD as the setpoint stream flows) and the plant freezes 0.3 s later, so what is
    tested does not hang on how well a real-time flight flies on a loaded machine (a
    take-off and a settle to 0.1 m first did: a CPU stall can diverge any real-time
    flight; its quality is tools/bench_realtime.py's business)."""
    with (
        sitl(
            tmp_path, fc_args=["--in-flight"], plant_extra=["--start", "hover"], realtime=True
        ) as sim,
        Pilot(sim.ground_ports[0], (sim.fc, sim.plant)) as p,
    ):
        p.target_ned = (0.0, 0.0, -1.0)  # NED: where the hover start is, 1 m up
        p.streaming.set()
        p.wait("the in-flight start", lambda: p.heartbeat().armed, timeout=300.0)
        time.sleep(0.3)
        sim.plant.send_signal(signal.SIGSTOP)
        try:
            p.wait("the failsafe", lambda: p.text_seen("sensor data stale"), timeout=5.0)
            time.sleep(stall_s)
        finally:
            sim.plant.send_signal(signal.SIGCONT)
        assert p.text_seen("no_imu")
        p.wait("the disarmed heartbeat", lambda: not p.heartbeat().armed, timeout=5.0)
        assert sim.fc.poll() is None  # the FC is still serving
        stats = sim.read_stats()
        assert stats["wall_clock_steps"] > 0
