"""Arm data over MAVLink: DEBUG_FLOAT_ARRAY messages with a fixed name and layout.

MAVLink's common set has no message for joint encoders or joint setpoints. Rather than a
custom dialect (which every router, GCS and log tool would have to be rebuilt with), the
arm travels in DEBUG_FLOAT_ARRAY (id 350, common.xml): one message per sample, atomic,
with its own µs timestamp, a 10-character ``name`` saying what it is and an ``array_id``
saying which layout of ``data[58]`` it uses. MAVLink 2 drops trailing zero bytes, so a
2-float message costs 40 bytes on the wire. Routers (MAVProxy, mavlink-router, MAVSDK's
forwarding) pass it on untouched and pymavlink, QGroundControl's MAVLink inspector and
``mavlogdump.py`` decode it. docs/mavlink.md, "Arm data", has the reasoning in full.

| name | direction | data (rad, rad/s, rad/s², N m) |
|---|---|---|
| ``ARM_ENC`` | plant → FC | ζ₁, ζ₂ |
| ``ARM_SP`` | ground → FC | ζ₁, ζ₂, ζ̇₁, ζ̇₂, ζ̈₁, ζ̈₂ |
| ``ARM_STATE`` | FC → ground | ζ₁, ζ₂, ζ̇₁, ζ̇₂, ζ_d1, ζ_d2, τ₁, τ₂ |

Joint angles are scalars about the body's right-pointing axis (docs/conventions.md, "The
arm"); they read the same in FLU and FRD, so unlike every vector they are not flipped.
``array_id`` is the layout's version (1 for all three): change a layout, bump it, and
old decoders refuse the new messages instead of misreading them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.checks import expect_type, frozen, time_us, vector
from mavlink_bridge.errors import FieldError

__all__ = [
    "ARM_ENCODERS",
    "ARM_SETPOINT",
    "ARM_STATE",
    "ArmEncoders",
    "ArmLayout",
    "ArmSetpoint",
    "ArmState",
    "arm_message_kind",
    "decode_arm_encoders",
    "decode_arm_setpoint",
    "decode_arm_state",
    "encode_arm_encoders",
    "encode_arm_setpoint",
    "encode_arm_state",
]

# Plausibility ranges: outside them a value is a unit error (degrees!) or a broken sender.
_JOINT_ANGLE_RANGE_RAD = 2.0 * math.pi  # one turn either way (angles are not wrapped)
_JOINT_RATE_RANGE_RADS = 100.0
_JOINT_ACCEL_RANGE_RADS2 = 1.0e4
_JOINT_TORQUE_RANGE_NM = 100.0  # plausibility only; the real limit is configuration


@dataclass(frozen=True, slots=True)
class ArmEncoders:
    """Plant → FC: the arm's joint encoder readings."""

    t_us: int
    angles: np.ndarray  # (2,) rad, [ζ₁, ζ₂] (docs/conventions.md "The arm")


@dataclass(frozen=True, slots=True)
class ArmSetpoint:
    """Ground → FC: the arm's joint reference and its feed-forward derivatives."""

    t_us: int
    angles: np.ndarray  # (2,) rad, ζ_d
    rates: np.ndarray  # (2,) rad/s, ζ̇_d
    accelerations: np.ndarray  # (2,) rad/s², ζ̈_d


@dataclass(frozen=True, slots=True)
class ArmState:
    """FC → ground: the firmware's arm telemetry."""

    t_us: int
    angles: np.ndarray  # (2,) rad, estimated ζ
    rates: np.ndarray  # (2,) rad/s, estimated ζ̇
    angles_setpoint: np.ndarray  # (2,) rad, the reference the inner loop is tracking
    torques: np.ndarray  # (2,) N m, commanded joint torques


@dataclass(frozen=True, slots=True)
class ArmLayout:
    """How one arm message sits in DEBUG_FLOAT_ARRAY: its name, layout id and length."""

    name: str  # DEBUG_FLOAT_ARRAY.name (≤ 10 characters)
    array_id: int  # DEBUG_FLOAT_ARRAY.array_id: the layout's version; bump on any change
    length: int  # floats used at the front of data[58]; the rest are zero


ARM_ENCODERS = ArmLayout("ARM_ENC", 1, 2)  # data = [ζ₁, ζ₂]
ARM_SETPOINT = ArmLayout("ARM_SP", 1, 6)  # data = [ζ₁, ζ₂, ζ̇₁, ζ̇₂, ζ̈₁, ζ̈₂]
ARM_STATE = ArmLayout("ARM_STATE", 1, 8)  # data = [ζ (2), ζ̇ (2), ζ_d (2), τ (2)]
_ARM_LAYOUTS = {layout.name: layout for layout in (ARM_ENCODERS, ARM_SETPOINT, ARM_STATE)}
_DEBUG_ARRAY_LEN = 58


def _encode_arm(
    layout: ArmLayout, t_us: int, parts: list[tuple[str, ArrayLike, float, str]]
) -> mavlink.MAVLink_debug_float_array_message:
    t = time_us(t_us, "t_us")
    data = [0.0] * _DEBUG_ARRAY_LEN
    k = 0
    for name, value, bound, unit in parts:
        for v in vector(value, 2, name, bound, unit).tolist():
            data[k] = v
            k += 1
    return mavlink.MAVLink_debug_float_array_message(
        t, layout.name.encode("ascii"), layout.array_id, data
    )


def arm_message_kind(msg: object) -> ArmLayout | None:
    """The arm layout a DEBUG_FLOAT_ARRAY carries (by name), or ``None`` if it is not ours."""
    get_type = getattr(msg, "get_type", None)
    if not callable(get_type) or get_type() != "DEBUG_FLOAT_ARRAY":
        return None
    name = msg.name  # type: ignore[attr-defined]
    if isinstance(name, bytes):
        name = name.rstrip(b"\0").decode("ascii", "replace")
    return _ARM_LAYOUTS.get(name)


def _decode_arm(
    msg: object, layout: ArmLayout, bounds: tuple[tuple[float, str], ...]
) -> tuple[int, list[np.ndarray]]:
    expect_type(msg, "DEBUG_FLOAT_ARRAY")
    kind = arm_message_kind(msg)
    if kind is not layout:
        raise FieldError(
            "DEBUG_FLOAT_ARRAY.name",
            "wrong_message",
            f"expected {layout.name!r}, got {msg.name!r}",  # type: ignore[attr-defined]
        )
    if int(msg.array_id) != layout.array_id:  # type: ignore[attr-defined]
        raise FieldError(
            "DEBUG_FLOAT_ARRAY.array_id",
            "unsupported",
            f"{layout.name} layout {layout.array_id} is supported, got {msg.array_id}",  # type: ignore[attr-defined]
        )
    data = np.array(msg.data, dtype=np.float64)  # type: ignore[attr-defined]
    if data.shape[0] < layout.length:
        raise FieldError("DEBUG_FLOAT_ARRAY.data", "wrong_shape", f"too short: {data.shape}")
    parts = []
    for j, (bound, unit) in enumerate(bounds):
        for i in (2 * j, 2 * j + 1):
            v = float(data[i])
            field = f"{layout.name}.data[{i}]"
            if not math.isfinite(v):
                raise FieldError(field, "not_finite", f"must be finite, got {v!r}")
            if abs(v) > bound:
                raise FieldError(
                    field, "out_of_range", f"|value| must be ≤ {bound:g} {unit}, got {v!r}"
                )
        parts.append(frozen(data[2 * j : 2 * j + 2].copy()))
    return int(msg.time_usec), parts  # type: ignore[attr-defined]


_ANGLE = (_JOINT_ANGLE_RANGE_RAD, "rad")
_RATE = (_JOINT_RATE_RANGE_RADS, "rad/s")
_ACCEL = (_JOINT_ACCEL_RANGE_RADS2, "rad/s²")
_TORQUE = (_JOINT_TORQUE_RANGE_NM, "N m")


def encode_arm_encoders(t_us: int, angles: ArrayLike) -> mavlink.MAVLink_debug_float_array_message:
    """Joint encoders (plant → FC): DEBUG_FLOAT_ARRAY "ARM_ENC", data = [ζ₁, ζ₂] rad.

    Joint angles are scalars about the body's right-pointing axis (docs/conventions.md): they
    are the same numbers in FLU and FRD, so nothing is flipped.
    """
    return _encode_arm(ARM_ENCODERS, t_us, [("angles", angles, *_ANGLE)])


def decode_arm_encoders(msg: mavlink.MAVLink_debug_float_array_message) -> ArmEncoders:
    """DEBUG_FLOAT_ARRAY "ARM_ENC" → :class:`ArmEncoders`."""
    t, (angles,) = _decode_arm(msg, ARM_ENCODERS, (_ANGLE,))
    return ArmEncoders(t, angles)


def encode_arm_setpoint(
    t_us: int, angles: ArrayLike, rates: ArrayLike, accelerations: ArrayLike
) -> mavlink.MAVLink_debug_float_array_message:
    """Joint setpoint (ground → FC): DEBUG_FLOAT_ARRAY "ARM_SP", data = [ζ_d, ζ̇_d, ζ̈_d]."""
    return _encode_arm(
        ARM_SETPOINT,
        t_us,
        [
            ("angles", angles, *_ANGLE),
            ("rates", rates, *_RATE),
            ("accelerations", accelerations, *_ACCEL),
        ],
    )


def decode_arm_setpoint(msg: mavlink.MAVLink_debug_float_array_message) -> ArmSetpoint:
    """DEBUG_FLOAT_ARRAY "ARM_SP" → :class:`ArmSetpoint`."""
    t, (angles, rates, accelerations) = _decode_arm(msg, ARM_SETPOINT, (_ANGLE, _RATE, _ACCEL))
    return ArmSetpoint(t, angles, rates, accelerations)


def encode_arm_state(
    t_us: int,
    angles: ArrayLike,
    rates: ArrayLike,
    angles_setpoint: ArrayLike,
    torques: ArrayLike,
) -> mavlink.MAVLink_debug_float_array_message:
    """Arm telemetry (FC → ground): DEBUG_FLOAT_ARRAY "ARM_STATE", data = [ζ, ζ̇, ζ_d, τ]."""
    return _encode_arm(
        ARM_STATE,
        t_us,
        [
            ("angles", angles, *_ANGLE),
            ("rates", rates, *_RATE),
            ("angles_setpoint", angles_setpoint, *_ANGLE),
            ("torques", torques, *_TORQUE),
        ],
    )


def decode_arm_state(msg: mavlink.MAVLink_debug_float_array_message) -> ArmState:
    """DEBUG_FLOAT_ARRAY "ARM_STATE" → :class:`ArmState`."""
    t, (angles, rates, sp, torques) = _decode_arm(msg, ARM_STATE, (_ANGLE, _RATE, _ANGLE, _TORQUE))
    return ArmState(t, angles, rates, sp, torques)
