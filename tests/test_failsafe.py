"""Failsafe detection (ams_fc.failsafe) and the commander's actions on it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ams_fc.commander import Commander, CommanderConfig, FlightMode, Verdict
from ams_fc.failsafe import FailsafeConfig, FailsafeMonitor
from ams_fc.topics import TrajectorySetpoint, VehicleState

TICK = 10_000  # the commander's 100 Hz


def _state(
    position=(0.0, 0.0, 2.0), flags=frozenset(), euler=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0)
) -> VehicleState:
    z3 = np.zeros(3)
    return VehicleState(
        t_us=0, position=np.array(position, float), velocity=np.array(velocity, float),
        euler=np.array(euler, float), euler_rates=z3, omega_body=z3, joint_angles=np.zeros(2),
        joint_rates=np.zeros(2), healthy=not flags, flags=frozenset(flags),
    )  # fmt: skip


def _setpoint(t_us: int, position=(0.0, 0.0, 2.0), position_only=False) -> TrajectorySetpoint:
    z2, z3 = np.zeros(2), np.zeros(3)
    return TrajectorySetpoint(
        t_us, np.array(position, float), z3, z3, 0.0, z2, z2, z2, position_only
    )


def _first_failure(monitor: FailsafeMonitor, states, setpoint=None):
    """(time of the first failure in s, the failure) over one state per tick."""
    for k, state in enumerate(states):
        failure = monitor.check(k * TICK, state, setpoint)
        if failure is not None:
            return k * TICK * 1e-6, failure
    return None, None


def test_a_stale_sensor_is_declared_after_its_timeout_and_lands() -> None:
    m = FailsafeMonitor(FailsafeConfig(sensor_timeout=0.2))
    states = [_state()] * 10 + [_state(flags={"no_aiding"})] * 50
    t, failure = _first_failure(m, states)
    assert t == pytest.approx(0.1 + 0.2)
    assert failure.kind == "sensors" and failure.action == "land"
    assert failure.text == "Failsafe: sensor data stale (no_aiding): landing"


def test_without_the_imu_nothing_can_be_flown_and_the_motors_stop() -> None:
    m = FailsafeMonitor(FailsafeConfig(sensor_action="land"))
    _, failure = _first_failure(m, [_state(flags={"no_imu", "no_aiding"})] * 50)
    assert failure.action == "terminate" and "no_aiding, no_imu" in failure.text


def test_an_unhealthy_estimator_is_declared_after_its_timeout() -> None:
    m = FailsafeMonitor(FailsafeConfig(estimator_timeout=0.5, estimator_action="hold"))
    t, failure = _first_failure(m, [_state(flags={"rejecting:pose"})] * 100)
    assert t == pytest.approx(0.5) and failure.kind == "estimator" and failure.action == "hold"
    assert "rejecting:pose" in failure.text


def test_a_flag_that_clears_in_time_is_no_failure() -> None:
    m = FailsafeMonitor(FailsafeConfig(sensor_timeout=0.2))
    flickering = [_state(flags={"no_imu"})] * 15 + [_state()] + [_state(flags={"no_imu"})] * 15
    assert _first_failure(m, flickering) == (None, None)


def test_the_geofence_fires_once_per_breach() -> None:
    m = FailsafeMonitor(FailsafeConfig(geofence_radius=5.0, geofence_altitude=10.0))
    assert m.check(0, _state((4.0, 0.0, 2.0)), None) is None
    failure = m.check(TICK, _state((3.0, 4.1, 2.0)), None)  # 5.08 m out
    assert failure.kind == "geofence" and failure.action == "hold"
    assert m.check(2 * TICK, _state((6.0, 0.0, 2.0)), None) is None  # still out: said already
    assert m.check(3 * TICK, _state((1.0, 0.0, 2.0)), None) is None  # back in
    assert m.check(4 * TICK, _state((0.0, 0.0, 10.5)), None).kind == "geofence"  # the ceiling


def test_no_geofence_by_default() -> None:
    assert FailsafeMonitor().check(0, _state((1e4, 0.0, 1e3)), None) is None


@pytest.mark.parametrize(
    ("state", "setpoint"),
    [
        (_state(euler=(0.0, np.radians(70.0), 0.0)), None),  # tilted past 60°
        (_state((0.0, 0.0, 2.0)), _setpoint(0, (4.0, 0.0, 2.0))),  # 4 m off a trajectory
    ],
)
def test_divergence_lasting_its_time_lands(state: VehicleState, setpoint) -> None:
    m = FailsafeMonitor(FailsafeConfig(div_time=1.0))
    t, failure = _first_failure(m, [state] * 150, setpoint)
    assert t == pytest.approx(1.0) and failure.kind == "divergence" and failure.action == "land"


def test_a_bare_position_step_far_away_is_not_divergence() -> None:
    m = FailsafeMonitor()
    far_step = _setpoint(0, (40.0, 0.0, 2.0), position_only=True)  # flown shaped, on its way
    assert _first_failure(m, [_state()] * 300, far_step) == (None, None)


def test_a_non_finite_estimate_is_divergence_at_once() -> None:
    m = FailsafeMonitor(FailsafeConfig(div_time=1.0))
    t, failure = _first_failure(m, [_state((np.nan, 0.0, 2.0))] * 20)
    assert failure.kind == "divergence" and t == 0.0


@pytest.mark.parametrize("field", ["sensor_timeout", "estimator_timeout", "div_time", "div_pos"])
def test_thresholds_must_be_positive(field: str) -> None:
    with pytest.raises(ValueError, match=field):
        FailsafeConfig(**{field: 0.0})


# -- the commander acting on them -------------------------------------------------------------
def _flying(failsafe: FailsafeConfig | None = None) -> tuple[Commander, int]:
    """A commander armed in OFFBOARD, in the air, with a stream at 50 Hz; returns (c, t)."""
    c = Commander(CommanderConfig(), failsafe)
    c.update(0, _state(velocity=(0.0, 0.0, 1.0)))
    assert c.arm(0).accepted
    for t in range(0, 100_001, 20_000):
        c.offboard_setpoint(_setpoint(t), t)
    assert c.set_mode(FlightMode.OFFBOARD, 100_000).accepted
    c.update(110_000, _state(velocity=(0.0, 0.0, 1.0)))  # moving: not landed
    assert not c.landed
    return c, 110_000


def _fly(c: Commander, t: int, seconds: float, state: VehicleState) -> int:
    for _ in range(round(seconds * 100)):
        t += TICK
        if c.mode is FlightMode.OFFBOARD:
            c.offboard_setpoint(_setpoint(t), t)
        c.update(t, state)
    return t


def test_stale_sensors_in_offboard_land_and_say_so() -> None:
    c, t = _flying()
    _fly(c, t, 0.5, _state(flags={"no_aiding"}))
    assert c.mode is FlightMode.AUTO_LAND
    assert c.failsafe == "Failsafe: sensor data stale (no_aiding): landing"
    assert c.failsafe in c.events and "Mode: AUTO_LAND" in c.events
    # The operator takes over with a commanded mode: the failsafe ends.
    assert c.set_mode(FlightMode.POSCTL, t + 600_000).accepted and c.failsafe is None


def test_without_aiding_the_landing_is_detected_on_the_thrust_not_the_drifting_velocity():
    """Dead reckoning after the aiding is lost: the estimated velocity drifts (here 0.3 m/s,
    3× the still speed), so — PX4's land detector without a position lock — the ground is
    the commanded thrust falling under landed_thrust of hover with the body not turning."""
    c, t = _flying()
    drifting = _state(flags={"no_aiding"}, velocity=(0.2, 0.0, 0.22))
    t = _fly(c, t, 0.5, drifting)
    assert c.mode is FlightMode.AUTO_LAND
    for _ in range(300):  # descending: the thrust near hover is flight, however slow
        t += TICK
        c.update(t, drifting, thrust_ratio=0.9)
    assert not c.on_ground and c.armed
    turning = dataclasses.replace(drifting, omega_body=np.radians([0.0, 0.0, 30.0]))
    for _ in range(200):  # a low thrust while spinning at 30 deg/s is no landing
        t += TICK
        c.update(t, turning, thrust_ratio=0.1)
    assert not c.landed
    for _ in range(20):
        t += TICK
        c.update(t, drifting, thrust_ratio=0.1)
    assert c.ground_contact and not c.landed
    for _ in range(100 + 200 + 5):  # landed_time_s, then disarm_after_land_s
        t += TICK
        c.update(t, drifting, thrust_ratio=0.1)
    assert "Landing detected" in c.events and not c.armed


def test_a_second_landing_failsafe_goes_on_with_the_landing_under_way():
    """A failure that lands while a landing is flown (the estimate stops converging after
    the aiding is lost) is announced, and the descent goes on from where it is."""
    c, t = _flying(FailsafeConfig(estimator_timeout=0.1))
    t = _fly(c, t, 0.5, _state(flags={"no_aiding"}, velocity=(0.0, 0.0, -0.5)))
    assert c.mode is FlightMode.AUTO_LAND
    descending = _state(flags={"no_aiding"}, velocity=(0.0, 0.0, -0.5))
    t_before = t + TICK
    before = c.update(t_before, descending)
    unconverged = _state(flags={"no_aiding", "not_converged"}, velocity=(0.0, 0.0, -0.5))
    t = _fly(c, t_before, 0.3, unconverged)
    assert "not_converged" in c.failsafe and c.mode is FlightMode.AUTO_LAND
    after = c.update(t, unconverged)
    # the same descent, on at MPC_LAND_SPEED, not re-anchored at the estimate
    expected = before.position[2] - 0.5 * (t - t_before) * 1e-6
    assert after.position[2] == pytest.approx(expected, abs=1e-9)


def test_the_geofence_holds_and_terminate_cuts_the_motors() -> None:
    c, t = _flying(FailsafeConfig(geofence_radius=3.0))
    t = _fly(c, t, 0.1, _state((3.5, 0.0, 2.0)))
    assert c.mode is FlightMode.AUTO_LOITER and "geofence" in c.failsafe
    c, t = _flying(FailsafeConfig(estimator_action="terminate", estimator_timeout=0.1))
    _fly(c, t, 0.3, _state(flags={"covariance"}))
    assert not c.armed and "terminating (motors off)" in c.failsafe
    assert "Disarmed (forced)" in c.events


def test_a_hold_failsafe_never_interrupts_a_landing() -> None:
    c, t = _flying(FailsafeConfig(geofence_radius=3.0))
    assert c.set_mode(FlightMode.AUTO_LAND, t).accepted
    _fly(c, t, 0.1, _state((3.5, 0.0, 2.0), velocity=(0.0, 0.0, -0.5)))
    assert c.mode is FlightMode.AUTO_LAND and "geofence" in c.failsafe


def test_pre_arm_checks_deny_with_the_reason() -> None:
    problems = ["parameters changed, not applied yet"]
    c = Commander(preflight=lambda: problems)
    c.update(0, _state(flags={"no_imu"}))
    answer = c.arm(0)
    assert answer.verdict is Verdict.DENIED and not c.armed
    assert answer.text == (
        "Arming denied: estimator not ready (no_imu); parameters changed, not applied yet"
    )
    c.update(TICK, _state())
    assert "parameters changed" in c.arm(TICK).text
    problems.clear()
    assert c.arm(2 * TICK).accepted
