#!/usr/bin/env python3
"""Offboard flight with nothing but pymavlink, the way a PX4 user scripts PX4 SITL.

Take off to 2 m, fly to a second point 1 m north, land, disarm — against `ams-fc` (or a
PX4 SITL: the script uses only PX4's common-set protocol)::

    python examples/pymavlink_offboard.py --connect udpin:0.0.0.0:14540

Setpoints stream on the wall clock at 20 Hz (PX4 needs ≥ 2 Hz before and during
OFFBOARD). Each point counts as reached when LOCAL_POSITION_NED stays within
``--tolerance`` of it for one second. Every wait is bounded; a failure prints one line and
exits with status 1.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from pymavlink import mavutil

PX4_MAIN_OFFBOARD = 6
PX4_CUSTOM_MODE = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
POSITION_ONLY = 0b0000_1101_1111_1000  # x, y, z and yaw used; velocities, accels ignored
STREAM_HZ = 20.0


class FlightError(RuntimeError):
    pass


class Vehicle:
    def __init__(self, connect: str, timeout: float) -> None:
        self.mav = mavutil.mavlink_connection(connect, source_system=246, source_component=191)
        self.timeout = timeout
        self.position: tuple[float, float, float] | None = None
        self.landed_state: int | None = None
        self.armed = False
        self.acks: dict[int, int] = {}
        self.target = (0.0, 0.0, 0.0)
        self._next_send = 0.0

    def pump(self) -> None:
        """Read what arrived; keep the setpoint stream flowing."""
        msg = self.mav.recv_match(blocking=True, timeout=0.02)
        while msg is not None:
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                self.position = (msg.x, msg.y, msg.z)
            elif kind == "EXTENDED_SYS_STATE":
                self.landed_state = msg.landed_state
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            elif kind == "COMMAND_ACK":
                self.acks[msg.command] = msg.result
            elif kind == "STATUSTEXT":
                print(f"vehicle: {msg.text}")
            msg = self.mav.recv_match(blocking=False)
        now = time.monotonic()
        if now >= self._next_send:
            self._next_send = now + 1.0 / STREAM_HZ
            self.mav.mav.set_position_target_local_ned_send(
                0, self.mav.target_system, self.mav.target_component,
                mavutil.mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
                *self.target, 0, 0, 0, 0, 0, 0, 0.0, 0.0,
            )  # fmt: skip

    def wait(self, what: str, done, timeout: float | None = None) -> None:
        deadline = time.monotonic() + (timeout or self.timeout)
        while not done():
            if time.monotonic() > deadline:
                raise FlightError(f"timed out waiting for {what}")
            self.pump()

    def command(self, what: str, command: int, *params: float, retry_s: float = 0.0) -> None:
        """COMMAND_LONG until ACCEPTED; a refusal is retried for ``retry_s`` (arming: PX4
        answers a failed pre-arm check TEMPORARILY_REJECTED, ams-fc DENIED)."""
        deadline = time.monotonic() + retry_s
        while True:
            self.acks.pop(command, None)
            p = [float(x) for x in params] + [0.0] * (7 - len(params))
            self.mav.mav.command_long_send(
                self.mav.target_system, self.mav.target_component, command, 0, *p
            )
            self.wait(f"the answer to {what}", lambda: command in self.acks)
            result = self.acks[command]
            if result == mavutil.mavlink.MAV_RESULT_ACCEPTED:
                return
            if time.monotonic() > deadline:
                name = mavutil.mavlink.enums["MAV_RESULT"][result].name
                raise FlightError(f"{what} refused: {name}")
            time.sleep(0.5)

    def distance(self) -> float:
        assert self.position is not None
        return math.dist(self.position, self.target)

    def fly_to(self, target: tuple[float, float, float], tolerance: float) -> float:
        """Fly to ``target`` (NED, m); the mean distance over the second it stayed within."""
        self.target = target
        inside_since, samples = None, []
        deadline = time.monotonic() + self.timeout
        while True:
            self.pump()
            d = self.distance()
            if d > tolerance:
                inside_since, samples = None, []
            else:
                inside_since = inside_since or time.monotonic()
                samples.append(d)
                if time.monotonic() - inside_since >= 1.0:
                    return sum(samples) / len(samples)
            if time.monotonic() > deadline:
                raise FlightError(f"did not reach {target} within {tolerance} m (at {d:.3f} m)")


def fly(v: Vehicle, altitude: float, tolerance: float) -> None:
    hb = v.mav.wait_heartbeat(timeout=v.timeout)
    if hb is None:
        raise FlightError("no heartbeat")
    v.mav.target_system, v.mav.target_component = hb.get_srcSystem(), hb.get_srcComponent()
    print(f"vehicle {v.mav.target_system}/{v.mav.target_component}")
    v.wait("LOCAL_POSITION_NED", lambda: v.position is not None)
    x, y, _ = v.position
    v.target = (x, y, -altitude)
    end = time.monotonic() + 1.0
    v.wait("a second of streaming", lambda: time.monotonic() > end)  # stream before OFFBOARD
    v.command("arming", mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, retry_s=v.timeout)
    v.command("OFFBOARD", mavutil.mavlink.MAV_CMD_DO_SET_MODE, PX4_CUSTOM_MODE, PX4_MAIN_OFFBOARD)
    for i, target in enumerate([(x, y, -altitude), (x + 1.0, y, -altitude)], start=1):
        error = v.fly_to(target, tolerance)
        print(f"reached point {i} {target}: mean distance {error:.3f} m")
    v.command("landing", mavutil.mavlink.MAV_CMD_NAV_LAND)
    on_ground = mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND
    v.wait("touchdown", lambda: v.landed_state == on_ground, timeout=4 * v.timeout)
    if v.armed:
        v.command("disarming", mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    v.wait("the disarmed heartbeat", lambda: not v.armed)
    print("landed and disarmed")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", default="udpin:0.0.0.0:14540", help="pymavlink connection")
    p.add_argument("--altitude", type=float, default=2.0, help="m above the start")
    p.add_argument("--tolerance", type=float, default=0.2, help="m")
    p.add_argument("--timeout", type=float, default=30.0, help="wall s bound of each wait")
    args = p.parse_args(argv)
    try:
        fly(Vehicle(args.connect, args.timeout), args.altitude, args.tolerance)
    except FlightError as err:
        print(f"pymavlink_offboard: error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
