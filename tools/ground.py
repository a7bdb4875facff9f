"""`ams-ground`: the offboard ground script, pymavlink only (docs/fc_process.md).

It connects to an `ams-fc` (or any PX4-like autopilot), streams the scenario's reference
as SET_POSITION_TARGET_LOCAL_NED (position + velocity + acceleration + yaw, NED) and
``ARM_SP`` joint setpoints, arms, switches to OFFBOARD, flies the scenario, lands and
disarms::

    ams-ground --connect udpin:0.0.0.0:14540 --scenario I

**Clock.** In lockstep the simulation runs faster or slower than real time, so the script
follows the *vehicle's* clock: every new ``time_boot_ms`` of the FC's ATTITUDE or
LOCAL_POSITION_NED (simulated time) may trigger one setpoint (at most ``--rate-hz`` in
simulated time), that of scenario time t − t_start, t_start being the vehicle time when
OFFBOARD was accepted. Before that the scenario's t = 0 reference is streamed (PX4 enters
OFFBOARD only with a stream already flowing).

**Signing.** With ``--signing-key FILE`` (the FC's key, docs/security.md) every message
sent is signed (MAVLink 2 signing, link id 0) and the vehicle's messages must be signed
too: pymavlink drops unsigned or wrongly signed ones (but RADIO_STATUS, ADSB_VEHICLE and
COLLISION, as PX4), and the summary counts them (``rejected_input``).

Every wait is bounded in wall-clock time (``--timeout``, ``--land-timeout``) and fails with
one line ``ams-ground: error: …`` and exit status 1. SIGINT stops it (status 130). The
vehicle leaving OFFBOARD on a failsafe of its own — announced by STATUSTEXT, or, where a
lossy link dropped that one message, by the HEARTBEAT's CRITICAL that PX4 repeats while a
failsafe acts — ends it with ``ams-ground: failsafe: …`` and exit status 3: the flight's
outcome, not the script's fault.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from ams_common.cli import CliParser, write_ready_file
from ams_common.vehicle import VehicleParams
from mavlink_bridge import frames
from mavlink_bridge.arm import encode_arm_setpoint
from mavlink_bridge.signing import ACCEPTED_UNSIGNED, load_key
from tools.interrupts import ctrl_c_interrupts
from tools.scenario import Scenario, load_scenario

__all__ = ["GroundError", "OffboardClient", "main"]

PX4_MAIN_OFFBOARD = 6
# Position, velocity, acceleration and yaw used; yaw rate ignored (PX4's 0x0800).
TYPE_MASK_PVA_YAW = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
PRESTREAM_S = 0.5  # simulated seconds of setpoints before the OFFBOARD switch
COMMAND_RETRY_S = 0.5  # wall seconds before a COMMAND_LONG is sent again (MAVSDK's default)
CLOCK_MESSAGES = frozenset({"ATTITUDE", "LOCAL_POSITION_NED"})


class GroundError(RuntimeError):
    """A failure reported as one line and exit status 1."""


class VehicleFailsafeError(GroundError):
    """The vehicle left OFFBOARD on a failsafe of its own (exit status 3): the flight's
    outcome, not a fault of the ground script."""


FAILSAFE_EXIT = 3


def result_name(result: int) -> str:
    """MAV_RESULT value → its name (``MAV_RESULT_DENIED``)."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else str(result)


@dataclass
class Summary:
    """What the run did, printed at the end."""

    setpoints: int = 0
    arm_setpoints: int = 0
    flown_s: float = 0.0
    vehicle_start_ms: int | None = None
    vehicle_end_ms: int | None = None
    rejected_input: int = 0  # BAD_DATA: garbage, bad CRC, refused signatures


class OffboardClient:
    """One pymavlink connection to the vehicle, with the setpoint stream driven by its clock.

    ``pump`` reads messages; each new vehicle time (``time_boot_ms``) lets ``on_tick`` send
    the stream's next setpoint, so the stream keeps flowing while the script waits for
    acknowledgements or states.
    """

    def __init__(
        self,
        connect: str,
        scenario: Scenario,
        vehicle: VehicleParams,
        rate_hz: float,
        timeout: float,
        log: Callable[[str], None] = print,
        signing_key: bytes | None = None,
    ) -> None:
        self.conn = mavutil.mavlink_connection(
            connect, source_system=245, source_component=190, dialect="common"
        )
        if signing_key is not None:
            self.conn.setup_signing(
                signing_key,
                sign_outgoing=True,
                allow_unsigned_callback=lambda mav, msg_id: msg_id in ACCEPTED_UNSIGNED,
                link_id=0,
            )
        self.scenario = scenario
        self.vehicle = vehicle
        self.period_ms = 1000.0 / rate_hz
        self.timeout = timeout
        self.log = log
        self.target = (1, 1)
        self.time_ms: int | None = None  # the latest vehicle time seen
        self.last_sent_ms: float | None = None
        self.streaming = False
        self.t_start_ms: int | None = None  # vehicle time at the OFFBOARD acceptance
        self.heartbeat: mavlink.MAVLink_heartbeat_message | None = None
        self.landed_state: int | None = None
        self.prearm_ok = False
        self.failsafe = ""  # the vehicle's last failsafe announcement (STATUSTEXT)
        self._failsafe_id = 0
        self.heartbeat_ms: int | None = None  # vehicle time when the latest heartbeat came
        self.acks: dict[int, mavlink.MAVLink_command_ack_message] = {}
        self.summary = Summary()

    # -- receiving -----------------------------------------------------------------------
    def pump(self, timeout: float = 0.05) -> list[mavlink.MAVLink_message]:
        """Read what has arrived (blocking up to ``timeout`` for the first message)."""
        out: list[mavlink.MAVLink_message] = []
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        while m is not None:
            self._handle(m)
            out.append(m)
            m = self.conn.recv_match(blocking=False)
        return out

    def _handle(self, m: mavlink.MAVLink_message) -> None:
        kind = m.get_type()
        if kind == "BAD_DATA":
            self.summary.rejected_input += 1
            return
        if kind == "HEARTBEAT" and m.get_srcComponent() == 1 and m.type != mavlink.MAV_TYPE_GCS:
            self.heartbeat = m
            self.heartbeat_ms = self.time_ms
        elif kind == "COMMAND_ACK":
            self.acks[m.command] = m
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = m.landed_state
        elif kind == "SYS_STATUS":
            bit = mavlink.MAV_SYS_STATUS_PREARM_CHECK
            self.prearm_ok = bool(m.onboard_control_sensors_health & bit)
        elif kind == "STATUSTEXT":
            self.log(f"vehicle: {m.text}")
            # A long text comes in chunks of one id (MAVLink 2): keep the failsafe's whole.
            chunk_id = int(getattr(m, "id", 0))
            if m.text.startswith("Failsafe"):
                self.failsafe, self._failsafe_id = m.text, chunk_id
            elif chunk_id and chunk_id == self._failsafe_id:
                self.failsafe += m.text
        elif kind in CLOCK_MESSAGES and (self.time_ms is None or m.time_boot_ms > self.time_ms):
            self.time_ms = m.time_boot_ms
            self.on_tick(m.time_boot_ms)

    def wait(self, what: str, done: Callable[[], object], timeout: float) -> object:
        """Pump until ``done()`` is truthy; GroundError after ``timeout`` wall seconds."""
        deadline = time.monotonic() + timeout
        while True:
            value = done()
            if value:
                return value
            if time.monotonic() >= deadline:
                raise GroundError(f"timed out after {timeout:g} s waiting for {what}")
            self.pump(min(0.05, max(0.0, deadline - time.monotonic())))

    # -- the stream ----------------------------------------------------------------------
    def scenario_time(self, t_ms: int) -> float:
        """Scenario time of vehicle time ``t_ms`` (0 before OFFBOARD was accepted)."""
        return 0.0 if self.t_start_ms is None else max(0.0, (t_ms - self.t_start_ms) * 1e-3)

    def on_tick(self, t_ms: int) -> None:
        """A new vehicle time: send the setpoint due, at most ``rate_hz`` in vehicle time."""
        if not self.streaming:
            return
        if self.last_sent_ms is not None and t_ms - self.last_sent_ms < self.period_ms - 1e-6:
            return
        self.last_sent_ms = t_ms
        self.send_setpoint(t_ms, self.scenario_time(t_ms))

    def send_setpoint(self, t_ms: int, t: float) -> None:
        """The scenario's reference at time t, stamped with vehicle time ``t_ms``."""
        r = self.scenario.reference(min(t, self.scenario.duration), self.vehicle)
        p, v, a = (frames.nwu_to_ned(x) for x in (r.position, r.velocity, r.acceleration))
        yaw_ned = float(np.arctan2(np.sin(-r.yaw), np.cos(-r.yaw)))  # ψ_NED = −ψ_NWU
        sys_id, comp_id = self.target
        self.conn.mav.set_position_target_local_ned_send(
            t_ms & 0xFFFFFFFF, sys_id, comp_id, mavlink.MAV_FRAME_LOCAL_NED, TYPE_MASK_PVA_YAW,
            *map(float, p), *map(float, v), *map(float, a), yaw_ned, 0.0,
        )  # fmt: skip
        self.conn.mav.send(
            encode_arm_setpoint(t_ms * 1000, r.joints, r.joint_rates, r.joint_accelerations)
        )
        self.summary.setpoints += 1
        self.summary.arm_setpoints += 1

    # -- commands ------------------------------------------------------------------------
    def command(self, command: int, *params: float) -> int:
        """COMMAND_LONG and its COMMAND_ACK's result (bounded by ``timeout``).

        Sent again every ``COMMAND_RETRY_S`` without an answer, with ``confirmation``
        counting up, as MAVSDK and QGroundControl do: on a lossy link the command or its
        ACK may be lost, and the commands used here are idempotent (arming an armed
        vehicle, setting the mode it is in, landing while landing are all accepted).
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        sys_id, comp_id = self.target
        name = mavlink.enums["MAV_CMD"][command].name
        self.acks.pop(command, None)
        deadline = time.monotonic() + self.timeout
        for confirmation in range(256):
            self.conn.mav.command_long_send(sys_id, comp_id, command, confirmation, *p)
            wait = min(COMMAND_RETRY_S, deadline - time.monotonic())
            with contextlib.suppress(GroundError):
                ack = self.wait(f"COMMAND_ACK of {name}", lambda: self.acks.get(command), wait)
                return ack.result
            if time.monotonic() >= deadline:
                break
        raise GroundError(
            f"timed out after {self.timeout:g} s waiting for COMMAND_ACK of {name} "
            f"({confirmation + 1} sends)"
        )

    def expect_accepted(self, what: str, command: int, *params: float) -> None:
        """Send a command; GroundError naming the result unless ACCEPTED."""
        result = self.command(command, *params)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise GroundError(f"{what} refused: {result_name(result)}")

    def main_mode(self) -> int | None:
        """PX4 main mode of the latest heartbeat."""
        hb = self.heartbeat
        return None if hb is None else (hb.custom_mode >> 16) & 0xFF

    def armed(self) -> bool:
        hb = self.heartbeat
        return hb is not None and bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def close(self) -> None:
        self.conn.close()


def fly(
    client: OffboardClient,
    duration: float,
    land: bool,
    land_timeout: float,
    in_flight: bool = False,
) -> Summary:
    """The whole flight: connect, pre-stream, arm, OFFBOARD (or, ``in_flight``, join a
    vehicle that starts in the air), scenario, land, disarm."""
    c = client
    c.log("waiting for the vehicle's heartbeat …")
    hb = c.wait("the vehicle's HEARTBEAT", lambda: c.heartbeat, c.timeout)
    c.target = (hb.get_srcSystem(), hb.get_srcComponent())
    c.log(f"vehicle {c.target[0]}/{c.target[1]} ({mavutil.mode_string_v10(hb)})")
    if in_flight:
        _join_in_flight(c)
    else:
        _arm_and_switch(c)
    c.log(f"OFFBOARD accepted at vehicle time {c.t_start_ms / 1000:.3f} s; flying {duration:g} s")
    _fly_scenario(c, duration)
    c.summary.flown_s = c.scenario_time(c.time_ms or 0)
    c.summary.vehicle_end_ms = c.time_ms
    c.log(f"scenario done ({c.summary.flown_s:.3f} s)")
    if not land:
        c.streaming = False
        return c.summary
    _land_and_disarm(c, land_timeout)
    return c.summary


def _arm_and_switch(c: OffboardClient) -> None:
    """PX4's offboard entry: stream first, then arm, then switch."""
    c.wait("the vehicle's clock (ATTITUDE / LOCAL_POSITION_NED)", lambda: c.time_ms, c.timeout)
    c.wait("the pre-arm check (SYS_STATUS)", lambda: c.prearm_ok, c.timeout)
    c.streaming = True
    first_ms = c.time_ms
    assert first_ms is not None
    c.summary.vehicle_start_ms = first_ms
    c.wait(
        f"{PRESTREAM_S} s of vehicle time with the setpoint stream",
        lambda: c.time_ms is not None and c.time_ms - first_ms >= PRESTREAM_S * 1000,
        c.timeout,
    )
    c.expect_accepted("arming", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    c.log("armed")
    c.expect_accepted(
        "OFFBOARD",
        mavlink.MAV_CMD_DO_SET_MODE,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        PX4_MAIN_OFFBOARD,
        0,
    )
    c.t_start_ms = c.time_ms


def _join_in_flight(c: OffboardClient) -> None:
    """A vehicle started in the air (``ams-fc --in-flight``) holds its clock at 0 until the
    stream flows: stream the t = 0 setpoint on the wall clock until it is armed in OFFBOARD.
    Scenario time is then vehicle time."""
    c.t_start_ms = 0
    c.summary.vehicle_start_ms = 0
    deadline = time.monotonic() + c.timeout
    while not (c.armed() and c.main_mode() == PX4_MAIN_OFFBOARD):
        if time.monotonic() >= deadline:
            raise GroundError(f"timed out after {c.timeout:g} s waiting for the in-flight start")
        c.send_setpoint(0, 0.0)
        c.pump(c.period_ms * 1e-3)
    c.streaming = True
    c.wait("the vehicle's clock", lambda: c.time_ms is not None, c.timeout)


def _fly_scenario(c: OffboardClient, duration: float) -> None:
    """The scenario, on the vehicle's clock; the wall clock only bounds a stalled vehicle."""
    last_ms, last_change = c.time_ms, time.monotonic()
    while c.time_ms is not None and c.scenario_time(c.time_ms) < duration:
        c.pump(0.05)
        if c.time_ms != last_ms:
            last_ms, last_change = c.time_ms, time.monotonic()
        elif time.monotonic() - last_change > c.timeout:
            raise GroundError(f"the vehicle's clock stopped for {c.timeout:g} s")
        fresh = c.heartbeat_ms is not None and c.heartbeat_ms > c.t_start_ms
        if fresh and (c.main_mode() != PX4_MAIN_OFFBOARD or not c.armed()):
            mode = mavutil.mode_string_v10(c.heartbeat)
            at = c.scenario_time(c.time_ms)
            left = f"the vehicle left OFFBOARD at t = {at:.2f} s (mode {mode}, armed {c.armed()})"
            if c.failsafe:
                raise VehicleFailsafeError(f"{left}: {c.failsafe}")
            if c.heartbeat.system_status == mavlink.MAV_STATE_CRITICAL:
                # PX4's heartbeat says CRITICAL while a failsafe acts, every second: on a
                # lossy link the one STATUSTEXT that named it may be what was lost
                raise VehicleFailsafeError(
                    f"{left}: a failsafe (HEARTBEAT CRITICAL; its announcement did not arrive)"
                )
            raise GroundError(left)


def _land_and_disarm(c: OffboardClient, land_timeout: float) -> None:
    c.landed_state = None  # only a report sent after the command counts
    c.expect_accepted("landing", mavlink.MAV_CMD_NAV_LAND)
    c.streaming = False
    c.log("landing …")
    c.wait(
        "EXTENDED_SYS_STATE landed_state ON_GROUND",
        lambda: c.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
        land_timeout,
    )
    c.log("on the ground")
    if c.armed():  # the commander may already have disarmed after touchdown
        c.expect_accepted("disarming", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
    c.log("disarmed")


def build_parser() -> argparse.ArgumentParser:
    p = CliParser(
        prog="ams-ground", description="Fly a scenario offboard over MAVLink (pymavlink)."
    )
    p.add_argument("--connect", default="udpin:0.0.0.0:14540", help="pymavlink connection")
    p.add_argument("--scenario", default="I", help="scenario name or TOML path (default I)")
    p.add_argument("--rate-hz", type=float, default=50.0, help="setpoints per vehicle second")
    p.add_argument("--timeout", type=float, default=10.0, help="wall s bound of each wait")
    p.add_argument("--land-timeout", type=float, default=60.0, help="wall s bound of landing")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        help="scenario s to fly (default: all of it; past its end the last reference is held)",
    )
    p.add_argument("--no-land", action="store_true", help="stop streaming at the end, no land")
    p.add_argument(
        "--in-flight",
        action="store_true",
        help="the vehicle starts in the air (ams-fc --in-flight): stream, wait until it is "
        "armed in OFFBOARD, fly from vehicle time 0 (no arming, no switch)",
    )
    p.add_argument(
        "--ready-file",
        type=Path,
        metavar="FILE",
        help="written (JSON: program, pid, addresses) once the connection is open",
    )
    p.add_argument(
        "--signing-key",
        type=Path,
        metavar="FILE",
        help="MAVLink 2 signing with the FC's key (64 hex digits, mode 600; docs/security.md)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of `ams-ground`; the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    for name in ("rate_hz", "timeout", "land_timeout"):
        if not getattr(args, name) > 0:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    if args.duration is not None and not args.duration > 0:
        parser.error("--duration must be positive")
    try:
        scenario = load_scenario(args.scenario)
    except (OSError, ValueError, KeyError) as exc:
        parser.error(f"--scenario {args.scenario}: {exc}")
    # Beyond the scenario's end its last reference is held (as the in-process runner does).
    duration = scenario.duration if args.duration is None else args.duration
    try:
        key = None if args.signing_key is None else load_key(args.signing_key)
    except ValueError as exc:
        parser.error(str(exc))

    def log(text: str) -> None:
        print(f"ams-ground: {text}", flush=True)

    client = None
    try:
        with ctrl_c_interrupts():  # even started as a background job (SIGINT ignored)
            client = OffboardClient(
                args.connect, scenario, VehicleParams(), args.rate_hz, args.timeout, log, key
            )
            write_ready_file(args.ready_file, "ams-ground", {"connect": args.connect})
            s = fly(client, duration, not args.no_land, args.land_timeout, args.in_flight)
    except VehicleFailsafeError as exc:
        print(f"ams-ground: failsafe: {exc}", file=sys.stderr, flush=True)
        return FAILSAFE_EXIT
    except GroundError as exc:
        print(f"ams-ground: error: {exc}", file=sys.stderr, flush=True)
        return 1
    except KeyboardInterrupt:
        print("ams-ground: interrupted", file=sys.stderr, flush=True)
        return 130
    except OSError as exc:
        print(f"ams-ground: error: {args.connect}: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        if client is not None:
            client.close()
    log(
        f"summary: setpoints={s.setpoints} arm_setpoints={s.arm_setpoints} "
        f"flown_s={s.flown_s:.3f} vehicle_ms={s.vehicle_start_ms}..{s.vehicle_end_ms} "
        f"rejected_input={s.rejected_input}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
