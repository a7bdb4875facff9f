"""What the FC tells the ground unasked: HEARTBEAT, the counters, the streams, TIMESYNC.

:class:`Telemetry` registers two firmware tasks (heartbeat and the rejection counters as
NAMED_VALUE_INT 1 Hz, telemetry 50 Hz), so in
lockstep everything is stamped with simulated time, like PX4's ``mavlink`` module. Stream
rates are per link (SET_MESSAGE_INTERVAL, served by the commands), each stream built once
per tick and only when due on some link. It also builds the messages sent on request
(AUTOPILOT_VERSION, any stream), answers TIMESYNC with the firmware clock and answers PING
requests (MAVLink's ping service).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ams_common import geodesy
from ams_common.rotations import quaternion_from_rotation, rotation_from_euler
from ams_fc.boot import AUTOPILOT, VEHICLE_TYPE
from ams_fc.commander import FlightMode
from ams_fc.gcs.adaptation import adaptive_estimates
from ams_fc.gcs.context import GroundContext, GroundLink, Message, clamp_int
from ams_fc.gcs.counters import counter_values, named_values
from ams_fc.topics import VehicleState
from mavlink_bridge import frames
from mavlink_bridge import messages as mm
from mavlink_bridge.errors import FieldError

__all__ = ["CAPABILITIES", "HEARTBEAT_HZ", "TELEMETRY_HZ", "TICK_US", "Stream", "Telemetry"]


#: AUTOPILOT_VERSION.capabilities: what PX4 announces, minus what this FC lacks (missions,
#: FTP, attitude/actuator targets). PARAM_FLOAT and PARAM_ENCODE_BYTEWISE (bit 16, the old
#: PARAM_UNION) are both set, as recent PX4 does: integers travel bit-cast in the float.
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
)

TELEMETRY_HZ = 50.0  # the telemetry task: no stream can be faster
HEARTBEAT_HZ = 1.0
TICK_US = round(1e6 / TELEMETRY_HZ)

# PX4's base_mode flags per mode (commander's get_mavlink_mode_state): custom mode always,
# plus what the mode stabilizes and whether it flies on its own.
_AUTO_FLAGS = (
    mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
)
_MODE_FLAGS = {
    FlightMode.POSCTL: mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED,
    FlightMode.OFFBOARD: _AUTO_FLAGS,
    FlightMode.AUTO_TAKEOFF: _AUTO_FLAGS,
    FlightMode.AUTO_LOITER: _AUTO_FLAGS,
    FlightMode.AUTO_LAND: _AUTO_FLAGS,
}

# SYS_STATUS sensor bits of the sensors the plant feeds, and how stale a sensor may be
# before it is reported unhealthy.
_SENSOR_BITS = {
    "imu": mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "mag": mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG,
    "baro": mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
    "gps": mavlink.MAV_SYS_STATUS_SENSOR_GPS,
    "pose": mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION,
}
_SENSOR_TIMEOUT_US = {
    "imu": 50_000,
    "mag": 500_000,
    "baro": 500_000,
    "gps": 1_000_000,
    "pose": 500_000,
}
_ALWAYS_PRESENT = (
    mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)


@dataclass(frozen=True)
class Stream:
    name: str
    default_hz: float
    build: Callable[[int], Message | None]

    @property
    def default_interval_us(self) -> int:
        return round(1e6 / self.default_hz)


class Telemetry:
    """Heartbeat, streams and on-request messages for every link of a context."""

    def __init__(self, ctx: GroundContext) -> None:
        self.ctx = ctx
        self.telemetry_errors = 0
        self._load: tuple[float, int] | None = None
        self.streams: dict[int, Stream] = {
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: Stream("SYS_STATUS", 1.0, self._sys_status),
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: Stream(
                "EXTENDED_SYS_STATE", 2.0, self._extended_sys_state
            ),
            mavlink.MAVLINK_MSG_ID_ATTITUDE: Stream("ATTITUDE", 50.0, self._attitude),
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: Stream(
                "ATTITUDE_QUATERNION", 50.0, self._attitude_quaternion
            ),
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: Stream(
                "LOCAL_POSITION_NED", 50.0, self._local_position
            ),
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: Stream(
                "GLOBAL_POSITION_INT", 10.0, self._global_position
            ),
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: Stream("HOME_POSITION", 0.5, self._home_position),
            mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY: Stream("ARM_STATE", 50.0, self._arm_state),
        }

    def install(self) -> None:
        """Register heartbeat and telemetry on the firmware's scheduler (after each reset).

        Registered after the firmware's own tasks, they run last at equal due times, so
        each telemetry sample shows the outputs of the same instant.
        """
        self.ctx.fw.scheduler.add("heartbeat", HEARTBEAT_HZ, self._heartbeat_task)
        self.ctx.fw.scheduler.add("telemetry", TELEMETRY_HZ, self._telemetry_task)
        estimates_hz = self.ctx.fw.params.config.system.adaptive_estimates_hz
        if estimates_hz > 0:  # the adaptive estimates (ams_fc/gcs/adaptation.py)
            self.ctx.fw.scheduler.add("estimates", estimates_hz, self._estimates_task)
        for link in self.ctx.links:
            link.next_due_us.clear()  # the clock may have jumped: send everything anew

    def on_timesync(self, link: GroundLink, msg: Message) -> None:
        if int(msg.tc1) == 0:  # a request: answer with our clock in ns (PX4's Timesync)
            # Never tc1 = 0 in the answer, even at t = 0: that would read as a request.
            clock_ns = max(1, self.ctx.now_us * 1000)
            link.send(mavlink.MAVLink_timesync_message(clock_ns, int(msg.ts1)))

    def on_ping(self, link: GroundLink, msg: Message) -> None:
        # MAVLink's ping service, as PX4 answers it: a request (target 0/0) comes back with
        # its time and sequence, addressed to the sender (MAVSDK measures link latency so);
        # a ping with a target is someone's answer and needs none.
        if int(msg.target_system) == 0 and int(msg.target_component) == 0:
            link.send(
                mavlink.MAVLink_ping_message(
                    int(msg.time_usec), int(msg.seq), msg.get_srcSystem(), msg.get_srcComponent()
                )
            )

    def heartbeat(self) -> Message:
        """HEARTBEAT as PX4's: quadrotor, PX4 autopilot, custom mode, STANDBY/ACTIVE, and
        CRITICAL while a failsafe is active."""
        c = self.ctx.fw.commander
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _MODE_FLAGS[c.mode]
        if c.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if c.armed else mavlink.MAV_STATE_STANDBY
        # PX4: CRITICAL while a failsafe acts; here also while the plant link is too slow
        if c.failsafe is not None or self.ctx.plant_link_critical:
            status = mavlink.MAV_STATE_CRITICAL
        return mavlink.MAVLink_heartbeat_message(
            VEHICLE_TYPE,
            AUTOPILOT,
            base,
            c.mode.px4_custom_mode,
            status,
            3,
        )

    def send_heartbeat(self) -> None:
        msg = self.heartbeat()
        for link in self.ctx.links:
            link.send(msg)

    def send_sys_status(self) -> None:
        msg = self._sys_status(self.ctx.now_us)
        for link in self.ctx.links:
            link.send(msg)

    def send_counters(self) -> None:
        """The rejection counters as NAMED_VALUE_INT on every link (.counters)."""
        t_ms = _boot_ms(self.ctx.now_us)
        messages = list(named_values(counter_values(self.ctx.counter_sources()), t_ms))
        if self.ctx.plant_latency_ms is not None:  # the plant link's latency (docs/mavlink.md)
            for name, ms in zip(("PLNK_P50", "PLNK_P99"), self.ctx.plant_latency_ms, strict=True):
                messages.append(mavlink.MAVLink_named_value_float_message(t_ms, name.encode(), ms))
        for msg in messages:
            for link in self.ctx.links:
                link.send(msg)

    def autopilot_version(self) -> Message:
        major, minor, patch = _package_version()
        version = (major << 24) | (minor << 16) | (patch << 8) | mavlink.FIRMWARE_VERSION_TYPE_DEV
        return mavlink.MAVLink_autopilot_version_message(
            CAPABILITIES,
            version,
            version,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x414D53,
        )

    def _heartbeat_task(self, now_us: int) -> None:
        self.send_heartbeat()
        self.send_counters()

    def _estimates_task(self, now_us: int) -> None:
        fw = self.ctx.fw
        t_ms = _boot_ms(now_us)
        for name, value in adaptive_estimates(
            fw.position_controller, fw.attitude_controller, fw.vehicle.g
        ):
            msg = mavlink.MAVLink_named_value_float_message(t_ms, name.encode(), value)
            for link in self.ctx.links:
                link.send(msg)

    def _telemetry_task(self, now_us: int) -> None:
        """Send every stream that is due on each link (rates per link, ≤ 50 Hz)."""
        built: dict[int, Message | None] = {}
        for link in self.ctx.links:
            due_now: list[Message] = []
            for msg_id, stream in self.streams.items():
                interval = link.intervals_us.get(msg_id, stream.default_interval_us)
                if interval < 0:
                    continue
                due = link.next_due_us.get(msg_id)
                if due is not None and now_us < due - TICK_US // 2:
                    continue
                if msg_id not in built:
                    built[msg_id] = self.build(stream, now_us)
                if built[msg_id] is None:
                    continue
                due_now.append(built[msg_id])
                # Keep the long-run rate exact between 50 Hz ticks; restart after a stall.
                base = due if due is not None and now_us - due < interval else now_us
                link.next_due_us[msg_id] = base + interval
            if due_now:  # one datagram per link and tick: one system call, not one a stream
                link.send_many(due_now)
        self.ctx.flush_events()

    def build(self, stream: Stream, now_us: int) -> Message | None:
        # The telemetry task shares the scheduler with the flight tasks: a task that raises
        # is re-run at the same due time and stalls the clock, so a telemetry bug must cost
        # a message, never the flight.
        try:
            return stream.build(now_us)
        except Exception:
            self.telemetry_errors += 1
            return None

    # -- telemetry builders (None: nothing to say yet) ------------------------------------------
    def _state(self) -> VehicleState | None:
        return self.ctx.fw.topics.vehicle_state.latest

    def _sys_status(self, now_us: int) -> Message:
        state = self._state()
        present = _ALWAYS_PRESENT
        health = 0 if self.ctx.output_fault else mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        flags = state.flags if state is not None else frozenset()
        stats = self.ctx.fw.estimator.health.stats
        for name in self.ctx.sensors_seen & _SENSOR_BITS.keys():  # encoders have no bit
            bits = _SENSOR_BITS[name]
            present |= bits
            last = stats[name].last_accepted_us
            fresh = last is not None and now_us - last <= _SENSOR_TIMEOUT_US[name]
            if fresh and f"rejecting:{name}" not in flags:
                health |= bits
        if state is not None and state.healthy:
            health |= mavlink.MAV_SYS_STATUS_AHRS
        if not self.ctx.fw.commander.preflight_problems():  # what arming checks (PX4)
            health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
        received = sum(lk.endpoint.stats.messages_received for lk in self.ctx.links)
        lost = sum(lk.endpoint.stats.lost_messages for lk in self.ctx.links)
        errors = sum(lk.endpoint.stats.receive_errors for lk in self.ctx.links)
        drop = 10000 * lost / (lost + received) if lost + received else 0
        return mavlink.MAVLink_sys_status_message(
            present,
            present,
            health,
            self._load_permille(now_us),
            65535,
            -1,
            -1,
            clamp_int(drop, 0, 10000),
            clamp_int(errors, 0, 65535),
            clamp_int(self.ctx.plant_rejections.total, 0, 65535),
            clamp_int(self.ctx.rejections.total, 0, 65535),
            0,
            0,
        )

    def _load_permille(self, now_us: int) -> int:
        """Firmware task CPU time per simulated time since the last call, ‰ (PX4's load)."""
        cpu = sum(t.stats.cpu_total_s for t in self.ctx.fw.scheduler.tasks)
        last, self._load = self._load, (cpu, now_us)
        if last is None or now_us <= last[1] or cpu < last[0]:
            return 0
        return clamp_int(1000.0 * (cpu - last[0]) / ((now_us - last[1]) * 1e-6), 0, 1000)

    def _extended_sys_state(self, now_us: int) -> Message:
        c = self.ctx.fw.commander
        if c.landed:
            landed = mavlink.MAV_LANDED_STATE_ON_GROUND
        elif c.mode is FlightMode.AUTO_LAND:
            landed = mavlink.MAV_LANDED_STATE_LANDING
        elif c.mode is FlightMode.AUTO_TAKEOFF:
            landed = mavlink.MAV_LANDED_STATE_TAKEOFF
        else:
            landed = mavlink.MAV_LANDED_STATE_IN_AIR
        return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)

    def _attitude(self, now_us: int) -> Message | None:
        state = self._state()
        if state is None:
            return None
        e = frames.euler_nwu_to_ned(state.euler)
        w = frames.flu_to_frd(state.omega_body)
        return mavlink.MAVLink_attitude_message(_boot_ms(now_us), *e.tolist(), *w.tolist())

    def _attitude_quaternion(self, now_us: int) -> Message | None:
        state = self._state()
        if state is None:
            return None
        q = quaternion_from_rotation(rotation_from_euler(state.euler))
        q_ned = frames.quaternion_nwu_to_ned(q)
        w = frames.flu_to_frd(state.omega_body)
        return mavlink.MAVLink_attitude_quaternion_message(
            _boot_ms(now_us), *q_ned.tolist(), *w.tolist(), [0.0, 0.0, 0.0, 0.0]
        )

    def _local_position(self, now_us: int) -> Message | None:
        state = self._state()
        if state is None:
            return None
        p, v = frames.nwu_to_ned(state.position), frames.nwu_to_ned(state.velocity)
        return mavlink.MAVLink_local_position_ned_message(
            _boot_ms(now_us), *p.tolist(), *v.tolist()
        )

    def _global_position(self, now_us: int) -> Message | None:
        state, home = self._state(), self.ctx.home
        if state is None or home is None:
            return None
        lat, lon, alt = geodesy.local_to_geodetic(
            state.position, home.lat_deg, home.lon_deg, home.alt_m
        )
        v = frames.nwu_to_ned(state.velocity) * 100.0
        hdg = round(math.degrees(-float(state.euler[2])) * 100.0) % 36000
        i32, i16 = (-(2**31), 2**31 - 1), (-(2**15), 2**15 - 1)
        return mavlink.MAVLink_global_position_int_message(
            _boot_ms(now_us),
            clamp_int(lat * 1e7, *i32),
            clamp_int(lon * 1e7, *i32),
            clamp_int(alt * 1e3, *i32),
            clamp_int(state.position[2] * 1e3, *i32),
            *(clamp_int(c, *i16) for c in v.tolist()),
            hdg,
        )

    def _home_position(self, now_us: int) -> Message | None:
        home = self.ctx.home
        if home is None:
            return None
        return mavlink.MAVLink_home_position_message(
            round(home.lat_deg * 1e7),
            round(home.lon_deg * 1e7),
            round(home.alt_m * 1e3),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            now_us,
        )

    def _arm_state(self, now_us: int) -> Message | None:
        state = self._state()
        if state is None:
            return None
        sp = self.ctx.fw.topics.trajectory_setpoint.latest
        out = self.ctx.fw.topics.actuator_outputs.latest
        # the reference the inner loop flies now: the setpoint carried to the clock
        target = sp.at(now_us).joint_angles if sp is not None else state.joint_angles
        torques = out.joint_torques if out is not None else np.zeros(2)
        try:
            return mm.encode_arm_state(
                now_us, state.joint_angles, state.joint_rates, target, torques
            )
        except FieldError:  # an estimate beyond the layout's ranges: skip this sample
            self.telemetry_errors += 1
            return None


def _boot_ms(now_us: int) -> int:
    return (now_us // 1000) % (1 << 32)


def _package_version() -> tuple[int, int, int]:
    try:
        parts = [int(p) for p in metadata.version("ams").split(".")[:3]]
    except (metadata.PackageNotFoundError, ValueError):
        return 0, 0, 0
    parts += [0] * (3 - len(parts))
    return parts[0] % 256, parts[1] % 256, parts[2] % 256
