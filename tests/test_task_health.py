"""A firmware task that raises: counted, reported, and (a control task) failed safe.

The scheduler counts the error and runs the other tasks; the task-health check turns a
control task that keeps raising into the failsafe of ``failsafe.TASK_ACTIONS``; the
firmware acts on it (terminate, or descend level on what still works). The firmware is
flown here on synthetic hover data, as its warm-up flies it (no plant); the processes'
reports (``ams-fc --stats``, ``metrics.json``) are tested in tests/faults/test_failsafes.py
and tests/test_closed_loop.py.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from ams_common.vehicle import VehicleParams
from ams_fc.commander import FlightMode
from ams_fc.control.descend import DESCENT_SPEED_GAIN, descent_setpoint
from ams_fc.estimation.alignment import in_flight_alignment
from ams_fc.failsafe import TASK_ACTIONS, TaskHealthMonitor
from ams_fc.firmware import Firmware
from ams_fc.gcs import PX4_SITL_HOME, GroundProtocol
from ams_fc.mavlink_fc import parse_args
from ams_fc.scheduler import Scheduler
from ams_fc.topics import (
    EncoderMeasurement,
    ImuMeasurement,
    PoseMeasurement,
    TrajectorySetpoint,
    VehicleState,
)

FAULT_US = 100_000  # the injected fault starts 0.1 s into the synthetic flight
TIMEOUT_US = 100_000  # FS_TASK_TO's default, 0.1 s


# -- the scheduler's record ----------------------------------------------------------------
def test_an_error_is_recorded_with_its_message_traceback_and_streak():
    s = Scheduler()
    fail = [True]

    def flaky(t: int) -> None:
        if fail[0]:
            raise ValueError(f"bad at {t}")

    task = s.add("flaky", 1000.0, flaky)
    s.run_due(2000)  # runs at 0, 1000, 2000: all raise
    assert task.stats.errors == 3 and task.stats.runs == 3
    assert task.stats.last_error == "ValueError: bad at 2000"
    assert task.stats.failing_since_us == 0  # the streak's first run
    assert "Traceback" in task.stats.first_traceback
    assert "bad at 0" in task.stats.first_traceback and "in flaky" in task.stats.first_traceback
    fail[0] = False
    s.run_due(3000)
    assert task.stats.failing_since_us is None and task.stats.errors == 3
    fail[0] = True
    s.run_due(5000)
    assert task.stats.failing_since_us == 4000  # a new streak
    assert "bad at 0" in task.stats.first_traceback  # the first error's stays


# -- the health check ----------------------------------------------------------------------
def _failing(name: str, since_us: int | None) -> Scheduler:
    s = Scheduler()
    task = s.add(name, 100.0, lambda t: None)
    task.stats.failing_since_us = since_us
    task.stats.last_error = "RuntimeError: boom"
    return s


@pytest.mark.parametrize("name", sorted(TASK_ACTIONS))
def test_a_control_task_failing_for_the_timeout_is_reported_once(name):
    s = _failing(name, 50_000)
    m = TaskHealthMonitor(TIMEOUT_US * 1e-6)
    assert m.check(50_000 + TIMEOUT_US - 1, s.tasks) == []
    (failure,) = m.check(50_000 + TIMEOUT_US, s.tasks)
    assert (failure.kind, failure.task, failure.action) == ("task", name, TASK_ACTIONS[name])
    assert failure.text.startswith(f"Failsafe: {name} task failing (RuntimeError: boom)")
    assert m.check(60_000 + TIMEOUT_US, s.tasks) == []  # once per streak
    s.tasks[0].stats.failing_since_us = None  # it recovered ...
    assert m.check(70_000 + TIMEOUT_US, s.tasks) == []
    s.tasks[0].stats.failing_since_us = 300_000  # ... and fails again: reported again
    assert len(m.check(300_000 + TIMEOUT_US, s.tasks)) == 1


def test_the_commander_is_no_control_task_and_the_actions_fit_what_is_left():
    # the estimator, the attitude loop and the mixer leave nothing to fly on; without the
    # position loop the estimate and the attitude loop still land the vehicle
    assert TASK_ACTIONS == {
        "estimator": "terminate", "outer": "land", "inner": "terminate", "mixer": "terminate",
    }  # fmt: skip
    m = TaskHealthMonitor(0.1)
    assert m.check(10**7, _failing("commander", 0).tasks) == []
    with pytest.raises(ValueError, match="task_timeout"):
        TaskHealthMonitor(0.0)


# -- the descent without the position loop -------------------------------------------------
def _state(euler=(0.0, 0.0, 0.0), vz: float = 0.0) -> VehicleState:
    z3 = np.zeros(3)
    return VehicleState(
        t_us=0, position=np.array([1.0, 2.0, 3.0]), velocity=np.array([0.3, -0.2, vz]),
        euler=np.array(euler, float), euler_rates=z3, omega_body=z3, joint_angles=np.zeros(2),
        joint_rates=np.zeros(2), healthy=True, flags=frozenset(),
    )  # fmt: skip


@pytest.mark.parametrize("tilt", [(0.0, 0.0), (0.2, -0.1)])
def test_the_descent_holds_the_land_speed_level_at_the_yaw(tilt):
    m, g, speed = 2.0, 9.81, 0.5
    roll, pitch = tilt
    sp = descent_setpoint(_state((roll, pitch, 1.2), vz=-speed), m, g, speed, 7)
    np.testing.assert_allclose(sp.euler, [0.0, 0.0, 1.2])
    # at the land speed the weight alone: U₁ cos φ cos θ = m g
    assert sp.thrust * np.cos(roll) * np.cos(pitch) == pytest.approx(m * g)
    np.testing.assert_allclose(sp.force_world, [0.0, 0.0, m * g])
    assert sp.t_us == 7
    on_ground = descent_setpoint(_state(vz=0.0), m, g, speed, 7)
    assert on_ground.thrust == pytest.approx(m * (g - DESCENT_SPEED_GAIN * speed))
    assert on_ground.thrust < m * g  # stays down
    too_fast = descent_setpoint(_state(vz=-2.0), m, g, speed, 7)
    assert too_fast.thrust > m * g  # brakes


# -- the firmware's actions ----------------------------------------------------------------
def _fly_hover(fw: Firmware, until_us: int, from_us: int = 0) -> None:
    """Synthetic hover at 1 m (IMU at rest, pose, encoders, offboard setpoint at the pose),
    armed in OFFBOARD at 0.05 s — the warm-up's flight (ams_fc/warmup.py) — from
    ``from_us`` (0: a new flight) to ``until_us``, 1 ms steps."""
    v = fw.vehicle
    position, z2, z3 = np.array([0.0, 0.0, 1.0]), np.zeros(2), np.zeros(3)
    pose = PoseMeasurement(0, position, np.array([1.0, 0.0, 0.0, 0.0]))
    if from_us == 0:
        fw.reset(0, in_flight_alignment(pose, z2))
    hover = TrajectorySetpoint(0, position, z3, z3, 0.0, z2, z2, z2)
    for t in range(from_us, until_us + 1, 1000):
        fw.push(ImuMeasurement(t, z3, np.array([0.0, 0.0, v.g])))
        if t % 10_000 == 0:
            fw.push(PoseMeasurement(t, position, pose.quaternion))
            fw.push(dataclasses.replace(hover, t_us=t), t)
        if t % 2000 == 0:
            fw.push(EncoderMeasurement(t, z2))
        fw.advance_to(t)
        if t == 50_000:
            fw.start_in_flight(t)


@pytest.fixture(scope="module")
def vehicle() -> VehicleParams:
    return VehicleParams()


@pytest.mark.parametrize("name", ["estimator", "inner", "mixer"])
def test_a_task_that_leaves_nothing_to_fly_on_terminates(vehicle, name):
    fw = Firmware(vehicle)
    fw.inject_task_fault(name, FAULT_US)
    _fly_hover(fw, FAULT_US + TIMEOUT_US - 2000)
    assert fw.commander.armed  # not yet: a streak shorter than FS_TASK_TO is tolerated
    _fly_hover(fw, FAULT_US + TIMEOUT_US + 2000, from_us=FAULT_US + TIMEOUT_US - 1000)
    assert not fw.commander.armed and fw.commander.failsafe is not None
    assert f"{name} task failing" in fw.commander.failsafe
    assert "terminating (motors off)" in fw.commander.failsafe
    out = fw.topics.actuator_outputs.latest
    np.testing.assert_array_equal(out.rotor_speeds, 0.0)  # even without a working mixer
    task = next(t for t in fw.scheduler.tasks if t.name == name)
    assert task.stats.errors > 0 and "injected task fault" in task.stats.last_error
    others = [t for t in fw.scheduler.tasks if t.name != name]
    assert all(t.stats.errors == 0 and t.stats.runs > 0 for t in others)


def test_without_the_position_loop_the_vehicle_descends_level(vehicle):
    fw = Firmware(vehicle)
    fw.inject_task_fault("outer", FAULT_US)
    _fly_hover(fw, FAULT_US + TIMEOUT_US + 10_000)
    c = fw.commander
    assert c.armed and c.mode is FlightMode.AUTO_LAND
    assert "outer task failing" in c.failsafe and c.failsafe.endswith("landing")
    wrench = fw.topics.wrench_setpoint.latest
    # the estimate is at rest: the descent asks for less than the weight, level
    expected = vehicle.total_mass * (vehicle.g - DESCENT_SPEED_GAIN * c.config.land_speed)
    assert wrench.thrust == pytest.approx(expected, rel=0.02)
    assert np.all(np.abs(wrench.moments) < 0.05)
    assert fw.topics.actuator_outputs.latest.rotor_speeds.min() > 0.0  # motors on


def test_a_failing_task_blocks_arming_and_the_fault_hook_refuses_unknown_tasks(vehicle):
    fw = Firmware(vehicle)
    fw.inject_task_fault("commander", 0)
    fw.advance_to(0)
    assert any("task commander failing" in p for p in fw.preflight_problems())
    with pytest.raises(ValueError, match=r"^task_fault: one of estimator, commander"):
        fw.inject_task_fault("nope", 0)
    fw.reset(0)  # the fault survives a rebuild, as a bug would
    fw.advance_to(0)
    commander = next(t for t in fw.scheduler.tasks if t.name == "commander")
    assert commander.stats.errors == 1


def test_the_cli_hook_parses_name_at_seconds():
    assert parse_args(["--task-fault", "inner@9.5"]).task_faults == (("inner", 9_500_000),)
    for bad in ("inner", "inner@-1", "@3", "inner@x"):
        with pytest.raises(SystemExit):
            parse_args(["--task-fault", bad])


def test_sys_status_prearm_health_is_the_arming_checks_not_only_the_estimate() -> None:
    """PX4 sets SYS_STATUS's PREARM_CHECK health when an arm request would pass its checks
    (a ground station shows "Ready to fly" from it); AHRS stays the estimate's health."""
    fw = Firmware(VehicleParams(), external_state=True)
    fw.reset(0)
    telemetry = GroundProtocol(fw, [], PX4_SITL_HOME).telemetry
    sys_status = telemetry.streams[mavlink.MAVLINK_MSG_ID_SYS_STATUS]
    ahrs, prearm = mavlink.MAV_SYS_STATUS_AHRS, mavlink.MAV_SYS_STATUS_PREARM_CHECK

    def health(t_us: int) -> int:
        return telemetry.build(sys_status, t_us).onboard_control_sensors_health

    t = 0
    for k in range(101):
        t = 2000 * k
        fw.push(dataclasses.replace(_state(), t_us=t))  # a healthy hover estimate
        fw.advance_to(t)
    assert health(t) & ahrs and health(t) & prearm
    fw.params.set("NAC_K_D_3", 0.1)  # set, applied only when the FC rebuilds the firmware
    assert fw.commander.preflight_problems()
    assert health(t) & ahrs and not health(t) & prearm
