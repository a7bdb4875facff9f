"""Commander: arming, flight modes and the failsafes that belong to them (PX4's commander).

A pure state machine: the firmware task feeds it the time and the vehicle state and asks
it for the setpoint the controllers should fly; MAVLink commands call its methods and get
an :class:`Answer` back: a :class:`Verdict` and a sentence for STATUSTEXT. The verdict
tells a refusal that may succeed later (``TEMPORARILY_REJECTED``: a missing setpoint
stream, the vehicle not landed yet) from one that cannot succeed now (``DENIED``: a failed
pre-arm check — the estimate not converged or a sensor stale, parameters not applied —,
a mode this commander lacks, arming disabled by the configuration, a takeoff target below
the vehicle). Pre-arm failures are DENIED because the MAVLink issue's contract says so;
PX4 answers them TEMPORARILY_REJECTED (a script that retries arming should retry both).

Modes carry PX4's custom-mode numbers (``main_mode``, ``sub_mode``) so that ground tools
read them as they read PX4's: POSCTL (3) holds position, OFFBOARD (6) flies the external
setpoint stream, AUTO (4) with sub-modes TAKEOFF (2), LOITER (3) and LAND (6).

Rules (PX4's, with PX4's parameter names in brackets):
- OFFBOARD is available while the last offboard setpoint is younger than
  ``offboard_loss_timeout`` [COM_OF_LOSS_T] and the estimate it needs is valid (PX4's
  ``offboardCheck.cpp``): one recent setpoint is enough, as MAVSDK sends one, switches and
  streams only then. If the stream stops for ``offboard_loss_timeout`` the failsafe action
  [COM_OBL_RC_ACT] runs: hold (loiter) for ``hold_before_land_s``, then land.
- Take-off handling (PX4's ``mc_pos_control/Takeoff``): armed, the vehicle spools up for
  ``spoolup_time`` [MPC_SPOOLUP_TIME], then is ready for take-off and stays on the ground
  (:attr:`Commander.idle`: the firmware then commands idle thrust, level) until a take-off
  is wanted — AUTO_TAKEOFF, or a setpoint ``takeoff_climb`` above the vehicle or climbing
  faster than ``takeoff_climb_rate`` (PX4's ``FlightTask::_checkTakeoff``). Landed again,
  it is ready for take-off again. A start in the air skips all this (PX4's COM_THROW_EN
  case): :meth:`Commander.arm` with ``in_air``.
- Arming needs the pre-arm checks to pass unless forced: a healthy estimate (converged,
  every sensor fresh — the health flags name what is not) and the firmware's checks
  (``preflight``); and ``arm_enabled``: a vehicle configured not to arm is never armed.
- In the air, :mod:`ams_fc.failsafe` watches for stale sensors, an unhealthy estimator,
  the geofence and divergence; each failure is announced and its action (hold, land,
  terminate) taken; :attr:`Commander.failsafe` names the active one.
- Takeoff climbs to a given local height, or ``takeoff_altitude`` [MIS_TAKEOFF_ALT] above
  the point where it was commanded (PX4: above home, which PX4 sets at arming).
- Land descends at ``land_speed`` [MPC_LAND_SPEED]. Ground contact (PX4's first land
  detector stage): the vehicle stopped descending (slower than half ``land_speed``, PX4's
  ``max_climb_rate``) while its thrust fell below ``landed_thrust`` of hover or the
  landing reference went on ``contact_gap`` below it; from then on
  :attr:`Commander.on_ground` tells the controllers to level and stop pushing sideways
  (the thrust direction means nothing once the feet carry the weight). Once landed (slow
  and still for ``landed_time_s``) the vehicle disarms after ``disarm_after_land_s``
  [COM_DISARM_LAND]. "Landed" ends when the take-off starts, or when the armed vehicle
  moves faster than 3 × ``landed_speed``.
  Without position aiding (``no_aiding``) the estimated velocity is IMU dead reckoning
  whose error grows with time, so — as PX4's land detector ignores vertical and horizontal
  movement without an altitude or position lock — contact and stillness are read from the
  commanded thrust instead: below ``landed_thrust`` of the hover thrust (PX4's low-throttle
  test) with the body turning slower than ``landed_rotation_deg`` [LNDMC_ROT_MAX]. A landing
  that is under way stays one: a further failsafe that lands does not restart it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Literal

import numpy as np

from ams_common.typed_config import require_positive
from ams_fc.estimation.health import FLAG_NO_AIDING
from ams_fc.failsafe import FailsafeConfig, FailsafeMonitor, Failure
from ams_fc.params import param
from ams_fc.topics import TrajectorySetpoint, VehicleState

__all__ = ["Answer", "Commander", "CommanderConfig", "FlightMode", "TakeoffState", "Verdict"]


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


class TakeoffState(Enum):
    """PX4's ``TakeoffState`` (mc_pos_control/Takeoff), in its order. PX4's ``rampup`` (the
    upward velocity limit raised over MPC_TKO_RAMP_T) has no state here: the climb is
    already limited, by AUTO_TAKEOFF's ``takeoff_speed`` and the setpoint shaper."""

    DISARMED = 0
    SPOOLUP = 1  # armed, the rotors spin up for ``spoolup_time``: idle thrust
    READY_FOR_TAKEOFF = 2  # on the ground at idle thrust until a take-off is wanted
    FLIGHT = 3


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
    offboard_loss_timeout: float = param(  # [COM_OF_LOSS_T]
        1.0, "Offboard setpoint loss timeout", "s", min=0.05, max=60.0
    )
    # Beyond PX4 (which flies a setpoint from its arrival): a SET_POSITION_TARGET_LOCAL_NED
    # whose time_boot_ms is in the vehicle's clock and at most this old is flown from its
    # stamp, carried forward along its own velocity and acceleration (ams_fc/gcs/setpoints.py).
    offboard_stamp_max: float = param(
        0.3, "Offboard setpoint stamp age flown from the stamp (0: from arrival)", "s",
        min=0.0, max=1.0,
    )  # fmt: skip
    offboard_loss_action: Literal["hold_then_land", "land", "hold"] = param(
        "hold_then_land", "Offboard loss action"
    )
    hold_before_land_s: float = param(
        5.0, "Hold time before landing (offboard loss)", "s", min=0.0, max=600.0
    )
    land_speed: float = param(  # [MPC_LAND_SPEED]
        0.5, "Landing descent speed", "m/s", min=0.1, max=3.0
    )
    takeoff_speed: float = param(
        1.0, "Take-off climb speed", "m/s", min=0.1, max=5.0
    )  # [MPC_TKO_SPEED]
    takeoff_altitude: float = param(  # above the arming point [MIS_TAKEOFF_ALT]
        2.5, "Default take-off altitude", "m", min=0.2, max=100.0
    )
    spoolup_time: float = param(  # [MPC_SPOOLUP_TIME]
        1.0, "Idle after arming before a take-off can start (spool-up)", "s", min=0.0, max=10.0
    )
    # A setpoint this far above the vehicle (m), or climbing this fast (m/s), asks for the
    # take-off (PX4's FlightTask::_checkTakeoff: 0.2 m, 0.3 m/s); less is noise on the ground.
    takeoff_climb: float = param(
        0.2, "Setpoint height above the vehicle that asks for the take-off", "m", min=0.01,
        max=10.0,
    )  # fmt: skip
    takeoff_climb_rate: float = param(
        0.3, "Setpoint climb rate that asks for the take-off", "m/s", min=0.01, max=10.0
    )
    landed_speed: float = param(  # slower than this counts as still
        0.1, "Landed detection speed", "m/s", min=0.01, max=1.0
    )
    landed_time_s: float = param(1.0, "Landed detection time", "s", min=0.05, max=10.0)
    # A descent the ground stops drives the thrust down (PX4: 30 % of the way from idle to
    # hover is "low throttle", with idle ≈ 0 here): ground contact in a landing, and
    # without position aiding the landed test itself.
    landed_thrust: float = param(
        0.3, "Landed detection low thrust (fraction of hover)", min=0.01, max=1.0
    )
    landed_rotation_deg: float = param(  # [LNDMC_ROT_MAX]
        20.0, "Landed detection body rate", "deg/s", min=1.0, max=360.0
    )
    contact_gap: float = param(  # see the module's rules
        0.1, "Ground contact gap under the landing reference", "m", min=0.01, max=1.0
    )
    disarm_after_land_s: float = param(  # [COM_DISARM_LAND]
        2.0, "Disarm delay after landing (0: at once)", "s", min=0.0, max=60.0
    )
    arm_enabled: bool = param(  # False: this vehicle must not arm (bench, HIL set-up)
        True, "Arming allowed"
    )

    def __post_init__(self) -> None:
        for name in (
            "offboard_loss_timeout",
            "takeoff_climb",
            "takeoff_climb_rate",
            "land_speed",
            "takeoff_speed",
            "takeoff_altitude",
            "landed_speed",
            "landed_time_s",
            "contact_gap",
            "landed_thrust",
            "landed_rotation_deg",
        ):
            require_positive(getattr(self, name), name)  # fmt: skip
        require_positive(self.hold_before_land_s, "hold_before_land_s", allow_zero=True)
        require_positive(self.offboard_stamp_max, "offboard_stamp_max", allow_zero=True)
        require_positive(self.disarm_after_land_s, "disarm_after_land_s", allow_zero=True)
        require_positive(self.spoolup_time, "spoolup_time", allow_zero=True)


class Commander:
    def __init__(
        self,
        config: CommanderConfig | None = None,
        failsafe: FailsafeConfig | None = None,
        preflight: Callable[[], list[str]] = list,
    ) -> None:
        """``preflight`` lists what the rest of the firmware finds wrong before arming
        (parameters not applied, a vehicle that cannot hover): each item denies arming."""
        self.config = config or CommanderConfig()
        self.monitor = FailsafeMonitor(failsafe)
        self._preflight = preflight
        # The active failsafe (its announcement), None when there is none: HEARTBEAT shows
        # MAV_STATE_CRITICAL while it lasts. A mode the operator commands ends it.
        self.failsafe: str | None = None
        self.armed = False
        self.mode = FlightMode.POSCTL
        self.landed = True
        self.ground_contact = False
        self.events: list[str] = []  # announcements (STATUSTEXT) not yet sent
        self.takeoff_state = TakeoffState.DISARMED
        self._armed_since_us = 0
        self._offboard_sp: TrajectorySetpoint | None = None
        self._offboard_sp_us: int | None = None  # when the last offboard setpoint arrived
        self._hold: TrajectorySetpoint | None = None
        self._mode_since_us = 0
        self._still_since_us: int | None = None
        self._landed_since_us: int | None = None
        self._land_after_hold = False  # the offboard-loss action hold_then_land is under way
        self._last_state: VehicleState | None = None
        self._takeoff_z: float | None = None  # the takeoff's target height, local NWU z
        self._land_z: float | None = None  # the landing reference's height, local NWU z

    @property
    def idle(self) -> bool:
        """Armed and not taking off yet (spool-up, ready for take-off): the firmware commands
        idle thrust, level, instead of the setpoint (PX4: a setpoint of no thrust)."""
        return self.armed and self.takeoff_state is not TakeoffState.FLIGHT

    @property
    def on_ground(self) -> bool:
        """Landed, or touching down: the controllers level and their adaptation holds."""
        return self.landed or self.ground_contact

    # -- commands ------------------------------------------------------------------------
    def arm(self, now_us: int, force: bool = False, in_air: bool = False) -> Answer:
        """``in_air``: the vehicle is already flying (a run that starts in the air), so the
        take-off handling starts in FLIGHT (PX4's skip_takeoff)."""
        if self.armed:
            return _accepted("already armed")
        if not self.config.arm_enabled:  # even forced: the configuration says never
            return _denied("Arming denied: arming is disabled in this vehicle's configuration")
        if not force:
            problems = self.preflight_problems()
            if problems:  # the contract: DENIED (PX4 answers TEMPORARILY_REJECTED)
                return _denied(f"Arming denied: {'; '.join(problems)}")
        self.armed = True
        self._armed_since_us = now_us
        self.takeoff_state = TakeoffState.FLIGHT if in_air else TakeoffState.SPOOLUP
        self.failsafe = None
        self.monitor.reset()
        self._hold = None
        self._announce("Armed")
        return _accepted("armed")

    def disarm(self, force: bool = False) -> Answer:
        if not self.armed:
            return _accepted("already disarmed")
        if not force and not self.landed:
            return _later("Disarming denied: not landed")
        self.armed = False
        self.takeoff_state = TakeoffState.DISARMED
        self.failsafe = None
        self._announce("Disarmed" + (" (forced)" if force else ""))
        return _accepted("disarmed")

    def set_mode(self, mode: FlightMode, now_us: int) -> Answer:
        if mode is FlightMode.OFFBOARD:
            problem = self._offboard_unavailable(now_us)
            if problem is not None:
                return _later(f"Switching to Offboard denied: {problem}")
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
        self._offboard_sp_us = now_us

    def fail(self, failure: Failure, now_us: int) -> None:
        """A failure found outside the commander's task (a firmware task that keeps
        raising): announced and acted on as the monitor's own."""
        self._fail(failure.text, failure.action, now_us)

    # -- the task ------------------------------------------------------------------------
    def update(
        self, now_us: int, state: VehicleState, thrust_ratio: float | None = None
    ) -> TrajectorySetpoint | None:
        """The setpoint to fly now, or None when the outputs must be off (disarmed).

        ``thrust_ratio``: the last commanded collective thrust over the hover thrust (PX4's
        land detector reads the thrust setpoint); None when unknown. While :attr:`idle` the
        setpoint is what the vehicle would fly once it takes off; whether it asks for the
        take-off decides the take-off state."""
        sp = self._setpoint(now_us, state, thrust_ratio)
        if sp is not None:
            self._update_takeoff(now_us, state, sp)
        return sp

    def _setpoint(
        self, now_us: int, state: VehicleState, thrust_ratio: float | None
    ) -> TrajectorySetpoint | None:
        self._last_state = state
        self._detect_landed(now_us, state, thrust_ratio)
        if not self.armed:
            return None
        c = self.config
        offboard = self.mode is FlightMode.OFFBOARD
        if (
            offboard
            and self._offboard_sp_us is not None
            and (now_us - self._offboard_sp_us > c.offboard_loss_timeout * 1e6)
        ):
            action = c.offboard_loss_action
            self._fail("Failsafe: offboard setpoints lost", action, now_us)
            self._land_after_hold = action == "hold_then_land"
        elif self._check_failures(now_us, state) is None and offboard:
            return self._offboard_sp
        if not self.armed:
            return None  # a failsafe terminated the flight
        held_long_enough = now_us - self._mode_since_us > c.hold_before_land_s * 1e6
        if self.mode is FlightMode.AUTO_LOITER and self._land_after_hold and held_long_enough:
            self._enter(FlightMode.AUTO_LAND, now_us, failsafe=self.failsafe)
        hold = self._hold_setpoint(now_us, state)
        t = (now_us - self._mode_since_us) * 1e-6
        if self.mode is FlightMode.AUTO_LAND:
            self._land_z = z = hold.position[2] - c.land_speed * t
            return _moved(hold, now_us, z, -c.land_speed)
        if self.mode is FlightMode.AUTO_TAKEOFF:
            if self.idle:  # the climb starts from the ground when the rotors are up
                self._mode_since_us, t = now_us, 0.0
            target = self._takeoff_z
            if target is None:
                target = hold.position[2] + c.takeoff_altitude
            z = min(hold.position[2] + c.takeoff_speed * t, target)
            if z >= target:
                self._enter(FlightMode.AUTO_LOITER, now_us)
            return _moved(hold, now_us, z, c.takeoff_speed if z < target else 0.0)
        return hold

    # -- internals -----------------------------------------------------------------------
    def _update_takeoff(self, now_us: int, state: VehicleState, sp: TrajectorySetpoint) -> None:
        """PX4's ``TakeoffHandling::updateTakeoffState``: spool-up, then ready for take-off
        until ``sp`` asks for one; landed again, ready again."""
        c = self.config
        spooled = now_us - self._armed_since_us >= c.spoolup_time * 1e6
        if self.takeoff_state is TakeoffState.SPOOLUP and spooled:
            self.takeoff_state = TakeoffState.READY_FOR_TAKEOFF
        if self.takeoff_state is TakeoffState.READY_FOR_TAKEOFF:
            here = sp.at(now_us)
            above = here.position[2] - state.position[2] > c.takeoff_climb
            climbs = above or here.velocity[2] > c.takeoff_climb_rate
            if self.mode is FlightMode.AUTO_TAKEOFF or climbs:
                self.takeoff_state = TakeoffState.FLIGHT
                self.landed = False
                self._still_since_us = None
        elif self.takeoff_state is TakeoffState.FLIGHT and self.landed:
            self.takeoff_state = TakeoffState.READY_FOR_TAKEOFF

    def _enter(self, mode: FlightMode, now_us: int, failsafe: str | None = None) -> None:
        """Switch mode; ``failsafe`` is the failsafe it serves (None: a commanded mode,
        which ends any failsafe)."""
        if mode is not self.mode:
            self._announce(f"Mode: {mode.name}")
        self.failsafe = failsafe
        if failsafe is None:
            self._land_after_hold = False
        self.mode = mode
        self._mode_since_us = now_us
        self._hold = None  # re-anchored at the state when next asked
        self._land_z = None
        self._takeoff_z = None  # a takeoff sets its own target after entering

    def preflight_problems(self) -> list[str]:
        """PX4's pre-arm checks: an estimate that has converged on fresh sensor data (its
        health flags name the stale sensor or the unconverged state), and the firmware's
        own checks (parameters). Empty: an arm request passes them (SYS_STATUS says so
        with its PREARM_CHECK health bit, as PX4's does)."""
        state = self._last_state
        problems = list(self._preflight())
        if state is None:
            problems.insert(0, "estimator not ready (no estimate yet)")
        elif not state.healthy:
            problems.insert(0, f"estimator not ready ({', '.join(sorted(state.flags))})")
        return problems

    def _check_failures(self, now_us: int, state: VehicleState) -> Failure | None:
        """In the air: the monitor's new failure, acted on (announced, mode changed)."""
        if self.landed:
            return None
        sp = self._offboard_sp if self.mode is FlightMode.OFFBOARD else None
        failure = self.monitor.check(now_us, state, sp)
        if failure is not None:
            self._fail(failure.text, failure.action, now_us)
        return failure

    def _fail(self, text: str, action: str, now_us: int) -> None:
        """Announce a failsafe and do its action: hold (loiter here), land, or terminate."""
        self._announce(text)
        if action == "terminate":
            self.disarm(force=True)
            self.failsafe = text
        elif self.mode is FlightMode.AUTO_LAND:
            # A landing under way goes on from where it is: re-entering would re-anchor the
            # descent at the estimate, and a hold never stops a landing.
            self.failsafe = text
        elif action == "land":
            self._enter(FlightMode.AUTO_LAND, now_us, failsafe=text)
        else:  # hold, hold_then_land
            self._enter(FlightMode.AUTO_LOITER, now_us, failsafe=text)

    def _hold_setpoint(self, now_us: int, state: VehicleState) -> TrajectorySetpoint:
        if self._hold is None:
            joints = state.joint_angles
            if self._offboard_sp is not None:
                joints = self._offboard_sp.joint_angles
            self._hold = TrajectorySetpoint(
                t_us=now_us, position=state.position.copy(), velocity=np.zeros(3),
                acceleration=np.zeros(3), yaw=float(state.euler[2]), joint_angles=joints.copy(),
                joint_rates=np.zeros(2), joint_accelerations=np.zeros(2), position_only=True,
            )  # fmt: skip
        return self._hold

    def _offboard_unavailable(self, now_us: int) -> str | None:
        """Why OFFBOARD cannot be entered now, None if it can (PX4's ``offboardCheck.cpp``):
        a setpoint younger than COM_OF_LOSS_T, and a valid estimate to fly it on."""
        last = self._offboard_sp_us
        if last is None or now_us - last > self.config.offboard_loss_timeout * 1e6:
            return "no offboard setpoint stream (none within COM_OF_LOSS_T)"
        state = self._last_state
        if state is None or not state.healthy:
            return "no valid position estimate"
        return None

    def _detect_landed(self, now_us: int, state: VehicleState, thrust_ratio: float | None) -> None:
        c = self.config
        low_thrust = thrust_ratio is not None and thrust_ratio < c.landed_thrust
        if FLAG_NO_AIDING in state.flags:
            # Dead reckoning: the velocity says nothing after a while; the thrust and the
            # gyro do (module docstring). A low thrust in a landing is the ground carrying
            # the weight; moving is never declared from the estimate.
            turning = float(np.linalg.norm(state.omega_body)) > np.radians(c.landed_rotation_deg)
            still = stopped = below_reference = low_thrust and not turning
            moving = False
        else:
            speed = float(np.linalg.norm(state.velocity))
            still = speed < c.landed_speed
            # Stopped by the ground: slower than half the landing speed (PX4's land
            # detector's max_climb_rate), not the landed test's stillness — the touchdown's
            # bounce reads as 0.1–0.15 m/s on the estimate and must not end the contact.
            stopped = abs(float(state.velocity[2])) < 0.5 * c.land_speed
            gap = None if self._land_z is None else state.position[2] - self._land_z
            # PX4's ground contact: "low throttle" or "hit ground" (here: left above the
            # landing reference), either with no vertical movement. The thrust is the
            # faster sign: a stiff vertical loop drops it within 50 ms of the touchdown,
            # long before the reference is a gap below.
            below_reference = low_thrust or (gap is not None and gap > c.contact_gap)
            moving = speed > 3.0 * c.landed_speed
        descending_or_idle = self.mode is FlightMode.AUTO_LAND or not self.armed
        if still and descending_or_idle:
            self._still_since_us = (
                self._still_since_us if self._still_since_us is not None else now_us
            )
        else:
            self._still_since_us = None
        self.ground_contact = (
            self.armed and self._land_z is not None and stopped and below_reference
        )
        was_landed = self.landed
        flying = self.takeoff_state is TakeoffState.FLIGHT and self.mode in (
            FlightMode.AUTO_TAKEOFF,
            FlightMode.OFFBOARD,
        )
        # Moving faster than 3× the still speed while armed is flight, whatever the mode
        # (a hold after a lift-off, a landing started in the air).
        if self.armed and (flying or moving):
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
