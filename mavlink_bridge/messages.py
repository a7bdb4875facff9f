"""MAVLink 2 codecs: the project's values (NWU/FLU, SI) ↔ pymavlink message objects.

Each ``encode_*`` takes plain numbers and numpy arrays in the project's frames and units
(world NWU, body FLU, m, m/s, rad, Pa, N m) and returns an unpacked pymavlink message of
the common dialect, the frame flip (:mod:`mavlink_bridge.frames`) and the unit scaling
done inside. Each ``decode_*`` takes such a message (parsed from the wire) and returns a
frozen dataclass of plain values in the project's frames and units. docs/mavlink.md has
the message map; the wire conventions follow PX4 (``SimulatorMavlink.cpp``), so the plant
could drive a PX4 SITL and the firmware could be driven by a PX4-compatible simulator.

Nothing garbage passes: NaN, ±inf, a value outside its range or outside what the wire
type can carry, a wrong message type or a wrong array layout raises
:class:`~mavlink_bridge.errors.FieldError` (a ``ValueError``) naming the field. Decoded
arrays are read-only: a decoded message is a value, shared by whoever reads it.

Two exceptions to "reject, don't fix", both where the physical device saturates: the IMU
readings of :func:`encode_hil_sensor` beyond the sensor's full scale, and the rotor speeds
and joint torques of :func:`encode_hil_actuator_controls` beyond their limits (the mixer
reports its saturation itself).

The arm's messages (DEBUG_FLOAT_ARRAY reuse) live in :mod:`mavlink_bridge.arm` and are
re-exported here, so that this module is the one place to import every codec from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge import frames
from mavlink_bridge.arm import (
    ARM_ENCODERS,
    ARM_SETPOINT,
    ARM_STATE,
    ArmEncoders,
    ArmLayout,
    ArmSetpoint,
    ArmState,
    arm_message_kind,
    decode_arm_encoders,
    decode_arm_setpoint,
    decode_arm_state,
    encode_arm_encoders,
    encode_arm_setpoint,
    encode_arm_state,
)
from mavlink_bridge.checks import (
    expect_type,
    frozen,
    scalar,
    small_int,
    time_us,
    unit_quaternion,
    vector,
    wire_vector,
)
from mavlink_bridge.errors import FieldError

__all__ = [
    "ACCEL_RANGE_MS2",
    "ARM_ENCODERS",
    "ARM_SETPOINT",
    "ARM_STATE",
    "GYRO_RANGE_RADS",
    "HIL_ACTUATOR_FLAG_LOCKSTEP",
    "HIL_SENSOR_ACCEL",
    "HIL_SENSOR_BARO",
    "HIL_SENSOR_DIFF_PRESS",
    "HIL_SENSOR_GYRO",
    "HIL_SENSOR_MAG",
    "HIL_SENSOR_RESET",
    "STANDARD_GRAVITY",
    "ActuatorControls",
    "ArmEncoders",
    "ArmLayout",
    "ArmSetpoint",
    "ArmState",
    "GpsFix",
    "GroundTruth",
    "HilSensor",
    "MocapPose",
    "arm_message_kind",
    "decode_arm_encoders",
    "decode_arm_setpoint",
    "decode_arm_state",
    "decode_att_pos_mocap",
    "decode_hil_actuator_controls",
    "decode_hil_gps",
    "decode_hil_sensor",
    "decode_hil_state_quaternion",
    "encode_arm_encoders",
    "encode_arm_setpoint",
    "encode_arm_state",
    "encode_att_pos_mocap",
    "encode_hil_actuator_controls",
    "encode_hil_gps",
    "encode_hil_sensor",
    "encode_hil_state_quaternion",
]

# ---------------------------------------------------------------------------------------------
# Wire constants
# ---------------------------------------------------------------------------------------------

#: Standard gravity g₀, m/s²: the definition of the unit "mG" (milli-g) of HIL_STATE_QUATERNION.
#: Not the model's g = 9.81 (docs/conventions.md): a unit is a unit.
STANDARD_GRAVITY = 9.80665

# HIL_SENSOR.fields_updated groups exactly as PX4 reads them (SimulatorMavlink.hpp,
# enum SensorSource): a group counts as updated only if *every* bit of it is set. Note that
# PX4's BARO group is bits 9, 11, 12 (abs_pressure, pressure_alt, temperature) and that
# bit 10 (diff_pressure) is a group of its own (an airspeed sensor): setting it tells PX4
# there is a pitot tube.
HIL_SENSOR_ACCEL = 0x0007  # xacc yacc zacc
HIL_SENSOR_GYRO = 0x0038  # xgyro ygyro zgyro
HIL_SENSOR_MAG = 0x01C0  # xmag ymag zmag
HIL_SENSOR_BARO = 0x1A00  # abs_pressure (9), pressure_alt (11), temperature (12)
HIL_SENSOR_DIFF_PRESS = 0x0400  # diff_pressure (10)
HIL_SENSOR_RESET = mavlink.HIL_SENSOR_UPDATED_RESET  # bit 31: "the simulation was reset"

#: HIL_ACTUATOR_CONTROLS.flags bit 0: the sender runs in lockstep with the simulator.
HIL_ACTUATOR_FLAG_LOCKSTEP = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
_MODE_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128, as PX4's mode_flag_armed
_MODE_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1, as PX4's mode_flag_custom

_UINT16_UNKNOWN = 0xFFFF  # HIL_GPS eph, epv, vel, cog: "unknown"
_UINT8_UNKNOWN = 0xFF  # HIL_GPS satellites_visible: "unknown"

# ---------------------------------------------------------------------------------------------
# Plausibility ranges. A value outside is a unit error or a broken sender, never a reading.
# ---------------------------------------------------------------------------------------------

#: IMU full scale per axis: PX4's simulated IMU (16 g, 2000 °/s; its int16 FIFO scaling
#: overflows beyond). The encoder *saturates* readings there, as the sensor itself would:
#: a touchdown at 0.5 m/s on the plant's contact dampers already peaks above 16 g.
ACCEL_RANGE_MS2 = 16.0 * STANDARD_GRAVITY
GYRO_RANGE_RADS = math.radians(2000.0)
#: Beyond this multiple of full scale an IMU value is not a reading but garbage: rejected.
_IMU_GARBAGE_FACTOR = 100.0
_MAG_RANGE_GAUSS = 16.0  # Earth's field is 0.25–0.65 G; 16 G is a common magnetometer range
_PRESSURE_RANGE_PA = (10_000.0, 120_000.0)  # ~16 km AMSL … deeper than the Dead Sea
_PRESSURE_ALT_RANGE_M = (-1_000.0, 20_000.0)
_TEMPERATURE_RANGE_C = (-80.0, 100.0)
_DIFF_PRESSURE_RANGE_PA = 10_000.0  # |q| ≈ 10 kPa is 130 m/s of airspeed
_BODY_RATE_RANGE_RADS = 100.0
_CONTROL_TOLERANCE = 1e-6  # float32 rounding of a control exactly at its bound

# ---------------------------------------------------------------------------------------------
# Decoded values
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class HilSensor:
    """A decoded HIL_SENSOR. A group that was not updated is ``None``."""

    t_us: int  # µs, simulated time (time_usec)
    sensor_id: int  # 0 is the primary IMU, whose messages drive the lockstep clock
    accel: np.ndarray | None  # (3,) m/s², specific force in FLU (+g up at rest)
    gyro: np.ndarray | None  # (3,) rad/s, body rates in FLU
    mag: np.ndarray | None  # (3,) gauss, FLU
    pressure_pa: float | None  # Pa, static (absolute) pressure; the baro group ...
    pressure_alt_m: float | None  # m, pressure altitude; ... is all three or none
    temperature_c: float | None  # °C
    diff_pressure_pa: float | None  # Pa, differential (pitot) pressure
    fields_updated: int  # the raw bitmask
    reset: bool  # bit 31: the simulation was reset (time may jump)


@dataclass(frozen=True, slots=True)
class GpsFix:
    """A decoded HIL_GPS (at least a 3D fix: anything less is rejected)."""

    t_us: int
    lat_deg: float
    lon_deg: float
    alt_m: float  # m AMSL
    velocity: np.ndarray  # (3,) m/s, world NWU
    eph_m: float | None  # horizontal accuracy, m (PX4 reads eph as cm); None = unknown
    epv_m: float | None  # vertical accuracy, m; None = unknown
    ground_speed: float | None  # m/s; None = unknown
    course_rad: float | None  # course over ground, rad from north towards east; None = unknown
    fix_type: int
    satellites_visible: int | None
    gps_id: int


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """A decoded HIL_STATE_QUATERNION: the simulator's truth (scoring and logs only)."""

    t_us: int
    quaternion: np.ndarray  # (4,) [w x y z], body FLU → world NWU, unit, w ≥ 0
    omega_body: np.ndarray  # (3,) rad/s, FLU
    lat_deg: float
    lon_deg: float
    alt_m: float  # m AMSL
    velocity: np.ndarray  # (3,) m/s, world NWU
    acceleration: np.ndarray  # (3,) m/s², world NWU, kinematic (p̈, not specific force)
    ind_airspeed: float  # m/s
    true_airspeed: float  # m/s


@dataclass(frozen=True, slots=True)
class ActuatorControls:
    """A decoded HIL_ACTUATOR_CONTROLS in physical units."""

    t_us: int
    rotor_speeds: np.ndarray  # (4,) rad/s, PX4 motor order, in [0, ω_max]
    joint_torques: np.ndarray  # (2,) N m, in [−τ_max, τ_max]
    armed: bool  # mode & MAV_MODE_FLAG_SAFETY_ARMED
    lockstep: bool  # flags & HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
    mode: int
    flags: int
    controls: np.ndarray  # (16,) the raw normalized controls as received


@dataclass(frozen=True, slots=True)
class MocapPose:
    """A decoded ATT_POS_MOCAP: motion-capture pose of the body."""

    t_us: int
    position: np.ndarray  # (3,) m, world NWU
    quaternion: np.ndarray  # (4,) [w x y z], body FLU → world NWU, unit, w ≥ 0
    position_variance: np.ndarray | None  # (3,) m², per axis; None = unknown
    attitude_variance: np.ndarray | None  # (3,) rad², roll/pitch/yaw; None = unknown


# ---------------------------------------------------------------------------------------------
# HIL_SENSOR (plant → FC): IMU, magnetometer, barometer
# ---------------------------------------------------------------------------------------------


def _clip(v: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """np.clip's value for finite input (checked before), without its wrapper's overhead:
    the codecs run thousands of times a second."""
    return np.minimum(np.maximum(v, lo), hi)


def _imu_reading(value: ArrayLike, field: str, full_scale: float, unit: str) -> np.ndarray:
    """A finite (3,) IMU reading saturated at ±full_scale; absurd values are rejected."""
    v = vector(value, 3, field, _IMU_GARBAGE_FACTOR * full_scale, unit)
    return _clip(v, -full_scale, full_scale)


def encode_hil_sensor(
    t_us: int,
    *,
    accel: ArrayLike | None = None,
    gyro: ArrayLike | None = None,
    mag: ArrayLike | None = None,
    pressure_pa: float | None = None,
    pressure_alt_m: float | None = None,
    temperature_c: float | None = None,
    diff_pressure_pa: float | None = None,
    sensor_id: int = 0,
) -> mavlink.MAVLink_hil_sensor_message:
    """HIL_SENSOR as PX4 reads it: FRD body, m/s², rad/s, gauss, hPa, °C.

    ``accel`` is the specific force in FLU (an accelerometer at rest, level, reads
    (0, 0, +g); on the wire that is (0, 0, −g) FRD), ``gyro`` the body rates in FLU, ``mag``
    the field in FLU. Accelerometer and gyro readings beyond the IMU's full scale
    (``ACCEL_RANGE_MS2``, ``GYRO_RANGE_RADS``) saturate there, as the sensor would; NaN,
    inf and values beyond 100× full scale are rejected.

    The barometer is the three of ``pressure_pa`` (Pa on this side, hPa on the wire),
    ``pressure_alt_m`` and ``temperature_c``, all or none, because PX4's BARO group is the
    three bits together. ``fields_updated`` gets every bit of each given group; fields of
    groups not given are sent as 0. ``sensor_id`` 0 is the primary IMU: PX4 sets its clock
    to ``time_usec`` of id-0 messages (lockstep), so ``t_us`` is the
    simulated time of the sample.
    """
    t = time_us(t_us, "t_us")
    sid = small_int(sensor_id, "sensor_id", 0, 255)
    fields = 0
    acc = gyr = mg = (0.0, 0.0, 0.0)
    if accel is not None:
        acc = frames.flu_to_frd(_imu_reading(accel, "accel", ACCEL_RANGE_MS2, "m/s²")).tolist()
        fields |= HIL_SENSOR_ACCEL
    if gyro is not None:
        gyr = frames.flu_to_frd(_imu_reading(gyro, "gyro", GYRO_RANGE_RADS, "rad/s")).tolist()
        fields |= HIL_SENSOR_GYRO
    if mag is not None:
        mg = frames.flu_to_frd(vector(mag, 3, "mag", _MAG_RANGE_GAUSS, "gauss")).tolist()
        fields |= HIL_SENSOR_MAG
    baro = {
        "pressure_pa": pressure_pa,
        "pressure_alt_m": pressure_alt_m,
        "temperature_c": temperature_c,
    }
    given = [name for name, v in baro.items() if v is not None]
    p_hpa = alt = temp = 0.0
    if given:
        if len(given) != len(baro):
            missing = next(name for name, v in baro.items() if v is None)
            raise FieldError(
                missing,
                "inconsistent",
                f"the barometer is pressure_pa, pressure_alt_m and temperature_c together "
                f"(PX4's BARO group); got only {', '.join(given)}",
            )
        p_hpa = scalar(pressure_pa, "pressure_pa", *_PRESSURE_RANGE_PA, "Pa") / 100.0
        alt = scalar(pressure_alt_m, "pressure_alt_m", *_PRESSURE_ALT_RANGE_M, "m")
        temp = scalar(temperature_c, "temperature_c", *_TEMPERATURE_RANGE_C, "°C")
        fields |= HIL_SENSOR_BARO
    dp_hpa = 0.0
    if diff_pressure_pa is not None:
        r = _DIFF_PRESSURE_RANGE_PA
        dp_hpa = scalar(diff_pressure_pa, "diff_pressure_pa", -r, r, "Pa") / 100.0
        fields |= HIL_SENSOR_DIFF_PRESS
    return mavlink.MAVLink_hil_sensor_message(
        t, *acc, *gyr, *mg, p_hpa, dp_hpa, alt, temp, fields, sid
    )


def decode_hil_sensor(msg: mavlink.MAVLink_hil_sensor_message) -> HilSensor:
    """HIL_SENSOR → :class:`HilSensor` in FLU and SI (Pa), groups read as PX4 reads them.

    A group is present only when every bit of it is set in ``fields_updated`` (PX4's
    ``(fields & GROUP) == GROUP``); a partly set group is ignored, as PX4 ignores it.
    Present groups are checked (finite, in range); absent ones are not read at all.
    """
    expect_type(msg, "HIL_SENSOR")
    fields = int(msg.fields_updated)

    def has(group: int) -> bool:
        return fields & group == group

    accel = gyro = mag = None
    if has(HIL_SENSOR_ACCEL):
        a = wire_vector(msg, ("xacc", "yacc", "zacc"), ACCEL_RANGE_MS2, "m/s²")
        accel = frozen(frames.frd_to_flu(a))
    if has(HIL_SENSOR_GYRO):
        g = wire_vector(msg, ("xgyro", "ygyro", "zgyro"), GYRO_RANGE_RADS, "rad/s")
        gyro = frozen(frames.frd_to_flu(g))
    if has(HIL_SENSOR_MAG):
        m = wire_vector(msg, ("xmag", "ymag", "zmag"), _MAG_RANGE_GAUSS, "gauss")
        mag = frozen(frames.frd_to_flu(m))
    pressure = alt = temp = diff = None
    if has(HIL_SENSOR_BARO):
        lo, hi = _PRESSURE_RANGE_PA
        pressure = 100.0 * scalar(
            msg.abs_pressure, "HIL_SENSOR.abs_pressure", lo / 100.0, hi / 100.0, "hPa"
        )
        alt = scalar(msg.pressure_alt, "HIL_SENSOR.pressure_alt", *_PRESSURE_ALT_RANGE_M, "m")
        temp = scalar(msg.temperature, "HIL_SENSOR.temperature", *_TEMPERATURE_RANGE_C, "°C")
    if has(HIL_SENSOR_DIFF_PRESS):
        r = _DIFF_PRESSURE_RANGE_PA / 100.0
        diff = 100.0 * scalar(msg.diff_pressure, "HIL_SENSOR.diff_pressure", -r, r, "hPa")
    return HilSensor(
        t_us=int(msg.time_usec),
        sensor_id=int(msg.id),
        accel=accel,
        gyro=gyro,
        mag=mag,
        pressure_pa=pressure,
        pressure_alt_m=alt,
        temperature_c=temp,
        diff_pressure_pa=diff,
        fields_updated=fields,
        reset=has(HIL_SENSOR_RESET),
    )


# ---------------------------------------------------------------------------------------------
# HIL_GPS (plant → FC)
# ---------------------------------------------------------------------------------------------

_INT16 = (-(1 << 15), (1 << 15) - 1)
_INT32 = (-(1 << 31), (1 << 31) - 1)


def _optional_uint16(value: float | None, scale: float, field: str, unit: str) -> int:
    """A uint16 wire field where 0xFFFF means unknown (``None``)."""
    if value is None:
        return _UINT16_UNKNOWN
    v = scalar(value, field, 0.0, (_UINT16_UNKNOWN - 1) / scale, unit)
    return round(v * scale)


def encode_hil_gps(
    t_us: int,
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    velocity: ArrayLike,
    *,
    eph_m: float | None,
    epv_m: float | None,
    satellites_visible: int | None = 10,
    fix_type: int = mavlink.GPS_FIX_TYPE_3D_FIX,
    gps_id: int = 0,
) -> mavlink.MAVLink_hil_gps_message:
    """HIL_GPS: lat/lon in 1e-7 deg, alt in mm AMSL, velocity in cm/s NED.

    ``velocity`` is in world NWU (m/s); it is sent as vn/ve/vd and as ground speed ``vel``
    and course over ground ``cog`` (centidegrees from north towards east, 0…35999;
    "unknown" at zero ground speed). ``eph_m``/``epv_m`` are the horizontal and vertical
    accuracy (m; ``None`` = unknown). They are keyword-only and without default on purpose:
    PX4's EKF gates GPS on them, so a simulator should say what its noise is.
    """
    t = time_us(t_us, "t_us")
    lat = scalar(lat_deg, "lat_deg", -90.0, 90.0, "deg")
    lon = scalar(lon_deg, "lon_deg", -180.0, 180.0, "deg")
    alt = scalar(alt_m, "alt_m", _INT32[0] / 1000.0, _INT32[1] / 1000.0, "m")
    v_ned = frames.nwu_to_ned(vector(velocity, 3, "velocity", _INT16[1] / 100.0, "m/s"))
    vn, ve, vd = (round(100.0 * v) for v in v_ned.tolist())
    speed = math.hypot(v_ned[0], v_ned[1])
    vel = round(100.0 * speed)
    if vel == 0:
        cog = _UINT16_UNKNOWN  # no course without motion
    else:
        cog = round(math.degrees(math.atan2(v_ned[1], v_ned[0])) * 100.0) % 36000
    sats = (
        _UINT8_UNKNOWN
        if satellites_visible is None
        else small_int(satellites_visible, "satellites_visible", 0, 254)
    )
    return mavlink.MAVLink_hil_gps_message(
        time_usec=t,
        fix_type=small_int(fix_type, "fix_type", 0, 255),
        lat=round(lat * 1e7),
        lon=round(lon * 1e7),
        alt=round(alt * 1000.0),
        eph=_optional_uint16(eph_m, 100.0, "eph_m", "m"),
        epv=_optional_uint16(epv_m, 100.0, "epv_m", "m"),
        vel=min(vel, _UINT16_UNKNOWN - 1),
        vn=vn,
        ve=ve,
        vd=vd,
        cog=cog,
        satellites_visible=sats,
        id=small_int(gps_id, "gps_id", 0, 255),
        yaw=0,  # 0 = "no heading from this receiver"
    )


def decode_hil_gps(
    msg: mavlink.MAVLink_hil_gps_message, *, min_fix_type: int = mavlink.GPS_FIX_TYPE_3D_FIX
) -> GpsFix:
    """HIL_GPS → :class:`GpsFix` (deg, m AMSL, m/s NWU).

    A fix worse than ``min_fix_type`` (default 3D) is rejected (``HIL_GPS.fix_type``):
    its position fields mean nothing, and returning them would be returning garbage.
    """
    expect_type(msg, "HIL_GPS")
    fix = int(msg.fix_type)
    if fix < min_fix_type:
        raise FieldError(
            "HIL_GPS.fix_type", "out_of_range", f"needs a fix of type ≥ {min_fix_type}, got {fix}"
        )
    lat = msg.lat * 1e-7
    lon = msg.lon * 1e-7
    if not -90.0 <= lat <= 90.0:
        raise FieldError("HIL_GPS.lat", "out_of_range", f"must be in [-90, 90] deg, got {lat!r}")
    if not -180.0 <= lon <= 180.0:
        raise FieldError("HIL_GPS.lon", "out_of_range", f"must be in [-180, 180] deg, got {lon!r}")
    velocity = frames.ned_to_nwu(np.array([msg.vn, msg.ve, msg.vd], dtype=np.float64) / 100.0)

    def optional(raw: int, scale: float) -> float | None:
        return None if raw == _UINT16_UNKNOWN else raw * scale

    cog = int(msg.cog)
    if cog != _UINT16_UNKNOWN and cog >= 36000:
        raise FieldError("HIL_GPS.cog", "out_of_range", f"must be in [0, 35999] cdeg, got {cog}")
    sats = int(msg.satellites_visible)
    return GpsFix(
        t_us=int(msg.time_usec),
        lat_deg=lat,
        lon_deg=lon,
        alt_m=msg.alt / 1000.0,
        velocity=frozen(velocity),
        eph_m=optional(int(msg.eph), 0.01),
        epv_m=optional(int(msg.epv), 0.01),
        ground_speed=optional(int(msg.vel), 0.01),
        course_rad=None if cog == _UINT16_UNKNOWN else math.radians(cog / 100.0),
        fix_type=fix,
        satellites_visible=None if sats == _UINT8_UNKNOWN else sats,
        gps_id=int(msg.id),
    )


# ---------------------------------------------------------------------------------------------
# HIL_STATE_QUATERNION (plant → FC and logs): ground truth
# ---------------------------------------------------------------------------------------------


def encode_hil_state_quaternion(
    t_us: int,
    quaternion: ArrayLike,
    omega_body: ArrayLike,
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    velocity: ArrayLike,
    acceleration: ArrayLike,
    *,
    ind_airspeed: float = 0.0,
    true_airspeed: float = 0.0,
) -> mavlink.MAVLink_hil_state_quaternion_message:
    """HIL_STATE_QUATERNION: the truth, for scoring and for tools that plot it.

    ``quaternion`` (w, x, y, z) rotates FLU into NWU (sent as FRD → NED), ``omega_body``
    is in FLU (sent FRD, rad/s), ``velocity`` in NWU m/s (sent NED, cm/s), and
    ``acceleration`` is the kinematic acceleration p̈ in NWU m/s², sent NED in mG
    (g₀ = 9.80665 m/s²). MAVLink leaves that frame unspecified and upstream simulators
    disagree (Gazebo sends body-frame mm/s², PX4 reads local NED); this project fixes it as
    world NED, documented in docs/mavlink.md. Airspeeds in m/s (sent cm/s; 0 if unknown).
    """
    t = time_us(t_us, "t_us")
    q = frames.quaternion_nwu_to_ned(unit_quaternion(quaternion, "quaternion"))
    w = frames.flu_to_frd(vector(omega_body, 3, "omega_body", _BODY_RATE_RANGE_RADS, "rad/s"))
    lat = scalar(lat_deg, "lat_deg", -90.0, 90.0, "deg")
    lon = scalar(lon_deg, "lon_deg", -180.0, 180.0, "deg")
    alt = scalar(alt_m, "alt_m", _INT32[0] / 1000.0, _INT32[1] / 1000.0, "m")
    v = frames.nwu_to_ned(vector(velocity, 3, "velocity", _INT16[1] / 100.0, "m/s"))
    a_bound = _INT16[1] * STANDARD_GRAVITY / 1000.0
    a = frames.nwu_to_ned(vector(acceleration, 3, "acceleration", a_bound, "m/s²"))
    mg = [round(x * 1000.0 / STANDARD_GRAVITY) for x in a.tolist()]
    ias = scalar(ind_airspeed, "ind_airspeed", 0.0, 655.34, "m/s")
    tas = scalar(true_airspeed, "true_airspeed", 0.0, 655.34, "m/s")
    return mavlink.MAVLink_hil_state_quaternion_message(
        time_usec=t,
        attitude_quaternion=q.tolist(),
        rollspeed=float(w[0]),
        pitchspeed=float(w[1]),
        yawspeed=float(w[2]),
        lat=round(lat * 1e7),
        lon=round(lon * 1e7),
        alt=round(alt * 1000.0),
        vx=round(100.0 * v[0]),
        vy=round(100.0 * v[1]),
        vz=round(100.0 * v[2]),
        ind_airspeed=round(100.0 * ias),
        true_airspeed=round(100.0 * tas),
        xacc=mg[0],
        yacc=mg[1],
        zacc=mg[2],
    )


def decode_hil_state_quaternion(msg: mavlink.MAVLink_hil_state_quaternion_message) -> GroundTruth:
    """HIL_STATE_QUATERNION → :class:`GroundTruth` in NWU/FLU and SI."""
    expect_type(msg, "HIL_STATE_QUATERNION")
    q = unit_quaternion(msg.attitude_quaternion, "HIL_STATE_QUATERNION.attitude_quaternion")
    w = wire_vector(msg, ("rollspeed", "pitchspeed", "yawspeed"), _BODY_RATE_RANGE_RADS, "rad/s")
    lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise FieldError(
            "HIL_STATE_QUATERNION.lat", "out_of_range", f"lat/lon out of range: {lat}, {lon}"
        )
    v = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64) / 100.0
    a = np.array([msg.xacc, msg.yacc, msg.zacc], dtype=np.float64) * (STANDARD_GRAVITY / 1000.0)
    return GroundTruth(
        t_us=int(msg.time_usec),
        quaternion=frozen(frames.quaternion_ned_to_nwu(q)),
        omega_body=frozen(frames.frd_to_flu(w)),
        lat_deg=lat,
        lon_deg=lon,
        alt_m=msg.alt / 1000.0,
        velocity=frozen(frames.ned_to_nwu(v)),
        acceleration=frozen(frames.ned_to_nwu(a)),
        ind_airspeed=msg.ind_airspeed / 100.0,
        true_airspeed=msg.true_airspeed / 100.0,
    )


# ---------------------------------------------------------------------------------------------
# HIL_ACTUATOR_CONTROLS (FC → plant)
# ---------------------------------------------------------------------------------------------

_N_CONTROLS = 16
_MOTORS = slice(0, 4)
_JOINTS = slice(4, 6)


def _positive_limit(value: float, field: str) -> float:
    return scalar(value, field, math.ulp(0.0), math.inf, "")  # finite and > 0


def encode_hil_actuator_controls(
    t_us: int,
    rotor_speeds: ArrayLike,
    joint_torques: ArrayLike,
    *,
    omega_max: float,
    joint_torque_limit: float,
    armed: bool,
    lockstep: bool = True,
) -> mavlink.MAVLink_hil_actuator_controls_message:
    """HIL_ACTUATOR_CONTROLS: controls 0–3 = ω/ω_max ∈ [0, 1] (PX4 motor order), 4–5 =
    τ/τ_max ∈ [−1, 1], 6–15 = 0.

    The normalization is linear in rotor *speed* (not thrust): the plant inverts it with
    ω = u ω_max, as Gazebo's PX4 motor model does (rotor velocity = control × scaling).
    Values beyond the limits saturate (what the actuator would do); NaN/inf are rejected.
    ``mode`` carries MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and, when ``armed``,
    MAV_MODE_FLAG_SAFETY_ARMED; ``flags`` bit 0 says lockstep. As PX4, a disarmed vehicle
    sends all controls 0, whatever it was given.
    """
    t = time_us(t_us, "t_us")
    w_max = _positive_limit(omega_max, "omega_max")
    tau_max = _positive_limit(joint_torque_limit, "joint_torque_limit")
    w = vector(rotor_speeds, 4, "rotor_speeds", math.inf, "rad/s")
    tau = vector(joint_torques, 2, "joint_torques", math.inf, "N m")
    controls = np.zeros(_N_CONTROLS)
    if armed:
        controls[_MOTORS] = _clip(w / w_max, 0.0, 1.0)
        controls[_JOINTS] = _clip(tau / tau_max, -1.0, 1.0)
    mode = _MODE_CUSTOM | (_MODE_ARMED if armed else 0)
    flags = HIL_ACTUATOR_FLAG_LOCKSTEP if lockstep else 0
    return mavlink.MAVLink_hil_actuator_controls_message(t, controls.tolist(), mode, flags)


def decode_hil_actuator_controls(
    msg: mavlink.MAVLink_hil_actuator_controls_message,
    *,
    omega_max: float,
    joint_torque_limit: float,
) -> ActuatorControls:
    """HIL_ACTUATOR_CONTROLS → rotor speeds ω = u ω_max and joint torques τ = u τ_max.

    Controls 0–5 must be finite and within their ranges (up to float32 rounding, which is
    clamped away); anything else is rejected, naming ``HIL_ACTUATOR_CONTROLS.controls[i]``.
    Controls 6–15 are not used and not read.
    """
    expect_type(msg, "HIL_ACTUATOR_CONTROLS")
    w_max = _positive_limit(omega_max, "omega_max")
    tau_max = _positive_limit(joint_torque_limit, "joint_torque_limit")
    raw = np.array(msg.controls, dtype=np.float64)
    if raw.shape != (_N_CONTROLS,):
        raise FieldError(
            "HIL_ACTUATOR_CONTROLS.controls", "wrong_shape", f"must be 16 floats, got {raw.shape}"
        )
    tol = _CONTROL_TOLERANCE
    for i in range(6):
        lo = 0.0 if i < 4 else -1.0
        v = float(raw[i])
        field = f"HIL_ACTUATOR_CONTROLS.controls[{i}]"
        if not math.isfinite(v):
            raise FieldError(field, "not_finite", f"must be finite, got {v!r}")
        if not lo - tol <= v <= 1.0 + tol:
            raise FieldError(field, "out_of_range", f"must be in [{lo:g}, 1], got {v!r}")
    u_motor = _clip(raw[_MOTORS], 0.0, 1.0)
    u_joint = _clip(raw[_JOINTS], -1.0, 1.0)
    mode, flags = int(msg.mode), int(msg.flags)
    return ActuatorControls(
        t_us=int(msg.time_usec),
        rotor_speeds=frozen(u_motor * w_max),
        joint_torques=frozen(u_joint * tau_max),
        armed=bool(mode & _MODE_ARMED),
        lockstep=bool(flags & HIL_ACTUATOR_FLAG_LOCKSTEP),
        mode=mode,
        flags=flags,
        controls=frozen(raw),
    )


# ---------------------------------------------------------------------------------------------
# ATT_POS_MOCAP (plant → FC): motion capture
# ---------------------------------------------------------------------------------------------

# Diagonal entries of the 6×6 upper-triangle covariance (row-major, 21 floats):
# x, y, z, roll, pitch, yaw. PX4 reads exactly these (mavlink_receiver.cpp).
_COV_POSITION = (0, 6, 11)
_COV_ATTITUDE = (15, 18, 20)
_N_COV = 21


def encode_att_pos_mocap(
    t_us: int,
    position: ArrayLike,
    quaternion: ArrayLike,
    *,
    position_variance: ArrayLike | None = None,
    attitude_variance: ArrayLike | None = None,
) -> mavlink.MAVLink_att_pos_mocap_message:
    """ATT_POS_MOCAP: ``position`` NWU m → x, y, z NED m; ``quaternion`` FLU→NWU → FRD→NED.

    Variances (per axis, m² and rad²) go on the covariance diagonal; the frame flip only
    changes signs, so diagonal variances are the same in both frames. Without a position
    variance the covariance's first element is NaN: MAVLink's "unknown".
    """
    t = time_us(t_us, "t_us")
    p = frames.nwu_to_ned(vector(position, 3, "position", 1.0e6, "m"))
    q = frames.quaternion_nwu_to_ned(unit_quaternion(quaternion, "quaternion"))
    cov = [0.0] * _N_COV
    if position_variance is None:
        if attitude_variance is not None:
            raise FieldError(
                "position_variance",
                "inconsistent",
                "is required when attitude_variance is given (a NaN first covariance entry "
                "means the whole covariance is unknown)",
            )
        cov[0] = math.nan
    else:
        pv = vector(position_variance, 3, "position_variance", 1.0e6, "m²")
        if np.any(pv < 0.0):
            raise FieldError("position_variance", "out_of_range", f"must be ≥ 0, got {pv}")
        for k, v in zip(_COV_POSITION, pv.tolist(), strict=True):
            cov[k] = v
        if attitude_variance is not None:
            av = vector(attitude_variance, 3, "attitude_variance", 100.0, "rad²")
            if np.any(av < 0.0):
                raise FieldError("attitude_variance", "out_of_range", f"must be ≥ 0, got {av}")
            for k, v in zip(_COV_ATTITUDE, av.tolist(), strict=True):
                cov[k] = v
    return mavlink.MAVLink_att_pos_mocap_message(t, q.tolist(), *p.tolist(), cov)


def decode_att_pos_mocap(msg: mavlink.MAVLink_att_pos_mocap_message) -> MocapPose:
    """ATT_POS_MOCAP → :class:`MocapPose` in NWU/FLU."""
    expect_type(msg, "ATT_POS_MOCAP")
    q = unit_quaternion(msg.q, "ATT_POS_MOCAP.q")
    p = wire_vector(msg, ("x", "y", "z"), 1.0e6, "m")
    cov = list(msg.covariance)
    pos_var = att_var = None
    if len(cov) == _N_COV and math.isfinite(cov[0]):
        values = np.array(cov, dtype=np.float64)
        for k in _COV_POSITION + _COV_ATTITUDE:
            if not (math.isfinite(values[k]) and values[k] >= 0.0):
                raise FieldError(
                    f"ATT_POS_MOCAP.covariance[{k}]",
                    "out_of_range",
                    f"a variance must be finite and ≥ 0, got {values[k]!r}",
                )
        pos_var = frozen(values[list(_COV_POSITION)])
        att = values[list(_COV_ATTITUDE)]
        att_var = frozen(att) if np.any(att > 0.0) else None
    return MocapPose(
        t_us=int(msg.time_usec),
        position=frozen(frames.ned_to_nwu(p)),
        quaternion=frozen(frames.quaternion_ned_to_nwu(q)),
        position_variance=pos_var,
        attitude_variance=att_var,
    )
