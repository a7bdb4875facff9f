"""Firmware plumbing: scheduler rates and overruns, parameters, commander rules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ams_common.vehicle import VehicleParams
from ams_fc.commander import Commander, CommanderConfig, FlightMode, TakeoffState, Verdict
from ams_fc.firmware import Firmware
from ams_fc.params import MAX_NAME_LENGTH
from ams_fc.scheduler import Scheduler
from ams_fc.topics import TrajectorySetpoint, VehicleState


# -- scheduler ------------------------------------------------------------------------------
def test_tasks_run_at_their_rates_in_lockstep_and_in_priority_order():
    s = Scheduler()
    runs: list[tuple[str, int]] = []
    for name, rate in (("estimator", 250.0), ("outer", 100.0), ("inner", 500.0)):
        s.add(name, rate, lambda t, n=name: runs.append((n, t)))
    for t in range(0, 1_000_000, 1000):  # the plant's 1 kHz clock
        s.run_due(t)
    counts = {n: sum(1 for r in runs if r[0] == n) for n in ("estimator", "outer", "inner")}
    assert counts == {"estimator": 250, "outer": 100, "inner": 500}
    assert [n for n, t in runs if t == 0] == ["estimator", "outer", "inner"]
    assert all(t % 2000 == 0 for n, t in runs if n == "inner")


def test_real_time_lateness_and_overruns_are_counted():
    """On its own wall clock (as spin does) a task three periods late skips them."""
    s = Scheduler()
    task = s.add("inner", 500.0, lambda t: None)
    # wall-clock readings at each run: the third run starts three periods late
    for now, wall in ((0, 0), (2000, 2500), (8000, 9000), (10000, 10100)):
        s.run_due(now, wall_clock=lambda wall=wall: wall, skip_until_us=wall)
    assert task.stats.overruns == 1
    assert task.stats.late_max_us > 2000
    assert task.next_due_us > 10000  # missed periods are skipped, not burst
    assert task.stats.runs == 4


def test_following_a_plant_clock_runs_every_period_however_late():
    """ams-fc --realtime: the schedule is the plant's clock; the wall clock only measures.
    A period late on the wall clock still runs at its simulated time (it is counted); only a
    backlog of newer sensor data (``skip_until_us``) skips what it supersedes."""
    s = Scheduler()
    runs: list[int] = []
    task = s.add("inner", 500.0, runs.append)
    for now, wall in ((0, 0), (2000, 2500), (8000, 13000), (10000, 13100)):
        s.run_due(now, wall_clock=lambda wall=wall: wall)
    assert runs == [0, 2000, 4000, 6000, 8000, 10000]
    assert task.stats.overruns == 4  # 4000 … 10000 each started a period or more late
    s.run_due(16000, wall_clock=lambda: 16000, skip_until_us=20000)  # a backlog up to 20 ms
    assert runs[-1] == 12000 and task.next_due_us == 22000


def test_spin_runs_on_a_clock():
    s = Scheduler()
    runs = []
    s.add("task", 1000.0, runs.append)
    now = [0]

    def clock() -> int:
        return now[0]

    def sleep(seconds: float) -> None:
        now[0] += round(seconds * 1e6)

    s.spin(10_000, clock, sleep)
    assert runs == list(range(0, 10_000, 1000))


# -- parameters -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def firmware() -> Firmware:
    return Firmware(VehicleParams().with_mass_error(-0.2))


def test_parameter_names_fit_mavlink(firmware):
    names = firmware.params.names()
    assert len(names) == len(set(names)) > 100
    assert all(len(n) <= MAX_NAME_LENGTH and n.upper() == n for n in names)


def test_parameters_round_trip_and_refuse_bad_values(firmware):
    p = firmware.params
    assert p.get("NAC_LAM_0") == p.config.inner.Lambda[0]
    assert p.set("NAC_LAM_0", 11.5) == 11.5 and p.config.inner.Lambda[0] == 11.5
    generation = p.generation
    with pytest.raises(ValueError, match=r"^NAC_LAM_0: -1 is below the minimum"):  # its range
        p.set("NAC_LAM_0", -1.0)
    assert p.get("NAC_LAM_0") == 11.5 and p.generation == generation  # nothing changed
    with pytest.raises(ValueError, match=r"^NOPE: unknown parameter"):
        p.set("NOPE", 1.0)
    assert p.set("MRAC_ATT", 1) == 1 and p.config.mrac.attitude == "small_angle"
    with pytest.raises(ValueError, match=r"MRAC_ATT: must be 0\.\.1"):
        p.set("MRAC_ATT", 2)
    assert p.set("MIX_AIRM", 1) == 1 and p.config.mixer.airmode is True
    with pytest.raises(ValueError, match="must be 0 or 1"):
        p.set("MIX_AIRM", 3)
    p.reset()
    assert p.get("NAC_LAM_0") == p.config.inner.Lambda[0] != 11.5


def test_a_parameter_change_reaches_the_controllers_on_reset():
    fw = Firmware(VehicleParams())
    fw.params.set("SYS_CTRL", 1)  # baseline
    fw.reset()
    assert type(fw.position_controller).__name__ == "BaselinePositionController"


# -- commander ------------------------------------------------------------------------------
def _state(t_us: int, healthy: bool = True, z: float = 2.0, vz: float = 0.0) -> VehicleState:
    return VehicleState(
        t_us=t_us, position=np.array([0.0, 0.0, z]), velocity=np.array([0.0, 0.0, vz]),
        euler=np.zeros(3), euler_rates=np.zeros(3), omega_body=np.zeros(3),
        joint_angles=np.zeros(2), joint_rates=np.zeros(2), healthy=healthy,
        flags=frozenset() if healthy else frozenset({"not_converged"}),
    )  # fmt: skip


def _setpoint(t_us: int) -> TrajectorySetpoint:
    z3, z2 = np.zeros(3), np.zeros(2)
    return TrajectorySetpoint(t_us, np.array([1.0, 0.0, 2.0]), z3, z3, 0.0, z2, z2, z2)


def test_arming_needs_a_healthy_estimate_unless_forced():
    c = Commander()
    c.update(0, _state(0, healthy=False))
    answer = c.arm(0)
    assert answer.verdict is Verdict.DENIED and "not_converged" in answer.text
    assert c.arm(0, force=True).accepted and c.armed


def test_offboard_needs_a_stream_and_its_loss_holds_then_lands():
    c = Commander(CommanderConfig(hold_before_land_s=2.0))
    c.update(0, _state(0))
    c.arm(0)
    answer = c.set_mode(FlightMode.OFFBOARD, 0)
    assert answer.verdict is Verdict.TEMPORARILY_REJECTED
    assert "no offboard setpoint stream" in answer.text
    for t in (0, 100_000, 200_000):
        c.offboard_setpoint(_setpoint(t), t)
    assert c.set_mode(FlightMode.OFFBOARD, 200_000).accepted
    assert c.update(250_000, _state(250_000)).position[0] == 1.0  # flies the stream
    t = 1_300_000  # > 1 s without a setpoint
    sp = c.update(t, _state(t))
    assert c.mode is FlightMode.AUTO_LOITER and "Failsafe: offboard setpoints lost" in c.events
    np.testing.assert_allclose(sp.position, [0.0, 0.0, 2.0])  # holds where it is
    t += 2_100_000
    c.update(t, _state(t))
    assert c.mode is FlightMode.AUTO_LAND
    later = c.update(t + 1_000_000, _state(t + 1_000_000, vz=-0.5))
    assert later.position[2] == pytest.approx(2.0 - 0.5 * 1.0)  # descends at MPC_LAND_SPEED


def test_ground_contact_is_declared_when_the_descent_stops_under_the_landing_reference():
    """PX4's first land-detector stage: descending at MPC_LAND_SPEED is flight; stopping
    while the reference goes on down is contact (the controllers then level); stillness for
    landed_time_s is the landing."""
    c = Commander(CommanderConfig(contact_gap=0.1, landed_time_s=1.0))
    c.update(0, _state(0))
    c.arm(0)
    assert c.set_mode(FlightMode.AUTO_LAND, 0).accepted
    ticks = iter(range(0, 10_000_000, 10_000))  # the commander's 100 Hz

    def fly(seconds: float, z=None) -> None:
        for _ in range(round(seconds * 100)):
            t = next(ticks)
            if z is None:  # down with the reference
                c.update(t, _state(t, z=2.0 - 0.5e-6 * t, vz=-0.5))
            else:
                c.update(t, _state(t, z=z))

    fly(2.0)
    assert not c.on_ground
    fly(0.14, z=1.0)  # stopped: the reference goes on down, 0.07 m below so far
    assert not c.ground_contact
    fly(0.1, z=1.0)
    assert c.ground_contact and c.on_ground and not c.landed
    fly(1.0, z=1.0)
    assert c.landed and "Landing detected" in c.events


def test_ground_contact_on_the_collapsing_thrust_and_kept_through_the_touchdown_bounce():
    """PX4's "low throttle" sign: a stiff vertical loop drops the thrust within tens of ms
    of the touchdown, long before the reference is ``contact_gap`` below — contact is
    declared then. And the bounce (0.1–0.15 m/s on the estimate) does not end it: "stopped"
    is slower than half the landing speed (PX4's max_climb_rate), not the landed test's
    stillness."""
    c = Commander(CommanderConfig(contact_gap=0.1, landed_thrust=0.3, land_speed=0.5))
    c.update(0, _state(0))
    c.arm(0)
    assert c.set_mode(FlightMode.AUTO_LAND, 0).accepted
    t = 0
    for _ in range(200):  # 2 s down with the reference at hover thrust
        t += 10_000
        c.update(t, _state(t, z=2.0 - 0.5e-6 * t, vz=-0.5), thrust_ratio=1.0)
    assert not c.on_ground
    z = 2.0 - 0.5e-6 * t
    t += 10_000
    c.update(t, _state(t, z=z, vz=0.12), thrust_ratio=0.8)  # stopped, the thrust still up
    assert not c.ground_contact
    for vz in (0.09, 0.14, -0.12, 0.05):  # the loop cut the thrust; the feet bounce
        t += 10_000
        c.update(t, _state(t, z=z, vz=vz), thrust_ratio=0.1)
        assert c.ground_contact, vz
    t += 10_000
    c.update(t, _state(t, z=z + 0.1, vz=0.4), thrust_ratio=0.1)  # climbing: not on the ground
    assert not c.ground_contact


def test_disarm_is_refused_in_the_air_unless_forced():
    c = Commander()
    c.update(0, _state(0))
    c.arm(0)
    for t in (0, 100_000, 1_100_000):
        c.offboard_setpoint(_setpoint(t), t)
    c.set_mode(FlightMode.OFFBOARD, 100_000)
    c.update(1_150_000, _state(1_150_000, z=1.0, vz=0.3))  # spooled up, asked to climb 1 m
    answer = c.disarm()
    assert answer.verdict is Verdict.TEMPORARILY_REJECTED and "not landed" in answer.text
    assert c.disarm(force=True).accepted and not c.armed


def test_refusals_say_whether_a_retry_can_help():
    """DENIED: never in this configuration; TEMPORARILY_REJECTED: the state may change."""
    c = Commander(CommanderConfig(arm_enabled=False))
    c.update(0, _state(0))
    for answer in (c.arm(0), c.arm(0, force=True)):  # forcing skips checks, not the config
        assert answer.verdict is Verdict.DENIED and "disabled" in answer.text
    assert not c.armed
    c = Commander()
    c.update(0, _state(0))
    answer = c.set_px4_mode(2, 0, 0)  # ALTCTL: this commander has no such mode
    assert answer.verdict is Verdict.DENIED and "2/0 unsupported" in answer.text
    assert c.mode is FlightMode.POSCTL
    assert c.set_mode(FlightMode.AUTO_TAKEOFF, 0).verdict is Verdict.TEMPORARILY_REJECTED
    assert c.set_px4_mode(4, 6, 0).accepted and c.mode is FlightMode.AUTO_LAND


def test_takeoff_climbs_to_its_target_or_the_default_height():
    c = Commander(CommanderConfig(takeoff_speed=1.0, takeoff_altitude=2.5, spoolup_time=0.0))
    c.update(0, _state(0, z=0.4))
    assert c.arm(0).accepted
    answer = c.takeoff(0, target_z=0.3)  # below the vehicle: asking again cannot help
    assert answer.verdict is Verdict.DENIED and "not above" in answer.text
    assert c.takeoff(0, target_z=1.5).accepted and c.mode is FlightMode.AUTO_TAKEOFF
    c.update(0, _state(0, z=0.4))
    assert c.update(500_000, _state(500_000, z=0.9)).position[2] == pytest.approx(0.9)
    sp = c.update(1_200_000, _state(1_200_000, z=1.5))
    assert sp.position[2] == pytest.approx(1.5) and c.mode is FlightMode.AUTO_LOITER
    c.set_mode(FlightMode.POSCTL, 2_000_000)
    assert c.takeoff(2_000_000).accepted  # no target: COM_TKO_ALT above where it is
    c.update(2_000_000, _state(2_000_000, z=1.5))
    sp = c.update(9_000_000, _state(9_000_000, z=4.0))
    assert sp.position[2] == pytest.approx(1.5 + 2.5)


def test_px4_custom_mode_encoding():
    assert FlightMode.OFFBOARD.px4_custom_mode == 6 << 16
    assert FlightMode.AUTO_LAND.px4_custom_mode == (4 << 16) | (6 << 24)
    assert FlightMode.from_px4(4, 6) is FlightMode.AUTO_LAND


def test_a_task_that_raises_is_counted_and_the_schedule_goes_on():
    s = Scheduler()
    good = []

    def bad(t: int) -> None:
        raise RuntimeError("boom")

    failing = s.add("bad", 500.0, bad)
    s.add("good", 500.0, good.append)
    for t in range(0, 10_000, 1000):
        s.run_due(t)
    assert failing.stats.errors == 5 and "boom" in failing.stats.last_error
    assert good == list(range(0, 10_000, 2000))


# -- take-off handling and offboard entry as PX4's ----------------------------------------
def test_offboard_is_available_on_one_recent_setpoint_as_px4s_offboard_check():
    """MAVSDK sends one setpoint, then switches (offboardCheck.cpp: younger than
    COM_OF_LOSS_T is enough); an older one, or an unhealthy estimate, is refused."""
    c = Commander(CommanderConfig(offboard_loss_timeout=1.0))
    c.update(0, _state(0))
    c.arm(0)
    c.offboard_setpoint(_setpoint(0), 0)
    assert c.set_mode(FlightMode.OFFBOARD, 900_000).accepted
    c.set_mode(FlightMode.POSCTL, 1_000_000)
    answer = c.set_mode(FlightMode.OFFBOARD, 1_100_000)  # 1.1 s old
    assert answer.verdict is Verdict.TEMPORARILY_REJECTED and "COM_OF_LOSS_T" in answer.text
    c.offboard_setpoint(_setpoint(1_200_000), 1_200_000)
    c.update(1_200_000, _state(1_200_000, healthy=False))
    answer = c.set_mode(FlightMode.OFFBOARD, 1_200_000)
    assert answer.verdict is Verdict.TEMPORARILY_REJECTED and "estimate" in answer.text


def test_armed_on_the_ground_it_idles_until_a_take_off_is_wanted():
    """PX4's Takeoff.cpp: spool-up, ready for take-off (idle: no lift, landed, disarm
    accepted) whatever POSCTL holds; a take-off afterwards flies; landed again, ready."""
    c = Commander(CommanderConfig(spoolup_time=1.0, landed_time_s=1.0, disarm_after_land_s=60.0))
    ground = 0.4
    c.update(0, _state(0, z=ground))
    assert c.takeoff_state is TakeoffState.DISARMED and not c.idle
    assert c.arm(0).accepted and c.takeoff_state is TakeoffState.SPOOLUP and c.idle
    for t in range(0, 10_000_001, 10_000):  # 10 s armed in POSCTL, the hold at the vehicle
        c.update(t, _state(t, z=ground + 0.01 * math.sin(t * 1e-5)))  # estimate noise
        if t == 990_000:
            assert c.takeoff_state is TakeoffState.SPOOLUP
    assert c.takeoff_state is TakeoffState.READY_FOR_TAKEOFF and c.idle and c.landed
    assert c.disarm().accepted and c.takeoff_state is TakeoffState.DISARMED
    t = 11_000_000
    c.arm(t)
    assert c.takeoff(t).accepted
    sp = c.update(t + 500_000, _state(t + 500_000, z=ground))  # spooling up: the climb waits
    assert c.idle and sp.position[2] == pytest.approx(ground)
    c.update(t + 1_000_000, _state(t + 1_000_000, z=ground))
    assert c.takeoff_state is TakeoffState.FLIGHT and not c.idle and not c.landed
    sp = c.update(t + 1_500_000, _state(t + 1_500_000, z=ground + 0.5, vz=1.0))
    assert sp.position[2] == pytest.approx(ground + 0.5)  # climbs from the spooled-up start
    c.set_mode(FlightMode.AUTO_LAND, t + 2_000_000)
    for k in range(300):  # back on the ground, still: landed, ready for take-off again
        tk = t + 2_000_000 + k * 10_000
        c.update(tk, _state(tk, z=ground))
    assert c.landed and c.takeoff_state is TakeoffState.READY_FOR_TAKEOFF and c.idle


def test_an_offboard_climb_request_is_a_take_off_and_an_in_air_arm_skips_it():
    c = Commander(CommanderConfig(spoolup_time=0.0))
    c.update(0, _state(0, z=0.4))
    c.arm(0)
    z3, z2 = np.zeros(3), np.zeros(2)
    near = TrajectorySetpoint(0, np.array([0.0, 0.0, 0.5]), z3, z3, 0.0, z2, z2, z2)
    c.offboard_setpoint(near, 0)  # 0.1 m up: ground noise, not a take-off
    assert c.set_mode(FlightMode.OFFBOARD, 0).accepted
    c.update(10_000, _state(10_000, z=0.4))
    assert c.idle and c.landed
    c.offboard_setpoint(_setpoint(20_000), 20_000)  # 1.6 m up
    c.update(20_000, _state(20_000, z=0.4))
    assert c.takeoff_state is TakeoffState.FLIGHT and not c.landed
    flying = Commander()
    flying.update(0, _state(0))
    assert flying.arm(0, in_air=True).accepted
    assert flying.takeoff_state is TakeoffState.FLIGHT and not flying.idle
