"""The current MAVSDK-Python (PyPI ``mavsdk`` 4.x: the native binding, no ``mavsdk_server``)
flies the real `ams-plant` + `ams-fc` as it flies PX4 SITL — from a first start.

One flow, as a new user meets it, on a cold numba cache (an empty ``NUMBA_CACHE_DIR`` for
the FC: the first start after an install):

* it discovers the vehicle within 5 s of `ams-fc` starting — the boot heartbeat
  (:mod:`ams_fc.boot`) — and its arming is refused while the firmware compiles and loads;
* then the flight: health, one setpoint, arm, ``offboard.start()`` (MAVSDK 4 sends a single
  setpoint, switches, and streams only then: PX4's offboardCheck accepts one setpoint
  younger than COM_OF_LOSS_T), two setpoints reached, ``land()`` from 2 m, landed and
  disarmed within 8 s of simulated time (the FC's clock, from the ATTITUDE timestamps).

A pymavlink companion streams the arm's ``ARM_SP`` (MAVSDK has no API for it,
docs/mavlink.md). Every wait is bounded (the boot's by a cold compile on a loaded machine);
the processes are stopped however the test ends.
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path
from typing import Any

import pytest

from tests.helpers import HOST, ArmCompanion, Sitl, first, sitl

masync = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.component_type import ComponentType  # noqa: E402

JOINTS = (math.radians(20.0), math.radians(30.0))  # scenario I's, as tests/test_mavsdk.py
POINTS_NED = ((0.0, 0.0, -2.0), (1.0, 0.0, -2.0))
REACH_M = 0.2
SETTLED_M_S = 0.05
DISCOVERY_S = 5.0  # the bound, from the FC's start
LAND_SIM_S = 8.0  # land() from 2 m to disarmed, simulated seconds
PHASE_TIMEOUT_S = 60.0  # wall-clock bound of each phase (lockstep runs near real time)
BOOT_TIMEOUT_S = 900.0  # the FC loads (or, on a cold numba cache, compiles) before it is armable


def _mavsdk() -> Any:
    config = masync.Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    return masync.Mavsdk(config)


async def _discover(port: int, started: float) -> tuple[Any, Any, float]:
    """(Mavsdk, the first autopilot, wall seconds from ``started``) listening on ``port``."""
    mavsdk = _mavsdk()
    await mavsdk.add_any_connection(f"udpin://{HOST}:{port}")
    drone = await mavsdk.first_autopilot(timeout_s=PHASE_TIMEOUT_S)
    assert drone is not None, "MAVSDK found no autopilot"
    return mavsdk, drone, time.monotonic() - started


async def _fly(sim: Sitl, log: dict[str, Any]) -> None:
    mavsdk, drone, log["found_s"] = await _discover(sim.ground_ports[0], sim.fc_started)
    try:
        action, offboard = ActionAsync(drone), OffboardAsync(drone)
        telemetry = TelemetryAsync(drone)
        try:  # still compiling and loading: not armable yet, and told so
            await asyncio.wait_for(action.arm(), 10.0)
            log["arm_while_booting"] = "accepted"
        except ActionError as refused:
            log["arm_while_booting"] = str(refused)
        log["booting_when_refused"] = "booted" not in sim.fc_stderr()
        clock = {"us": 0}  # the FC's simulated time, from its ATTITUDE stream

        async def follow_clock() -> None:
            async for att in telemetry.subscribe_attitude_euler():
                clock["us"] = att.timestamp_us

        ticker = asyncio.create_task(follow_clock())
        await first(
            telemetry.subscribe_health(),
            lambda h: h.is_local_position_ok and h.is_home_position_ok and h.is_armable,
            BOOT_TIMEOUT_S,
        )
        await offboard.set_position_ned(PositionNedYaw(*POINTS_NED[0], 0.0))  # one setpoint
        await asyncio.wait_for(action.arm(), 10.0)
        await asyncio.wait_for(offboard.start(), 10.0)  # the switch PX4 accepts
        mode = await first(telemetry.subscribe_flight_mode(), lambda m: m.name == "OFFBOARD", 10.0)
        log["mode"] = mode.name
        for target in POINTS_NED:
            await offboard.set_position_ned(PositionNedYaw(*target, 0.0))
            pv = await first(
                telemetry.subscribe_position_velocity_ned(),
                lambda pv, tg=target: (
                    math.dist((pv.position.north_m, pv.position.east_m, pv.position.down_m), tg)
                    < REACH_M
                ),
                PHASE_TIMEOUT_S,
            )
            log[str(target)] = round(pv.position.down_m, 3)
            await first(  # settled there before the next move (as a script waits at a point)
                telemetry.subscribe_position_velocity_ned(),
                lambda pv: (
                    math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s)
                    < SETTLED_M_S
                ),
                PHASE_TIMEOUT_S,
            )
        await asyncio.wait_for(offboard.stop(), 10.0)
        await asyncio.wait_for(action.land(), 10.0)
        land_us = clock["us"]
        await first(telemetry.subscribe_armed(), lambda armed: not armed, PHASE_TIMEOUT_S)
        log["land_to_disarm_sim_s"] = round((clock["us"] - land_us) * 1e-6, 2)
        ticker.cancel()
    finally:
        mavsdk.destroy()


def test_mavsdk4_first_start_discovered_in_5_s_then_offboard_flight_lands_and_disarms(
    tmp_path: Path,
) -> None:
    log: dict[str, Any] = {}
    cold = {"NUMBA_CACHE_DIR": str(tmp_path / "numba_cache")}  # empty: nothing compiled yet
    with sitl(tmp_path, links=2, fc_env=cold) as sim, ArmCompanion(sim.ground_ports[1], JOINTS):
        try:
            asyncio.run(asyncio.wait_for(_fly(sim, log), BOOT_TIMEOUT_S + 6 * PHASE_TIMEOUT_S))
        finally:
            print("MAVSDK 4 flight:", log)
        stats = sim.wait_stats(lambda st: not st["armed"])
    assert log["found_s"] < DISCOVERY_S, log
    assert log["arm_while_booting"] != "accepted", log
    assert log["booting_when_refused"], "the FC had booted: the refusal tested nothing"
    assert log["mode"] == "OFFBOARD"
    assert 0.0 < log["land_to_disarm_sim_s"] < LAND_SIM_S, log
    commands = stats["ground"]["commands"]
    assert commands.get("MAV_CMD_DO_SET_MODE:ACCEPTED", 0) >= 1, commands
    assert commands.get("MAV_CMD_DO_SET_MODE:TEMPORARILY_REJECTED", 0) == 0, commands
    assert stats["armed"] is False and stats["mode"] == "AUTO_LAND", stats
    x, y, z = sim.truth_position_nwu()
    assert math.dist((x, -y), POINTS_NED[1][:2]) < 0.3 and z < 0.45  # landed where it was sent
