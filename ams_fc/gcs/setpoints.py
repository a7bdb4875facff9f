"""Offboard input: SET_POSITION_TARGET_LOCAL_NED and ``ARM_SP`` → the firmware's setpoint.

:func:`offboard_setpoint` reads one SET_POSITION_TARGET_LOCAL_NED as PX4 does (type_mask
bits mean *ignore*, LOCAL_NED and BODY_NED frames) into the firmware's NWU
:class:`~ams_fc.topics.TrajectorySetpoint`; :class:`OffboardInput` keeps what the next
setpoint continues from (the previous setpoint, the latest arm joint reference) and pushes
the result to the firmware. Rejections are counted and announced through the context.

**Time-stamped setpoints (beyond PX4).** PX4 ignores ``time_boot_ms`` and flies a setpoint
from its arrival, so a setpoint 50 ms late on the ground link is flown 50 ms late. Here a
stamp in the vehicle's own clock (what ``ams-ground`` sends: the vehicle time of the
telemetry it evaluated the reference for) that is no older than ``COM_OF_STAM_MX`` makes
the setpoint's time its stamp (and an ``ARM_SP``'s ``time_usec`` the joint reference's):
every loop then evaluates it at its own time along its velocity, acceleration and jerk
(:meth:`~ams_fc.topics.TrajectorySetpoint.at`; the jerk estimated from the stream's
consecutive accelerations, :mod:`ams_fc.gcs.jerk`), and the delay and jitter of the link
drop out of the flight. A stamp in the future, older than the bound, or of another clock
(MAVSDK stamps its own uptime) is flown from its arrival, as PX4 does; the stream's
freshness (COM_OF_LOSS_T) is always judged by the arrival.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ams_fc.gcs.context import GroundContext, GroundLink, Message
from ams_fc.gcs.jerk import JerkEstimator
from ams_fc.topics import TrajectorySetpoint, VehicleState
from mavlink_bridge import frames
from mavlink_bridge import messages as mm
from mavlink_bridge.errors import FieldError

__all__ = ["OffboardInput", "SenderClock", "boot_ms_to_us", "offboard_setpoint", "stamped_time"]


# An offboard setpoint older than this is not extended (velocity integration, yaw rate):
# the next one re-anchors at the estimate instead of jumping along a stale derivative.
_ANCHOR_MAX_AGE_US = 1_000_000
# An ARM_SP received within this time of the last position setpoint is pushed at once,
# merged into that setpoint; otherwise it waits for the next position setpoint.
_MERGE_WINDOW_US = 200_000

# Plausibility of offboard setpoints (beyond: a unit error or a broken sender).
_POSITION_LIMIT_M = 1.0e4
_VELOCITY_LIMIT_MS = 100.0
_ACCEL_LIMIT_MS2 = 100.0
_YAW_LIMIT_RAD = 2.0 * math.pi
_YAW_RATE_LIMIT_RADS = 20.0

# SET_POSITION_TARGET_*.type_mask bits (POSITION_TARGET_TYPEMASK).
_TM_POSITION = (1, 2, 4)
_TM_VELOCITY = (8, 16, 32)
_TM_ACCEL = (64, 128, 256)
_TM_ANY_ACCEL = _TM_ACCEL[0] | _TM_ACCEL[1] | _TM_ACCEL[2]  # any acceleration ignored
_TM_FORCE = 512
_TM_YAW = 1024
_TM_YAW_RATE = 2048
_SETPOINT = "SET_POSITION_TARGET_LOCAL_NED"


@dataclass(frozen=True)
class SenderClock:
    """The latest accepted ``time_boot_ms`` of one sender and the FC time it arrived at.

    UDP may deliver datagrams out of order; a setpoint stamped before the last one accepted
    from the same sender is older news and must not pull the vehicle back to it. PX4 does
    not check this (it stamps setpoints at receipt); we do, with two ways for a sender to
    start over: its clock is uint32 ms and compared modulo 2³² (half the range ahead counts
    as newer), and after ``_ANCHOR_MAX_AGE_US`` of FC time without an accepted setpoint
    (or a firmware clock that went back) its history is forgotten — a restarted script
    whose clock began anew is heard again after a second. Equal stamps are accepted: a
    sender that does not fill ``time_boot_ms`` sends 0 every time.
    """

    time_boot_ms: int
    received_us: int

    def is_older(self, time_boot_ms: int, now_us: int) -> bool:
        if not 0 <= now_us - self.received_us <= _ANCHOR_MAX_AGE_US:
            return False  # forgotten: a new stream
        behind = (self.time_boot_ms - time_boot_ms) % (1 << 32)
        return 0 < behind < 1 << 31


def stamped_time(stamp_us: int, now_us: int, max_age_s: float) -> int:
    """The setpoint's time on the FC clock (µs): its stamp when that is in the vehicle's
    clock — after boot, 0 to ``max_age_s`` before now — else ``now_us``, its arrival
    (module docstring)."""
    return stamp_us if stamp_us >= 0 and 0 <= now_us - stamp_us <= max_age_s * 1e6 else now_us


def boot_ms_to_us(time_boot_ms: int, now_us: int) -> int:
    """A uint32 ``time_boot_ms`` as µs on the FC clock: the latest time ≤ now it can mean
    (the wire's ms wrap every 49.7 days; before boot it is negative)."""
    now_ms = now_us // 1000
    return (now_ms - (now_ms - time_boot_ms) % (1 << 32)) * 1000


def _wrap_pi(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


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
        position_only=bool(np.all(np.isnan(vel)) and np.all(np.isnan(acc))),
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


class OffboardInput:
    """Offboard setpoints and arm joint references from the ground, merged and pushed."""

    def __init__(self, ctx: GroundContext) -> None:
        self.ctx = ctx
        self._last_sp: TrajectorySetpoint | None = None
        self._last_position_us: int | None = None
        self._arm_sp: tuple[int, mm.ArmSetpoint] | None = None
        self._senders: dict[tuple[int, int], SenderClock] = {}
        self._jerk = JerkEstimator()

    @property
    def _stamp_max(self) -> float:
        return self.ctx.fw.params.config.commander.offboard_stamp_max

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
            # (dt < 0: a stamped setpoint's time precedes the ARM_SP's arrival)
            if abs(dt) <= _ANCHOR_MAX_AGE_US * 1e-6:
                angles = arm.angles + arm.rates * dt + 0.5 * arm.accelerations * dt * dt
                return angles, arm.rates + arm.accelerations * dt, np.array(arm.accelerations)
            return np.array(arm.angles), zero, zero
        if previous is not None:
            carried = previous.at(now_us)
            return carried.joint_angles, carried.joint_rates, carried.joint_accelerations
        if state is not None:
            return np.array(state.joint_angles), zero, zero
        return zero, zero, zero

    def on_setpoint(self, link: GroundLink, msg: Message) -> None:
        if not self.ctx.addressed_to_us(msg):
            return
        now = self.ctx.now_us
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        stamp = int(msg.time_boot_ms)
        clock = self._senders.get(sender)
        if clock is not None and clock.is_older(stamp, now):
            err = FieldError(
                f"{_SETPOINT}.time_boot_ms",
                "not_increasing",
                f"{stamp} ms is older than the last accepted ({clock.time_boot_ms} ms): reordered",
            )
            self.ctx.reject(link, err, "Offboard setpoint")
            return
        state = self.ctx.fw.topics.vehicle_state.latest
        previous = self._fresh_previous(now)
        stamp_us = boot_ms_to_us(stamp, now)
        t_sp = stamped_time(stamp_us, now, self._stamp_max)
        try:
            sp = offboard_setpoint(
                msg, t_sp, state, previous, self._joint_reference(t_sp, state, previous)
            )
        except FieldError as err:
            self.ctx.reject(link, err, "Offboard setpoint")
            return
        usable = (  # for the jerk estimate (ams_fc.gcs.jerk): stamped, local, r̈ used
            t_sp == stamp_us
            and int(msg.coordinate_frame) == mavlink.MAV_FRAME_LOCAL_NED
            and not int(msg.type_mask) & _TM_ANY_ACCEL
        )
        jerk = self._jerk.update(sender, t_sp, sp.acceleration, usable)
        if jerk.any():
            sp = dataclasses.replace(sp, jerk=jerk)
        self._last_sp, self._last_position_us = sp, now
        self._senders[sender] = SenderClock(stamp, now)
        self.ctx.fw.push(sp, now)

    def on_debug_array(self, link: GroundLink, msg: Message) -> None:
        kind = mm.arm_message_kind(msg)
        if kind is not mm.ARM_SETPOINT:
            self.ctx.ignored["DEBUG_FLOAT_ARRAY"] += 1
            return
        try:
            arm = mm.decode_arm_setpoint(msg)
        except FieldError as err:
            self.ctx.reject(link, err, "Arm setpoint")
            return
        now = self.ctx.now_us
        self._arm_sp = (stamped_time(arm.t_us, now, self._stamp_max), arm)
        last, t_last = self._last_sp, self._last_position_us
        if last is not None and t_last is not None and 0 <= now - t_last <= _MERGE_WINDOW_US:
            angles, rates, accels = self._joint_reference(now, None, None)
            sp = dataclasses.replace(
                last.at(now), joint_angles=angles, joint_rates=rates, joint_accelerations=accels
            )
            self._last_sp = sp
            self.ctx.fw.push(sp, now)
