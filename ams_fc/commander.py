"""Commander: arming, flight modes and the failsafes that belong to them (PX4's commander).

A pure state machine: the firmware task feeds it the time and the vehicle state and asks
it for the setpoint the controllers should fly; MAVLink commands call its methods and get
an :class:`Answer` back: a :class:`Verdict` and a sentence for STATUSTEXT. The verdict
tells a refusal that may succeed later (``TEMPORARILY_REJECTED``: a pre-arm check, a
missing setpoint stream, the vehicle not landed yet) from one that cannot succeed in this
configuration (``DENIED``: a mode this commander lacks, arming disabled by the vehicle's
configuration, a takeoff target below the vehicle), so a ground station knows whether
retrying can help — the distinction PX4 draws in its COMMAND_ACKs.

Modes carry PX4's custom-mode numbers (``main_mode``, ``sub_mode``) so that ground tools
read them as they read PX4's: POSCTL (3) holds position, OFFBOARD (6) flies the external
setpoint stream, AUTO (4) with sub-modes TAKEOFF (2), LOITER (3) and LAND (6).

Rules (PX4's, with PX4's parameter names in brackets):
- OFFBOARD is entered only while setpoints already stream at ≥ ``offboard_min_rate_hz``
  (PX4 requires the stream before the switch). If the stream stops for
  ``offboard_loss_timeout`` [COM_OF_LOSS_T] the failsafe action [COM_OBL_RC_ACT] runs:
  hold (loiter) for ``hold_before_land_s``, then land.
- Arming needs a healthy estimate unless forced (PX4's pre-arm checks, minimal here), and
  ``arm_enabled``: a vehicle configured not to arm (a bench set-up) is never armed.
- Takeoff climbs to a given local height, or ``takeoff_altitude`` [MIS_TAKEOFF_ALT] above
  the point where it was commanded (PX4: above home, which PX4 sets at arming).
- Land descends at ``land_speed`` [MPC_LAND_SPEED]; once landed (slow and still for
  ``landed_time_s``) the vehicle disarms after ``disarm_after_land_s`` [COM_DISARM_LAND].
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Literal

import numpy as np

from ams_common.typed_config import require_positive
from ams_fc.topics import TrajectorySetpoint, VehicleState

__all__ = ["Answer", "Commander", "CommanderConfig", "FlightMode", "Verdict"]


class FlightMode(Enum):
    """(main_mode, sub_mode) of PX4's custom_mode."""

    POSCTL = (3, 0)
    OFFBOARD = (6, 0)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_LAND = (4, 6)

    @property
    def px4_custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> FlightMode | None:
        for mode in cls:
            if mode.value == (main, sub) or (mode.value[0] == main and main in (3, 6)):
                return mode
        return None


class Verdict(Enum):
    """How a command was answered (mapped onto MAV_RESULT by the ground protocol)."""

    ACCEPTED = "accepted"
    TEMPORARILY_REJECTED = "temporarily_rejected"  # the state may change: try again later
    DENIED = "denied"  # impossible in this configuration: retrying cannot help


@dataclass(frozen=True)
class Answer:
    verdict: Verdict
    text: str  # what happened, or why not (STATUSTEXT)

    @property
    def accepted(self) -> bool:
        return self.verdict is Verdict.ACCEPTED


def _accepted(text: str) -> Answer:
    return Answer(Verdict.ACCEPTED, text)


def _later(text: str) -> Answer:
    return Answer(Verdict.TEMPORARILY_REJECTED, text)


def _denied(text: str) -> Answer:
    return Answer(Verdict.DENIED, text)


@dataclass(frozen=True)
class CommanderConfig:
    offboard_loss_timeout: float = 1.0  # s [COM_OF_LOSS_T]
    offboard_loss_action: Literal["hold_then_land", "land", "hold"] = "hold_then_land"
    offboard_min_rate_hz: float = 2.0
    hold_before_land_s: float = 5.0
    land_speed: float = 0.5  # m/s [MPC_LAND_SPEED]
    takeoff_speed: float = 1.0  # m/s [MPC_TKO_SPEED]
    takeoff_altitude: float = 2.5  # m above the arming point [MIS_TAKEOFF_ALT]
    landed_speed: float = 0.1  # m/s: slower than this counts as still
    landed_time_s: float = 1.0
    disarm_after_land_s: float = 2.0  # [COM_DISARM_LAND]
    arm_enabled: bool = True  # False: this vehicle must not arm (bench, HIL set-up)

    def __post_init__(self) -> None:
        for name in (
            "offboard_loss_timeout",
            "offboard_min_rate_hz",
            "land_speed",
            "takeoff_speed",
            "takeoff_altitude",
            "landed_speed",
            "landed_time_s",
        ):
            require_positive(getattr(self, name), name)  # fmt: skip
        require_positive(self.hold_before_land_s, "hold_before_land_s", allow_zero=True)
        require_positive(self.disarm_after_land_s, "disarm_after_land_s", allow_zero=True)


class Commander:
    def __init__(self, config: CommanderConfig | None = None) -> None:
        self.config = config or CommanderConfig()
        self.armed = False
        self.mode = FlightMode.POSCTL
        self.landed = True
        self.events: list[str] = []  # announcements (STATUSTEXT) not yet sent
        self._offboard_sp: TrajectorySetpoint | None = None
        self._sp_times: list[int] = []
        self._hold: TrajectorySetpoint | None = None
        self._mode_since_us = 0
        self._still_since_us: int | None = None
        self._landed_since_us: int | None = None
        self._failsafe = False
        self._last_state: VehicleState | None = None
        self._takeoff_z: float | None = None  # the takeoff's target height, local NWU z

    # -- commands ------------------------------------------------------------------------
    def arm(self, now_us: int, force: bool = False) -> Answer:
        if self.armed:
            return _accepted("already armed")
        if not self.config.arm_enabled:  # even forced: the configuration says never
            return _denied("Arming denied: arming is disabled in this vehicle's configuration")
        state = self._last_state
        if not force and (state is None or not state.healthy):
            flags = ", ".join(sorted(state.flags)) if state is not None else "no estimate yet"
            return _later(f"Arming denied: estimator not ready ({flags})")
        self.armed = True
        self._hold = None
        self._announce("Armed")
        return _accepted("armed")

    def disarm(self, force: bool = False) -> Answer:
        if not self.armed:
            return _accepted("already disarmed")
        if not force and not self.landed:
            return _later("Disarming denied: not landed")
        self.armed = False
        self._announce("Disarmed" + (" (forced)" if force else ""))
        return _accepted("disarmed")

    def set_mode(self, mode: FlightMode, now_us: int) -> Answer:
        if mode is FlightMode.OFFBOARD and not self._offboard_stream_ok(now_us):
            return _later("Switching to Offboard denied: no offboard setpoint stream")
        if mode is FlightMode.AUTO_TAKEOFF:
            return self.takeoff(now_us)
        self._enter(mode, now_us)
        return _accepted(mode.name)

    def set_px4_mode(self, main: int, sub: int, now_us: int) -> Answer:
        """A mode by PX4's custom-mode numbers; one this commander lacks is DENIED."""
        mode = FlightMode.from_px4(main, sub)
        if mode is None:
            return _denied(f"Mode change denied: mode {main}/{sub} unsupported")
        return self.set_mode(mode, now_us)

    def takeoff(self, now_us: int, target_z: float | None = None) -> Answer:
        """AUTO_TAKEOFF to local height ``target_z`` (NWU, m), or ``takeoff_altitude`` above
        where the vehicle is when None (PX4's NaN altitude: MIS_TAKEOFF_ALT)."""
        if not self.armed:
            return _later("Takeoff denied: disarmed")
        state = self._last_state
        if target_z is not None and state is not None and target_z <= state.position[2]:
            return _denied(
                f"Takeoff denied: target height {target_z:.2f} m is not above the vehicle"
                f" ({state.position[2]:.2f} m)"
            )
        self._enter(FlightMode.AUTO_TAKEOFF, now_us)
        self._takeoff_z = target_z
        return _accepted(FlightMode.AUTO_TAKEOFF.name)

    @property
    def latest_offboard_setpoint(self) -> TrajectorySetpoint | None:
        """The offboard setpoint received last (what OFFBOARD flies)."""
        return self._offboard_sp

    def offboard_setpoint(self, setpoint: TrajectorySetpoint, now_us: int) -> None:
        self._offboard_sp = setpoint
        self._sp_times = [*self._sp_times[-4:], now_us]

    # -- the task ------------------------------------------------------------------------
    def update(self, now_us: int, state: VehicleState) -> TrajectorySetpoint | None:
        """The setpoint to fly now, or None when the outputs must be off (disarmed)."""
        self._last_state = state
        self._detect_landed(now_us, state)
        if not self.armed:
            return None
        c = self.config
        if self.mode is FlightMode.OFFBOARD:
            if self._sp_times and now_us - self._sp_times[-1] > c.offboard_loss_timeout * 1e6:
                self._failsafe = True
                self._announce("Failsafe: offboard setpoints lost")
                action = c.offboard_loss_action
                self._enter(
                    FlightMode.AUTO_LAND if action == "land" else FlightMode.AUTO_LOITER, now_us
                )
            else:
                return self._offboard_sp
        held_long_enough = now_us - self._mode_since_us > c.hold_before_land_s * 1e6
        if (
            self.mode is FlightMode.AUTO_LOITER
            and self._failsafe
            and c.offboard_loss_action == "hold_then_land"
            and held_long_enough
        ):
            self._enter(FlightMode.AUTO_LAND, now_us)
        hold = self._hold_setpoint(now_us, state)
        t = (now_us - self._mode_since_us) * 1e-6
        if self.mode is FlightMode.AUTO_LAND:
            z = hold.position[2] - c.land_speed * t
            return _moved(hold, now_us, z, -c.land_speed)
        if self.mode is FlightMode.AUTO_TAKEOFF:
            target = self._takeoff_z
            if target is None:
                target = hold.position[2] + c.takeoff_altitude
            z = min(hold.position[2] + c.takeoff_speed * t, target)
            if z >= target:
                self._enter(FlightMode.AUTO_LOITER, now_us)
            return _moved(hold, now_us, z, c.takeoff_speed if z < target else 0.0)
        return hold

    # -- internals -----------------------------------------------------------------------
    def _enter(self, mode: FlightMode, now_us: int) -> None:
        if mode is not self.mode:
            self._announce(f"Mode: {mode.name}")
        if mode is not FlightMode.AUTO_LOITER or not self._failsafe:
            self._failsafe = self._failsafe and mode is FlightMode.AUTO_LAND
        self.mode = mode
        self._mode_since_us = now_us
        self._hold = None  # re-anchored at the state when next asked
        self._takeoff_z = None  # a takeoff sets its own target after entering

    def _hold_setpoint(self, now_us: int, state: VehicleState) -> TrajectorySetpoint:
        if self._hold is None:
            joints = state.joint_angles
            if self._offboard_sp is not None:
                joints = self._offboard_sp.joint_angles
            self._hold = TrajectorySetpoint(
                t_us=now_us, position=state.position.copy(), velocity=np.zeros(3),
                acceleration=np.zeros(3), yaw=float(state.euler[2]), joint_angles=joints.copy(),
                joint_rates=np.zeros(2), joint_accelerations=np.zeros(2),
            )  # fmt: skip
        return self._hold

    def _offboard_stream_ok(self, now_us: int) -> bool:
        period = 1e6 / self.config.offboard_min_rate_hz
        times = self._sp_times
        return len(times) >= 2 and now_us - times[-1] <= period and times[-1] - times[-2] <= period

    def _detect_landed(self, now_us: int, state: VehicleState) -> None:
        c = self.config
        still = float(np.linalg.norm(state.velocity)) < c.landed_speed
        descending_or_idle = self.mode is FlightMode.AUTO_LAND or not self.armed
        if still and descending_or_idle:
            self._still_since_us = (
                self._still_since_us if self._still_since_us is not None else now_us
            )
        else:
            self._still_since_us = None
        was_landed = self.landed
        if self.mode in (FlightMode.AUTO_TAKEOFF, FlightMode.OFFBOARD) and self.armed:
            self.landed = False
        elif (
            self._still_since_us is not None
            and now_us - self._still_since_us > c.landed_time_s * 1e6
        ):
            self.landed = True
        if self.landed and not was_landed:
            self._announce("Landing detected")
            self._landed_since_us = now_us
        if (self.armed and self.landed and self.mode is FlightMode.AUTO_LAND
                and self._landed_since_us is not None
                and now_us - self._landed_since_us > c.disarm_after_land_s * 1e6):  # fmt: skip
            self.disarm()

    def _announce(self, text: str) -> None:
        self.events.append(text)


def _moved(sp: TrajectorySetpoint, now_us: int, z: float, vz: float) -> TrajectorySetpoint:
    position = sp.position.copy()
    position[2] = z
    return TrajectorySetpoint(
        t_us=now_us, position=position, velocity=np.array([0.0, 0.0, vz]),
        acceleration=np.zeros(3), yaw=sp.yaw, joint_angles=sp.joint_angles,
        joint_rates=sp.joint_rates, joint_accelerations=sp.joint_accelerations,
    )  # fmt: skip
