"""The FC's ground side: PX4's MAVLink protocol towards MAVSDK, QGroundControl and MAVProxy.

One :class:`GroundProtocol` serves every ground link of the ``ams-fc`` process (PX4 SITL's
offboard-API link, which sends to 127.0.0.1:14540 from port 14580, and its GCS link, to
:14550 from :18570). It owns no socket and no clock: the process
(:mod:`ams_fc.mavlink_fc`) hands it every received message, and it registers its telemetry
and heartbeat as firmware tasks (:meth:`GroundProtocol.install`), so in lockstep everything
it sends is stamped with simulated time, like PX4's ``mavlink`` module under lockstep.

What the ground sees, and why it looks like PX4 (docs/fc_process.md has the tables):

* **Identity.** HEARTBEAT from system 1, component 1, ``MAV_TYPE_QUADROTOR``,
  ``MAV_AUTOPILOT_PX4``, PX4's custom-mode encoding (``main << 16 | sub << 24``). Tools
  decide everything else from this: MAVSDK and QGC choose PX4's mode names and PX4's
  *bytewise* parameter encoding because ``autopilot`` says PX4.
* **Commands.** Every COMMAND_LONG / COMMAND_INT addressed to us gets exactly one
  COMMAND_ACK; a command we do not implement is ``MAV_RESULT_UNSUPPORTED``, a malformed
  argument ``DENIED``; a refusal by the commander is what the commander says it is:
  ``TEMPORARILY_REJECTED`` when the state may change (PX4's answer to a failed pre-arm
  check), ``DENIED`` when this configuration never allows it. The reason of a refusal
  follows as STATUSTEXT, as PX4's ``mavlink_log_critical`` does.
* **Offboard setpoints.** SET_POSITION_TARGET_LOCAL_NED with PX4's type_mask rules, turned
  into the firmware's NWU :class:`~ams_fc.topics.TrajectorySetpoint` (:func:`offboard_setpoint`);
  the arm's ``ARM_SP`` joint reference is merged into it.
* **Parameters.** PX4's parameter protocol over :class:`~ams_fc.params.ParameterStore`.
"""

from __future__ import annotations

import dataclasses
import math
import struct
import time
import unicodedata
from collections import Counter, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib import metadata

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ams_fc.commander import Answer, FlightMode, Verdict
from ams_fc.firmware import Firmware
from ams_fc.topics import TrajectorySetpoint, VehicleState
from mavlink_bridge import frames, geodesy
from mavlink_bridge import messages as mm
from mavlink_bridge.errors import FieldError
from mavlink_bridge.transport import UdpEndpoint

__all__ = [
    "CAPABILITIES",
    "COMPONENT_ID",
    "PX4_SITL_HOME",
    "SYSTEM_ID",
    "GroundLink",
    "GroundProtocol",
    "Home",
    "Rejections",
    "int32_from_param_float",
    "offboard_setpoint",
    "param_float_from_int32",
]

Message = mavlink.MAVLink_message

SYSTEM_ID = 1
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1, PX4's autopilot component
FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: arm/disarm without checks (PX4, ArduPilot)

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
_TICK_US = round(1e6 / TELEMETRY_HZ)

# An offboard setpoint older than this is not extended (velocity integration, yaw rate):
# the next one re-anchors at the estimate instead of jumping along a stale derivative.
_ANCHOR_MAX_AGE_US = 1_000_000
# An ARM_SP received within this time of the last position setpoint is pushed at once,
# merged into that setpoint; otherwise it waits for the next position setpoint.
_MERGE_WINDOW_US = 200_000
_PARAM_BURST = 20  # PARAM_VALUEs per link and service() call while streaming the list
_WARN_INTERVAL_S = 1.0  # at most one STATUSTEXT per rejection kind per second (wall clock)
_STATUSTEXT_LEN = 50

# Plausibility of offboard setpoints (beyond: a unit error or a broken sender).
_POSITION_LIMIT_M = 1.0e4
_VELOCITY_LIMIT_MS = 100.0
_ACCEL_LIMIT_MS2 = 100.0
_YAW_LIMIT_RAD = 2.0 * math.pi
_YAW_RATE_LIMIT_RADS = 20.0

_OK = mavlink.MAV_RESULT_ACCEPTED
_LATER = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
_DENIED = mavlink.MAV_RESULT_DENIED
_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
_VERDICT_RESULTS = {
    Verdict.ACCEPTED: _OK,
    Verdict.TEMPORARILY_REJECTED: _LATER,
    Verdict.DENIED: _DENIED,
}
_RESULT_NAMES = {
    _OK: "ACCEPTED",
    _LATER: "TEMPORARILY_REJECTED",
    _DENIED: "DENIED",
    _UNSUPPORTED: "UNSUPPORTED",
    mavlink.MAV_RESULT_FAILED: "FAILED",
}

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

# SET_POSITION_TARGET_*.type_mask bits (POSITION_TARGET_TYPEMASK).
_TM_POSITION = (1, 2, 4)
_TM_VELOCITY = (8, 16, 32)
_TM_ACCEL = (64, 128, 256)
_TM_FORCE = 512
_TM_YAW = 1024
_TM_YAW_RATE = 2048
_SETPOINT = "SET_POSITION_TARGET_LOCAL_NED"


# ---------------------------------------------------------------------------------------------
# Small value types
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Home:
    """The geodetic point of the local frame's origin (HOME_POSITION, GLOBAL_POSITION_INT)."""

    lat_deg: float
    lon_deg: float
    alt_m: float  # m AMSL


#: PX4 SITL's default home (Zürich Irchel park), also the plant's world origin.
PX4_SITL_HOME = Home(47.397742, 8.545594, 488.0)


class Rejections:
    """Rejected input counted by ``"<field>:<reason>"`` (``FieldError.field``/``.reason``)."""

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()

    def add(self, field: str, reason: str) -> int:
        """Count one rejection; returns how many of this kind there have been."""
        key = f"{field}:{reason}"
        self.counts[key] += 1
        return self.counts[key]

    @property
    def total(self) -> int:
        return sum(self.counts.values())


@dataclass(frozen=True)
class Reply:
    """What a command handler answers: the ACK result, an optional STATUSTEXT (why), and
    messages that follow the ACK (REQUEST_MESSAGE)."""

    result: int
    text: str | None = None
    then: tuple[Message, ...] = ()


def param_float_from_int32(value: int) -> float:
    """PX4's bytewise encoding: the int32's four bytes read as the float32 ``param_value``.

    MAVLink's parameter messages have one float field for every type; PX4 (and hence
    MAVSDK and QGC when the heartbeat says PX4) copy an INT32 parameter's bytes into it
    (``memcpy``), not its numeric value: 1 travels as 1.4e-45. ArduPilot casts instead.
    """
    return struct.unpack("<f", struct.pack("<i", value))[0]


def int32_from_param_float(value: float) -> int:
    """Inverse of :func:`param_float_from_int32` (pymavlink hands the float as a double;
    packing it back to float32 recovers the exact four bytes)."""
    return struct.unpack("<i", struct.pack("<f", value))[0]


def _clamp_int(value: float, lo: int, hi: int) -> int:
    return int(min(max(round(value), lo), hi))


def _wrap_pi(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


# ---------------------------------------------------------------------------------------------
# Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED → TrajectorySetpoint (NWU)
# ---------------------------------------------------------------------------------------------


def _used_components(
    msg: Message, names: tuple[str, ...], bits: tuple[int, ...], mask: int, bound: float, unit: str
) -> np.ndarray:
    """The components the type_mask says are used (NaN where ignored), validated.

    NaN in an *ignored* field is legal (MAVSDK and PX4 fill unused fields so); in a used
    field it is garbage and rejected, like ±inf and values beyond ``bound``.
    """
    out = np.full(len(names), np.nan)
    for i, (name, bit) in enumerate(zip(names, bits, strict=True)):
        if mask & bit:
            continue
        v = float(getattr(msg, name))
        field = f"{_SETPOINT}.{name}"
        if not math.isfinite(v):
            raise FieldError(field, "not_finite", f"is used by type_mask but is {v!r}")
        if abs(v) > bound:
            raise FieldError(
                field, "out_of_range", f"|value| must be ≤ {bound:g} {unit}, got {v!r}"
            )
        out[i] = v
    return out


def offboard_setpoint(
    msg: Message,
    now_us: int,
    state: VehicleState | None,
    previous: TrajectorySetpoint | None,
    joints: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> TrajectorySetpoint:
    """The firmware setpoint for one SET_POSITION_TARGET_LOCAL_NED, as PX4 reads it.

    ``type_mask`` bits set mean *ignore*. Per axis, a used position is the target; an axis
    with only a velocity flies that velocity along a position reference that moves with it
    (the outer loop is a position loop): the reference continues from ``previous`` carried
    forward to now, or starts at the estimate. Accelerations are feed-forward. An axis with
    neither holds the reference. A message using no position and no velocity at all is
    refused, as is FORCE_SET (PX4 refuses it too).

    Frames: ``MAV_FRAME_LOCAL_NED`` converts to NWU by the flip; ``MAV_FRAME_BODY_NED``
    velocities and accelerations are rotated by the current heading into the local frame
    (PX4's reading: x forward, y right, z down, level); body-frame positions are refused,
    as PX4 drops them. Yaw: used → the target heading; else a used yaw rate turns the
    previous target heading by rate × elapsed time; else the heading is held.
    ``previous`` should be None when older than ~1 s (the caller decides freshness).
    Raises :class:`FieldError` naming the offending field.
    """
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
        raise FieldError(
            f"{_SETPOINT}.coordinate_frame",
            "unsupported",
            f"frame {frame}: only MAV_FRAME_LOCAL_NED (1) and BODY_NED (8)",
        )
    if mask & _TM_FORCE:
        raise FieldError(f"{_SETPOINT}.type_mask", "unsupported", "force setpoints (FORCE_SET)")
    pos = _used_components(msg, ("x", "y", "z"), _TM_POSITION, mask, _POSITION_LIMIT_M, "m")
    vel = _used_components(msg, ("vx", "vy", "vz"), _TM_VELOCITY, mask, _VELOCITY_LIMIT_MS, "m/s")
    acc = _used_components(msg, ("afx", "afy", "afz"), _TM_ACCEL, mask, _ACCEL_LIMIT_MS2, "m/s²")
    if np.all(np.isnan(pos)) and np.all(np.isnan(vel)):
        raise FieldError(
            f"{_SETPOINT}.type_mask",
            "unsupported",
            f"uses no position and no velocity (type_mask {mask:#06x})",
        )

    if previous is not None:
        carried = previous.at(now_us)
        anchor, anchor_yaw = carried.position, carried.yaw
    elif state is not None:
        anchor, anchor_yaw = state.position, float(state.euler[2])
    else:
        anchor, anchor_yaw = np.zeros(3), 0.0

    if frame == mavlink.MAV_FRAME_BODY_NED:
        if not np.all(np.isnan(pos)):
            raise FieldError(
                f"{_SETPOINT}.x",
                "unsupported",
                "positions in MAV_FRAME_BODY_NED (PX4 ignores them)",
            )
        if state is None:
            raise FieldError(
                f"{_SETPOINT}.coordinate_frame",
                "unsupported",
                "MAV_FRAME_BODY_NED before there is a heading estimate",
            )
        psi_ned = -float(state.euler[2])
        vel, acc = _heading_to_local(vel, psi_ned), _heading_to_local(acc, psi_ned)

    pos_nwu, vel_nwu, acc_nwu = (frames.ned_to_nwu(v) for v in (pos, vel, acc))
    position = np.where(np.isnan(pos_nwu), anchor, pos_nwu)
    velocity = np.nan_to_num(vel_nwu, nan=0.0)
    acceleration = np.nan_to_num(acc_nwu, nan=0.0)

    yaw = _used_components(msg, ("yaw",), (_TM_YAW,), mask, _YAW_LIMIT_RAD, "rad")[0]
    rate = _used_components(
        msg, ("yaw_rate",), (_TM_YAW_RATE,), mask, _YAW_RATE_LIMIT_RADS, "rad/s"
    )[0]
    if not math.isnan(yaw):
        psi = _wrap_pi(-yaw)  # ψ_NWU = −ψ_NED
    elif not math.isnan(rate) and previous is not None:
        psi = _wrap_pi(previous.yaw - rate * (now_us - previous.t_us) * 1e-6)
    else:
        psi = anchor_yaw
    angles, rates, accels = joints
    return TrajectorySetpoint(
        t_us=now_us,
        position=position,
        velocity=velocity,
        acceleration=acceleration,
        yaw=psi,
        joint_angles=angles,
        joint_rates=rates,
        joint_accelerations=accels,
    )


def _heading_to_local(v_body: np.ndarray, psi_ned: float) -> np.ndarray:
    """A body-NED vector (heading frame: x forward, y right, z down) in local NED.

    Ignored components (NaN) count as zero in the rotation; the rotated horizontal pair is
    used if either body component was, the vertical component passes through.
    """
    x, y, z = v_body
    if math.isnan(x) and math.isnan(y):
        return v_body.copy()
    bx, by = np.nan_to_num([x, y], nan=0.0)
    c, s = math.cos(psi_ned), math.sin(psi_ned)
    return np.array([c * bx - s * by, s * bx + c * by, z])


# ---------------------------------------------------------------------------------------------
# Links
# ---------------------------------------------------------------------------------------------


class GroundLink:
    """One ground link: its endpoint and its own stream configuration (PX4: per instance).

    ``intervals_us`` holds SET_MESSAGE_INTERVAL overrides (−1 = stream off); streams not
    in it run at their default rate. ``param_queue`` holds the parameter indices still to
    send for a PARAM_REQUEST_LIST.
    """

    def __init__(self, name: str, endpoint: UdpEndpoint) -> None:
        self.name = name
        self.endpoint = endpoint
        self.intervals_us: dict[int, int] = {}
        self.next_due_us: dict[int, int] = {}
        self.param_queue: deque[int] = deque()
        self.heartbeats_received = 0

    def send(self, message: Message) -> bool:
        return self.endpoint.send(message)


@dataclass(frozen=True)
class _Stream:
    name: str
    default_hz: float
    build: Callable[[int], Message | None]

    @property
    def default_interval_us(self) -> int:
        return round(1e6 / self.default_hz)


# ---------------------------------------------------------------------------------------------
# The protocol
# ---------------------------------------------------------------------------------------------


class GroundProtocol:
    """PX4's ground-side MAVLink behaviour over a :class:`~ams_fc.firmware.Firmware`.

    The process calls :meth:`handle` for every message a ground link receives,
    :meth:`service` once per loop (parameter streaming, commander events) and
    :meth:`install` after every ``firmware.reset()`` (which rebuilds the scheduler).
    ``home`` may be None until the plant's first GPS fix sets it (``--home first``).
    ``plant_errors`` reports the plant link's rejections for SYS_STATUS.
    """

    def __init__(self, firmware: Firmware, links: Iterable[GroundLink], home: Home | None) -> None:
        self.fw = firmware
        self.links = list(links)
        self.home = home
        self.rejections = Rejections()
        self.ignored: Counter[str] = Counter()  # messages we do not act on, by type
        self.commands: Counter[str] = Counter()  # "COMMAND_NAME:RESULT"
        self.sensors_seen: set[str] = set()  # filled by the plant side (SYS_STATUS present)
        self.plant_errors: Callable[[], int] = lambda: 0
        self.output_fault = False  # the process sets it when the outputs were not finite
        self.telemetry_errors = 0
        self._last_sp: TrajectorySetpoint | None = None
        self._last_position_us: int | None = None
        self._arm_sp: tuple[int, mm.ArmSetpoint] | None = None
        self._text_id = 0
        self._warned: dict[str, float] = {}
        self._load: tuple[float, int] | None = None
        self._streams: dict[int, _Stream] = {
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: _Stream("SYS_STATUS", 1.0, self._sys_status),
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _Stream(
                "EXTENDED_SYS_STATE", 2.0, self._extended_sys_state
            ),
            mavlink.MAVLINK_MSG_ID_ATTITUDE: _Stream("ATTITUDE", 50.0, self._attitude),
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _Stream(
                "ATTITUDE_QUATERNION", 50.0, self._attitude_quaternion
            ),
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _Stream(
                "LOCAL_POSITION_NED", 50.0, self._local_position
            ),
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _Stream(
                "GLOBAL_POSITION_INT", 10.0, self._global_position
            ),
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: _Stream(
                "HOME_POSITION", 0.5, self._home_position
            ),
            mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY: _Stream("ARM_STATE", 50.0, self._arm_state),
        }
        self._commands: dict[int, Callable[[GroundLink, Message, tuple[float, ...]], Reply]] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink.MAV_CMD_NAV_LAND: self._cmd_land,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
        }

    # -- wiring ---------------------------------------------------------------------------------
    @property
    def now_us(self) -> int:
        """The firmware's clock (simulated time in lockstep)."""
        return self.fw.scheduler.now_us

    def install(self) -> None:
        """Register heartbeat and telemetry on the firmware's scheduler (after each reset).

        Registered after the firmware's own tasks, they run last at equal due times, so
        each telemetry sample shows the outputs of the same instant.
        """
        self.fw.scheduler.add("heartbeat", HEARTBEAT_HZ, self._heartbeat_task)
        self.fw.scheduler.add("telemetry", TELEMETRY_HZ, self._telemetry_task)
        for link in self.links:
            link.next_due_us.clear()  # the clock may have jumped: send everything anew

    def service(self) -> None:
        """Per loop: stream pending PARAM_VALUEs and announce commander events."""
        store = self.fw.params
        names = store.names()
        for link in self.links:
            for _ in range(min(_PARAM_BURST, len(link.param_queue))):
                i = link.param_queue.popleft()
                link.send(self._param_value(names[i], i, len(names)))
        self.flush_events()

    def flush_events(self) -> None:
        """Commander announcements → STATUSTEXT on every link (PX4's mavlink_log)."""
        events = self.fw.commander.events
        while events:
            text = events.pop(0)
            critical = text.startswith("Failsafe") or "denied" in text
            severity = mavlink.MAV_SEVERITY_CRITICAL if critical else mavlink.MAV_SEVERITY_INFO
            self.statustext(text, severity)

    # -- receiving ------------------------------------------------------------------------------
    def handle(self, link: GroundLink, msg: Message) -> None:
        """Act on one message received on ``link``."""
        kind = msg.get_type()
        handler = {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint,
            "DEBUG_FLOAT_ARRAY": self._on_debug_array,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "TIMESYNC": self._on_timesync,
        }.get(kind)
        if kind == "HEARTBEAT":
            link.heartbeats_received += 1
        elif handler is None:
            self.ignored[kind] += 1
        else:
            handler(link, msg)

    @staticmethod
    def _for_us(msg: Message) -> bool:
        """Addressed to this autopilot (or broadcast), as PX4 checks every targeted message."""
        system = int(msg.target_system)
        component = int(getattr(msg, "target_component", 0))
        return system in (0, SYSTEM_ID) and component in (0, COMPONENT_ID)

    def _reject(self, link: GroundLink, err: FieldError, what: str) -> None:
        """Count a rejected input; tell the sender, at most once a second per kind."""
        n = self.rejections.add(err.field, err.reason)
        key = f"{err.field}:{err.reason}"
        now = time.monotonic()
        if now - self._warned.get(key, -math.inf) >= _WARN_INTERVAL_S:
            self._warned[key] = now
            self.statustext(
                f"{what} rejected: {err} ({n} so far)", mavlink.MAV_SEVERITY_WARNING, [link]
            )

    # -- commands -------------------------------------------------------------------------------
    def _on_command_long(self, link: GroundLink, msg: Message) -> None:
        params = tuple(float(getattr(msg, f"param{i}")) for i in range(1, 8))
        self._command(link, msg, params)

    def _on_command_int(self, link: GroundLink, msg: Message) -> None:
        # COMMAND_INT carries params 5 and 6 as scaled integers (lat/lon ×1e7); the commands
        # served here do not read them, so they pass as plain numbers.
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command(link, msg, tuple(float(p) for p in params))

    def _command(self, link: GroundLink, msg: Message, params: tuple[float, ...]) -> None:
        if not self._for_us(msg):
            self.ignored["command_for_other_system"] += 1
            return
        command = int(msg.command)
        handler = self._commands.get(command)
        reply = Reply(_UNSUPPORTED) if handler is None else handler(link, msg, params)
        entry = mavlink.enums["MAV_CMD"].get(command)
        self._answer(link, msg, command, reply, entry.name if entry is not None else str(command))

    def _answer(
        self, link: GroundLink, msg: Message, command: int, reply: Reply, label: str
    ) -> None:
        """COMMAND_ACK to the sender, then the reason (STATUSTEXT) and any follow-ups."""
        ack = mavlink.MAVLink_command_ack_message(
            command, reply.result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        link.send(ack)
        self.commands[f"{label}:{_RESULT_NAMES.get(reply.result, reply.result)}"] += 1
        if reply.text:
            ok = reply.result == _OK
            severity = mavlink.MAV_SEVERITY_INFO if ok else mavlink.MAV_SEVERITY_CRITICAL
            self.statustext(reply.text, severity, [link])
        for follow in reply.then:
            link.send(follow)
        self.flush_events()

    @staticmethod
    def _commander_reply(answer: Answer) -> Reply:
        # The commander classifies its refusals (retry may help or not); the reason goes
        # out as STATUSTEXT, an acceptance needs no words (the commander announces events).
        result = _VERDICT_RESULTS[answer.verdict]
        return Reply(result) if answer.accepted else Reply(result, answer.text)

    def _cmd_arm_disarm(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        if not math.isfinite(p[0]) or round(p[0]) not in (0, 1):
            return Reply(_DENIED, f"Unsupported ARM_DISARM param1: {p[0]!r}")
        force = math.isfinite(p[1]) and round(p[1]) == FORCE_MAGIC
        c = self.fw.commander
        if round(p[0]) == 1:
            return self._commander_reply(c.arm(self.now_us, force=force))
        return self._commander_reply(c.disarm(force=force))

    def _set_mode(self, base_mode: float, main: float, sub: float) -> Reply:
        if not all(math.isfinite(v) for v in (base_mode, main, sub)):
            return Reply(_DENIED, "Mode change denied: non-finite mode numbers")
        if not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return Reply(_DENIED, "Mode change denied: only PX4 custom modes are supported")
        return self._commander_reply(
            self.fw.commander.set_px4_mode(round(main), round(sub), self.now_us)
        )

    def _cmd_set_mode(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        return self._set_mode(p[0], p[1], p[2])

    def _cmd_takeoff(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        # param7 is the target altitude AMSL, as PX4 reads it; NaN means "the default":
        # the commander's COM_TKO_ALT (PX4's MIS_TAKEOFF_ALT) above where it is.
        altitude = p[6]
        if math.isnan(altitude):
            return self._commander_reply(self.fw.commander.takeoff(self.now_us))
        if not math.isfinite(altitude):
            return Reply(_DENIED, f"Takeoff denied: altitude {altitude!r}")
        if self.home is None:  # AMSL needs the local frame's origin (--home first, no fix)
            return Reply(_LATER, "Takeoff denied: no home position yet")
        target_z = altitude - self.home.alt_m  # local NWU z is height above the home
        return self._commander_reply(self.fw.commander.takeoff(self.now_us, target_z))

    def _cmd_land(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        return self._commander_reply(self.fw.commander.set_mode(FlightMode.AUTO_LAND, self.now_us))

    def _cmd_request_message(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        if not math.isfinite(p[0]):
            return Reply(_DENIED)
        wanted = round(p[0])
        if wanted == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return Reply(_OK, then=(self.autopilot_version(),))
        if wanted == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return Reply(_OK, then=(self.heartbeat(),))
        stream = self._streams.get(wanted)
        if stream is None:
            return Reply(_DENIED)
        built = self._build(stream, self.now_us)
        return Reply(_LATER) if built is None else Reply(_OK, then=(built,))

    def _cmd_capabilities(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        return Reply(_OK, then=(self.autopilot_version(),))

    def _cmd_set_interval(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return Reply(_DENIED)
        msg_id, interval = round(p[0]), round(p[1])
        if msg_id not in self._streams or interval < -1:
            return Reply(_DENIED)
        # Per link, as PX4's per-instance streams: the offboard API and the GCS each ask.
        if interval == 0:
            link.intervals_us.pop(msg_id, None)  # back to the default rate
        else:  # −1 switches the stream off; faster than the telemetry task is clamped
            link.intervals_us[msg_id] = interval if interval < 0 else max(interval, _TICK_US)
        link.next_due_us.pop(msg_id, None)
        return Reply(_OK)

    def _cmd_get_interval(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        msg_id = round(p[0]) if math.isfinite(p[0]) else -1
        stream = self._streams.get(msg_id)
        interval = 0  # "not available"
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            interval = round(1e6 / HEARTBEAT_HZ)
        elif stream is not None:
            interval = link.intervals_us.get(msg_id, stream.default_interval_us)
        return Reply(
            _OK, then=(mavlink.MAVLink_message_interval_message(max(msg_id, 0), interval),)
        )

    def _on_set_mode(self, link: GroundLink, msg: Message) -> None:
        # PX4 turns SET_MODE into a DO_SET_MODE command, so the sender gets its ACK.
        if int(msg.target_system) not in (0, SYSTEM_ID):
            self.ignored["command_for_other_system"] += 1
            return
        custom = int(msg.custom_mode)
        main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
        reply = self._set_mode(float(msg.base_mode), float(main), float(sub))
        self._answer(link, msg, mavlink.MAV_CMD_DO_SET_MODE, reply, "SET_MODE")

    # -- offboard setpoints ---------------------------------------------------------------------
    def _fresh_previous(self, now_us: int) -> TrajectorySetpoint | None:
        sp = self._last_sp
        if sp is None or not 0 <= now_us - sp.t_us <= _ANCHOR_MAX_AGE_US:
            return None
        return sp

    def _joint_reference(
        self, now_us: int, state: VehicleState | None, previous: TrajectorySetpoint | None
    ) -> tuple[np.ndarray, ...]:
        """ζ_d, ζ̇_d, ζ̈_d now: the latest ARM_SP carried along its derivatives (for at most
        the anchor age, then held still), else the previous setpoint's, else the estimate."""
        zero = np.zeros(2)
        if self._arm_sp is not None:
            t, arm = self._arm_sp
            dt = (now_us - t) * 1e-6
            if 0.0 <= dt <= _ANCHOR_MAX_AGE_US * 1e-6:
                angles = arm.angles + arm.rates * dt + 0.5 * arm.accelerations * dt * dt
                return angles, arm.rates + arm.accelerations * dt, np.array(arm.accelerations)
            return np.array(arm.angles), zero, zero
        if previous is not None:
            carried = previous.at(now_us)
            return carried.joint_angles, carried.joint_rates, carried.joint_accelerations
        if state is not None:
            return np.array(state.joint_angles), zero, zero
        return zero, zero, zero

    def _on_setpoint(self, link: GroundLink, msg: Message) -> None:
        if not self._for_us(msg):
            self.ignored["setpoint_for_other_system"] += 1
            return
        now = self.now_us
        state = self.fw.topics.vehicle_state.latest
        previous = self._fresh_previous(now)
        try:
            sp = offboard_setpoint(
                msg, now, state, previous, self._joint_reference(now, state, previous)
            )
        except FieldError as err:
            self._reject(link, err, "Offboard setpoint")
            return
        self._last_sp, self._last_position_us = sp, now
        self.fw.push(sp, now)

    def _on_debug_array(self, link: GroundLink, msg: Message) -> None:
        kind = mm.arm_message_kind(msg)
        if kind is not mm.ARM_SETPOINT:
            self.ignored["DEBUG_FLOAT_ARRAY"] += 1
            return
        try:
            arm = mm.decode_arm_setpoint(msg)
        except FieldError as err:
            self._reject(link, err, "Arm setpoint")
            return
        now = self.now_us
        self._arm_sp = (now, arm)
        last, t_last = self._last_sp, self._last_position_us
        if last is not None and t_last is not None and 0 <= now - t_last <= _MERGE_WINDOW_US:
            angles, rates, accels = self._joint_reference(now, None, None)
            sp = dataclasses.replace(
                last.at(now), joint_angles=angles, joint_rates=rates, joint_accelerations=accels
            )
            self._last_sp = sp
            self.fw.push(sp, now)

    # -- parameters -----------------------------------------------------------------------------
    def _param_value(self, name: str, index: int, count: int) -> Message:
        spec = self.fw.params.specs[name]
        value = self.fw.params.get(name)
        if spec.kind == "float":
            wire, ptype = float(value), mavlink.MAV_PARAM_TYPE_REAL32
        else:  # int, bool, enum: INT32, bit-cast (PX4)
            wire, ptype = param_float_from_int32(int(value)), mavlink.MAV_PARAM_TYPE_INT32
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), wire, ptype, count, index)

    def _on_param_request_list(self, link: GroundLink, msg: Message) -> None:
        if not self._for_us(msg):
            return
        link.param_queue = deque(range(len(self.fw.params.names())))

    def _on_param_request_read(self, link: GroundLink, msg: Message) -> None:
        if not self._for_us(msg):
            return
        names = self.fw.params.names()
        index = int(msg.param_index)
        name = str(msg.param_id).rstrip("\0")
        if index >= 0:
            if index >= len(names):
                self.rejections.add("PARAM_REQUEST_READ.param_index", "out_of_range")
                self.statustext(
                    f"Parameter index {index} unknown ({len(names)} parameters)",
                    mavlink.MAV_SEVERITY_WARNING,
                    [link],
                )
                return
            name = names[index]
        elif name not in self.fw.params.specs:
            self.rejections.add("PARAM_REQUEST_READ.param_id", "unsupported")
            self.statustext(f"Parameter {name!r} unknown", mavlink.MAV_SEVERITY_WARNING, [link])
            return
        link.send(self._param_value(name, names.index(name), len(names)))

    def _on_param_set(self, link: GroundLink, msg: Message) -> None:
        if not self._for_us(msg):
            return
        store = self.fw.params
        names = store.names()
        name = str(msg.param_id).rstrip("\0")
        if name not in store.specs:
            self.rejections.add("PARAM_SET.param_id", "unsupported")
            self.statustext(f"Parameter {name!r} unknown", mavlink.MAV_SEVERITY_WARNING, [link])
            return
        index = names.index(name)
        try:
            value = self._param_from_wire(name, float(msg.param_value), int(msg.param_type))
            store.set(name, value)
        except ValueError as err:
            self.rejections.add("PARAM_SET.param_value", "refused")
            link.send(self._param_value(name, index, len(names)))  # unchanged
            self.statustext(f"Param {err}", mavlink.MAV_SEVERITY_WARNING, [link])
            return
        echo = self._param_value(name, index, len(names))
        for other in self.links:  # PX4 announces a change on every link
            other.send(echo)
        if self.fw.commander.armed:
            self.statustext(
                f"{name} stored; takes effect after disarming", mavlink.MAV_SEVERITY_INFO, [link]
            )

    def _param_from_wire(self, name: str, value: float, ptype: int) -> float | int:
        """The value a PARAM_SET carries, by its declared type (ValueError says why not)."""
        spec = self.fw.params.specs[name]
        if ptype == mavlink.MAV_PARAM_TYPE_INT32:
            if spec.kind == "float":
                raise ValueError(f"{name}: type mismatch: REAL32 expected, got INT32")
            typed: float | int = int32_from_param_float(value)
        elif ptype == mavlink.MAV_PARAM_TYPE_REAL32:
            # A float for an integer parameter is read by value (pymavlink's param_set_send
            # sends REAL32 by default); ParameterStore.set refuses non-integers.
            if not math.isfinite(value):
                raise ValueError(f"{name}: must be finite, got {value!r}")
            typed = value
        else:
            raise ValueError(f"{name}: param_type {ptype} unsupported (REAL32 or INT32)")
        if spec.path == ("system", "output") and typed == spec.choices.index("wrench"):
            raise ValueError(
                f"{name}: wrench output cannot drive a plant over HIL_ACTUATOR_CONTROLS"
            )
        return typed

    def _on_timesync(self, link: GroundLink, msg: Message) -> None:
        if int(msg.tc1) == 0:  # a request: answer with our clock in ns (PX4's Timesync)
            # Never tc1 = 0 in the answer, even at t = 0: that would read as a request.
            link.send(mavlink.MAVLink_timesync_message(max(1, self.now_us * 1000), int(msg.ts1)))

    # -- sending --------------------------------------------------------------------------------
    def statustext(
        self, text: str, severity: int, links: Iterable[GroundLink] | None = None
    ) -> None:
        """STATUSTEXT, split into MAVLink 2 chunks (id, chunk_seq) beyond 50 bytes."""
        chunks = _chunks(text, _STATUSTEXT_LEN)
        text_id = 0
        if len(chunks) > 1:
            self._text_id = self._text_id % 65535 + 1
            text_id = self._text_id
        targets = self.links if links is None else list(links)
        for seq, chunk in enumerate(chunks):
            msg = mavlink.MAVLink_statustext_message(severity, chunk, text_id, seq)
            for link in targets:
                link.send(msg)

    def heartbeat(self) -> Message:
        """HEARTBEAT as PX4's: quadrotor, PX4 autopilot, custom mode, STANDBY/ACTIVE."""
        c = self.fw.commander
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _MODE_FLAGS[c.mode]
        if c.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if c.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_PX4,
            base,
            c.mode.px4_custom_mode,
            status,
            3,
        )

    def send_heartbeat(self) -> None:
        msg = self.heartbeat()
        for link in self.links:
            link.send(msg)

    def send_sys_status(self) -> None:
        msg = self._sys_status(self.now_us)
        for link in self.links:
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

    def _telemetry_task(self, now_us: int) -> None:
        """Send every stream that is due on each link (rates per link, ≤ 50 Hz)."""
        built: dict[int, Message | None] = {}
        for link in self.links:
            for msg_id, stream in self._streams.items():
                interval = link.intervals_us.get(msg_id, stream.default_interval_us)
                if interval < 0:
                    continue
                due = link.next_due_us.get(msg_id)
                if due is not None and now_us < due - _TICK_US // 2:
                    continue
                if msg_id not in built:
                    built[msg_id] = self._build(stream, now_us)
                if built[msg_id] is None:
                    continue
                link.send(built[msg_id])
                # Keep the long-run rate exact between 50 Hz ticks; restart after a stall.
                base = due if due is not None and now_us - due < interval else now_us
                link.next_due_us[msg_id] = base + interval
        self.flush_events()

    def _build(self, stream: _Stream, now_us: int) -> Message | None:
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
        return self.fw.topics.vehicle_state.latest

    def _sys_status(self, now_us: int) -> Message:
        state = self._state()
        present = _ALWAYS_PRESENT
        health = 0 if self.output_fault else mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        flags = state.flags if state is not None else frozenset()
        stats = self.fw.estimator.health.stats
        for name in self.sensors_seen & _SENSOR_BITS.keys():  # encoders have no bit
            bits = _SENSOR_BITS[name]
            present |= bits
            last = stats[name].last_accepted_us
            fresh = last is not None and now_us - last <= _SENSOR_TIMEOUT_US[name]
            if fresh and f"rejecting:{name}" not in flags:
                health |= bits
        if state is not None and state.healthy:
            health |= mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
        received = sum(lk.endpoint.stats.messages_received for lk in self.links)
        lost = sum(lk.endpoint.stats.lost_messages for lk in self.links)
        errors = sum(lk.endpoint.stats.receive_errors for lk in self.links)
        drop = 10000 * lost / (lost + received) if lost + received else 0
        return mavlink.MAVLink_sys_status_message(
            present,
            present,
            health,
            self._load_permille(now_us),
            65535,
            -1,
            -1,
            _clamp_int(drop, 0, 10000),
            _clamp_int(errors, 0, 65535),
            _clamp_int(self.plant_errors(), 0, 65535),
            _clamp_int(self.rejections.total, 0, 65535),
            0,
            0,
        )

    def _load_permille(self, now_us: int) -> int:
        """Firmware task CPU time per simulated time since the last call, ‰ (PX4's load)."""
        cpu = sum(t.stats.cpu_total_s for t in self.fw.scheduler.tasks)
        last, self._load = self._load, (cpu, now_us)
        if last is None or now_us <= last[1] or cpu < last[0]:
            return 0
        return _clamp_int(1000.0 * (cpu - last[0]) / ((now_us - last[1]) * 1e-6), 0, 1000)

    def _extended_sys_state(self, now_us: int) -> Message:
        c = self.fw.commander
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
        q = frames.quaternion_from_rotation(frames.rotation_from_euler(state.euler))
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
        state, home = self._state(), self.home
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
            _clamp_int(lat * 1e7, *i32),
            _clamp_int(lon * 1e7, *i32),
            _clamp_int(alt * 1e3, *i32),
            _clamp_int(state.position[2] * 1e3, *i32),
            *(_clamp_int(c, *i16) for c in v.tolist()),
            hdg,
        )

    def _home_position(self, now_us: int) -> Message | None:
        home = self.home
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
        sp = self.fw.topics.trajectory_setpoint.latest
        out = self.fw.topics.actuator_outputs.latest
        target = sp.joint_angles if sp is not None else state.joint_angles
        torques = out.joint_torques if out is not None else np.zeros(2)
        try:
            return mm.encode_arm_state(
                now_us, state.joint_angles, state.joint_rates, target, torques
            )
        except FieldError:  # an estimate beyond the layout's ranges: skip this sample
            self.telemetry_errors += 1
            return None

    def stats(self) -> dict:
        """Counters for the process's stats file."""
        return {
            "rejected": dict(self.rejections.counts),
            "ignored": dict(self.ignored),
            "commands": dict(self.commands),
            "telemetry_errors": self.telemetry_errors,
            "links": {
                lk.name: {
                    "peer": list(lk.endpoint.peer) if lk.endpoint.peer else None,
                    "heartbeats_received": lk.heartbeats_received,
                    "intervals_us": {str(k): v for k, v in lk.intervals_us.items()},
                    **lk.endpoint.stats.as_dict(),
                }
                for lk in self.links
            },
        }


def _boot_ms(now_us: int) -> int:
    return (now_us // 1000) % (1 << 32)


# STATUSTEXT.text is a MAVLink char[]: pymavlink decodes it as ASCII, QGC as Latin-1, so
# the FC sends ASCII only. The project's messages use a few symbols; they get spellings.
_ASCII_SPELLINGS = str.maketrans({
    "≤": "<=", "≥": ">=", "²": "^2", "³": "^3", "µ": "u", "°": "deg", "−": "-", "×": "x",
    "→": "->", "…": "...", "ψ": "psi", "θ": "theta", "φ": "phi", "ζ": "zeta", "τ": "tau",
    "ω": "omega", "δ": "delta", "σ": "sigma", "Δ": "Delta",
})  # fmt: skip


def _ascii(text: str) -> bytes:
    """``text`` in ASCII: known symbols spelled out, accents dropped, anything else '?'."""
    decomposed = unicodedata.normalize("NFKD", text.translate(_ASCII_SPELLINGS))
    kept = "".join(c for c in decomposed if not unicodedata.combining(c))
    return kept.encode("ascii", "replace")


def _chunks(text: str, size: int) -> list[bytes]:
    """``text`` (as ASCII) in chunks of ``size`` bytes for MAVLink 2's chunked STATUSTEXT.

    A receiver ends a chunked text at the first chunk shorter than 50 bytes, so a text
    whose last chunk is exactly 50 bytes gets an empty chunk after it.
    """
    data = _ascii(text)
    chunks = [data[i : i + size] for i in range(0, len(data), size)] or [b""]
    if len(chunks) > 1 and len(chunks[-1]) == size:
        chunks.append(b"")
    return chunks


def _package_version() -> tuple[int, int, int]:
    try:
        parts = [int(p) for p in metadata.version("ams").split(".")[:3]]
    except (metadata.PackageNotFoundError, ValueError):
        return 0, 0, 0
    parts += [0] * (3 - len(parts))
    return parts[0] % 256, parts[1] % 256, parts[2] % 256
